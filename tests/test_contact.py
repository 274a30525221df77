"""Contact detection from commanded vs measured joint angles, on postures with known walls."""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely
from map_synthetic import ROBOT, make_run
from scipy.optimize import brentq

from proprioslam.contact import (
    ContactConfig,
    contact_points_body,
    detect_contacts,
    place_contacts,
    resisted_joints,
)
from proprioslam.evaluation.map_metrics import map_metrics
from proprioslam.robot import compose, footprint_corners, transform_points

WIDTH = 0.42
BASE = np.sin(np.arange(ROBOT.n_joints) * 2 * np.pi / 8)  # the paper's wave, 8 joints a period


def _outer_points_by_hand(q: np.ndarray) -> np.ndarray:
    """Outer side of every interior joint's bend, from neighbour joints (not the code's rule)."""
    p = ROBOT.joint_positions(q)
    out = np.full_like(p, np.nan)
    for j in range(1, p.shape[0] - 1):
        away = p[j] - 0.5 * (p[j - 1] + p[j + 1])
        if np.linalg.norm(away) < 1e-9:  # a straight joint has no outer side
            continue
        out[j] = p[j] + 0.5 * ROBOT.segment_width * away / np.linalg.norm(away)
    return out


def _lateral(pts: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, float]:
    """Lateral coordinate about the wave's axis (joint 34 to joint 2, same phase, headwards)."""
    p = ROBOT.joint_positions(q)
    u = (p[2] - p[34]) / np.linalg.norm(p[2] - p[34])
    rel = pts - p[2]
    return u[0] * rel[..., 1] - u[1] * rel[..., 0], math.atan2(u[1], u[0])


def _straight_tube_case(n_obs: int = 40):
    """A periodic posture that exactly fills a straight tube, sliding along it.

    The scale of the wave is chosen so that the footprint is ``WIDTH`` wide; the walls are the
    two lines through the apex outer points (exactly straight: the chain is periodic).
    """

    def width(scale: float) -> float:
        c = ROBOT.segment_corners(scale * BASE).reshape(-1, 2)
        lat, _ = _lateral(c, scale * BASE)
        return float(np.ptp(lat)) - WIDTH

    q = brentq(width, 0.3, 1.2) * BASE
    outer = _outer_points_by_hand(q)
    lat, axis = _lateral(outer, q)
    apex = [
        j
        for j in range(1, ROBOT.n_joints - 1)
        if abs(q[j]) >= abs(q[j - 1]) and abs(q[j]) >= abs(q[j + 1])
    ]
    lo, hi = np.nanmin(lat), np.nanmax(lat)
    assert np.allclose(np.abs(lat[apex] - 0.5 * (hi + lo)), 0.5 * (hi - lo), atol=1e-9)
    # world: wave axis along +x, walls at y = lo, hi; slide 5 cm per observation
    start = compose(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, -axis]))
    poses = np.array([compose(np.array([0.05 * i, 0.0, 0.0]), start) for i in range(n_obs)])
    wy = transform_points(poses[0], outer[apex])[:, 1]
    y_lo, y_hi = wy.min(), wy.max()
    assert np.allclose(np.sort(np.abs(wy - 0.5 * (y_lo + y_hi))), 0.5 * (y_hi - y_lo), atol=1e-9)
    t = np.arange(n_obs) * 0.5
    measured = np.tile(q, (n_obs, 1))
    return t, measured, poses, (y_lo, y_hi), apex


def _resist_all_bends(measured: np.ndarray, amount: float = 0.15) -> np.ndarray:
    """Every bending joint short of its command, as if the tube squeezed the whole wave."""
    cmd = measured.copy()
    bent = np.abs(measured) > math.radians(5)
    cmd[bent] += np.sign(measured[bent]) * amount
    return cmd


def _resist(measured: np.ndarray, joints, amount: float = 0.5) -> np.ndarray:
    """Only the given joints short of their command (what the pybullet snake shows: the
    joints whose outer side touches a wall fall 25-35 deg short, the others track)."""
    cmd = measured.copy()
    cmd[:, joints] += np.sign(measured[:, joints]) * amount
    return cmd


def test_contacts_lie_exactly_on_the_walls():
    t, measured, poses, (y_lo, y_hi), apex = _straight_tube_case()
    nodes = np.arange(0, t.size, 8)
    cfg = ContactConfig(interval_s=0.5)
    active = np.ones_like(measured, dtype=bool)
    c = detect_contacts(t, measured, _resist(measured, apex), active, poses, nodes, ROBOT, cfg)
    assert len(c) == t.size * len(apex)  # every touching joint, at every observation
    assert set(c.joint.tolist()) == set(apex)
    w = place_contacts(c, poses[nodes])
    dist = np.minimum(np.abs(w[:, 1] - y_lo), np.abs(w[:, 1] - y_hi))
    assert dist.max() < 1e-9
    # left bends (q > 0) press the right wall (lower y here, the body heads to +x)
    left_bend = measured[0, c.joint] > 0
    assert np.all(np.abs(w[left_bend, 1] - y_lo) < 1e-9)
    assert np.all(np.abs(w[~left_bend, 1] - y_hi) < 1e-9)


def test_apex_rule_recovers_the_walls_when_the_whole_wave_is_squeezed():
    t, measured, poses, (y_lo, y_hi), apex = _straight_tube_case(n_obs=4)
    nodes = np.array([0])
    active = np.ones_like(measured, dtype=bool)
    cmd = _resist_all_bends(measured)
    dists = {}
    for on in (False, True):
        cfg = ContactConfig(interval_s=0.5, apex_only=on)
        c = detect_contacts(t, measured, cmd, active, poses, nodes, ROBOT, cfg)
        w = place_contacts(c, poses[nodes])
        dists[on] = np.minimum(np.abs(w[:, 1] - y_lo), np.abs(w[:, 1] - y_hi))
        if on:
            assert set(c.joint.tolist()) == set(apex)
    assert np.mean(dists[False] > 0.05) > 0.5
    assert dists[True].max() < 1e-9


def test_only_anchored_resisted_joints_in_the_commanded_direction_count():
    q = 0.8 * BASE
    measured = q[None, :]
    cfg = ContactConfig()
    on = np.ones_like(measured, dtype=bool)
    resisted = resisted_joints(measured, _resist_all_bends(measured), on, cfg)
    bent = np.abs(q) >= cfg.min_command_rad
    assert np.array_equal(resisted[0], bent)
    # moving joints (not active reference points) are no evidence
    assert not resisted_joints(measured, _resist_all_bends(measured), ~on, cfg).any()
    # over-bent joints (pushed past the command) are not this bend's wall
    assert not resisted_joints(measured, _resist_all_bends(measured, -0.15), on, cfg).any()
    # a tracking error below the threshold is servo noise
    small = _resist_all_bends(measured, 0.5 * cfg.error_threshold_rad)
    assert not resisted_joints(measured, small, on, cfg).any()


def test_contact_point_is_on_the_outer_side_of_the_bend():
    q = 0.8 * BASE
    got = contact_points_body(ROBOT, q)
    want = _outer_points_by_hand(q)
    q = q.copy()
    q[[0, -1]] = 0.0  # end joints have no hand-rule point
    # interior apexes of symmetric bends: there the bisector rule and the hand rule agree
    apex = np.abs(q) > 0.7
    assert np.abs(got[apex] - want[apex]).max() < 1e-12
    assert np.allclose(
        np.linalg.norm(got - ROBOT.joint_positions(q), axis=-1), 0.5 * ROBOT.segment_width
    )


@pytest.fixture(scope="module")
def curved():
    return make_run(n_obs=100, advance=3.0, wave_travel=6.0)


def test_curved_tube_contacts_are_precise_and_replaced_rigidly(curved):
    run = curved
    nodes = np.arange(0, run.t.size, 10)
    active = np.ones_like(run.measured, dtype=bool)
    # the joints that touch: the most bent joint of each bend (where the curve peaks)
    a = np.abs(run.measured)
    touching = np.zeros_like(active)
    touching[:, 1:-1] = (a[:, 1:-1] >= a[:, :-2]) & (a[:, 1:-1] >= a[:, 2:]) & (a[:, 1:-1] > 0.3)
    cmd = run.measured + touching * np.sign(run.measured) * 0.5
    cfg = ContactConfig(interval_s=0.1)
    c = detect_contacts(run.t, run.measured, cmd, active, run.poses, nodes, ROBOT, cfg)
    assert len(c) == touching.sum()
    w = place_contacts(c, run.poses[nodes])
    walls = shapely.MultiLineString([run.left, run.right])
    d = shapely.distance(walls, shapely.points(w))
    # the joints only sample the sinusoid: an apex joint sits up to half a segment from the
    # curve's peak, which lowers its outer point by at most ~2.3 cm here
    assert d.max() < 0.025
    truth = footprint_corners(run.segment_poses, ROBOT.segment_length, ROBOT.segment_width)
    m = map_metrics(shapely.Polygon(), w, run.left, run.right, truth)
    assert m.contact_precision == 1.0
    assert m.contact_recall > 0.8
    shift = np.array([-2.0, 0.5, -1.1])
    moved = place_contacts(c, compose(shift, run.poses[nodes]))
    cs, sn = np.cos(shift[2]), np.sin(shift[2])
    assert np.abs(moved - (w @ np.array([[cs, sn], [-sn, cs]]) + shift[:2])).max() < 1e-9


def test_no_contacts_is_an_empty_result(curved):
    run = curved
    none = detect_contacts(
        run.t, run.measured, run.measured, np.ones_like(run.measured, bool), run.poses, [0], ROBOT
    )
    assert len(none) == 0 and place_contacts(none, run.poses[:1]).shape == (0, 2)
