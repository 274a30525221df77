"""Trajectory metrics on cases small enough to check by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from proprioslam.evaluation.metrics import (
    MetricsError,
    align_first_pose,
    apply_transform,
    associate,
    ate,
    evaluate_trajectory,
    path_length,
    pose_nees,
    rpe,
    rpe_pairs,
    termination_error,
    umeyama_se2,
)
from proprioslam.robot import compose

# Ground truth in the simulator's world: starts at (5, 5) heading north, drives 3 m north.
GT_WORLD = np.array([[5.0, 5.0, math.pi / 2], [5.0, 6.0, math.pi / 2], [5.0, 8.0, math.pi / 2]])
# The estimate in its own world frame (identity at the first sample): ends 0.4 m short and
# 0.3 m to the left.
EST = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.6, 0.3, 0.0]])


def test_first_pose_frame_of_the_ground_truth() -> None:
    np.testing.assert_allclose(
        align_first_pose(GT_WORLD), [[0, 0, 0], [1, 0, 0], [3, 0, 0]], atol=1e-12
    )


def test_termination_error_is_the_end_point_distance_in_the_first_pose_frame() -> None:
    assert termination_error(EST, GT_WORLD) == pytest.approx(0.5, abs=1e-12)  # 3-4-5
    # the estimate's own offset does not matter: it is also taken relative to its first pose
    moved = compose(np.array([[-2.0, 7.0, 1.0]]), EST)
    assert termination_error(moved, GT_WORLD) == pytest.approx(0.5, abs=1e-12)


def test_ate_first_pose() -> None:
    res = ate(EST, GT_WORLD, "first_pose")
    np.testing.assert_allclose(res.errors, [0.0, 0.0, 0.5], atol=1e-12)
    assert res.rmse == pytest.approx(math.sqrt(0.25 / 3), abs=1e-12)
    assert res.mean == pytest.approx(0.5 / 3)
    assert res.max == pytest.approx(0.5)
    assert res.median == pytest.approx(0.0, abs=1e-12)


def test_umeyama_recovers_a_known_rigid_motion() -> None:
    gt = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    est = np.array([[5.0, 0.0], [5.0, 1.0], [4.0, 1.0], [4.0, 0.0]])  # gt turned 90 deg, +5 x
    np.testing.assert_allclose(umeyama_se2(est, gt), [0.0, 5.0, -math.pi / 2], atol=1e-12)


def test_ate_se2_on_a_stretched_segment() -> None:
    # gt: two points 2 m apart on x; est: 2.5 m apart, tilted by atan(0.75). The best rigid fit
    # untilts it and leaves 0.25 m at each end.
    gt = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    est = np.array([[-1.0, -0.75, 0.0], [1.0, 0.75, 0.0]])
    res = ate(est, gt, "se2")
    np.testing.assert_allclose(res.errors, [0.25, 0.25], atol=1e-12)
    assert res.rmse == pytest.approx(0.25, abs=1e-12)
    np.testing.assert_allclose(res.transform, [0.0, 0.0, -math.atan2(0.75, 1.0)], atol=1e-12)
    # without alignment the error is the raw displacement
    np.testing.assert_allclose(ate(est, gt, "none").errors, [0.75, 0.75], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("mirror", [False, True])
def test_umeyama_is_the_least_squares_rotation(seed: int, mirror: bool) -> None:
    # brute force over the angle (translation optimal given the angle) must not beat it,
    # also when the best orthogonal fit would be a reflection (mirrored point set)
    rng = np.random.default_rng(seed)
    gt = rng.normal(size=(12, 2))
    est = gt * np.array([1.0, -1.0]) if mirror else gt @ np.array([[0.6, -0.8], [0.8, 0.6]])
    est = est + rng.normal(scale=0.1, size=est.shape) + np.array([3.0, -1.0])

    def cost(theta: np.ndarray) -> np.ndarray:
        c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
        ex, ey = (est - est.mean(axis=0)).T
        gx, gy = (gt - gt.mean(axis=0)).T
        return np.sum((c * ex - s * ey - gx) ** 2 + (s * ex + c * ey - gy) ** 2, axis=1)

    x, y, th = umeyama_se2(est, gt)
    grid = np.linspace(-math.pi, math.pi, 20001)
    best = float(cost(np.array([th]))[0])
    assert best <= float(cost(grid).min()) + 1e-9
    moved = apply_transform([x, y, th], np.column_stack([est, np.zeros(len(est))]))
    assert np.sum((moved[:, :2] - gt) ** 2) == pytest.approx(best, rel=1e-9)


def test_umeyama_refuses_a_trajectory_that_does_not_move() -> None:
    still = np.zeros((5, 3))
    with pytest.raises(MetricsError, match="degenerate"):
        ate(still, still, "se2")


# RPE: ground truth along x in 0.5 m steps (0 .. 3 m).
GT_LINE = np.column_stack([np.arange(7) * 0.5, np.zeros(7), np.zeros(7)])


def test_rpe_pairs_follow_evo() -> None:
    # consecutive: sample 0, then an index each time 1 m has been travelled since the last
    np.testing.assert_array_equal(rpe_pairs(GT_LINE, 1.0), [[0, 2], [2, 4], [4, 6]])
    np.testing.assert_array_equal(rpe_pairs(GT_LINE, 1.2), [[0, 3], [3, 6]])
    np.testing.assert_array_equal(
        rpe_pairs(GT_LINE, 0.5), [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [5, 6]]
    )
    np.testing.assert_array_equal(
        rpe_pairs(GT_LINE, 1.0, all_pairs=True), [[0, 2], [1, 3], [2, 4], [3, 5], [4, 6]]
    )
    assert rpe_pairs(GT_LINE, 10.0).shape == (0, 2)
    assert path_length(GT_LINE) == pytest.approx(3.0)


def test_rpe_translation_and_rotation_by_hand() -> None:
    est = GT_LINE.copy()
    est[6] = [3.0, 0.2, 0.1]  # the last metre drifted 0.2 m sideways and turned 0.1 rad
    res = rpe(est, GT_LINE, 1.0)
    np.testing.assert_allclose(res.translation, [0.0, 0.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(res.rotation, [0.0, 0.0, 0.1], atol=1e-12)
    assert res.translation_rmse_m == pytest.approx(math.sqrt(0.04 / 3))
    assert res.rotation_rmse_rad == pytest.approx(math.sqrt(0.01 / 3))
    assert res.translation_rmse_per_m == pytest.approx(res.translation_rmse_m)

    est = GT_LINE.copy()
    est[4, 2] = 0.1  # a heading error at 2 m: both pairs see it, in opposite ways
    res = rpe(est, GT_LINE, 1.0)
    np.testing.assert_allclose(res.rotation, [0.0, 0.1, 0.1], atol=1e-12)
    np.testing.assert_allclose(res.translation, [0.0, 0.0, 2 * math.sin(0.05)], atol=1e-12)
    # over 2 m, consecutive pairs need 4 m of path; all pairs gives (0,4) (1,5) (2,6), and
    # only (0, 4) ends on the turned pose
    res2 = rpe(est, GT_LINE, 2.0, all_pairs=True)
    np.testing.assert_array_equal(res2.pairs, [[0, 4], [1, 5], [2, 6]])
    np.testing.assert_allclose(res2.rotation, [0.1, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(res2.translation, [0.0, 0.0, 0.0], atol=1e-12)
    assert res2.rotation_rmse_rad_per_m == pytest.approx(math.sqrt(0.01 / 3) / 2.0)


def test_rpe_pairs_come_from_the_reference_unless_asked() -> None:
    est = GT_LINE.copy()
    est[:, 0] *= 0.5  # a stalling odometry: half the distance, 1.5 m in all
    res = rpe(est, GT_LINE, 1.0)
    np.testing.assert_array_equal(res.pairs, [[0, 2], [2, 4], [4, 6]])
    np.testing.assert_allclose(res.translation, [0.5, 0.5, 0.5], atol=1e-12)
    # evo's default picks pairs on the estimate: its 1.5 m path holds one 1 m pair, (0, 4),
    # which hides that the odometry lost half the distance over the last metre of truth
    est_pairs = rpe(est, GT_LINE, 1.0, pairs_from="estimate")
    np.testing.assert_array_equal(est_pairs.pairs, [[0, 4]])
    np.testing.assert_allclose(est_pairs.translation, [1.0], atol=1e-12)
    with pytest.raises(MetricsError, match="too short"):
        rpe(est, GT_LINE, 2.0, pairs_from="estimate")


@pytest.mark.parametrize("seed", [0, 1])
def test_rpe_is_invariant_to_moving_the_whole_estimate(seed: int) -> None:
    rng = np.random.default_rng(seed)
    steps = np.column_stack([np.full(50, 0.2), rng.normal(0, 0.02, 50), rng.normal(0, 0.05, 50)])
    gt = [np.zeros(3)]
    for s in steps:
        gt.append(compose(gt[-1], s))
    gt = np.array(gt)
    est = gt + rng.normal(0, 0.01, gt.shape)
    a = rpe(est, gt, 1.0)
    b = rpe(compose(np.array([[3.0, -2.0, 2.0]]), est), gt, 1.0)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-12)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)


def test_associate_interpolates_through_the_pi_crossing() -> None:
    t_gt = np.array([0.0, 1.0, 2.0])
    gt = np.array([[0.0, 0.0, 3.0], [1.0, 2.0, -3.0], [3.0, 2.0, -2.9]])
    t_est = np.array([-0.5, 0.25, 1.0, 1.5, 2.0, 2.5])
    a = associate(t_est, t_gt, gt)
    np.testing.assert_array_equal(a.index, [1, 2, 3, 4])
    np.testing.assert_allclose(a.t, [0.25, 1.0, 1.5, 2.0])
    # heading 3.0 -> -3.0 is a 0.283 rad turn through pi, not a 6 rad turn back through 0
    expected_heading = 3.0 + 0.25 * (2 * math.pi - 6.0)
    np.testing.assert_allclose(a.gt[0], [0.25, 0.5, expected_heading], atol=1e-12)
    np.testing.assert_allclose(a.gt[1], gt[1], atol=1e-12)
    np.testing.assert_allclose(a.gt[2], [2.0, 2.0, -2.95], atol=1e-12)
    np.testing.assert_allclose(a.gt[3], gt[2], atol=1e-12)


def test_associate_leaves_out_samples_in_long_ground_truth_gaps() -> None:
    t_gt = np.array([0.0, 1.0, 5.0])
    gt = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [5.0, 0.0, 0.0]])
    a = associate(np.array([0.5, 3.0, 5.0]), t_gt, gt, max_gap_s=2.0)
    np.testing.assert_array_equal(a.index, [0, 2])
    with pytest.raises(MetricsError, match="increasing"):
        associate(np.array([0.5]), np.array([0.0, 0.0]), gt[:2])


def test_evaluate_trajectory_end_to_end() -> None:
    # the robot drives 4 m in a straight line at 0.1 m/s; GT at 20 Hz in the sim world,
    # estimate at 50 Hz in its own frame, perfect but for a 0.1 m/m under-estimate of travel
    t_gt = np.arange(0, 40.0 + 1e-9, 0.05)
    heading = 0.7
    start = np.array([2.0, -1.0, heading])
    gt = compose(start[None, :], np.column_stack([0.1 * t_gt, 0 * t_gt, 0 * t_gt]))
    t_est = np.arange(0, 40.0 + 1e-9, 0.02)
    est = np.column_stack([0.09 * t_est, 0 * t_est, 0 * t_est])
    res = evaluate_trajectory(t_est, est, t_gt, gt, rpe_delta_m=1.0)
    assert res.n_associated == len(t_est)
    assert res.path_length_gt_m == pytest.approx(4.0, abs=1e-9)
    assert res.termination_error_m == pytest.approx(0.4, abs=1e-9)
    # first-pose ATE: error 0.01 t grows linearly, RMSE of a ramp 0..0.4 = 0.4 / sqrt(3)
    assert res.ate_rmse_m == pytest.approx(0.4 / math.sqrt(3), rel=1e-3)
    # SE(2) can only shift along the line: the centred ramp leaves 0.4 / sqrt(12)
    assert res.ate_rmse_se2_m == pytest.approx(0.4 / math.sqrt(12), rel=1e-3)
    # each metre of true travel is estimated as 0.9 m: RPE 0.1 m per m, no rotation
    assert res.rpe_translation_rmse_per_m == pytest.approx(0.1, abs=2e-3)
    assert res.rpe_rotation_rmse_rad_per_m == pytest.approx(0.0, abs=1e-12)
    assert res.n_rpe_pairs >= 3
    assert set(res.to_dict()) >= {"termination_error_m", "ate_rmse_m", "ate_rmse_se2_m"}


def test_bad_inputs_are_metrics_errors() -> None:
    with pytest.raises(MetricsError, match="associated"):
        ate(EST, GT_WORLD[:2])
    with pytest.raises(MetricsError, match=r"\(N, 3\)"):
        termination_error(EST[:, :2], GT_WORLD[:, :2])
    with pytest.raises(MetricsError, match="non-finite"):
        ate(np.full((3, 3), np.nan), GT_WORLD)
    with pytest.raises(MetricsError, match="alignment"):
        ate(EST, GT_WORLD, "sim3")
    with pytest.raises(MetricsError, match="too short"):
        rpe(EST, GT_WORLD, 100.0)
    with pytest.raises(MetricsError, match="time span"):
        evaluate_trajectory(np.array([10.0, 11.0]), EST[:2], np.array([0.0, 1.0]), GT_WORLD[:2])


def test_all_pairs_match_a_brute_force_search_also_where_the_robot_stands_still() -> None:
    rng = np.random.default_rng(8)
    steps = rng.uniform(0.0, 0.05, (400, 2)) * (rng.uniform(size=(400, 1)) > 0.3)  # pauses
    xy = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    poses = np.column_stack([xy, np.zeros(len(xy))])
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    expected = []
    for i in range(len(cum) - 1):
        ahead = cum[i:] - cum[i]
        j = int(np.argmin(np.abs(ahead - 1.0)))
        if abs(ahead[j] - 1.0) <= 0.1:
            expected.append((i, i + j))
    np.testing.assert_array_equal(rpe_pairs(poses, 1.0, all_pairs=True), expected)


def test_pose_nees_of_a_known_error() -> None:
    """The error is the true pose seen from the estimate: a pose facing +y, truth 0.1 m ahead."""
    est = np.array([[1.0, 2.0, math.pi / 2]])
    gt = np.array([[1.0, 2.1, math.pi / 2 + 0.02]])
    cov = np.diag([0.01, 1.0, 0.01**2])[None]  # 0.1 m sigma along the pose, 1 m across
    heading, position = pose_nees(est, cov, gt)
    assert heading == pytest.approx(4.0)
    assert position == pytest.approx(1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pose_nees_is_near_its_dof_for_honest_covariances(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 4000
    gt = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    a = rng.normal(size=(n, 3, 3)) * [0.03, 0.02, 0.01]
    cov = a @ a.transpose(0, 2, 1) + np.diag([1e-4, 1e-4, 1e-5])
    err = np.einsum("nij,nj->ni", np.linalg.cholesky(cov), rng.normal(size=(n, 3)))
    est = compose(gt, -err)  # gt = est + err, to first order, in the estimate's frame
    heading, position = pose_nees(est, cov, gt)
    assert heading == pytest.approx(1.0, abs=0.1)
    assert position == pytest.approx(2.0, abs=0.2)
    heading4, position4 = pose_nees(est, 4.0 * cov, gt)
    assert heading4 == pytest.approx(heading / 4.0) and position4 == pytest.approx(position / 4.0)


def test_pose_nees_refuses_unusable_covariances() -> None:
    poses = np.zeros((2, 3))
    with pytest.raises(MetricsError, match=r"\(2, 3, 3\)"):
        pose_nees(poses, np.zeros((1, 3, 3)), poses)
    with pytest.raises(MetricsError, match="positive heading variance"):
        pose_nees(poses, np.zeros((2, 3, 3)), poses)
    cov = np.repeat(np.diag([0.0, 0.0, 1.0])[None], 2, axis=0)
    with pytest.raises(MetricsError, match="singular"):
        pose_nees(poses, cov, poses)
