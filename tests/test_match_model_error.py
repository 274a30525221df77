"""Model-error terms of the match covariance: contour control points and the rotation centre."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_postures import make_tube, snake_in_tube

from proprioslam.contour import ContourConfig, extract_contours, find_sinusoid_features
from proprioslam.match import (
    MatchConfig,
    _degenerate_directions,
    _fit_lsq,
    _information_weights,
    _jacobian_at,
    _model_covariance,
    _Problem,
    _refit_in_subspace,
    _remap_degenerate,
    _total_covariance,
    _with_rotation_centre_error,
    contour_bend,
    control_point_basis,
    match_contours,
)
from proprioslam.robot import RobotModel, relative

ROBOT = RobotModel()
RADIUS = 3.0


def _arc():
    return make_tube(16.0, lambda s: np.full_like(s, 1.0 / RADIUS))


def _straight_to_bend():
    # straight until 8 m, then a bend of radius 3 m after a 0.5 m ramp
    return make_tube(16.0, lambda s: np.clip((s - 8.0) / 0.5, 0.0, 1.0) / RADIUS)


def _model_cov(tube, u_a: float, u_b: float, cfg: MatchConfig) -> tuple[np.ndarray, np.ndarray]:
    """The control-point term alone, for two stable poses at head arc lengths u_a, u_b, and
    the tube's unit tangent at a's robot pose (in a's frame)."""
    pa, pb = snake_in_tube(tube, ROBOT, u_a), snake_in_tube(tube, ROBOT, u_b)
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    truth = relative(pa.pose, pb.pose)
    problem = _Problem(a.curves(), b.curves(), cfg.k, True)
    r, jac, w = _jacobian_at(problem, truth, cfg.normal_smoothing_m)
    cov = np.linalg.inv(
        (jac * _information_weights(r, w, cfg)[:, None]).T @ jac
        + np.diag(1.0 / np.square(cfg.weak_prior_sigma))
    )
    model = _model_covariance(problem, truth, cov, _information_weights(r, w, cfg), jac, a, b, cfg)
    # Tube tangent at the centreline point nearest to a's robot pose, into a's frame.
    d = np.hypot(*(tube.xy - pa.pose[:2]).T)
    heading = tube.heading[int(np.argmin(d))] - pa.pose[2]
    return model, np.array([math.cos(heading), math.sin(heading)])


def test_control_point_basis_reproduces_the_contour():
    tube = _arc()
    q = snake_in_tube(tube, ROBOT, 9.0).q
    c = extract_contours(q, ROBOT, ContourConfig(walls="spline"))  # the basis is a spline's
    f = find_sinusoid_features(q, ROBOT)
    for pts, curve in ((f.peak_points, c.peaks), (c.centre_points, c.centre)):
        grid, basis = control_point_basis(pts, curve)
        arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(curve, axis=0).T))]
        assert grid[-1] == pytest.approx(arc[-1])
        np.testing.assert_allclose(basis.sum(axis=1), 1.0, atol=1e-9)  # a shift moves all
        on_curve = np.stack([np.interp(arc, grid, basis @ pts[:, i]) for i in range(2)], 1)
        assert np.max(np.hypot(*(on_curve - curve).T)) < 2e-3
    # Control points that do not make the polyline: no basis (the term is skipped).
    assert control_point_basis(f.peak_points + 0.1, c.peaks) is None


def test_in_a_constant_radius_arc_the_error_is_mostly_along_the_arc():
    cfg = MatchConfig(control_point_sigma_m=0.004, control_point_bend_rad=math.inf)
    model, along = _model_cov(_arc(), 9.0, 9.6, cfg)
    across = np.array([-along[1], along[0]])
    var_along, var_across = along @ model[:2, :2] @ along, across @ model[:2, :2] @ across
    assert var_along > 10.0 * var_across
    # A few millimetres of apex error make centimetres of slide: the contours barely fix it.
    assert math.sqrt(var_along) > 0.01
    # Linear in the assumed control-point error.
    model2, _ = _model_cov(
        _arc(), 9.0, 9.6, MatchConfig(control_point_sigma_m=0.008, control_point_bend_rad=math.inf)
    )
    np.testing.assert_allclose(model2, 4.0 * model, rtol=1e-9, atol=1e-15)
    zero, _ = _model_cov(_arc(), 9.0, 9.6, MatchConfig(control_point_sigma_m=0.0))
    assert not np.any(zero)


def test_a_straight_to_bend_contour_fixes_the_slide_better_than_an_arc():
    cfg = MatchConfig(control_point_sigma_m=0.004, control_point_bend_rad=math.inf)
    # Robot poses straddling the start of the bend (the body is ~3.5 m long in the tube).
    junction, along_j = _model_cov(_straight_to_bend(), 9.4, 10.0, cfg)
    arc, along_a = _model_cov(_arc(), 9.4, 10.0, cfg)
    var_j = along_j @ junction[:2, :2] @ along_j
    var_a = along_a @ arc[:2, :2] @ along_a
    assert var_j < 0.25 * var_a


def test_control_point_error_scales_with_the_bend_of_the_curves():
    # A straight tube: (almost) no bend, (almost) no control-point term; an arc bending more
    # than the reference gets the full term; a reference twice the bend halves the sd.
    straight_tube = make_tube(16.0, lambda s: np.zeros_like(s))
    small, _ = _model_cov(straight_tube, 9.0, 9.47, MatchConfig(control_point_bend_rad=0.6))
    unscaled, _ = _model_cov(straight_tube, 9.0, 9.47, MatchConfig(control_point_bend_rad=math.inf))
    assert np.trace(small) < 0.05 * np.trace(unscaled)  # spline wiggles: ~0.07 rad of bend
    full, _ = _model_cov(_arc(), 9.0, 9.6, MatchConfig(control_point_bend_rad=math.inf))
    bent, _ = _model_cov(_arc(), 9.0, 9.6, MatchConfig(control_point_bend_rad=0.6))
    np.testing.assert_allclose(bent, full, rtol=1e-9, atol=1e-15)  # arc bends > 0.6 rad
    bend = max(
        contour_bend(x)
        for u in (9.0, 9.6)
        for x in extract_contours(snake_in_tube(_arc(), ROBOT, u).q, ROBOT).curves()
    )
    half, _ = _model_cov(_arc(), 9.0, 9.6, MatchConfig(control_point_bend_rad=2.0 * bend))
    assert 0.1 * np.trace(full) < np.trace(half) <= 0.25 * np.trace(full) * (1 + 1e-9)


def test_rotation_centre_error_adds_lever_times_heading_variance():
    cov = np.array([[4e-6, 1e-6, 2e-6], [1e-6, 9e-6, -1e-6], [2e-6, -1e-6, 1e-4]])
    out = _with_rotation_centre_error(cov, 0.5)
    expected = cov.copy()
    expected[0, 0] += 0.25 * 1e-4
    expected[1, 1] += 0.25 * 1e-4
    np.testing.assert_allclose(out, expected)
    np.testing.assert_array_equal(_with_rotation_centre_error(cov, 0.0), cov)
    assert out is not cov and cov[0, 0] == 4e-6  # the input is left alone


def test_model_terms_only_add_to_the_covariance():
    """Postures half a wave apart in an arc: the model terms add a positive semi-definite
    part, and more translation variance."""
    tube = _arc()
    pa, pb = snake_in_tube(tube, ROBOT, 9.0), snake_in_tube(tube, ROBOT, 9.55, phase=1.0)
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    truth = relative(pa.pose, pb.pose)
    cfg = MatchConfig()
    problem = _Problem(a.curves(), b.curves(), cfg.k, True)
    with_model = _total_covariance(problem, truth, a, b, cfg, 0.0)
    without = _total_covariance(
        problem,
        truth,
        a,
        b,
        MatchConfig(control_point_sigma_m=0.0, rotation_centre_sigma_m=0.0),
        0.0,
    )
    assert np.all(np.linalg.eigvalsh(with_model - without) > -1e-15)  # only adds
    assert np.trace(with_model[:2, :2]) > np.trace(without[:2, :2])


def test_refit_holds_the_degenerate_direction_and_fits_the_rest_better():
    """In a gentle bend (R 15 m) the along-tube direction is degenerate: the refit keeps the
    guess there exactly and fits the remaining directions at least as well as projecting the
    free fit does."""
    tube = make_tube(16.0, lambda s: np.full_like(s, 1.0 / 15.0))
    pa, pb = snake_in_tube(tube, ROBOT, 9.0), snake_in_tube(tube, ROBOT, 9.47)
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    truth = relative(pa.pose, pb.pose)
    heading = tube.heading[int(np.argmin(np.hypot(*(tube.xy - pa.pose[:2]).T)))] - pa.pose[2]
    along = np.array([math.cos(heading), math.sin(heading)])  # tube tangent, a's frame
    guess = truth + np.r_[0.2 * along, math.radians(2.0)]
    cfg = MatchConfig()
    problem = _Problem(a.curves(), b.curves(), cfg.k, True)
    free = _fit_lsq(problem, guess, cfg)
    smooth = _total_covariance(problem, free, a, b, cfg, cfg.degenerate_normal_smoothing_m)
    bad = _degenerate_directions(np.linalg.inv(smooth), cfg)
    assert bad.shape[1] == 1 and abs(bad[:2, 0] @ along) > 0.99
    projected, _ = _remap_degenerate(free, guess, bad)
    refit = _refit_in_subspace(problem, guess, projected, bad, cfg)
    assert abs(bad[:, 0] @ (refit - guess)) < 1e-9
    rms = [np.sqrt(np.mean(problem.evaluate(x)[0] ** 2)) for x in (projected, refit)]
    assert rms[1] <= rms[0] + 1e-12
    # and the matcher uses it: the default result is the refit one
    rel, *_ = match_contours(a, b, guess, cfg)
    np.testing.assert_allclose(rel, refit, atol=1e-6)
    rel_p, *_ = match_contours(a, b, guess, MatchConfig(refit_degenerate=False))
    np.testing.assert_allclose(rel_p, projected, atol=1e-6)


def test_refit_with_every_direction_degenerate_keeps_the_projected_pose():
    """Stable poses matched far apart (a long `max_match_span`) can leave no direction the
    contours determine; the refit then has nothing to fit and keeps the projection (it used
    to fail on an empty parameter vector)."""
    tube = make_tube(16.0, lambda s: np.full_like(s, 1.0 / 15.0))
    pa, pb = snake_in_tube(tube, ROBOT, 9.0), snake_in_tube(tube, ROBOT, 9.47)
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    guess = relative(pa.pose, pb.pose) + np.array([0.05, -0.02, 0.01])
    cfg = MatchConfig()
    problem = _Problem(a.curves(), b.curves(), cfg.k, True)
    projected, n = _remap_degenerate(guess + np.array([0.01, 0.01, 0.002]), guess, np.eye(3))
    assert n == 3
    np.testing.assert_allclose(projected, guess, atol=1e-15)
    refit = _refit_in_subspace(problem, guess, projected, np.eye(3), cfg)
    np.testing.assert_array_equal(refit, projected)
