"""The frame of a match's covariance: the fit's parameters vs the local frame GTSAM reads.

Why: the fit's covariance is of b's translation in a's frame and its heading; the pose graph,
the odometry gate and the match cycles read a covariance in the local frame of the measured
pose. In a bend the two differ by the bend's turn (session 13, issue 8).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from synthetic_postures import s_bend, snake_in_tube

from proprioslam.contour import extract_contours
from proprioslam.match import (
    Match,
    MatchConfig,
    covariance_in_local_frame,
    gate_against_odometry,
    match_stable_poses,
)
from proprioslam.robot import RobotModel, relative


def test_a_quarter_turn_swaps_the_translation_axes() -> None:
    fit = np.array([[4.0, 0.0, 0.5], [0.0, 1.0, 0.2], [0.5, 0.2, 9.0]]) * 1e-6
    local = covariance_in_local_frame(np.array([1.0, 1.0, math.pi / 2]), fit)
    # R(pi/2)^T (dx, dy) = (dy, -dx)
    expected = np.array([[1.0, 0.0, 0.2], [0.0, 4.0, -0.5], [0.2, -0.5, 9.0]]) * 1e-6
    np.testing.assert_allclose(local, expected, atol=1e-18)
    np.testing.assert_array_equal(covariance_in_local_frame(np.array([0.3, 0.1, 0.0]), fit), fit)


def test_the_local_frame_is_what_relative_measures() -> None:
    """Perturb the fit's parameters with the fit's covariance: the error ``relative(rel,
    perturbed)`` (the gate's and GTSAM's) has the converted covariance, not the fit's."""
    rng = np.random.default_rng(3)
    rel = np.array([0.6, 0.5, -0.55])
    fit = np.array([[0.03**2, 0.9 * 0.03 * 0.01, 0.0], [0.9 * 0.03 * 0.01, 0.01**2, 0.0],
                    [0.0, 0.0, 0.004**2]])  # fmt: skip
    d = rng.multivariate_normal(np.zeros(3), fit, size=40000)
    errors = relative(rel, rel + d)
    sample = np.cov(errors.T)
    local = covariance_in_local_frame(rel, fit)
    np.testing.assert_allclose(sample, local, atol=0.04 * np.max(np.abs(local)))
    assert np.max(np.abs(sample - fit)) > 0.3 * np.max(np.abs(fit))  # the fit frame is not it


def _bend_poses():
    robot = RobotModel()
    tube = s_bend()
    postures = [snake_in_tube(tube, robot, u) for u in (8.0, 8.45)]
    poses = [
        SimpleNamespace(index=10 * i, contours=extract_contours(p.q, robot))
        for i, p in enumerate(postures)
    ]
    return poses, relative(postures[0].pose, postures[1].pose)


def test_match_stable_poses_hands_over_the_configured_frame() -> None:
    poses, truth = _bend_poses()
    fit = match_stable_poses(*poses, truth, MatchConfig(covariance_frame="fit"))
    local = match_stable_poses(*poses, truth, MatchConfig(covariance_frame="local"))
    assert abs(truth[2]) > 0.05  # the two frames differ only where the pose turns
    np.testing.assert_array_equal(local.rel, fit.rel)
    np.testing.assert_allclose(local.cov, covariance_in_local_frame(fit.rel, fit.cov), atol=0)
    assert MatchConfig().covariance_frame == "local"


def test_the_gate_judges_a_bend_match_in_its_own_frame() -> None:
    """A match in a 0.6 rad bend, weak along a's x axis (sd 30 mm) and strong across (2 mm),
    3 cm off the odometry along that weak axis: consistent, chi2 ~1. Read in the wrong frame
    the weak axis is turned by 0.6 rad and the same fit looks like a slip."""
    theta = 0.6
    guess = np.array([0.8, 0.4, theta])
    rel = guess + np.array([0.03, 0.0, 0.0])  # 3 cm along a's x
    fit = np.diag([0.03**2, 0.002**2, 0.003**2])
    odo = np.diag([0.002**2, 0.002**2, 0.002**2])
    chi2 = {}
    for frame in ("fit", "local"):
        cov = fit if frame == "fit" else covariance_in_local_frame(rel, fit)
        m = Match(0, 1, rel.copy(), cov, 0.0, True, "ok", guess=guess.copy())
        gate_against_odometry(m, odo, MatchConfig())
        chi2[frame] = m.innovation_chi2
        assert m.accepted == (frame == "local")
    assert chi2["local"] == pytest.approx(0.03**2 / (0.03**2 + 0.002**2), rel=0.02)
    assert chi2["fit"] > 11.34


def test_an_unknown_frame_is_a_config_error() -> None:
    with pytest.raises(ValueError, match="unknown match covariance_frame 'world'"):
        MatchConfig(covariance_frame="world")
