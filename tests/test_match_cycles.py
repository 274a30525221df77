"""Match triangles take back matches that the odometry gate rejected across a slip."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from synthetic_postures import s_bend, snake_in_tube

from proprioslam.contour import extract_contours
from proprioslam.match import Match, MatchConfig, gate_against_odometry, match_stable_poses
from proprioslam.pipeline import confirm_by_cycles
from proprioslam.robot import RobotModel, relative

ROBOT = RobotModel()

COV = np.diag([0.003**2, 0.003**2, 0.002**2])
TRUTH = {0: np.zeros(3), 1: np.array([0.24, 0.01, 0.02]), 2: np.array([0.49, 0.0, 0.05])}


def _match(i: int, j: int, slip: np.ndarray, rng: np.random.Generator) -> Match:
    """A fit near the truth; the guess (odometry) carries ``slip`` if the span crosses 1->2."""
    rel = relative(TRUTH[i], TRUTH[j])
    noisy = rel + rng.normal(0.0, 1.0, 3) * np.sqrt(np.diag(COV))
    guess = rel + (slip if i <= 1 < j else 0.0)
    m = Match(i, j, noisy, COV.copy(), 0.0, True, "ok", guess=guess)
    return gate_against_odometry(m, COV.copy(), MatchConfig())


def test_matches_across_a_slip_are_taken_back() -> None:
    rng = np.random.default_rng(0)
    slip = np.array([-0.08, 0.04, -0.043])  # seed 9's slip between two stable poses
    ms = [_match(0, 1, slip, rng), _match(1, 2, slip, rng), _match(0, 2, slip, rng)]
    assert [m.accepted for m in ms] == [True, False, False]
    assert all(m.odometry_rejected for m in ms[1:])
    assert confirm_by_cycles(ms, 11.34) == 2
    assert all(m.accepted for m in ms) and [m.cycle_confirmed for m in ms] == [False, True, True]


def test_an_inconsistent_triangle_stays_rejected() -> None:
    rng = np.random.default_rng(1)
    slip = np.array([-0.08, 0.04, -0.043])
    ms = [_match(0, 1, slip, rng), _match(1, 2, slip, rng), _match(0, 2, slip, rng)]
    ms[2].rel = ms[2].rel + np.array([0.05, 0.0, 0.03])  # one of them slid along the tube
    assert confirm_by_cycles(ms, 11.34) == 0
    assert [m.accepted for m in ms] == [True, False, False]


def test_a_fit_rejected_for_its_own_reasons_is_not_taken_back() -> None:
    rng = np.random.default_rng(2)
    slip = np.array([-0.08, 0.04, -0.043])
    ms = [_match(0, 1, slip, rng), _match(1, 2, slip, rng), _match(0, 2, slip, rng)]
    ms[1].odometry_rejected = False  # e.g. its residual was too large
    ms[1].reason = "residual rms 0.040 m > 0.030 m"
    assert confirm_by_cycles(ms, 11.34) == 0
    assert not ms[2].accepted


def test_matches_that_turned_too_far_from_a_slipped_guess_are_taken_back() -> None:
    """Seed 11 of the friction-0.9 tubes: the odometry turned 21 deg in one 9 cm step; the
    matches across it fitted the truth but the 20 deg rotation gate rejected them, and the
    map kept the error (termination error 0.207 m; 0.042 m once a match cycle takes them
    back). Here: three postures in an S-bend, the guesses across the second step 21 deg off."""
    tube = s_bend()
    postures = [snake_in_tube(tube, ROBOT, u) for u in (8.0, 8.45, 8.9)]
    poses = [
        SimpleNamespace(index=10 * i, contours=extract_contours(p.q, ROBOT))
        for i, p in enumerate(postures)
    ]
    slip = np.array([0.06, -0.012, math.radians(21.0)])
    ms = []
    for i, j in [(0, 1), (1, 2), (0, 2)]:
        truth = relative(postures[i].pose, postures[j].pose)
        guess = truth + (slip if i <= 1 < j else 0.0)
        m = match_stable_poses(poses[i], poses[j], guess, MatchConfig())
        m.i, m.j = i, j
        ms.append(m)
    assert [m.accepted for m in ms] == [True, False, False]
    assert all(m.reason.startswith("turned") and m.odometry_rejected for m in ms[1:])
    assert confirm_by_cycles(ms, 11.34) == 2
    assert all(m.accepted for m in ms)
    for m in ms:  # what was taken back is the truth, not the 21 deg guess
        e = relative(relative(postures[m.i].pose, postures[m.j].pose), m.rel)
        # these geometric postures fit to 5 mm typically, 72 mm and 1.1 deg at worst
        # (test_match.py::test_two_stable_poses_in_a_curved_tube); here 7-31 mm
        assert np.hypot(e[0], e[1]) < 0.05 and abs(e[2]) < math.radians(1.2)


def _chain_with_a_slip(robust_slipped: bool) -> tuple[np.ndarray, np.ndarray, set[int]]:
    """Five nodes 0.5 m apart on a straight line (node 0 the first sample, nodes 1-4 stable
    poses); odometry exact except step 2 (stable poses 1 -> 2), which slipped by 40 mm and
    25 mrad; exact span-1 matches, the one across the slip cycle-confirmed. Returns the
    optimised nodes, the truth and the steps `slipped_steps` found."""
    from proprioslam.config import GraphConfig, MapConfig
    from proprioslam.pipeline import build_graph, slipped_steps
    from proprioslam.robot import compose

    truth = np.array([[0.5 * k, 0.0, 0.0] for k in range(5)])
    slip = np.array([0.04, -0.01, 0.025])
    cov = np.diag([0.004**2, 0.004**2, 0.003**2])
    steps = [(relative(truth[k], truth[k + 1]) + (slip if k == 2 else 0.0), cov) for k in range(4)]
    raw = [truth[0]]
    for rel, _ in steps:
        raw.append(compose(raw[-1], rel))
    samples = np.arange(5) * 10
    motion = SimpleNamespace(poses=np.zeros((41, 3)))
    motion.poses[samples] = np.array(raw)
    odometry = SimpleNamespace(node_samples=samples, steps=steps)
    stable = [SimpleNamespace(index=int(s)) for s in samples[1:]]
    m_cov = np.diag([0.003**2, 0.003**2, 0.002**2])
    matches = []
    for i in range(3):  # stable poses i -> i + 1 are nodes i + 1 -> i + 2
        m = Match(i, i + 1, relative(truth[i + 1], truth[i + 2]), m_cov.copy(), 0.0, True, "ok")
        m.cycle_confirmed = i == 1  # the one across the slip
        matches.append(m)
    cfg = MapConfig(graph=GraphConfig(robust_slipped_odometry=robust_slipped))
    graph = build_graph(motion, odometry, stable, matches, cfg)
    opt = graph.optimise()
    found = slipped_steps(matches, stable, samples, cfg)
    return np.array([opt[k] for k in range(5)]), truth, found


def test_a_step_a_confirmed_match_contradicts_does_not_outweigh_it() -> None:
    opt, truth, found = _chain_with_a_slip(True)
    assert found == {2}
    assert _chain_with_a_slip(False)[2] == set()  # switched off: no step is robust
    robust_err = abs(opt[3, 2] - truth[3, 2])
    opt_plain, _, _ = _chain_with_a_slip(False)
    plain_err = abs(opt_plain[3, 2] - truth[3, 2])
    # Gaussian odometry against a Huber match: the optimum keeps much of the 25 mrad slip;
    # with the kernel on the slipped step too, the matches' exact answer wins
    assert plain_err > 0.005 and robust_err < 0.3 * plain_err
