"""Stable sinusoid poses: the rest states of the concertina gait (paper, Section V, Fig. 5).

A stable pose is a time when the whole body is a still, anchored sinusoid. It is found from
the log alone, not from the gait's timing, so a real robot's log and other gaits work:

1. every joint is still: its joint-angle variance over a sliding window (centred, ``window``
   samples, as the reference-point rule of the motion model) is below ``max_variance_rad2``;
2. the control mask is ~1 everywhere (at least ``min_mask`` on a ``min_mask_fraction`` of the
   joints): every joint holds its full sinusoid, nothing is being moved;
3. both hold for at least ``min_duration_s`` (one rest state = one maximal such interval);
4. the body is anchored at the chosen sample: the motion model has no gap there and at least
   ``min_active_fraction`` of the joints are active reference points;
5. the posture is a sinusoid: its contours (peaks, troughs, centreline) can be extracted.

One stable pose per rest state, at the middle sample of the interval (farthest from the
motion before and after), with the posture averaged over the interval to beat sensor noise.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from proprioslam.contour import ContourConfig, ContourError, Contours, extract_contours
from proprioslam.kernels import stable_pose as _kernels

__all__ = [
    "RestState",
    "StablePose",
    "StablePoseConfig",
    "detect_rest_states",
    "detect_stable_poses",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StablePoseConfig:
    """How rest states are told apart from motion in the joint log."""

    window: int = 20  # samples in the centred sliding joint-variance window
    max_variance_rad2: float = 1e-4  # every joint's window variance must be below this
    min_mask: float = 0.98  # the control mask counts as 1 from here
    min_mask_fraction: float = 1.0  # share of joints whose mask must be ~1
    min_duration_s: float = 0.5  # shortest rest state
    min_active_fraction: float = 0.5  # share of joints that are active reference points

    def __post_init__(self) -> None:
        if self.window < 2:
            raise ValueError(f"stable pose window must be >= 2 samples, got {self.window}")
        if not self.max_variance_rad2 > 0:
            raise ValueError("stable pose max_variance_rad2 must be positive")
        for name in ("min_mask_fraction", "min_active_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"stable pose {name} must be in [0, 1]")


@dataclass
class RestState:
    """A maximal interval of samples ``[start, stop)`` when the whole body is still."""

    start: int
    stop: int
    t_start: float
    t_stop: float

    @property
    def middle(self) -> int:
        return (self.start + self.stop - 1) // 2


@dataclass
class StablePose:
    """A stable sinusoid pose: sample ``index`` of the run, its posture and wall contours."""

    index: int  # sample index into the run (the motion model's pose there is this pose)
    t: float
    q: np.ndarray  # (n-1,) posture, averaged over the rest state
    contours: Contours  # in this pose's body frame
    t_start: float = float("nan")  # the rest state it was taken from
    t_stop: float = float("nan")
    meta: dict = field(default_factory=dict)


def window_variance(q: np.ndarray, window: int) -> np.ndarray:
    """Centred sliding-window variance of every joint, ``(N, J)``; windows clip at the ends.

    Running sums of q and q^2 (sequential, as ``np.cumsum``), differenced over each window;
    compiled (`kernels/stable_pose.pyx`): on a 20 m log the numpy version was a fifth of the
    stage. tests/test_stable_pose_variance.py holds it to the numpy formula bit for bit.
    """
    q = np.ascontiguousarray(q, dtype=float)
    if q.ndim != 2:
        raise ValueError(f"window_variance needs (N, J) joint angles, got {q.shape}")
    return _kernels.window_variance(q, int(window))


def detect_rest_states(run, cfg: StablePoseConfig | None = None) -> list[RestState]:
    """Intervals when every joint is still and the mask is ~1 everywhere (steps 1-3)."""
    cfg = cfg or StablePoseConfig()
    t = np.asarray(run.t, dtype=float)
    q = np.asarray(run.measured, dtype=float)
    mask = np.asarray(run.mask, dtype=float)
    if t.size == 0:
        return []
    still = np.all(window_variance(q, cfg.window) < cfg.max_variance_rad2, axis=1)
    full = np.mean(mask >= cfg.min_mask, axis=1) >= cfg.min_mask_fraction - 1e-12
    ok = still & full
    edges = np.diff(np.r_[0, ok.astype(np.int8), 0])
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    out = []
    for a, b in zip(starts, stops, strict=True):
        if t[b - 1] - t[a] >= cfg.min_duration_s:
            out.append(RestState(int(a), int(b), float(t[a]), float(t[b - 1])))
    return out


def detect_stable_poses(
    run, motion, cfg: StablePoseConfig | None = None, contour_cfg: ContourConfig | None = None
) -> list[StablePose]:
    """One stable pose per anchored rest state whose posture is a sinusoid (steps 1-5).

    ``motion`` (a MotionEstimate: ``active``, ``gap``) may be None to skip the anchoring check.
    """
    cfg = cfg or StablePoseConfig()
    contour_cfg = contour_cfg or ContourConfig()
    q_all = np.asarray(run.measured, dtype=float)
    poses: list[StablePose] = []
    for rest in detect_rest_states(run, cfg):
        i = rest.middle
        if motion is not None:
            if bool(np.asarray(motion.gap)[i]):
                log.info("rest state at t=%.2f s skipped: no reference point", rest.t_start)
                continue
            active = float(np.mean(np.asarray(motion.active)[i]))
            if active < cfg.min_active_fraction:
                log.info(
                    "rest state at t=%.2f s skipped: %.0f%% joints anchored",
                    rest.t_start,
                    100 * active,
                )
                continue
        q = q_all[rest.start : rest.stop].mean(axis=0)
        try:
            contours = extract_contours(q, run.robot, contour_cfg)
        except ContourError as exc:
            log.info("rest state at t=%.2f s skipped: %s", rest.t_start, exc)
            continue
        poses.append(
            StablePose(
                index=i,
                t=float(np.asarray(run.t)[i]),
                q=q,
                contours=contours,
                t_start=rest.t_start,
                t_stop=rest.t_stop,
            )
        )
    return poses
