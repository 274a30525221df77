"""Contours of stable sinusoid poses: peaks, troughs and inflections detected, not hard-coded."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_postures import s_bend, snake_in_tube, straight

from proprioslam.contour import (
    ContourConfig,
    ContourError,
    extract_contours,
    find_sinusoid_features,
    fit_contour,
    offset_contour,
)
from proprioslam.robot import RobotModel, transform_points


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _dist(points: np.ndarray, curve: np.ndarray) -> np.ndarray:
    return np.array([np.hypot(*(curve - p).T).min() for p in points])


@pytest.mark.parametrize(
    ("n_segments", "interval", "amp_deg"),
    [(40, 2 * math.pi / 8, 70.0), (30, 2 * math.pi / 12, 40.0), (25, 2 * math.pi / 6, 55.0)],
)
def test_extrema_of_free_sinusoid_found_at_the_known_joints(n_segments, interval, amp_deg):
    """Algorithm 1's posture: |sin| = 1 joints are apexes, sin = 0 joints are inflections."""
    robot = RobotModel(n_segments=n_segments)
    j = np.arange(robot.n_joints)
    q = math.radians(amp_deg) * np.sin(j * interval)
    f = find_sinusoid_features(q, robot)
    period = 2 * math.pi / interval
    # Complete half-waves only: apexes strictly between two inflections.
    zeros = np.arange(0, robot.n_joints, period / 2)[1:]
    zeros = zeros[zeros < robot.n_joints - 1]
    np.testing.assert_allclose(np.sort(f.inflection_index), zeros, atol=1e-6)
    apex = np.sort(np.r_[f.peak_index, f.trough_index])
    expected = (zeros[:-1] + zeros[1:]) / 2  # the |sin| = 1 joints between inflections
    np.testing.assert_allclose(apex, expected, atol=0.15)
    # q > 0 bends left towards the head, so those apexes are on the right: troughs.
    for idx in f.trough_index:
        assert q[int(round(idx))] > 0
    for idx in f.peak_index:
        assert q[int(round(idx))] < 0


def test_curves_run_from_tail_to_head_and_peaks_are_on_the_left():
    robot = RobotModel()
    p = snake_in_tube(straight(), robot, 8.0)
    c = extract_contours(p.q, robot)
    for curve in c.curves():
        # Body frame x points to the head (the tube axis is within ~45 deg of it).
        tube_dir = transform_points(np.r_[0.0, 0.0, -p.pose[2]], np.array([[1.0, 0.0]]))[0]
        assert (curve[-1] - curve[0]) @ tube_dir > 1.0
    # Left of the centreline (looking headwards) means cross(direction, offset) > 0.
    d = c.centre[-1] - c.centre[0]
    mid = c.centre.mean(axis=0)
    assert _cross(d, c.peaks.mean(axis=0) - mid) > 0.1
    assert _cross(d, c.troughs.mean(axis=0) - mid) < -0.1


@pytest.mark.parametrize("u_head", [7.0, 8.3, 9.6, 11.2])
def test_contours_follow_the_walls_of_a_curved_tube(u_head):
    robot = RobotModel()
    tube = s_bend()
    p = snake_in_tube(tube, robot, u_head)
    f = find_sinusoid_features(p.q, robot)
    c = extract_contours(p.q, robot)
    left, right = tube.walls()
    centre, _ = tube.at(tube.s)
    assert len(f.peak_points) >= 3 and len(f.trough_points) >= 3
    # Measured: apexes <= 10 mm, splines <= 20 mm, centreline <= 27 mm off (tight 0.11 m
    # bends of the paper's gait, sampled by 0.15 m segments).
    assert _dist(transform_points(p.pose, f.peak_points), left).max() < 0.012
    assert _dist(transform_points(p.pose, f.trough_points), right).max() < 0.012
    assert _dist(transform_points(p.pose, c.peaks), left).max() < 0.025
    assert _dist(transform_points(p.pose, c.troughs), right).max() < 0.025
    assert _dist(transform_points(p.pose, c.centre), centre).max() < 0.03
    spacing = np.hypot(*np.diff(c.peaks, axis=0).T)
    assert spacing.max() <= ContourConfig().spacing_m + 1e-9


def test_midpoint_centreline_is_exact_in_a_straight_tube():
    robot = RobotModel()
    tube = straight()
    p = snake_in_tube(tube, robot, 8.0)
    c = extract_contours(p.q, robot, ContourConfig(centre="midpoints"))
    centre, _ = tube.at(tube.s)
    assert _dist(transform_points(p.pose, c.centre_points), centre).max() < 0.002


def test_not_a_sinusoid_is_refused():
    robot = RobotModel()
    with pytest.raises(ContourError, match="peaks"):
        extract_contours(np.zeros(robot.n_joints), robot)
    with pytest.raises(ContourError, match="joint angles"):
        extract_contours(np.zeros(5), robot)
    one_bend = np.r_[np.full(10, 0.5), np.zeros(robot.n_joints - 10)]
    with pytest.raises(ContourError):
        extract_contours(one_bend, robot)


def test_fit_contour_passes_through_its_control_points():
    pts = np.array([[0.0, 0.0], [1.0, 0.3], [2.0, 0.1], [3.1, -0.2]])
    curve = fit_contour(pts, 0.01)
    assert _dist(pts, curve).max() < 1e-9
    assert np.allclose(curve[0], pts[0]) and np.allclose(curve[-1], pts[-1])
    with pytest.raises(ContourError):
        fit_contour(pts[:1], 0.01)


def _arc(radius: float, length: float, step: float, offset: float = 0.0) -> np.ndarray:
    """Points of a left-turning arc (centre at (0, radius)), moved ``offset`` to its left."""
    phi = np.arange(0.0, length / radius + 1e-12, step / radius)
    r = radius - offset
    return np.c_[r * np.sin(phi), radius - r * np.cos(phi)]


def test_offset_contour_follows_a_bend_the_apex_spline_cuts():
    """Four apexes 1.2 m apart on a wall of a 2 m bend: the centreline's shape carries the
    wall between them; a spline through the apexes alone is millimetres off."""
    centre = _arc(2.0, 3.8, 0.02)
    wall = _arc(2.0, 3.8, 0.001, offset=0.21)  # the inner (left) wall, densely
    phi = (0.1 + 1.2 * np.arange(4)) / 2.0
    apexes = np.c_[1.79 * np.sin(phi), 2.0 - 1.79 * np.cos(phi)]
    off = offset_contour(centre, apexes, 0.02)
    spline = fit_contour(apexes, 0.02)
    assert _dist(off, wall).max() < 5e-4
    assert _dist(spline, wall).max() > 3e-3  # what the offset model removes (~4x here)
    # Through every apex, tail to head, at the spacing asked for.
    assert _dist(apexes, off).max() < 1e-12
    assert np.allclose(off[0], apexes[0]) and np.allclose(off[-1], apexes[-1])
    assert np.hypot(*np.diff(off, axis=0).T).max() <= 0.02 + 1e-9


def test_offset_contour_carries_a_changing_width():
    """Apexes whose offset from a straight centreline grows linearly (a widening tube):
    the contour is that line, between the first and the last apex."""
    centre = np.c_[np.linspace(0.0, 4.0, 201), np.zeros(201)]
    x = np.array([0.5, 1.4, 2.2, 3.3])
    apexes = np.c_[x, 0.2 + 0.01 * x]
    off = offset_contour(centre, apexes, 0.02)
    assert np.allclose(off[:, 1], 0.2 + 0.01 * off[:, 0], atol=1e-12)
    assert off[0, 0] == pytest.approx(0.5) and off[-1, 0] == pytest.approx(3.3)


def test_offset_contour_refuses_apexes_out_of_order():
    centre = np.c_[np.linspace(0.0, 4.0, 201), np.zeros(201)]
    with pytest.raises(ContourError, match="tail to head"):
        offset_contour(centre, np.array([[0.5, 0.2], [2.0, 0.2], [1.0, 0.2]]), 0.02)
    with pytest.raises(ContourError):
        offset_contour(centre, np.array([[0.5, 0.2]]), 0.02)


def test_wall_model_spline_is_the_papers_contour():
    robot = RobotModel()
    p = snake_in_tube(s_bend(), robot, 9.0)
    f = find_sinusoid_features(p.q, robot)
    c = extract_contours(p.q, robot, ContourConfig(walls="spline"))
    assert np.array_equal(c.peaks, fit_contour(f.peak_points, ContourConfig().spacing_m))
    with pytest.raises(ValueError, match="walls"):
        ContourConfig(walls="bezier")
