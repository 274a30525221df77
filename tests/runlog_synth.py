"""Synthetic concertina-like runs for log tests and the log I/O bench (no simulator needed).

The samples look like a real run where it matters for the log: the commanded angles follow the
paper's Algorithm 1 and f_mask, the measured angles lag them with seeded noise, and the
ground-truth segment poses come from the robot's kinematics on a slowly advancing base.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from proprioslam.robot import RobotModel, compose


@dataclass
class SyntheticSample:
    t: float
    measured: np.ndarray
    commanded: np.ndarray
    mask: np.ndarray
    segment_poses: np.ndarray


def f_mask(n_joints: int, phase: float, n_segments: int) -> np.ndarray:
    """The paper's control mask (two Gaussians clamped at 1, unit steps outside)."""
    i = np.arange(n_joints, dtype=float)
    big_t = 0.9 * n_segments

    def g(x: np.ndarray, mu: float, sigma: float) -> np.ndarray:
        return 1.5 * np.exp(-((x - mu) ** 2) / (2.0 * sigma**2))

    h = np.minimum(1.0, np.maximum(g(i, phase - big_t, 5.0), g(i, phase, 9.0)))
    inside = (i <= phase) & (i >= phase - big_t)
    return np.where(inside, h, 1.0)


def synthetic_samples(
    robot: RobotModel, duration_s: float, rate_hz: float, seed: int
) -> Iterator[SyntheticSample]:
    """Yield control-rate samples for ``duration_s`` seconds."""
    rng = np.random.default_rng(seed)
    nj = robot.n_joints
    amp = math.radians(70.0)
    shape = amp * np.sin(np.arange(nj) * 2.0 * math.pi / 8.0)
    mask_speed = 8.0  # joints per second
    period = (robot.n_segments + 0.9 * robot.n_segments) / mask_speed
    measured = shape.copy()
    base = np.zeros(3)
    n = int(duration_s * rate_hz)
    for k in range(n):
        t = k / rate_hz
        phase = (t % period) * mask_speed
        mask = f_mask(nj, phase, robot.n_segments)
        commanded = shape * mask
        measured += 0.2 * (commanded - measured) + rng.normal(0.0, 2e-4, nj)
        base = compose(base, np.array([0.06 / rate_hz, 0.0, 0.01 / rate_hz]))
        poses_body = robot.segment_poses(measured)
        poses = compose(np.broadcast_to(base, poses_body.shape), poses_body)
        yield SyntheticSample(t, measured.copy(), commanded, mask, poses)


def synthetic_walls(length_m: float = 5.0, width_m: float = 0.42) -> list[np.ndarray]:
    """Two straight wall polylines."""
    x = np.linspace(-1.0, length_m, 50)
    return [np.stack([x, np.full_like(x, s * width_m / 2)], axis=1) for s in (1.0, -1.0)]
