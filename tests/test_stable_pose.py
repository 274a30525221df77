"""Stable sinusoid poses: rest states found from the joint log, one stable pose per rest."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from synthetic_postures import s_bend, snake_in_tube

from proprioslam.robot import RobotModel
from proprioslam.stable_pose import (
    StablePoseConfig,
    detect_rest_states,
    detect_stable_poses,
    window_variance,
)

ROBOT = RobotModel()
RATE = 48.0


def _synthetic_log(phases, seed: int, noise_rad: float = 0.002):
    """Join phases (kind, seconds, posture, mask) into a Run-like log.

    A "rest" holds its posture; a "move" blends from the previous posture to its own with a
    smoothstep while the mask dips on the moving joints. Returns the run and the true rest
    intervals as sample ranges.
    """
    rng = np.random.default_rng(seed)
    q_rows, m_rows, rests = [], [], []
    q_prev = phases[0][2]
    n = 0
    for kind, seconds, q, mask in phases:
        steps = int(round(seconds * RATE))
        if kind == "rest":
            q_rows.append(np.repeat(q[None], steps, 0))
            rests.append((n, n + steps))
        else:
            s = np.linspace(0.0, 1.0, steps)[:, None]
            w = s * s * (3 - 2 * s)
            q_rows.append((1 - w) * q_prev + w * q)
        m_rows.append(np.repeat(mask[None], steps, 0))
        q_prev = q
        n += steps
    q = np.vstack(q_rows)
    measured = q + rng.normal(scale=noise_rad, size=q.shape)
    run = SimpleNamespace(
        t=np.arange(n) / RATE,
        measured=measured,
        commanded=q,
        mask=np.vstack(m_rows),
        robot=ROBOT,
        gait={},
        prior={"width_min": 0.4, "width_max": 0.45},
    )
    return run, rests


def _phases():
    tube = s_bend()
    ones = np.ones(ROBOT.n_joints)
    dip = ones.copy()
    dip[10:25] = 0.3
    partial = ones.copy()
    partial[30:] = 0.6  # tail still being moved: not a rest of the whole body
    q = [snake_in_tube(tube, ROBOT, u).q for u in (8.0, 8.45, 8.9, 9.35)]
    return [
        ("rest", 1.5, q[0], ones),  # rest 0
        ("move", 2.0, q[1], dip),
        ("rest", 2.0, q[1], ones),  # rest 1
        ("move", 2.0, q[2], dip),
        ("rest", 0.3, q[2], ones),  # too short
        ("move", 1.0, q[2] * 0.999 + 0.001, dip),
        ("rest", 1.5, q[2], partial),  # mask not 1 everywhere
        ("move", 2.0, q[3], dip),
        ("rest", 1.2, q[3], ones),  # rest 2
        ("move", 2.0, np.zeros(ROBOT.n_joints), dip),
        ("rest", 1.5, np.zeros(ROBOT.n_joints), ones),  # still, but a straight body
    ]


@pytest.mark.parametrize("seed", range(3))
def test_rest_states_are_the_still_full_mask_intervals(seed):
    run, rests = _synthetic_log(_phases(), seed)
    found = detect_rest_states(run, StablePoseConfig())
    expected = [rests[i] for i in (0, 1, 4, 5)]  # 0.3 s and partial-mask rests excluded
    assert len(found) == len(expected)
    half = StablePoseConfig().window // 2
    for r, (a, b) in zip(found, expected, strict=True):
        # Inside the true rest, losing at most half a variance window at each moving end.
        assert a <= r.start <= a + half + 1
        assert b - half - 1 <= r.stop <= b


@pytest.mark.parametrize("seed", range(3))
def test_one_stable_pose_per_sinusoid_rest(seed):
    phases = _phases()
    run, rests = _synthetic_log(phases, seed)
    poses = detect_stable_poses(run, None)
    # Rests 0, 1 and 2 are sinusoids; the straight body has no peaks and is skipped.
    assert len(poses) == 3
    truth = [phases[i][2] for i in (0, 2, 8)]
    for p, (a, b), q in zip(poses, [rests[i] for i in (0, 1, 4)], truth, strict=True):
        assert a <= p.index < b
        assert p.t == pytest.approx(run.t[p.index])
        # The posture is averaged over the rest: noise shrinks by sqrt(samples).
        assert np.abs(p.q - q).max() < 0.002
        assert len(p.contours.peaks) > 10 and len(p.contours.centre) > 10


def test_anchoring_from_the_motion_model_is_required():
    run, rests = _synthetic_log(_phases(), 0)
    n, j = run.measured.shape
    motion = SimpleNamespace(gap=np.zeros(n, bool), active=np.ones((n, j), bool))
    assert len(detect_stable_poses(run, motion)) == 3
    a, b = rests[1]
    motion.gap[a:b] = True  # no reference point during the second rest
    assert len(detect_stable_poses(run, motion)) == 2
    motion.gap[:] = False
    motion.active[:, :] = False
    motion.active[:, :5] = True  # hardly anything anchored
    assert detect_stable_poses(run, motion) == []


def test_sensor_noise_above_the_threshold_hides_the_rest():
    run, _ = _synthetic_log(_phases(), 1, noise_rad=0.02)  # variance 4e-4 > 1e-4
    assert detect_rest_states(run) == []
    loose = StablePoseConfig(max_variance_rad2=2e-3)
    assert len(detect_rest_states(run, loose)) >= 3


def test_window_variance_matches_numpy():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(50, 4))
    v = window_variance(x, 6)
    for i in (0, 10, 49):
        lo = min(max(i - 3, 0), 50)
        hi = min(lo + 6, 50)
        np.testing.assert_allclose(v[i], x[lo:hi].var(axis=0), atol=1e-12)


def test_paper_gait_gives_one_rest_state_per_cycle():
    """Algorithm 1 with f_mask, replayed kinematically: the full-mask rest recurs per cycle."""
    gait_mod = pytest.importorskip("sim.gait")
    gait = gait_mod.GaitConfig()
    cycle = gait.cycle_time(ROBOT.n_segments)
    t = np.arange(0.0, 3.5 * cycle, 1.0 / RATE)
    cmd, mask = zip(
        *(gait_mod.commanded_angles(gait, ROBOT.n_segments, float(ti)) for ti in t), strict=True
    )
    rng = np.random.default_rng(0)
    cmd = np.array(cmd)
    run = SimpleNamespace(
        t=t,
        measured=cmd + rng.normal(scale=0.002, size=cmd.shape),
        commanded=cmd,
        mask=np.array(mask),
        robot=ROBOT,
    )
    rests = detect_rest_states(run)
    inner = [r for r in rests if r.start > 0 and r.stop < t.size]
    assert len(inner) == 3  # one per cycle boundary inside the log
    mids = np.array([run.t[r.middle] for r in inner])
    np.testing.assert_allclose(np.diff(mids), cycle, atol=2.0 / RATE)
    poses = detect_stable_poses(run, None)
    assert len(poses) == len(rests)
    assert all(math.isfinite(p.t) for p in poses)
