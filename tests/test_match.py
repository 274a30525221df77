"""Contour matching: Algorithm 2 (paper and fast), the match optimiser, its covariance."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from synthetic_postures import s_bend, snake_in_tube, straight

from proprioslam.contour import Contours, extract_contours
from proprioslam.match import (
    MatchConfig,
    _Problem,
    f_cost,
    f_cost_paper,
    f_match,
    f_match_paper,
    match_consecutive,
    match_contours,
    match_stable_poses,
)
from proprioslam.robot import RobotModel, invert, relative, transform_points

ROBOT = RobotModel()
TUBES = {"s_bend": s_bend(), "tight_s_bend": s_bend(kappa=0.5, period=7.0)}


def _random_curve(rng: np.random.Generator, n: int) -> np.ndarray:
    steps = rng.normal(size=(n, 2)) * 0.05 + np.array([0.1, 0.0])
    return np.cumsum(steps, axis=0)


def _crop_tail(curve: np.ndarray, fraction: float) -> np.ndarray:
    arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(curve, axis=0).T))]
    return curve[arc >= fraction * arc[-1]]


def _err(rel: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    d = relative(truth, rel)
    return float(np.hypot(d[0], d[1])), abs(math.degrees(float(d[2])))


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("k", [1, 3, 10])
def test_fast_f_match_agrees_with_the_paper_version(seed, k):
    rng = np.random.default_rng(seed)
    for _ in range(5):
        back = _random_curve(rng, int(rng.integers(5, 60)))
        front = _random_curve(rng, int(rng.integers(5, 60))) + rng.normal(size=2) * 0.5
        fast, paper = f_match(front, back, k), f_match_paper(front, back, k)
        assert fast == pytest.approx(paper, rel=1e-9, abs=1e-12)


def test_fast_f_cost_agrees_with_the_paper_version_on_snake_contours():
    tube = TUBES["s_bend"]
    a = extract_contours(snake_in_tube(tube, ROBOT, 8.0).q, ROBOT)
    b = extract_contours(snake_in_tube(tube, ROBOT, 8.5).q, ROBOT)
    rng = np.random.default_rng(7)
    for _ in range(4):
        rel = np.r_[rng.uniform(0.2, 0.6), rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2)]
        for b_front in (True, False):
            assert f_cost(a, b, rel, 10, b_front) == pytest.approx(
                f_cost_paper(a, b, rel, 10, b_front), rel=1e-9
            )


def test_f_match_of_parallel_lines_is_2k_times_their_distance():
    back = np.array([[0.0, 0.0], [3.0, 0.0]])
    front = np.array([[1.0, 0.02], [5.0, 0.02]])
    assert f_match(front, back, 10) == pytest.approx(20 * 0.02)
    assert f_match_paper(front, back, 10) == pytest.approx(20 * 0.02)


@pytest.mark.parametrize("name", list(TUBES))
def test_cost_is_invariant_to_the_lengthwise_overlap(name):
    """The paper's claim: f_match compares the overlapping sections, whatever their length."""
    tube = TUBES[name]
    left, _ = tube.walls()
    centre, normal = tube.at(tube.s)
    delta = 0.01
    parallel = left + delta * normal  # a curve at exactly delta from the wall everywhere
    mm = 1000  # samples per metre (1 mm spacing)
    costs = []
    for overlap in (0.5, 1.0, 2.0, 3.5):
        back = left[3 * mm : 7 * mm]  # 4 m of wall
        start = 7 * mm - int(overlap * mm)
        front = parallel[start : start + 4 * mm]
        costs.append(f_match(front, back, 10))
    np.testing.assert_allclose(costs, 20 * delta, rtol=2e-3)


@pytest.mark.parametrize("name", list(TUBES))
@pytest.mark.parametrize("seed", range(3))
def test_moved_contour_is_recovered_to_1cm_and_half_a_degree(name, seed):
    """A contour moved by a known pose, from guesses up to 0.3 m and 15 deg off."""
    rng = np.random.default_rng(seed)
    tube = TUBES[name]
    a = extract_contours(snake_in_tube(tube, ROBOT, rng.uniform(6.5, 12.0)).q, ROBOT)
    truth = np.r_[rng.uniform(0.2, 0.6), rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2)]
    # b sees the head-side 70% of the same walls, in its own frame.
    b = Contours(*(transform_points(invert(truth), _crop_tail(c, 0.3)) for c in a.curves()))
    for _ in range(4):
        offset = np.r_[rng.uniform(-0.3, 0.3, 2), math.radians(rng.uniform(-15.0, 15.0))]
        rel, _, _, accepted, reason, _ = match_contours(a, b, truth + offset, MatchConfig())
        dist, angle = _err(rel, truth)
        assert accepted, reason
        assert dist < 0.01 and angle < 0.5


def test_paper_nelder_mead_also_recovers_a_moved_contour():
    tube = TUBES["s_bend"]
    a = extract_contours(snake_in_tube(tube, ROBOT, 9.0).q, ROBOT)
    truth = np.r_[0.45, 0.05, 0.1]
    b = Contours(*(transform_points(invert(truth), _crop_tail(c, 0.3)) for c in a.curves()))
    guess = truth + np.r_[0.2, -0.1, math.radians(8.0)]
    rel, _, _, accepted, _, _ = match_contours(a, b, guess, MatchConfig(optimiser="nelder-mead"))
    dist, angle = _err(rel, truth)
    assert accepted and dist < 0.01 and angle < 0.5


@pytest.mark.parametrize("name", list(TUBES))
@pytest.mark.parametrize("seed", range(3))
def test_two_stable_poses_in_a_curved_tube(name, seed):
    """Different postures one gait step apart: the walls are sampled at different points."""
    rng = np.random.default_rng(seed)
    tube = TUBES[name]
    u = rng.uniform(6.5, 12.0)
    pa = snake_in_tube(tube, ROBOT, u)
    pb = snake_in_tube(tube, ROBOT, u + rng.uniform(0.3, 0.7))
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    truth = relative(pa.pose, pb.pose)
    offset = np.r_[rng.uniform(-0.3, 0.3, 2), math.radians(rng.uniform(-15.0, 15.0))]
    rel, cov, _, accepted, reason, info = match_contours(a, b, truth + offset, MatchConfig())
    dist, angle = _err(rel, truth)
    assert accepted, reason
    # Measured over 16 such cases (seeds 0-7, both tubes): median 5.3 mm, worst 72 mm and
    # 1.13 deg with the default offset walls (splines through the apexes: 4.2 mm, 51 mm,
    # 1.0 deg). These geometric postures put the inflections up to 27 mm off the centreline
    # in the S-bend's tight turns and the offset walls inherit that; on pybullet runs the
    # offset walls are the better ones (contour.offset_contour, ContourConfig.walls).
    assert dist < 0.08 and angle < 1.2
    assert info["degenerate"] == 0
    # The covariance is honest: the error is within its 99% ellipsoid (chi2, 3 dof).
    e = rel - truth
    assert e @ np.linalg.solve(cov, e) < 11.3
    assert np.sqrt(np.linalg.eigvalsh(cov)).max() < 0.1


def test_straight_tube_covariance_is_degenerate_along_the_tube():
    tube = straight()
    pa, pb = snake_in_tube(tube, ROBOT, 8.0), snake_in_tube(tube, ROBOT, 8.47)
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    truth = relative(pa.pose, pb.pose)
    along = np.r_[math.cos(-pa.pose[2]), math.sin(-pa.pose[2])]  # tube axis in a's frame
    across = np.r_[-along[1], along[0]]
    guess = truth.copy()
    guess[:2] += 0.2 * along + 0.03 * across
    guess[2] += math.radians(3.0)
    rel, cov, _, accepted, reason, info = match_contours(a, b, guess, MatchConfig())
    assert accepted, reason
    e = rel - truth
    assert abs(e[:2] @ across) < 0.003 and abs(math.degrees(e[2])) < 0.1  # seen: fixed
    assert abs((rel - guess)[:2] @ along) < 0.01  # not seen: the guess is kept
    assert info["degenerate"] >= 1
    sd_along = math.sqrt(along @ cov[:2, :2] @ along)
    sd_across = math.sqrt(across @ cov[:2, :2] @ across)
    assert sd_across < 0.005
    # 0.22 m since the session-13 calibration (correlation length 0.25 m: twice the samples'
    # information), against < 5 mm across and the odometry's ~cm: still nothing seen
    assert sd_along > 0.2 and sd_along > 100 * sd_across
    # Fused with odometry that is 5 cm off along the tube, sigma 2 cm: the odometry wins.
    odo = truth.copy()
    odo[:2] += 0.05 * along
    info_o, info_m = np.eye(3) / 0.02**2, np.linalg.inv(cov)
    fused = np.linalg.solve(info_o + info_m, info_o @ odo + info_m @ rel)
    assert abs((fused - odo)[:2] @ along) < 0.003
    assert abs((fused - truth)[:2] @ across) < 0.003


def test_covariance_does_not_depend_on_k():
    tube = TUBES["s_bend"]
    pa, pb = snake_in_tube(tube, ROBOT, 9.0), snake_in_tube(tube, ROBOT, 9.5)
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    truth = relative(pa.pose, pb.pose)
    sds = []
    for k in (10, 40):
        _, cov, _, _, _, _ = match_contours(a, b, truth, MatchConfig(k=k))
        sds.append(np.sqrt(np.diag(cov)))
    np.testing.assert_allclose(sds[0], sds[1], rtol=0.25)


def test_analytic_jacobian_matches_finite_differences():
    tube = TUBES["tight_s_bend"]
    pa, pb = snake_in_tube(tube, ROBOT, 8.0), snake_in_tube(tube, ROBOT, 8.6)
    a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
    x0 = relative(pa.pose, pb.pose) + np.r_[0.03, -0.02, 0.02]
    for b_front in (True, False):
        problem = _Problem(a.curves(), b.curves(), 10, b_front)
        _, jac, _, _ = problem.evaluate(x0)
        h = 1e-6
        num = np.column_stack(
            [
                (problem.evaluate(x0 + h * e)[0] - problem.evaluate(x0 - h * e)[0]) / (2 * h)
                for e in np.eye(3)
            ]
        )
        np.testing.assert_allclose(jac, num, atol=1e-6)


def test_bad_fits_are_rejected_with_a_reason():
    tube = TUBES["s_bend"]
    pa = snake_in_tube(tube, ROBOT, 8.0)
    a = extract_contours(pa.q, ROBOT)
    # Too little overlap: b is almost a body length ahead.
    pb = snake_in_tube(tube, ROBOT, 10.6)
    b = extract_contours(pb.q, ROBOT)
    m = match_contours(a, b, relative(pa.pose, pb.pose), MatchConfig())
    assert not m[3] and m[4].startswith("overlap")
    # Residual: walls of a tube bending the other way.
    other = s_bend(kappa=-0.35)
    pc = snake_in_tube(other, ROBOT, 8.5)
    c = extract_contours(pc.q, ROBOT)
    m = match_contours(a, c, np.r_[0.45, 0.0, 0.0], MatchConfig())
    assert not m[3] and m[4].startswith("residual")
    # Distance from the guess.
    pd = snake_in_tube(tube, ROBOT, 8.5)
    d = extract_contours(pd.q, ROBOT)
    guess = relative(pa.pose, pd.pose) + np.r_[0.25, 0.0, 0.0]
    m = match_contours(a, d, guess, MatchConfig(max_shift_m=0.1))
    assert not m[3] and m[4].startswith("moved")
    with pytest.raises(ValueError, match="optimiser"):
        match_contours(a, d, guess, MatchConfig(optimiser="simplex"))


def test_the_overlap_gate_accepts_0_6_m_of_shared_wall_by_default():
    """Stable poses two strides of the stride-matched gait apart share 0.6-0.8 m of wall: the
    default accepts them (0.8 m, the old default, does not); less than 0.6 m is rejected."""
    tube = TUBES["s_bend"]
    pa = snake_in_tube(tube, ROBOT, 8.0)
    a = extract_contours(pa.q, ROBOT)
    pb, pc = snake_in_tube(tube, ROBOT, 10.0), snake_in_tube(tube, ROBOT, 10.1)
    b, c = extract_contours(pb.q, ROBOT), extract_contours(pc.q, ROBOT)
    m = match_contours(a, b, relative(pa.pose, pb.pose), MatchConfig())
    assert m[3] and 0.6 < m[5]["overlap_m"] < 0.8, m[4]
    assert _err(m[0], relative(pa.pose, pb.pose))[0] < 0.02
    m = match_contours(a, b, relative(pa.pose, pb.pose), MatchConfig(min_overlap_m=0.8))
    assert not m[3] and m[4].startswith("overlap")
    m = match_contours(a, c, relative(pa.pose, pc.pose), MatchConfig())
    assert not m[3] and m[4] == f"overlap {m[5]['overlap_m']:.2f} m < 0.60 m"


def test_only_a_fit_far_from_the_guess_counts_as_the_odometry_disagreeing():
    """Shift and rotation gates compare the fit with the odometry guess, so a match they
    reject is marked ``odometry_rejected`` (a match cycle may take it back); a fit rejected
    for its own residual or overlap is not."""
    tube = TUBES["s_bend"]
    pa, pd = snake_in_tube(tube, ROBOT, 8.0), snake_in_tube(tube, ROBOT, 8.5)
    a = SimpleNamespace(index=0, contours=extract_contours(pa.q, ROBOT))
    d = SimpleNamespace(index=10, contours=extract_contours(pd.q, ROBOT))
    truth = relative(pa.pose, pd.pose)
    for cfg, offset, reason in [
        (MatchConfig(max_shift_m=0.1), np.r_[0.25, 0.0, 0.0], "moved"),
        (MatchConfig(max_rotation_rad=math.radians(5.0)), np.r_[0, 0, math.radians(8.0)], "turned"),
    ]:
        m = match_stable_poses(a, d, truth + offset, cfg)
        assert not m.accepted and m.reason.startswith(reason) and m.odometry_rejected
        assert _err(m.rel, truth)[0] < 0.02  # the fit itself found the true pose
    assert match_stable_poses(a, d, truth, MatchConfig()).odometry_rejected is False
    far = SimpleNamespace(
        index=20, contours=extract_contours(snake_in_tube(tube, ROBOT, 10.6).q, ROBOT)
    )
    m = match_stable_poses(a, far, relative(pa.pose, snake_in_tube(tube, ROBOT, 10.6).pose))
    assert not m.accepted and m.reason.startswith("overlap") and not m.odometry_rejected


def test_match_stable_poses_and_consecutive_use_the_odometry_guess():
    tube = TUBES["s_bend"]
    postures = [snake_in_tube(tube, ROBOT, u) for u in (8.0, 8.45, 8.9)]
    poses = [
        SimpleNamespace(index=10 * i, contours=extract_contours(p.q, ROBOT))
        for i, p in enumerate(postures)
    ]
    world = np.array([p.pose for p in postures])
    raw = np.zeros((30, 3))
    raw[[0, 10, 20]] = world + np.r_[0.0, 0.0, 0.0]
    raw[10, 0] += 0.1  # odometry error on the second pose
    motion = SimpleNamespace(poses=raw)
    matches = match_consecutive(poses, motion)
    assert [(m.i, m.j) for m in matches] == [(0, 10), (10, 20)]
    for m, (p, q) in zip(matches, [(0, 1), (1, 2)], strict=True):
        assert m.accepted, m.reason
        np.testing.assert_allclose(m.guess, relative(raw[10 * p], raw[10 * q]))
        dist, _ = _err(m.rel, relative(world[p], world[q]))
        assert dist < 0.05 and m.cov.shape == (3, 3)
    single = match_stable_poses(poses[0], poses[1], matches[0].guess)
    np.testing.assert_allclose(single.rel, matches[0].rel)
