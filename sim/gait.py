"""Concertina gait: the paper's Algorithm 1 and control mask f_mask (section III).

Algorithm 1 sets joint ``i`` to ``jointAmp * sin(i * interval) * f_mask(i, t)``. The mask
position ``t`` is in joint units and advances at ``mask_speed`` joints per second from the head
(joint 0) towards the tail: the straightened band between the two Gaussians travels down the
body and the snake moves head first. Once ``t`` reaches ``reset`` (default ``n + T``, when every
joint's mask is back at 1) it starts again at 0; ``t = 0`` and ``t = reset`` give the same full
sinusoid, so the reset is seamless. Joint angles follow ``proprioslam.robot``:
``q[j] = heading(seg j) - heading(seg j + 1)``, joint 0 at the head.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from sim.stride_matching import StrideMatchingConfig

__all__ = [
    "GAITS",
    "GaitConfig",
    "commanded_angles",
    "f_mask",
    "gait_config",
    "gaussian",
    "joint_values",
]

# `record --gait` / `sweep --gait`: the mask re-tuned every cycle (default), or the paper's
GAITS = ("stride-matched", "paper")


@dataclass(frozen=True)
class GaitConfig:
    """Gait parameters (paper values by default); ``T`` and ``reset`` scale with n if None.

    ``stride_matching`` (on by default; None is the paper's fixed mask) lets the controller
    re-tune ``sigma2`` every cycle so that the step is a whole in-tube wavelength
    (`sim.stride_matching`); ``sigma2`` is then the first cycle's value.
    """

    joint_amp_deg: float = 70.0  # jointAmp
    interval: float = 2.0 * math.pi / 8.0  # sampling interval of the static sinusoid (rad)
    peak_distance: float | None = None  # T, joints between the Gaussian peaks; None: 0.9 n
    sigma1: float = 5.0
    sigma2: float = 9.0
    mask_speed: float = 8.0  # joints per second
    reset: float | None = None  # mask position (joints) where it restarts at 0; None: n + T
    stride_matching: StrideMatchingConfig | None = field(default_factory=StrideMatchingConfig)

    def __post_init__(self) -> None:
        if not self.mask_speed > 0:
            raise ValueError(f"mask_speed must be positive, got {self.mask_speed}")
        if self.sigma1 <= 0 or self.sigma2 <= 0:
            raise ValueError("sigma1 and sigma2 must be positive")
        if self.stride_matching is not None and not isinstance(
            self.stride_matching, StrideMatchingConfig
        ):
            raise ValueError("stride_matching must be a StrideMatchingConfig or None")

    def T(self, n_segments: int) -> float:
        """Distance between the Gaussian peaks, in joints (paper: T = 0.9 n)."""
        return 0.9 * n_segments if self.peak_distance is None else float(self.peak_distance)

    def reset_at(self, n_segments: int) -> float:
        """Mask position at which it resets to 0 (default n + T)."""
        if self.reset is not None:
            return float(self.reset)
        return n_segments + self.T(n_segments)

    def cycle_time(self, n_segments: int) -> float:
        """Seconds per gait cycle (one sweep of the mask)."""
        return self.reset_at(n_segments) / self.mask_speed

    def to_dict(self, n_segments: int | None = None) -> dict:
        """The `gait` metadata record; with ``n_segments`` also the resolved T, reset, period."""
        d = asdict(self)
        d["jointAmp"] = self.joint_amp_deg
        if n_segments is not None:
            d["T"] = self.T(n_segments)
            d["reset_at"] = self.reset_at(n_segments)
            d["cycle_time_s"] = self.cycle_time(n_segments)
        return d


def gait_config(name: str | None = None, **kw: object) -> GaitConfig:
    """The gait called ``name`` (one of `GAITS`; None: the default), other fields from ``kw``.

    "paper" is Algorithm 1 with the paper's fixed mask; "stride-matched" re-tunes sigma2 every
    cycle (`sim.stride_matching`). Unknown names are a ValueError with a one-line message.
    """
    if name is not None and name not in GAITS:
        raise ValueError(f"unknown gait {name!r}: choose from {', '.join(GAITS)}")
    if name == "paper":
        kw["stride_matching"] = None
    return GaitConfig(**kw)  # type: ignore[arg-type]


def gaussian(x: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    """The paper's G(x, mu, sigma) = 1.5 exp(-(x - mu)^2 / (2 sigma^2))."""
    return 1.5 * np.exp(-((np.asarray(x, dtype=float) - mu) ** 2) / (2.0 * sigma**2))


def f_mask(i: np.ndarray, t: float, T: float, sigma1: float, sigma2: float) -> np.ndarray:
    """The control mask at joints ``i`` and mask position ``t`` (paper, section III)."""
    i = np.asarray(i, dtype=float)
    h = np.minimum(1.0, np.maximum(gaussian(i, t - T, sigma1), gaussian(i, t, sigma2)))
    return np.where((i < t - T) | (i > t), 1.0, h)


def joint_values(cfg: GaitConfig, n_joints: int) -> np.ndarray:
    """Algorithm 1's static sinusoid, jointAmp * sin(i * interval), in radians."""
    i = np.arange(n_joints)
    return np.radians(cfg.joint_amp_deg) * np.sin(i * cfg.interval)


def mask_position(cfg: GaitConfig, n_segments: int, time: float) -> float:
    """Mask position ``t`` (joints) at gait time ``time`` (s), wrapped at the reset."""
    return (cfg.mask_speed * time) % cfg.reset_at(n_segments)


def commanded_angles(
    cfg: GaitConfig, n_segments: int, time: float
) -> tuple[np.ndarray, np.ndarray]:
    """Servo targets and mask at gait time ``time``: ``(jointVal * f_mask, f_mask)``."""
    n_joints = n_segments - 1
    t = mask_position(cfg, n_segments, time)
    mask = f_mask(np.arange(n_joints), t, cfg.T(n_segments), cfg.sigma1, cfg.sigma2)
    return joint_values(cfg, n_joints) * mask, mask
