"""The common-mode slide of the whole body along its path, in the odometry's covariance.

Why a term of its own: the per-anchor slip is independent per anchor and the pose fit
averages it away, so the odometry claimed its along-tube direction far too well (optimised
node position NEES 6-42 on 20 m runs, where 2 is honest). A slide of every anchor together
moves the end pose along the chord and, in a bend, turns it with the arc.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_concertina import make_concertina

from proprioslam.motion_model import MotionModelConfig, common_slide_covariance, estimate_motion

SIGMA = 0.004


def test_a_straight_span_slides_along_its_chord_only() -> None:
    np.testing.assert_allclose(
        common_slide_covariance(np.array([0.5, 0.0, 0.0]), SIGMA),
        SIGMA**2 * 0.5 * np.diag([1.0, 0.0, 0.0]),
        atol=1e-20,
    )
    sideways = common_slide_covariance(np.array([0.0, 0.5, 0.0]), SIGMA)  # travel along y
    np.testing.assert_allclose(sideways, SIGMA**2 * 0.5 * np.diag([0.0, 1.0, 0.0]), atol=1e-20)


def test_on_an_arc_the_heading_turns_with_the_slide() -> None:
    """An arc of radius 2 m turning 0.3 rad: the slide is rank one, along the chord (seen from
    the end pose, -theta/2 from its x axis) and turning 1/R per metre of slide."""
    radius, theta = 2.0, 0.3
    rel = np.array([radius * math.sin(theta), radius * (1 - math.cos(theta)), theta])
    chord = 2 * radius * math.sin(theta / 2)
    cov = common_slide_covariance(rel, SIGMA)
    v = np.array([math.cos(-theta / 2), math.sin(-theta / 2), theta / chord])
    np.testing.assert_allclose(cov, SIGMA**2 * chord * np.outer(v, v), rtol=1e-12)
    assert np.linalg.matrix_rank(cov, tol=1e-15) == 1
    assert cov[2, 2] / (cov[0, 0] + cov[1, 1]) == pytest.approx((theta / chord) ** 2)
    assert theta / chord == pytest.approx(1 / radius, rel=0.01)


def test_a_short_turning_span_does_not_claim_a_huge_heading_slide() -> None:
    cov = common_slide_covariance(np.array([1e-4, 0.0, 0.1]), SIGMA)  # 1 mm/rad: clamped
    assert cov[2, 2] == pytest.approx(SIGMA**2 * 1e-4 * 5.0**2)


def test_nothing_without_a_slide_or_without_motion() -> None:
    assert not common_slide_covariance(np.array([0.5, 0.1, 0.2]), 0.0).any()
    assert not common_slide_covariance(np.array([0.0, 0.0, 0.2]), SIGMA).any()


def test_the_odometry_carries_it_on_top_of_the_propagated_covariance() -> None:
    run = make_concertina(cycles=2, curvature=0.7, noise_rad=math.radians(0.5), seed=4).run
    with_slide = estimate_motion(run, MotionModelConfig(common_slide_sigma_m=SIGMA))
    without = estimate_motion(run, MotionModelConfig(common_slide_sigma_m=0.0))
    n = len(with_slide.t)
    for i0, i1 in ((10, n // 2), (n // 3, n - 1)):
        rel, cov = with_slide.odometry(i0, i1)
        rel0, cov0 = without.odometry(i0, i1)
        np.testing.assert_array_equal(rel, rel0)  # the estimate itself is unchanged
        slide = with_slide.common_slide_sigma_m  # SIGMA, or more if this run's anchors slipped
        assert slide >= SIGMA
        np.testing.assert_allclose(cov - cov0, common_slide_covariance(rel, slide), atol=1e-18)
    np.testing.assert_array_equal(with_slide.pose_covariance(n - 1), without.pose_covariance(n - 1))


@pytest.mark.parametrize("bad", [-0.001, math.inf, math.nan])
def test_the_config_refuses_a_slide_that_is_not_a_finite_sigma(bad: float) -> None:
    with pytest.raises(ValueError, match="common_slide_sigma_m"):
        MotionModelConfig(common_slide_sigma_m=bad)
