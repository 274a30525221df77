"""Self-posture motion model on a synthetic kinematic concertina with exactly known anchors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2
from synthetic_concertina import make_concertina

from proprioslam.motion_model import (
    MotionModelConfig,
    _fit_pose,
    _relative_error_jacobian,
    estimate_joint_noise,
    estimate_motion,
    joint_position_jacobian,
)
from proprioslam.robot import RobotModel, compose, relative, transform_points, wrap_angle

CYCLE = 300  # samples per synthetic cycle at the defaults: 2 holds of 50 + 2 moves of 100


def _pose_error(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    e = np.asarray(est - true, dtype=float)
    e[..., 2] = wrap_angle(e[..., 2])
    return e


def test_joint_position_jacobian_matches_finite_differences() -> None:
    robot = RobotModel()
    q = np.random.default_rng(0).uniform(-0.6, 0.6, robot.n_joints)
    body = robot.joint_positions(q)
    joints = np.arange(robot.n_joints)
    jac = joint_position_jacobian(body, joints, robot.middle)
    h = 1e-6
    for k in range(robot.n_joints):
        dq = np.zeros_like(q)
        dq[k] = h
        num = (robot.joint_positions(q + dq) - robot.joint_positions(q - dq)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, k], num, atol=1e-7)


def test_fit_pose_recovers_a_rigid_motion() -> None:
    rng = np.random.default_rng(1)
    body = rng.normal(size=(6, 2))
    pose = np.array([0.7, -1.2, 2.5])
    fitted, rms = _fit_pose(body, transform_points(pose, body))
    np.testing.assert_allclose(fitted, pose, atol=1e-12)
    assert rms < 1e-12


def test_relative_error_jacobian_matches_finite_differences() -> None:
    p0, p1 = np.array([0.3, -0.2, 0.9]), np.array([1.4, 0.8, -2.0])
    rel = relative(p0, p1)
    jac = _relative_error_jacobian(p0, p1)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        num = relative(rel, relative(p0 + d[:3], p1 + d[3:])) / h
        np.testing.assert_allclose(jac[:, k], num, atol=1e-5)


@pytest.mark.parametrize("curvature", [0.0, 0.7], ids=["straight", "curved"])
def test_noise_free_concertina_is_reconstructed_exactly(curvature: float) -> None:
    s = make_concertina(cycles=2, curvature=curvature, seed=2)
    est = estimate_motion(s.run, MotionModelConfig())
    assert s.distance_m > 1.0
    if curvature:
        assert abs(s.true_poses[-1, 2]) > 0.5  # the body really turned along the curve
    err = _pose_error(est.poses, s.true_poses)
    assert np.abs(err[:, :2]).max() < 1e-6
    assert np.abs(err[:, 2]).max() < 1e-6
    assert est.n_gaps == 0 and not est.single.any()
    assert est.n_reference_points > 20
    # every reference point's world position is where that joint really was (and stayed)
    robot = s.run.robot
    for ref in est.reference_points:
        true_xy = transform_points(
            s.true_poses[ref.i_on], robot.joint_positions(s.true_q[ref.i_on])[ref.joint]
        )
        assert np.linalg.norm(ref.xy - true_xy) < 1e-6
        assert s.still[ref.i_on + 1 : ref.i_off + 1, ref.joint].all()
        assert ref.t_on <= ref.t_off


def test_gap_holds_the_pose_and_is_counted() -> None:
    s = make_concertina(cycles=2, gap_after_cycle=0, gap_slide_m=0.05, seed=3)
    est = estimate_motion(s.run, MotionModelConfig())
    slide = np.flatnonzero(s.gap_samples)
    assert est.n_gaps == 1
    assert est.gap[slide].all()
    window = slice(slide[0] - 1, slide[-1] + 1)
    assert np.ptp(est.poses[window], axis=0).max() == 0.0  # no motion invented
    assert np.ptp(s.true_poses[window, :2], axis=0).max() > 0.04  # while the body slid
    before = _pose_error(est.poses[slide[0] - 1], s.true_poses[slide[0] - 1])
    assert np.abs(before).max() < 1e-6
    # afterwards the only error is the unseen slide (straight tube: a pure translation)
    after = np.linalg.norm(est.poses[-1, :2] - s.true_poses[-1, :2])
    assert after == pytest.approx(0.05, abs=1e-6)
    # and the uncertainty says so: the held pose's covariance grows over the gap
    c0 = np.trace(est.pose_covariance(int(slide[0]) - 1)[:2, :2])
    c1 = np.trace(est.pose_covariance(int(slide[-1]))[:2, :2])
    assert c1 > c0 + 0.5 * 2 * est.config.gap_sigma_m**2 * (slide.size / 50.0)


def test_what_is_held_is_one_of_two_rules() -> None:
    assert MotionModelConfig().hold == "body"
    with pytest.raises(ValueError, match="hold must be 'body' or 'pose'"):
        MotionModelConfig(hold="heading")


def test_odometry_contract() -> None:
    s = make_concertina(cycles=2, noise_rad=math.radians(0.5), seed=5)
    est = estimate_motion(s.run, MotionModelConfig())
    n = len(est.t)
    rel, cov = est.odometry(10, 10)
    np.testing.assert_allclose(rel, 0.0, atol=1e-12)
    assert not cov.any()
    for i0, i1 in ((0, n - 1), (CYCLE, n - 1), (5, 400)):
        rel, cov = est.odometry(i0, i1)
        np.testing.assert_allclose(rel, relative(est.poses[i0], est.poses[i1]))
        np.testing.assert_allclose(compose(est.poses[i0], rel), est.poses[i1], atol=1e-12)
        assert np.allclose(cov, cov.T) and np.linalg.eigvalsh(cov).min() > 0
    # random access gives the same answer as sequential access (checkpoint replay)
    a = est.odometry(CYCLE + 17, n - 2)[1]
    est.odometry(3, 20)
    np.testing.assert_allclose(est.odometry(CYCLE + 17, n - 2)[1], a, rtol=1e-10)
    with pytest.raises(ValueError):
        est.odometry(20, 10)
    with pytest.raises(ValueError):
        est.odometry(0, n)


def test_covariance_grows_with_distance() -> None:
    s = make_concertina(cycles=3, noise_rad=math.radians(0.5), seed=6)
    est = estimate_motion(s.run, MotionModelConfig(slip_sigma_m=0.01))
    ends = [CYCLE * c - 1 for c in (1, 2, 3)]  # the ends of the cycles (all at rest)
    traces = [np.trace(est.odometry(0, i)[1][:2, :2]) for i in ends]
    assert traces[0] < traces[1] < traces[2]


def test_fewer_anchors_give_a_larger_covariance() -> None:
    s = make_concertina(cycles=2, noise_rad=math.radians(0.5), seed=7)
    full = estimate_motion(s.run, MotionModelConfig())
    sparse_mask = s.run.mask.copy()
    # only 1 joint in 4 may anchor (1 in 3 was too close to call at neighbourhood 3: which
    # joints anchor, not only how many, sets the covariance)
    keep = np.zeros(sparse_mask.shape[1], dtype=bool)
    keep[::4] = True
    sparse_mask[:, ~keep] = np.minimum(sparse_mask[:, ~keep], 0.5)
    s.run.mask = sparse_mask
    sparse = estimate_motion(s.run, MotionModelConfig())
    assert sparse.active.sum() < 0.5 * full.active.sum()
    n = len(full.t)
    assert np.trace(sparse.odometry(0, n - 1)[1]) > np.trace(full.odometry(0, n - 1)[1])


def test_joint_noise_is_estimated_from_still_joints() -> None:
    sigma = math.radians(0.5)
    s = make_concertina(cycles=2, noise_rad=sigma, seed=8)
    cfg = MotionModelConfig()
    est = estimate_motion(s.run, cfg)
    assert est.joint_noise_rad == pytest.approx(sigma, rel=0.1)
    clean = make_concertina(cycles=1, seed=8)
    assert estimate_joint_noise(clean.run.measured, est.active[: len(clean.run.t)], cfg) == (
        cfg.joint_noise_floor_rad
    )


def test_slow_motion_of_anchored_joints_is_not_taken_for_noise() -> None:
    """Anchored joints still move a little (within the anchor test's variance threshold); the
    noise estimate must see the white noise only. A 3 mrad drift over 2 s with 0.2 mrad of
    white noise: the estimate is 0.2 mrad (the window variance would have said ~2 mrad), and
    without the noise it is the floor."""
    t = np.arange(960) / 48.0
    rng = np.random.default_rng(3)
    drift = 0.003 * np.sin(2 * np.pi * t / 2.0)[:, None] * np.ones((1, 5))
    active = np.ones(drift.shape, dtype=bool)
    cfg = MotionModelConfig(joint_noise_floor_rad=1e-6)
    noisy = drift + rng.normal(0.0, 2e-4, drift.shape)
    assert estimate_joint_noise(noisy, active, cfg) == pytest.approx(2e-4, rel=0.05)
    assert estimate_joint_noise(drift, active, cfg) < 2e-5  # the drift alone: ~1e-5
    active[:, 2] = False  # only samples where the joint is anchored count
    noisy[:, 2] += rng.normal(0.0, 0.01, len(t))
    assert estimate_joint_noise(noisy, active, cfg) == pytest.approx(2e-4, rel=0.05)


def _noise_study(curvature: float, draws: int, cycles: int) -> dict[float, dict]:
    out = {}
    for deg in (0.1, 0.5, 1.0):
        sigma = math.radians(deg)
        errs, nees_pose, nees_odo, pred, handovers = [], [], [], [], []
        for d in range(draws):
            s = make_concertina(
                cycles=cycles, curvature=curvature, noise_rad=sigma, seed=9, noise_seed=50 + d
            )
            # the default continuous hand-over included: its moved world positions are part
            # of the covariance replay (the pose NEES mean was ~5.3 before they were)
            # white joint noise only: no anchor slip, no common slide of the body either
            cfg = MotionModelConfig(slip_sigma_m=0.0, common_slide_sigma_m=0.0)
            est = estimate_motion(s.run, cfg)
            handovers.append(int(est.handed_over.sum()))
            n = len(est.t)
            e = _pose_error(est.poses[-1], s.true_poses[-1])
            cov = est.pose_covariance(n - 1)
            errs.append(float(np.hypot(*e[:2])))
            pred.append(float(np.trace(cov[:2, :2])))
            nees_pose.append(float(e @ np.linalg.solve(cov, e)))
            i0 = CYCLE // 2
            rel, ocov = est.odometry(i0, n - 1)
            eo = relative(rel, relative(s.true_poses[i0], s.true_poses[n - 1]))
            nees_odo.append(float(eo @ np.linalg.solve(ocov, eo)))
        out[deg] = {
            "rms": math.sqrt(np.mean(np.square(errs))),
            "pred_rms": math.sqrt(np.mean(pred)),
            "nees_pose": np.array(nees_pose),
            "nees_odo": np.array(nees_odo),
            "handovers": handovers,
        }
    return out


def _check_noise_study(study: dict[float, dict], p: float) -> None:
    rms = {deg: r["rms"] for deg, r in study.items()}
    # first-order error: proportional to the joint noise (ratios 5 and 2)
    assert 3.0 < rms[0.5] / rms[0.1] < 8.0
    assert 1.4 < rms[1.0] / rms[0.5] < 2.8
    for r in study.values():
        assert r["rms"] < 2.0 * r["pred_rms"]  # bounded by what the covariance predicts
        assert min(r["handovers"]) > 0  # the study exercises the hand-over's covariance
    # consistency: the mean NEES over all draws is a chi-square(3 * draws) / draws variable
    for key in ("nees_pose", "nees_odo"):
        nees = np.concatenate([r[key] for r in study.values()])
        dof = 3 * nees.size
        lo, hi = chi2.ppf(p, dof) / nees.size, chi2.ppf(1 - p, dof) / nees.size
        assert lo < nees.mean() < hi, (key, nees.mean(), lo, hi)


def test_joint_noise_error_grows_linearly_and_covariance_is_consistent() -> None:
    _check_noise_study(_noise_study(0.0, draws=3, cycles=2), p=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("curvature", [0.0, 0.7], ids=["straight", "curved"])
def test_noise_study_many_draws(curvature: float) -> None:
    _check_noise_study(_noise_study(curvature, draws=10, cycles=2), p=1e-3)


def test_bad_shapes_are_rejected() -> None:
    s = make_concertina(cycles=1)
    s.run.measured = s.run.measured[:, :-1]
    with pytest.raises(ValueError, match="do not match"):
        estimate_motion(s.run)


def test_short_runs() -> None:
    s = make_concertina(cycles=1)
    one = type(s.run)(**{**vars(s.run), "t": s.run.t[:1], "measured": s.run.measured[:1]})
    one.mask = s.run.mask[:1]
    est = estimate_motion(one)
    np.testing.assert_array_equal(est.poses, np.zeros((1, 3)))
    assert est.odometry(0, 0)[1].shape == (3, 3)
    empty = type(s.run)(**{**vars(s.run), "t": s.run.t[:0], "measured": s.run.measured[:0]})
    empty.mask = s.run.mask[:0]
    with pytest.raises(ValueError, match="no joint-state samples"):
        estimate_motion(empty)


DEMO = Path(__file__).resolve().parents[1] / "logs" / "demo.mcap"


@pytest.mark.slow
@pytest.mark.skipif(not DEMO.exists(), reason="logs/demo.mcap not bundled")
def test_demo_log_against_ground_truth() -> None:
    """The bundled simulated run: termination error and reference-point precision (bench has
    the full figures: bench/motion_model_sim.py)."""
    from proprioslam.evaluation.ground_truth import read_ground_truth
    from proprioslam.evaluation.metrics import associate, path_length, termination_error
    from proprioslam.runlog import read_run

    run = read_run(DEMO)
    gt = read_ground_truth(DEMO)
    est = estimate_motion(run)
    assoc = associate(run.t, gt.t, gt.segment_poses[:, run.robot.middle])
    term = termination_error(est.poses[assoc.index], assoc.gt)
    assert term < 0.02 * path_length(assoc.gt)  # measured 0.34 %
    assert est.n_gaps == 0
    # an active reference point's joint barely moves in the world while it is active
    th = gt.segment_poses[:, :-1, 2]
    half = 0.5 * run.robot.segment_length
    jw = gt.segment_poses[:, :-1, :2] - half * np.stack([np.cos(th), np.sin(th)], axis=-1)
    gi = np.clip(np.searchsorted(gt.t, run.t), 0, len(gt.t) - 1)
    slips = [
        np.linalg.norm(jw[gi[r.i_off], r.joint] - jw[gi[r.i_on], r.joint])
        for r in est.reference_points
    ]
    assert np.median(slips) < 0.003  # measured 0.7 mm
