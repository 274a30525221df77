"""Reference-point activation: window variance, neighbourhood, hold time, and the full rule."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_concertina import make_concertina

from proprioslam.anchors import (
    detect_reference_points,
    held_for,
    neighbourhood_max,
    window_variance,
)
from proprioslam.motion_model import MotionModelConfig


@pytest.mark.parametrize("centred", [True, False])
@pytest.mark.parametrize("window", [1, 4, 7, 20])
def test_window_variance_matches_brute_force(centred: bool, window: int) -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(size=(60, 5)).cumsum(axis=0) + 100.0  # offset: cumsum precision
    got = window_variance(x, window, centred=centred)
    for i in range(len(x)):
        start = i - window // 2 if centred else i - window + 1
        lo, hi = max(start, 0), min(start + window, len(x))
        np.testing.assert_allclose(got[i], x[lo:hi].var(axis=0), atol=1e-9)


def test_neighbourhood_max_truncates_at_the_ends() -> None:
    x = np.array([[5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 7.0]])
    np.testing.assert_array_equal(neighbourhood_max(x, 2), [[5, 5, 5, 0, 7, 7, 7]])
    np.testing.assert_array_equal(neighbourhood_max(x, 0), x)


def test_neighbourhood_wider_than_the_body_is_the_whole_body() -> None:
    """Any k past the body's length gives every joint the maximum over all joints (a config
    with a huge neighbourhood used to allocate N x (J + 2k) floats)."""
    x = np.array([[5.0, 0.0, 0.0, 0.0, 7.0, 1.0, 0.0], [0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 3.0]])
    whole = np.repeat(x.max(axis=1, keepdims=True), x.shape[1], axis=1)
    for k in (6, 7, 10**9):
        np.testing.assert_array_equal(neighbourhood_max(x, k), whole)
    np.testing.assert_array_equal(neighbourhood_max(x[:, :1], 10**9), x[:, :1])


def test_held_for_counts_consecutive_samples() -> None:
    c = np.array([1, 1, 1, 0, 1, 1, 1, 1, 0, 1], dtype=bool)[:, None]
    want = np.array([0, 0, 1, 0, 0, 0, 1, 1, 0, 0], dtype=bool)[:, None]
    np.testing.assert_array_equal(held_for(c, 3), want)
    np.testing.assert_array_equal(held_for(c, 1), c)


def _still_run(n: int = 100, joints: int = 15) -> tuple[np.ndarray, np.ndarray]:
    q = np.tile(np.linspace(-0.5, 0.5, joints), (n, 1))
    return q, np.ones_like(q)


def test_still_masked_joint_activates_after_hold_time() -> None:
    q, mask = _still_run()
    cfg = MotionModelConfig(min_hold=5)
    act = detect_reference_points(q, mask, cfg)
    assert not act[:4].any()
    assert act[4:].all()


def test_moving_neighbour_within_k_blocks_and_beyond_k_does_not() -> None:
    q, mask = _still_run()
    cfg = MotionModelConfig(neighbourhood=4, min_hold=1)
    q[:, 10] += np.linspace(0.0, 2.0, len(q))  # joint 10 moves steadily
    act = detect_reference_points(q, mask, cfg)
    assert not act[:, 6:15].any()  # within +-4 of the moving joint
    assert act[:, :6].all()  # joint 5 is 5 away


def test_mask_below_threshold_deactivates_only_that_joint() -> None:
    q, mask = _still_run()
    mask[50:, 3] = 0.97
    act = detect_reference_points(q, mask, MotionModelConfig(min_hold=1))
    assert act[:50, 3].all() and not act[50:, 3].any()
    assert act[:, 4].all()


def test_variance_threshold_separates_noise_from_motion() -> None:
    rng = np.random.default_rng(11)
    q, mask = _still_run(n=400, joints=9)
    q = q + rng.normal(0.0, np.radians(1.0), q.shape)  # 1 deg noise: var 3e-4 < 1e-3
    assert detect_reference_points(q, mask, MotionModelConfig(min_hold=1))[20:-20].all()
    q[:, 4] += 0.3 * np.sin(np.arange(len(q)) / 3.0)  # oscillation: var ~0.045
    act = detect_reference_points(q, mask, MotionModelConfig(min_hold=1, neighbourhood=4))
    assert not act.any()  # every joint is within +-4 of joint 4
    act = detect_reference_points(q, mask, MotionModelConfig(min_hold=1, neighbourhood=3))
    assert act[20:-20, [0, 8]].all() and not act[:, 1:8].any()  # 0 and 8 are 4 away


def test_shape_errors_are_reported() -> None:
    with pytest.raises(ValueError, match="must both be"):
        detect_reference_points(np.zeros((5, 3)), np.zeros((5, 4)), MotionModelConfig())


@pytest.mark.parametrize("curvature", [0.0, 0.7])
def test_detection_on_synthetic_concertina(curvature: float) -> None:
    """Every active joint is truly still in the world; nearly all anchored joints are found."""
    s = make_concertina(cycles=2, curvature=curvature, noise_rad=np.radians(0.5), seed=4)
    act = detect_reference_points(s.run.measured, s.run.mask, MotionModelConfig())
    precision = s.still[act].mean()
    recall = act[s.anchored].mean()
    assert precision == 1.0
    # lost to recall: the +-k joints next to the moving block and the min-hold delay
    assert recall > 0.6
