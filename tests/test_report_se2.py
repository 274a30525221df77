"""Map figures after the SE(2) fit: a map whose only error is one rigid motion scores as exact.

A straight tube along x; the robot drives from x = 2 to x = 8. The estimate is the truth seen
with a heading error at the start (every pose and the free space turned about the first pose),
which is what drift early in a run does to a map that is otherwise right.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import shapely

from proprioslam.evaluation.ground_truth import GroundTruth
from proprioslam.evaluation.report import evaluate_result
from proprioslam.robot import RobotModel, relative, transform_points

W = 0.42
X = np.linspace(0.0, 10.0, 101)
WALLS = [
    np.column_stack([X, np.full_like(X, W / 2)]),
    np.column_stack([X, np.full_like(X, -W / 2)]),
]


def _case(heading_error: float):
    robot = RobotModel(n_segments=3)
    t = np.linspace(0.0, 60.0, 301)
    true = np.column_stack([np.linspace(2.0, 8.0, t.size), np.zeros(t.size), np.zeros(t.size)])
    segs = np.repeat(true[:, None, :], robot.n_segments, axis=1)  # all segments on the path
    gt = GroundTruth(t=t, segment_poses=segs, walls=WALLS, tube={})
    turn = np.array([0.0, 0.0, heading_error])
    est = relative(true[0], true)  # the estimator's world: the first pose is the origin
    est = np.column_stack([transform_points(turn, est[:, :2]), est[:, 2] + heading_error])
    half = 0.5 * robot.segment_length  # the footprints reach half a segment past the path
    box = shapely.box(-half, -W / 2, 6.0 + half, W / 2)  # the traversed tube, estimator's world
    free = shapely.affinity.rotate(box, heading_error, origin=(0.0, 0.0), use_radians=True)
    contacts = transform_points(turn, np.array([[1.0, W / 2], [3.0, -W / 2], [5.0, W / 2]]))
    result = SimpleNamespace(
        run=SimpleNamespace(t=t, robot=robot, path=None),
        trajectory_raw=est,
        trajectory_optimised=est,
        free_space_raw=free,
        free_space_optimised=free,
        contacts_raw=contacts,
        contacts_optimised=contacts,
        node_samples=np.arange(0, t.size, 50),
        node_poses_optimised=est[::50],
        # marginals of 1 deg and 0.1 m (body frame) at every node
        node_covariances=np.repeat(np.diag([0.01, 0.01, math.radians(1.0) ** 2])[None], 7, 0),
    )
    return result, gt


def test_a_rigidly_turned_map_is_exact_after_the_fit_and_not_before():
    result, gt = _case(math.radians(3.0))
    out = evaluate_result(result, gt)
    for name in ("raw", "optimised"):
        assert out[f"free_space_iou_se2_{name}"] == pytest.approx(1.0, abs=3e-3)
        assert out[f"contact_precision_se2_{name}"] == 1.0
        # 3 degrees about x = 2 moves the far end 0.31 m: into the wall in the first-pose frame
        assert out[f"free_space_iou_{name}"] < 0.75
        assert out[f"contact_precision_{name}"] < 1.0
    assert out["ate_rmse_se2_optimised_m"] == pytest.approx(0.0, abs=1e-9)
    # every node's heading is 3 sigma off
    assert out["nees_heading_optimised"] == pytest.approx(9.0)


def test_without_error_both_frames_agree():
    result, gt = _case(0.0)
    out = evaluate_result(result, gt)
    for key in ("free_space_iou", "contact_precision", "coverage", "deviation"):
        assert out[f"{key}_se2_optimised"] == pytest.approx(out[f"{key}_optimised"], abs=1e-9)


def test_the_optimised_free_space_is_fetched_once_for_both_frames():
    result, gt = _case(math.radians(1.0))
    calls = []

    def fetch():
        calls.append(1)
        return result.free_space_optimised

    out = evaluate_result(result, gt, optimised_free_space=fetch)
    assert calls == [1]
    assert out["free_space_iou_se2_optimised"] == pytest.approx(1.0, abs=3e-3)
