"""The inflections' offset inside a bend, and its correction (contour.bend_corrected_inflections).

Known answers: points on a circle move out by exactly kappa / k^2; a sinusoid body laid along a
circular bend has its inflections inside the centreline, and the correction moves them back.
"""

from __future__ import annotations

import numpy as np
import pytest

from proprioslam.config import ConfigError, load_config
from proprioslam.contour import (
    ContourConfig,
    bend_corrected_inflections,
    extract_contours,
    find_sinusoid_features,
)
from proprioslam.evaluation.metrics import umeyama_se2
from proprioslam.robot import RobotModel, transform_points


def _on_circle(radius: float, chord: float, n: int) -> np.ndarray:
    """n points on a circle about (0, radius), ``chord`` apart, turning left (right if < 0)."""
    step = 2.0 * np.arcsin(chord / (2.0 * abs(radius))) * np.sign(radius)
    t = np.arange(n) * step
    return np.column_stack((radius * np.sin(t), radius - radius * np.cos(t)))


@pytest.mark.parametrize("radius", [2.0, -2.0, 0.8])
@pytest.mark.parametrize("gain", [1.0, 0.5])
def test_points_on_a_circle_move_out_by_gain_kappa_over_k2(radius, gain):
    chord = 0.4
    p = _on_circle(radius, chord, 9)
    out = bend_corrected_inflections(p, gain)
    expected = gain * (1.0 / abs(radius)) / (np.pi / chord) ** 2
    moved = np.hypot(out[:, 0], out[:, 1] - radius) - abs(radius)  # > 0: outwards
    # chords stand for arcs: the curvature estimate is exact to ~(chord / radius)^2 / 6
    assert moved == pytest.approx(np.full(9, expected), rel=0.05)
    # only across the path, never along it
    along = np.einsum("ij,ij->i", out - p, np.gradient(p, axis=0))
    assert np.all(np.abs(along) < 1e-3 * expected)


def test_straight_line_and_short_or_zero_gain_are_unchanged():
    line = np.column_stack((np.linspace(0.0, 3.0, 8), 0.1 * np.linspace(0.0, 3.0, 8)))
    np.testing.assert_allclose(bend_corrected_inflections(line, 1.0), line, atol=1e-15)
    arc = _on_circle(1.5, 0.4, 7)
    np.testing.assert_array_equal(bend_corrected_inflections(arc, 0.0), arc)
    np.testing.assert_array_equal(bend_corrected_inflections(arc[:2], 1.0), arc[:2])
    twice = np.vstack([arc[:3], arc[2:5]])  # a repeated point: left to the spline's error
    np.testing.assert_array_equal(bend_corrected_inflections(twice, 1.0), twice)
    # three or four points: chords to the neighbours
    three = bend_corrected_inflections(arc[:3], 1.0)
    assert np.hypot(three[1, 0], three[1, 1] - 1.5) > 1.5


def _sinusoid_in_bend(radius: float, amplitude: float, wavelength: float, robot: RobotModel):
    """Joint angles of a body lying along ``y = A sin(k u)`` about a circular centreline (u
    its arc length), each segment a chord of the curve, and the joint positions (world)."""
    k = 2.0 * np.pi / wavelength
    u = np.linspace(0.0, 6.5, 200_001)
    th = u / radius
    centre = np.column_stack((radius * np.sin(th), radius - radius * np.cos(th)))
    normal = np.column_stack((-np.sin(th), np.cos(th)))
    curve = centre + (amplitude * np.sin(k * u))[:, None] * normal
    ends, i = [curve[0]], 0
    for _ in range(robot.n_segments):  # the next point exactly one segment length away
        j = i + int(np.argmax(np.hypot(*(curve[i:] - ends[-1]).T) >= robot.segment_length))
        a, d = curve[j - 1], curve[j] - curve[j - 1]
        f = a - ends[-1]
        qa, qb, qc = d @ d, 2.0 * f @ d, f @ f - robot.segment_length**2
        ends.append(a + d * (-qb + np.sqrt(qb * qb - 4.0 * qa * qc)) / (2.0 * qa))
        i = j
    ends = np.array(ends)[::-1]  # head first: the head is at the far end
    seg = ends[:-1] - ends[1:]
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    q = (heading[:-1] - heading[1:] + np.pi) % (2.0 * np.pi) - np.pi
    return q, ends[1:-1]


@pytest.mark.parametrize("radius", [2.0, -2.0])
def test_a_sinusoid_in_a_bend_has_its_inflections_inside_and_they_are_moved_back(radius):
    robot = RobotModel()
    wavelength = 0.9
    q, joints = _sinusoid_in_bend(radius, 0.03, wavelength, robot)
    body_in_world = umeyama_se2(robot.joint_positions(q), joints)  # body frame -> world

    def to_world(points):
        return transform_points(body_in_world, points)

    np.testing.assert_allclose(to_world(robot.joint_positions(q)), joints, atol=1e-9)
    f = find_sinusoid_features(q, robot, ContourConfig())
    law = (1.0 / abs(radius)) / (2.0 * np.pi / wavelength) ** 2  # kappa / k^2: 10.3 mm

    def inside(points):  # distance inside the centreline circle
        w = to_world(points)
        return abs(radius) - np.hypot(w[:, 0], w[:, 1] - radius)

    before = inside(f.inflection_points)[1:-1]  # the ends take their neighbours' curvature
    after = inside(bend_corrected_inflections(f.inflection_points, 1.0))[1:-1]
    assert len(before) >= 8
    # inside by the law plus the joints' sampling of the curvature (0.15 m segments)
    assert np.all((before > law) & (before < 1.4 * law))
    assert np.mean(before - after) == pytest.approx(law, rel=0.05)
    assert np.all(np.abs(after) < 0.35 * law)
    # and the contours carry the corrected points, by the config's gain
    for gain in (ContourConfig().bend_offset_gain, 0.0, 1.0):
        c = extract_contours(q, robot, ContourConfig(bend_offset_gain=gain))
        expected = bend_corrected_inflections(f.inflection_points, gain)
        np.testing.assert_allclose(c.centre_points, expected)
    assert ContourConfig().bend_offset_gain > 0.0


def test_a_straight_sinusoid_is_unchanged():
    robot = RobotModel()
    q, joints = _sinusoid_in_bend(1e6, 0.03, 0.9, robot)
    f = find_sinusoid_features(q, robot, ContourConfig())
    moved = bend_corrected_inflections(f.inflection_points, 1.0) - f.inflection_points
    assert np.abs(moved).max() < 1e-5


def test_gain_out_of_range_is_a_config_error(tmp_path):
    with pytest.raises(ValueError, match="bend_offset_gain"):
        ContourConfig(bend_offset_gain=-0.5)
    path = tmp_path / "bad.toml"
    path.write_text("[contour]\nbend_offset_gain = 7\n")
    with pytest.raises(ConfigError, match="bend_offset_gain"):
        load_config(path)
