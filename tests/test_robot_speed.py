"""The faster kinematics give the numbers of the plain chain formulas, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from proprioslam.robot import RobotModel, footprint_corners


def _poses_plain(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """Segment centres walked along the chain on (..., n, 2) arrays (the original code)."""
    th = robot.segment_headings(q)
    d = np.stack([np.cos(th), np.sin(th)], axis=-1) * (0.5 * robot.segment_length)
    m, n = robot.middle, robot.n_segments
    centres = np.zeros(th.shape + (2,))
    if m > 0:
        steps = d[..., :m, :] + d[..., 1 : m + 1, :]
        centres[..., :m, :] = np.cumsum(steps[..., ::-1, :], axis=-2)[..., ::-1, :]
    if m < n - 1:
        centres[..., m + 1 :, :] = np.cumsum(-(d[..., m:-1, :] + d[..., m + 1 :, :]), axis=-2)
    return np.concatenate([centres, th[..., None]], axis=-1)


def _corners_plain(poses: np.ndarray, length: float, width: float) -> np.ndarray:
    local = np.array([[0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5], [0.5, -0.5]]) * [length, width]
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    x = poses[..., None, 0] + c[..., None] * local[:, 0] - s[..., None] * local[:, 1]
    y = poses[..., None, 1] + s[..., None] * local[:, 0] + c[..., None] * local[:, 1]
    return np.stack([x, y], axis=-1)


@pytest.mark.parametrize("n", [3, 4, 7, 40])
@pytest.mark.parametrize("shape", [(), (50,), (4, 6)])
def test_kinematics_equal_the_plain_formulas_exactly(n, shape):
    robot = RobotModel(n_segments=n, segment_length=0.13, segment_width=0.04)
    q = np.random.default_rng(n + len(shape)).uniform(-1.5, 1.5, shape + (n - 1,))
    poses = _poses_plain(robot, q)
    assert np.array_equal(robot.segment_poses(q), poses)
    back = np.stack([np.cos(poses[..., :-1, 2]), np.sin(poses[..., :-1, 2])], axis=-1)
    joints = poses[..., :-1, :2] - back * (0.5 * robot.segment_length)
    assert np.array_equal(robot.joint_positions(q), joints)
    assert np.array_equal(robot.segment_corners(q), _corners_plain(poses, 0.13, 0.04))


def test_footprint_corners_of_a_known_pose():
    corners = footprint_corners(np.array([1.0, 2.0, np.pi / 2]), 0.2, 0.1)
    expected = [[0.95, 2.1], [0.95, 1.9], [1.05, 1.9], [1.05, 2.1]]
    assert np.allclose(corners, expected, atol=1e-15)
