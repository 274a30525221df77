"""Stride matching: the gait tunes its mask so each stable pose re-touches the last one's spots.

Why: a stable pose's wall contours are splines through the few apexes where the sinusoid
presses on the walls (about 0.8 m apart on each wall). Consecutive stable poses are matched
against each other, and between apexes a rough wall is unknown. If one gait cycle moves the
body by a whole in-tube wavelength, every apex lands where an apex of the previous stable pose
was, both contours pass through the same wall points, and the match compares like with like.
With the paper's mask (sigma2 = 9) the stride is one wavelength at wall friction 0.05-0.6
(0.77-0.79 m against a 0.79 m wavelength, straight 0.42 m tube), but only 0.64 m at the default
friction 0.9: each apex lands 12-15 cm behind an old one. The stride depends on the friction
and on sigma2 (the width of the mask's leading Gaussian: 0.86 / 0.80 / 0.72 / 0.64 m at sigma2
6 / 7 / 8 / 9 and friction 0.9; 0.99 / 0.91 / 0.85 / 0.77 m at friction 0.3), so no fixed
sigma2 matches every tube.

So the robot measures, from its own joint angles only, how far the apexes of this stable pose
lie from those of the previous one (`apex_offset`; the two poses are placed by the estimator's
self-posture motion model over the cycle), and changes sigma2 for the next cycle by a
proportional step (`StrideMatcher`). sigma2 only shapes the mask inside the moving band, and
the band is empty at the cycle's reset, so the change is seamless.

This is the robot's controller, so it lives in `sim`; it uses the estimator's proprioceptive
building blocks (motion model, sinusoid features), never ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from proprioslam.contour import ContourError, find_sinusoid_features
from proprioslam.motion_model import MotionModelConfig, estimate_motion
from proprioslam.robot import RobotModel, transform_points

__all__ = [
    "StrideMatchingConfig",
    "StrideMatcher",
    "apex_offset",
    "apexes_world",
    "true_apex_offsets",
]


@dataclass(frozen=True)
class StrideMatchingConfig:
    """The controller's settings (`GaitConfig.stride_matching`; None there: the paper's mask)."""

    gain: float = 0.6  # share of the measured offset corrected per cycle
    # the apex offset to hold (m): 0 re-touches the last stable pose's spots; a few cm behind
    # (< 0) spreads the touched spots along the wall over the cycles (more contact coverage)
    # at the cost of consecutive contours through different wall points
    target_offset_m: float = 0.0
    # d stride / d sigma2 (m): measured -0.06 to -0.08 between sigma2 6 and 9 (see module doc)
    stride_per_sigma2_m: float = -0.07
    sigma2_min: float = 5.0  # keep the leading Gaussian no narrower than the trailing one
    sigma2_max: float = 12.0
    max_step: float = 1.5  # largest sigma2 change in one cycle
    rest_average_s: float = 0.4  # posture averaged over this much of the rest before the reset
    history_s: float = 2.5  # samples kept before the previous reset (the motion model warms up)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.gain) and 0.0 < self.gain <= 1.0):
            raise ValueError(f"stride matching gain must be in (0, 1], got {self.gain!r}")
        if not (math.isfinite(self.stride_per_sigma2_m) and self.stride_per_sigma2_m < 0):
            raise ValueError("stride_per_sigma2_m must be < 0 (a wider band shortens the step)")
        if not 0 < self.sigma2_min <= self.sigma2_max:
            raise ValueError("need 0 < sigma2_min <= sigma2_max")
        if not (math.isfinite(self.target_offset_m) and abs(self.target_offset_m) < 0.3):
            raise ValueError(f"target_offset_m must be within +-0.3 m, got {self.target_offset_m}")
        if not self.max_step > 0 or not self.rest_average_s > 0 or not self.history_s > 0:
            raise ValueError("max_step, rest_average_s and history_s must be positive")


def apexes_world(q: np.ndarray, pose: np.ndarray, robot: RobotModel) -> tuple[np.ndarray, ...]:
    """The posture's peaks and troughs (left and right wall apexes, tail end first), placed by
    the robot pose ``pose``."""
    f = find_sinusoid_features(np.asarray(q, dtype=float), robot)
    return transform_points(pose, f.peak_points), transform_points(pose, f.trough_points)


def apex_offset(
    old: tuple[np.ndarray, np.ndarray], new: tuple[np.ndarray, np.ndarray]
) -> float | None:
    """Median signed distance (m) from each new apex to the nearest old apex on the same wall,
    along that wall (positive: the new one lies ahead, towards the head); None if no pair.

    The wall's direction at an old apex is the chord between its old neighbours (tail to
    head), so bends are followed. An apex farther than half the apex spacing from every old
    one has no partner (the body's ends reach new wall).
    """
    offsets = []
    for a, b in zip(old, new, strict=True):
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        if a.shape[0] < 2 or b.shape[0] == 0:
            continue
        spacing = float(np.median(np.linalg.norm(np.diff(a, axis=0), axis=1)))
        for p in b:
            k = int(np.argmin(np.linalg.norm(a - p, axis=1)))
            lo, hi = max(k - 1, 0), min(k + 1, a.shape[0] - 1)
            d = a[hi] - a[lo]
            d = d / np.linalg.norm(d)
            along = float(np.dot(p - a[k], d))
            if abs(along) <= 0.5 * spacing:
                offsets.append(along)
    return float(np.median(offsets)) if offsets else None


def true_apex_offsets(
    samples: list, robot: RobotModel, cycle_time_s: float, cycles: int
) -> list[float | None]:
    """The apex offset of every completed cycle as the TRUE poses give it: the rest postures
    at the start and at each cycle's end (the controller's reset sample) placed by the
    simulator's middle-segment poses. For checking the controller (tests, bench), never by it.
    ``samples``: the simulator's `Sample`s of the run, in order."""
    t = np.array([s.t for s in samples])
    ends = [0] + [int(np.searchsorted(t, (c + 1) * cycle_time_s - 1e-9)) for c in range(cycles)]
    placed = [
        apexes_world(samples[k].measured, samples[k].segment_poses[robot.middle], robot)
        for k in ends
    ]
    return [apex_offset(a, b) for a, b in zip(placed[:-1], placed[1:], strict=True)]


@dataclass
class StrideMatcher:
    """Per-cycle controller: feed it every sample, ask it for the next cycle's sigma2."""

    robot: RobotModel
    sigma2: float  # the mask's sigma2 for the cycle now running
    cfg: StrideMatchingConfig = field(default_factory=StrideMatchingConfig)
    motion_cfg: MotionModelConfig = field(default_factory=MotionModelConfig)
    sigma2_history: list[float] = field(default_factory=list)  # per completed cycle
    offset_history: list[float | None] = field(default_factory=list)  # measured at its end
    _t: list[float] = field(default_factory=list, repr=False)
    _q: list[np.ndarray] = field(default_factory=list, repr=False)
    _mask: list[np.ndarray] = field(default_factory=list, repr=False)
    _prev_reset: int | None = field(default=None, repr=False)  # sample index in the buffers

    def add(self, t: float, measured: np.ndarray, mask: np.ndarray) -> None:
        """One control tick's sensed joint angles and the mask that was commanded."""
        self._t.append(float(t))
        self._q.append(np.asarray(measured, dtype=float))
        self._mask.append(np.asarray(mask, dtype=float))
        if self._prev_reset is None and self._t[-1] - self._t[0] >= self.cfg.rest_average_s:
            # the gait starts from the full sinusoid, at rest: the first cycle is measured
            # from here (the band has not yet bent the head joints)
            self._prev_reset = len(self._t) - 1

    def _rest_posture(self, end: int) -> np.ndarray:
        t = np.asarray(self._t)
        start = int(np.searchsorted(t, t[end] - self.cfg.rest_average_s))
        return np.mean(self._q[start : end + 1], axis=0)

    def cycle_done(self) -> float:
        """The cycle ended at the last sample added: measure, and return the next sigma2."""
        end = len(self._t) - 1
        offset = None
        if self._prev_reset is not None and end > self._prev_reset:
            offset = self._measure(self._prev_reset, end)
        self.sigma2_history.append(self.sigma2)
        self.offset_history.append(offset)
        if offset is not None:
            error = offset - self.cfg.target_offset_m
            step = self.cfg.gain * error / -self.cfg.stride_per_sigma2_m
            step = float(np.clip(step, -self.cfg.max_step, self.cfg.max_step))
            lo, hi = self.cfg.sigma2_min, self.cfg.sigma2_max
            self.sigma2 = float(np.clip(self.sigma2 + step, lo, hi))
        # keep only what the next measurement needs: from history_s before this reset
        t = np.asarray(self._t)
        keep = int(np.searchsorted(t, t[end] - self.cfg.history_s))
        del self._t[:keep], self._q[:keep], self._mask[:keep]
        self._prev_reset = end - keep
        return self.sigma2

    def _measure(self, a: int, b: int) -> float | None:
        run = SimpleNamespace(
            t=np.asarray(self._t),
            measured=np.asarray(self._q),
            mask=np.asarray(self._mask),
            robot=self.robot,
        )
        try:
            motion = estimate_motion(run, self.motion_cfg)
        except ValueError:
            return None
        if motion.gap[a] or motion.gap[b]:
            return None  # no anchor at a rest: the two poses are not tied together
        try:
            old = apexes_world(self._rest_posture(a), motion.poses[a], self.robot)
            new = apexes_world(self._rest_posture(b), motion.poses[b], self.robot)
        except ContourError:
            return None
        return apex_offset(old, new)
