"""Score one reconstruction against the ground truth in its log (evaluation only).

This is where the estimator's results meet the simulator's truth: the estimator's world frame
is the robot pose at its first sample, so every estimate is moved into the ground truth's world
by the true robot pose at that time before maps are compared; trajectories are compared in
their first-pose frames (DESIGN.md).

Every map figure is given twice: in that frame (``free_space_iou_optimised``, ...), and after
the least-squares SE(2) fit of the trajectory onto the truth that ``ate_rmse_se2_*_m`` uses
(``free_space_iou_se2_optimised``, ...). The first counts every centimetre of drift since the
start; the second forgives one rigid motion of the whole map, so it measures the map's shape
(on 20 m runs a few centimetres of along-track drift, spread over the run, costs the first
figure far more than the map's shape is wrong).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from proprioslam.evaluation.ground_truth import GroundTruth, read_ground_truth
from proprioslam.evaluation.map_metrics import MapMetricsConfig, evaluate_maps, to_frame
from proprioslam.evaluation.metrics import (
    MetricsError,
    associate,
    ate,
    evaluate_trajectory,
    pose_nees,
)
from proprioslam.robot import footprint_corners, relative

if TYPE_CHECKING:  # the pipeline imports this module lazily; no import cycle at run time
    from proprioslam.pipeline import Result


def true_robot_poses(gt: GroundTruth, middle: int) -> np.ndarray:
    """The ground-truth robot pose (middle segment, DESIGN.md) at every ground-truth sample."""
    return gt.segment_poses[:, middle, :]


def ground_truth_trajectory(result: Result, gt: GroundTruth | None) -> tuple | None:
    """The true robot poses ``(t, poses)`` in the estimator's world frame, or None.

    The estimator's world is the robot pose at its first sample, so the ground truth is moved
    by the inverse of the true pose at that time. Written as `trajectory_ground_truth.tum`: evo
    (or any TUM tool) then compares it with the estimates without alignment, which is the
    first-pose alignment of `ate_rmse_*_m`.
    """
    if gt is None or gt.t.size == 0:
        return None
    gt_robot = true_robot_poses(gt, result.run.robot.middle)
    origin = associate(result.run.t[:1], gt.t, gt_robot).gt[0]
    return gt.t.copy(), relative(origin, gt_robot)


def evaluation_of(
    result: Result,
    gt: GroundTruth | None = None,
    *,
    optimised_free_space: Callable[[], Any] | None = None,
) -> tuple[dict[str, Any], tuple | None]:
    """The report figures and the true trajectory of ``result``, without changing it (what
    a worker process computes and sends back). ``optimised_free_space``: see
    `evaluate_result`."""
    if gt is None:
        gt = read_ground_truth(result.run.path)
    figures = (
        evaluate_result(result, gt, optimised_free_space=optimised_free_space)
        if gt is not None
        else {}
    )
    return figures, ground_truth_trajectory(result, gt)


def evaluate_result(
    result: Result,
    gt: GroundTruth | None = None,
    cfg: MapMetricsConfig | None = None,
    *,
    optimised_free_space: Callable[[], Any] | None = None,
) -> dict[str, Any]:
    """Report figures against ground truth; an empty dict when the log carries none.

    ``optimised_free_space``: called for the optimised map's free space when it is needed
    (last), instead of reading ``result.free_space_optimised``, so that the other figures can
    be computed while that map is still being merged.
    """
    if gt is None:
        gt = read_ground_truth(result.run.path)
    if gt is None or gt.t.size == 0:
        return {}
    robot = result.run.robot
    t = result.run.t
    gt_robot = true_robot_poses(gt, robot.middle)
    out: dict[str, Any] = {}
    for name, traj in (("raw", result.trajectory_raw), ("optimised", result.trajectory_optimised)):
        errors = evaluate_trajectory(t, traj, gt.t, gt_robot)
        out[f"termination_error_{name}_m"] = errors.termination_error_m
        out[f"ate_rmse_{name}_m"] = errors.ate_rmse_m
        out[f"ate_rmse_se2_{name}_m"] = errors.ate_rmse_se2_m
        out[f"rpe_translation_rmse_per_m_{name}"] = errors.rpe_translation_rmse_per_m
        out[f"rpe_rotation_rmse_rad_per_m_{name}"] = errors.rpe_rotation_rmse_rad_per_m
        out["path_length_true_m"] = errors.path_length_gt_m
    # The estimator's world frame, seen from the ground truth's world.
    origin = associate(t[:1], gt.t, gt_robot).gt[0]
    out.update(_node_consistency(result, gt, gt_robot, origin))
    if len(gt.walls) >= 2:
        body = footprint_corners(gt.segment_poses, robot.segment_length, robot.segment_width)
        fit = _se2_fits(result, gt, gt_robot)
        free_opt: list = []  # the optimised free space, fetched once, when its turn comes

        def optimised(pose: np.ndarray):
            if not free_opt:
                free_opt.append(
                    optimised_free_space()
                    if optimised_free_space is not None
                    else result.free_space_optimised
                )
            return to_frame(pose, free_opt[0]), to_frame(pose, points=result.contacts_optimised)

        maps = {
            "raw": (
                to_frame(origin, result.free_space_raw),
                to_frame(origin, points=result.contacts_raw),
            ),
        }
        if fit["raw"] is not None:
            maps["se2_raw"] = (
                to_frame(fit["raw"], result.free_space_raw),
                to_frame(fit["raw"], points=result.contacts_raw),
            )
        maps["optimised"] = lambda: optimised(origin)  # after the others: it may still be merged
        if fit["optimised"] is not None:
            maps["se2_optimised"] = lambda: optimised(fit["optimised"])
        out.update(evaluate_maps(maps, gt.walls[0], gt.walls[1], body, cfg))
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in out.items()}


def _node_consistency(
    result: Result, gt: GroundTruth, gt_robot: np.ndarray, origin: np.ndarray
) -> dict[str, float | None]:
    """Do the optimised graph's marginals cover its errors at the nodes (first-pose frame)?
    ``nees_heading_optimised`` near 1 and ``nees_position_optimised`` near 2 if they do."""
    nodes = associate(result.run.t[result.node_samples], gt.t, gt_robot)
    try:
        heading, position = pose_nees(
            result.node_poses_optimised[nodes.index],
            result.node_covariances[nodes.index],
            relative(origin, nodes.gt),
        )
    except MetricsError:  # no node within the ground truth's time span, a singular marginal
        heading = position = None
    return {"nees_heading_optimised": heading, "nees_position_optimised": position}


def _se2_fits(result: Result, gt: GroundTruth, gt_robot: np.ndarray) -> dict[str, Any]:
    """The rigid motion (estimator world -> truth world) of ``ate_rmse_se2_*_m`` for the raw
    and the optimised trajectory; None for one that does not move."""
    assoc = associate(result.run.t, gt.t, gt_robot)
    fits: dict[str, Any] = {}
    for name, traj in (("raw", result.trajectory_raw), ("optimised", result.trajectory_optimised)):
        try:
            fits[name] = ate(traj[assoc.index], assoc.gt, "se2").transform
        except MetricsError:
            fits[name] = None
    return fits
