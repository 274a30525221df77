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


def test_slip_term_grows_with_the_fit_residual_only_above_the_floor() -> None:
    from proprioslam.motion_model import slip_sigma

    cfg = MotionModelConfig()
    calm = np.full(100, 0.0005)  # 0.5 mm residuals: anchors agree, the calibrated floor holds
    assert slip_sigma(calm, cfg) == cfg.slip_sigma_m
    rng = np.random.default_rng(5)
    slippy = np.r_[rng.uniform(0.0, 0.004, 90), np.full(10, 0.006), np.full(5, np.nan)]
    p90 = float(np.percentile(slippy[np.isfinite(slippy)], 90))
    assert slip_sigma(slippy, cfg) == pytest.approx(cfg.slip_sigma_per_fit_residual * p90)
    off = MotionModelConfig(slip_sigma_per_fit_residual=0.0)
    assert slip_sigma(slippy, off) == off.slip_sigma_m
    assert slip_sigma(np.full(4, np.nan), cfg) == cfg.slip_sigma_m  # no fit at all


def test_a_slippier_run_gets_a_wider_odometry_covariance() -> None:
    from synthetic_concertina import make_concertina

    from proprioslam.motion_model import estimate_motion

    s = make_concertina(cycles=2, noise_rad=math.radians(0.5), seed=7)
    calm = estimate_motion(s.run, MotionModelConfig(slip_sigma_per_fit_residual=0.0))
    scaled = estimate_motion(s.run, MotionModelConfig(slip_sigma_per_fit_residual=50.0))
    assert scaled.slip_sigma_m > calm.slip_sigma_m == MotionModelConfig().slip_sigma_m
    n = len(calm.t)
    assert np.trace(scaled.odometry(0, n - 1)[1]) > np.trace(calm.odometry(0, n - 1)[1])
    np.testing.assert_array_equal(scaled.poses, calm.poses)  # only the covariance changes


def test_the_common_slide_grows_with_the_slip_term() -> None:
    """A run whose anchors disagree gets a larger slip term, and its body's common slide grows
    by the same factor (unless `common_slide_follows_slip` is off)."""
    from synthetic_concertina import make_concertina

    from proprioslam.motion_model import common_slide_covariance, estimate_motion

    s = make_concertina(cycles=2, noise_rad=math.radians(0.5), seed=7)
    calm = estimate_motion(s.run, MotionModelConfig(slip_sigma_per_fit_residual=0.0))
    slippy_cfg = MotionModelConfig(slip_sigma_per_fit_residual=50.0)
    slippy = estimate_motion(s.run, slippy_cfg)
    ratio = slippy.slip_sigma_m / slippy_cfg.slip_sigma_m
    assert ratio > 1.5
    assert calm.common_slide_sigma_m == MotionModelConfig().common_slide_sigma_m
    assert slippy.common_slide_sigma_m == pytest.approx(ratio * slippy_cfg.common_slide_sigma_m)
    fixed = estimate_motion(
        s.run, MotionModelConfig(slip_sigma_per_fit_residual=50.0, common_slide_follows_slip=False)
    )
    assert fixed.common_slide_sigma_m == slippy_cfg.common_slide_sigma_m
    n = len(slippy.t)
    rel, cov = slippy.odometry(0, n - 1)
    _, cov_fixed = fixed.odometry(0, n - 1)
    grown = common_slide_covariance(rel, slippy.common_slide_sigma_m)
    np.testing.assert_allclose(
        cov - cov_fixed,
        grown - common_slide_covariance(rel, fixed.common_slide_sigma_m),
        atol=1e-15,
    )
