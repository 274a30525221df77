"""Blocky (piecewise-straight) walls in the simulator: one SDF shape whose corners add no
energy, and a snake that crawls through a short blocky tube.

The frictionless crawling measurement lives in bench/sim_physics.py (``blocky``): in any tube
whose width varies (blocky or smooth bumps) the squeezed, frictionless snake is pushed along
the width gradient and sloshes back and forth by up to metres per cycle while the gait runs,
which is real physics, so "the walls add no energy" is tested here without the gait: a box
sliding along the corners, and the snake with its posture held.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from proprioslam.robot import RobotModel
from sim.gait import GaitConfig
from sim.sdf import load_tube
from sim.tube import TubeConfig, generate_tube
from sim.world import SimConfig, anchor_slip, import_pybullet, simulate, simulate_tube

ROBOT = RobotModel()
GAIT = GaitConfig()

_SLIDER = """<?xml version="1.0"?>
<robot name="slider">
  <link name="world"/>
  <link name="carriage"><inertial><mass value="0.001"/>
    <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial></link>
  <link name="box"><inertial><mass value="{m}"/>
    <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
    <collision><geometry><box size="{lx} {ly} {lz}"/></geometry></collision></link>
  <joint name="x" type="prismatic"><parent link="world"/><child link="carriage"/>
    <axis xyz="1 0 0"/><limit lower="-100" upper="100" effort="0" velocity="100"/></joint>
  <joint name="y" type="prismatic"><parent link="carriage"/><child link="box"/>
    <axis xyz="0 1 0"/><limit lower="-100" upper="100" effort="0" velocity="100"/></joint>
</robot>
"""


def test_box_sliding_along_blocky_corners_gains_no_energy() -> None:
    """A segment-sized box on a planar slider, pushed onto a frictionless blocky wall by a
    constant force F and launched along it: kinetic energy plus the force's potential F y can
    only fall (impacts at the corners dissipate); piecewise geometry shoots a body along
    (FACTS.md), so any gain here is the wall model adding energy."""
    p = import_pybullet()
    cfg = TubeConfig(
        seed=1, length=6.0, entrance_canal_length=1.0, turn_max_deg=0.0, wall_style="blocky"
    )
    tube = generate_tube(cfg)
    sim = SimConfig()
    mass, force, v0 = 0.1, 1.0, 1.0  # kg, N (towards the right wall, -y), m/s along +x
    client = p.connect(p.DIRECT)
    try:
        p.setPhysicsEngineParameter(
            fixedTimeStep=sim.dt, numSolverIterations=sim.solver_iterations, physicsClientId=client
        )
        p.setGravity(0, 0, 0, physicsClientId=client)
        with tempfile.TemporaryDirectory() as tmp:
            wall = load_tube(p, tube, Path(tmp), client)
            (Path(tmp) / "slider.urdf").write_text(
                _SLIDER.format(m=mass, lx=0.15, ly=0.05, lz=0.05)
            )
            box = p.loadURDF(
                str(Path(tmp) / "slider.urdf"), useFixedBase=True, physicsClientId=client
            )
        for body in (wall, box):
            for link in (-1, 0, 1):
                p.changeDynamics(
                    body,
                    link,
                    lateralFriction=0.0,
                    restitution=0.0,
                    linearDamping=0.0,
                    angularDamping=0.0,
                    physicsClientId=client,
                )
        p.setJointMotorControlArray(
            box, [0, 1], p.VELOCITY_CONTROL, forces=[0.0, 0.0], physicsClientId=client
        )
        x0 = cfg.entrance_canal_length + 1.2  # past the 1 m ramp: full-size corners
        y_wall = float(np.interp(x0, tube.right[:, 0], tube.right[:, 1]))
        p.resetJointState(box, 0, x0, targetVelocity=v0, physicsClientId=client)
        p.resetJointState(box, 1, y_wall + 0.025 + 0.001, physicsClientId=client)
        m_x = mass + 0.001
        energy, xs = [], []
        for _ in range(int(3.5 / sim.dt)):
            p.applyExternalForce(
                box, 1, (0, -force, 0), (0, 0, 0), p.LINK_FRAME, physicsClientId=client
            )
            p.stepSimulation(physicsClientId=client)
            (x, vx, *_), (y, vy, *_) = p.getJointStates(box, [0, 1], physicsClientId=client)
            energy.append(0.5 * m_x * vx**2 + 0.5 * mass * vy**2 + force * y)
            xs.append(x)
    finally:
        p.disconnect(physicsClientId=client)
    energy = np.array(energy)
    e0 = energy[int(0.2 / sim.dt)]  # after the box has settled onto the wall
    kinetic0 = 0.5 * m_x * v0**2
    # It slid past many corners of the right wall...
    corners = tube.s[1:-1][np.abs(np.diff(np.diff(tube.right[:, 1]))) > 1e-9]
    passed = np.count_nonzero((corners > xs[0] + 0.1) & (corners < xs[-1] - 0.1))
    assert passed >= 6, (xs[0], xs[-1])
    # ...and never gained energy from them (1% of its kinetic energy: contact-spring noise).
    assert energy[int(0.2 / sim.dt) :].max() - e0 < 0.01 * kinetic0
    assert energy[-1] <= e0 + 1e-4


def test_bullet_normals_on_blocky_pieces_are_the_pieces_normals() -> None:
    """No hidden friction: a box corner pressed into a straight piece (more than one SDF cell
    from its corners) gets Bullet's contact normal = the piece's geometric normal. (Piecewise
    box walls err by 0.3-4% here, FACTS.md; the SDF's rounding is confined to the corners.)"""
    p = import_pybullet()
    cfg = TubeConfig(seed=5, length=5.0, entrance_canal_length=1.0, wall_style="blocky")
    tube = generate_tube(cfg)
    client = p.connect(p.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            wall = load_tube(p, tube, Path(tmp), client)
        half = [0.075, 0.025, 0.025]
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        rng = np.random.default_rng(1)
        worst, checked = 0.0, 0
        for side, poly in ((1.0, tube.left), (-1.0, tube.right)):
            d = np.diff(poly, axis=0)
            turn = np.abs(np.diff(np.arctan2(d[:, 1], d[:, 0])))
            corners = np.concatenate([[0], np.flatnonzero(turn > 1e-7) + 1, [len(poly) - 1]])
            for a, b in zip(corners[:-1], corners[1:], strict=True):
                piece = poly[b] - poly[a]
                length = float(np.linalg.norm(piece))
                if tube.s[a] < cfg.entrance_canal_length + 1.0 or length < 0.16:
                    continue  # the calm ramp; pieces too short to stay a cell off corners
                u = piece / length
                inward = -side * np.array([-u[1], u[0]])  # the piece's normal into the tube
                point = poly[a] + rng.uniform(0.07, length - 0.07) * u
                # A box rotated by 45 deg with one lower corner 4 mm inside the wall.
                th = np.arctan2(u[1], u[0]) + np.pi / 4
                corner_local = side * np.array([half[0], half[1]])  # the one nearest the wall
                c, s_ = np.cos(th), np.sin(th)
                offset = np.array(
                    [
                        c * corner_local[0] - s_ * corner_local[1],
                        s_ * corner_local[0] + c * corner_local[1],
                    ]
                )
                centre = point - 0.004 * inward - offset
                box = p.createMultiBody(
                    0.1,
                    shape,
                    basePosition=[*centre, 0.0],
                    baseOrientation=p.getQuaternionFromEuler([0, 0, th]),
                    physicsClientId=client,
                )
                pts = p.getClosestPoints(box, wall, 0.0, physicsClientId=client)
                p.removeBody(box, physicsClientId=client)
                deepest = min(pts, key=lambda q: q[8])
                n_world = np.array(deepest[7][:2])
                n_world /= np.linalg.norm(n_world)
                assert deepest[8] == pytest.approx(-0.004, abs=1e-3)
                tangential = abs(float(np.dot(n_world, u)))
                worst = max(worst, tangential)
                assert np.dot(n_world, inward) > 0.99  # pushes the box back into the tube
                checked += 1
    finally:
        p.disconnect(physicsClientId=client)
    assert checked >= 20
    assert worst < 3e-4, worst  # measured 3.3e-5 (seed 5); box pieces: 3e-3 to 4e-2


@pytest.mark.slow
def test_snake_crawls_through_a_short_blocky_tube() -> None:
    """A whole run through 3 m of curved blocky tube at the default friction: the snake reaches
    the end head first at a normal pace, and its anchors hold on the straight pieces."""
    cfg = TubeConfig(seed=2, length=3.0, entrance_canal_length=6.5, wall_style="blocky")
    samples: list = []
    result = simulate(cfg, ROBOT, GAIT, SimConfig(max_time=120.0), samples.append)
    assert result.reason == "reached_end", result
    assert 0.35 < np.mean(result.cycle_progress_m) < 0.95, result.cycle_progress_m
    t = np.array([s.t for s in samples])
    mask = np.array([s.mask for s in samples])
    poses = np.array([s.segment_poses for s in samples])
    slips = anchor_slip(t, mask, poses)
    assert len(slips) > 40
    assert np.median(slips) < 0.005, np.median(slips)


@pytest.mark.slow
def test_held_snake_in_frictionless_blocky_tube_gains_no_energy() -> None:
    """The squeezed snake, its posture held (constant servo targets: passive, damping springs),
    between frictionless blocky walls with no floor friction: the walls push it to and fro along
    the width variation (real forces), but with nothing injecting energy its peak kinetic energy
    cannot grow and it stays near where it started. (Seams in piecewise walls shot a snake
    16 m along a straight tube in 5 cycles, FACTS.md.)"""
    cfg = TubeConfig(
        seed=1,
        length=20.0,
        entrance_canal_length=1.0,
        turn_max_deg=0.0,
        wall_style="blocky",
        wall_friction=0.0,
        floor_friction=0.0,
    )
    tube = generate_tube(cfg)
    held = GaitConfig(mask_speed=1e-6)  # the mask never moves: the t = 0 sinusoid, held
    samples: list = []
    simulate_tube(tube, ROBOT, held, SimConfig(max_time=30.0), samples.append, tail_s=3.0)
    poses = np.array([s.segment_poses for s in samples])
    velocity = np.diff(poses[:, :, :2], axis=0) * SimConfig().control_rate_hz
    kinetic = 0.5 * 0.1 * (velocity**2).sum(axis=(1, 2))  # J, 0.1 kg segments
    third = len(kinetic) // 3
    assert kinetic[-third:].max() <= 1.1 * kinetic[:third].max()
    s_mid = tube.progress(poses[:, ROBOT.middle, :2])
    assert np.abs(s_mid - s_mid[0]).max() < 1.5  # measured 0.8 m: sloshing, not travelling
