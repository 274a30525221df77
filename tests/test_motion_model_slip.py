"""Slip rejection in the motion model's trace: a reference point that moves against the others
leaves the pose fit and is anchored again where it is (MotionModelConfig.slip_reject_m)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proprioslam.motion_model import MotionModelConfig, _trace


def _still_body_with_one_slip(slip_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Six anchored joints of a robot that never moves; joint 2 slides ``slip_m`` along x
    over samples 40-49 (in the body frame, as a slipping anchor shows in the joint angles)."""
    n, nj = 120, 6
    rng = np.random.default_rng(3)
    base = rng.uniform(-0.4, 0.4, size=(nj, 2))
    body = np.repeat(base[None], n, axis=0)
    ramp = np.clip((np.arange(n) - 40) / 10.0, 0.0, 1.0)
    body[:, 2, 0] += slip_m * ramp
    return body, np.ones((n, nj), dtype=bool)


def test_a_slipping_anchor_biases_the_pose_without_rejection() -> None:
    body, active = _still_body_with_one_slip(0.02)
    tr = _trace(np.arange(120) / 48.0, body, active, max_average=24)
    err = np.hypot(tr.poses[-1, 0], tr.poses[-1, 1])
    assert err > 0.002  # the fit averages the slipped point in: ~slip / 6
    assert tr.reanchored.sum() == 0


def test_rejection_keeps_the_pose_and_reanchors_the_slipped_point() -> None:
    body, active = _still_body_with_one_slip(0.02)
    tr = _trace(np.arange(120) / 48.0, body, active, max_average=24, slip_reject_m=0.005)
    assert tr.reanchored.sum() >= 1
    # once the point has left the fit, the five still ones give the pose exactly
    assert np.abs(tr.poses[50:]).max() < 1e-9
    # the slipped joint is tentative again: re-averaged where it now is, out of the fit until
    # the promotion rule for new points takes it (an established one drops out)
    assert not tr.fit_set[-1, 2] and tr.fit_set[-1, [0, 1, 3, 4, 5]].all()
    assert tr.update_count[60, 2] > 0


def test_small_disagreements_are_not_rejected() -> None:
    body, active = _still_body_with_one_slip(0.003)  # below the 5 mm threshold
    tr = _trace(np.arange(120) / 48.0, body, active, max_average=24, slip_reject_m=0.005)
    assert tr.reanchored.sum() == 0


def test_slip_reject_must_be_positive() -> None:
    with pytest.raises(ValueError, match="slip_reject_m"):
        MotionModelConfig(slip_reject_m=0.0)
    assert MotionModelConfig().slip_reject_m == math.inf
