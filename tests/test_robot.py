"""Kinematics of the planar snake: closed-form cases and SE(2) algebra."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proprioslam.robot import RobotModel, compose, invert, relative, transform_points, wrap_angle


def test_straight_snake_lies_on_the_x_axis() -> None:
    robot = RobotModel()
    poses = robot.segment_poses(np.zeros(robot.n_joints))
    expected_x = (robot.middle - np.arange(robot.n_segments)) * robot.segment_length
    np.testing.assert_allclose(poses[:, 0], expected_x, atol=1e-12)
    np.testing.assert_allclose(poses[:, 1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(poses[robot.middle], [0.0, 0.0, 0.0])


def test_joint_angle_convention() -> None:
    """q[j] is heading(seg j) - heading(seg j+1): bending joint 0 turns only the head."""
    robot = RobotModel(n_segments=5, segment_length=1.0)
    q = np.array([math.pi / 2, 0.0, 0.0, 0.0])
    poses = robot.segment_poses(q)
    np.testing.assert_allclose(poses[:, 2], [math.pi / 2, 0, 0, 0, 0], atol=1e-12)
    # Joint 0 sits at the back of the head, at x = 1.5; the head centre is 0.5 above it.
    np.testing.assert_allclose(robot.joint_positions(q)[0], [1.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(poses[0, :2], [1.5, 0.5], atol=1e-12)


def test_tail_side_convention() -> None:
    robot = RobotModel(n_segments=5, segment_length=1.0)
    q = np.array([0.0, 0.0, math.pi / 2, 0.0])  # joint 2: between the middle (2) and segment 3
    poses = robot.segment_poses(q)
    np.testing.assert_allclose(poses[3], [-0.5, 0.5, -math.pi / 2], atol=1e-12)


def test_consecutive_segments_share_their_joint() -> None:
    rng = np.random.default_rng(3)
    robot = RobotModel()
    q = rng.uniform(-1.0, 1.0, size=(7, robot.n_joints))
    poses = robot.segment_poses(q)
    joints = robot.joint_positions(q)
    th = poses[..., 2]
    half = robot.segment_length / 2
    front_of_next = poses[..., 1:, :2] + half * np.stack(
        [np.cos(th[..., 1:]), np.sin(th[..., 1:])], -1
    )
    np.testing.assert_allclose(joints, front_of_next, atol=1e-12)
    corners = robot.segment_corners(q)
    assert corners.shape == (7, robot.n_segments, 4, 2)


def test_se2_algebra() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3))
    b = rng.normal(size=(50, 3))
    np.testing.assert_allclose(compose(a, invert(a))[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(wrap_angle(compose(a, invert(a))[:, 2]), 0.0, atol=1e-12)
    ab = compose(a, b)
    np.testing.assert_allclose(relative(a, ab)[:, :2], b[:, :2], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(relative(a, ab)[:, 2] - b[:, 2]), 0.0, atol=1e-12)
    pts = transform_points(a[0], b[:, :2])
    np.testing.assert_allclose(pts, compose(a[0], np.c_[b[:, :2], np.zeros(50)])[:, :2])


def test_metadata_round_trip_and_validation() -> None:
    robot = RobotModel(segment_length=0.12)
    assert RobotModel.from_dict(robot.to_dict()) == robot
    with pytest.raises(ValueError, match="unknown robot fields"):
        RobotModel.from_dict({"n_segments": 40, "colour": "red"})
    with pytest.raises(ValueError, match="segment_length"):
        RobotModel(segment_length=-1.0)
