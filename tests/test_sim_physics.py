"""Physics of the simulated testbed: the SDF wall, kinematics, determinism, friction, anchors.

The slow tests run real gait cycles with the default `SimConfig` (the settings every log is
recorded with), so they validate those settings: change dt or solver iterations and these
tests say whether the physics still holds.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
import pytest

from proprioslam.robot import RobotModel, footprint_corners, relative
from sim.gait import GaitConfig
from sim.sdf import cell_node_offsets, load_tube, sdf_bytes
from sim.tube import TubeConfig, arc_tube, generate_tube
from sim.world import SimConfig, anchor_slip, import_pybullet, simulate, simulate_tube

ROBOT = RobotModel()
GAIT = GaitConfig()
CYCLE = GAIT.cycle_time(ROBOT.n_segments)


def _collect(samples: list):
    t = np.array([s.t for s in samples])
    return (
        t,
        np.array([s.measured for s in samples]),
        np.array([s.commanded for s in samples]),
        np.array([s.mask for s in samples]),
        np.array([s.segment_poses for s in samples]),
    )


# ------------------------------------------------------------------------------- fast tests
def test_cell_nodes_are_the_32_distinct_btminisdf_nodes() -> None:
    nodes = cell_node_offsets()
    assert nodes.shape == (32, 3)
    assert len({tuple(n) for n in nodes}) == 32
    np.testing.assert_array_equal(nodes[1], [1, -1, -1])  # corner order: x fastest
    np.testing.assert_array_equal(nodes[2], [-1, 1, -1])
    np.testing.assert_allclose(nodes[9], [1 / 3, -1, -1])  # edge nodes along x first


def test_sdf_file_size_matches_its_header() -> None:
    tube = arc_tube(3.0, 3.0, 0.42)
    data = sdf_bytes(tube)
    nx, ny, nz = np.frombuffer(data[48:60], dtype="<u4")
    n_grid, n_fields = np.frombuffer(data[108:124], dtype="<u8")
    assert nz == 1 and n_fields == 1 and n_grid == nx * ny
    n_nodes = int(np.frombuffer(data[132:140], dtype="<u8")[0])
    n_cells = n_nodes // 32
    expected = 124 + (16 + 8 * n_nodes) + (16 + 128 * n_cells) + (16 + 4 * n_grid)
    assert len(data) == expected


@pytest.mark.parametrize("wall_style", ["smooth", "blocky"])
def test_bullet_reads_the_sdf_as_the_tube_field(wall_style: str) -> None:
    """A box pushed into a rough, curved wall: Bullet's contact depth and normal are the
    field's value and gradient at the box's deepest lower corner (checks layout and sign).
    Blocky walls are the same one field, corners included."""
    p = import_pybullet()
    tube = generate_tube(
        TubeConfig(seed=3, length=4.0, roughness_amplitude=0.005, wall_style=wall_style)
    )
    client = p.connect(p.DIRECT)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            body = load_tube(p, tube, Path(tmp), client)
        half = [0.5 * ROBOT.segment_length, 0.5 * ROBOT.segment_width, 0.5 * ROBOT.segment_height]
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=client)
        rng = np.random.default_rng(0)
        checked = 0
        for k in rng.integers(400, len(tube.s) - 100, size=12):
            side = 1.0 if k % 2 else -1.0
            normal = np.array([-math.sin(tube.heading[k]), math.cos(tube.heading[k])])
            wall = tube.left[k] if side > 0 else tube.right[k]
            depth = rng.uniform(0.003, 0.02)
            th = tube.heading[k] + rng.uniform(-0.4, 0.4)
            centre = wall + side * normal * (depth - 0.025)  # the box straddles the wall
            box = p.createMultiBody(
                0.1,
                shape,
                basePosition=[*centre, 0.0],
                baseOrientation=p.getQuaternionFromEuler([0, 0, th]),
                physicsClientId=client,
            )
            pts = p.getClosestPoints(box, body, 0.0, physicsClientId=client)
            corners = footprint_corners(
                np.array([*centre, th]), ROBOT.segment_length, ROBOT.segment_width
            )
            field = tube.free_distance(corners)
            if field.min() < -1e-3:
                assert pts, "no contact for a penetrating corner"
                deepest = min(pts, key=lambda c: c[8])
                assert deepest[8] == pytest.approx(field.min(), abs=1.5e-3)
                n_world = np.array(deepest[7][:2])
                assert np.dot(n_world, -side * normal) > 0.95  # pushes back into the tube
                assert abs(deepest[5][2] + half[2]) < 1e-6  # lower corners only
                checked += 1
            p.removeBody(box, physicsClientId=client)
        assert checked >= 6
    finally:
        p.disconnect(physicsClientId=client)


def test_anchor_slip_on_synthetic_motion() -> None:
    t = np.arange(0, 3.0, 0.02)
    mask = np.ones((len(t), 2))
    mask[t > 2.0, 1] = 0.5  # joint 1 released at t = 2
    poses = np.zeros((len(t), 3, 3))
    poses[:, :, 0] = 0.01 * t[:, None]  # everything creeps at 1 cm/s
    slips = anchor_slip(t, mask, poses, min_duration=1.0, settle=0.25)
    # Segment 0 (joint 0 only) is held for 3 s, segments 1 and 2 until t = 2.
    # 1 cm/s x (last held sample - first sample >= settle): (2.00 - 0.26) and (2.98 - 0.26).
    np.testing.assert_allclose(sorted(slips), [0.0174, 0.0174, 0.0272], atol=1e-9)


# ------------------------------------------------------------------------------- slow tests
@pytest.mark.slow
def test_curved_tube_head_first_progress_and_kinematics() -> None:
    """Two gait cycles in a bending tube: the snake moves head first ~0.4-0.9 m per cycle, and
    the robot model applied to `measured` reproduces the ground truth in the body frame."""
    samples: list = []
    tube_cfg = TubeConfig(seed=2, length=6.0, turn_max_deg=60.0, entrance_canal_length=6.5)
    result = simulate(tube_cfg, ROBOT, GAIT, SimConfig(max_time=2 * CYCLE), samples.append)
    t, measured, commanded, mask, poses = _collect(samples)
    assert result.cycles == 2 and result.reason == "time_limit"
    assert all(0.35 < p < 0.95 for p in result.cycle_progress_m), result.cycle_progress_m
    assert result.progress_m > 0.7  # the head leads
    # Kinematics: RobotModel(measured) == ground truth in the middle segment's frame.
    mid = ROBOT.middle
    gt_body = relative(poses[:, mid : mid + 1, :], poses)
    model = ROBOT.segment_poses(measured)
    err = np.linalg.norm(gt_body[..., :2] - model[..., :2], axis=-1)
    assert err.max() < 1e-3
    assert np.abs(np.angle(np.exp(1j * (gt_body[..., 2] - model[..., 2])))).max() < 1e-3
    # The servos follow the gait, pressed against the walls (FACTS: 10-17 deg RMS jammed).
    rms = math.degrees(math.sqrt(np.mean((measured - commanded) ** 2)))
    assert 1.0 < rms < 25.0


@pytest.mark.slow
def test_runs_are_bit_identical() -> None:
    def run() -> tuple:
        samples: list = []
        cfg = SimConfig(max_time=2.0, ramp_time=1.0, hold_time=0.5, joint_noise_std_deg=0.5, seed=4)
        simulate(TubeConfig(seed=9, length=3.0), ROBOT, GAIT, cfg, samples.append)
        return _collect(samples)

    for a, b in zip(run(), run(), strict=True):
        np.testing.assert_array_equal(a, b)


def _arc_run(radius: float, wall_friction: float, floor_friction: float, cycles: int):
    cfg = TubeConfig(wall_friction=wall_friction, floor_friction=floor_friction)
    length = 12.0
    tube = arc_tube(length, radius, 0.42, cfg)
    samples: list = []
    snake_len = ROBOT.n_segments * ROBOT.segment_length
    result = simulate_tube(
        tube,
        ROBOT,
        GAIT,
        SimConfig(max_time=cycles * CYCLE),
        samples.append,
        tail_s=0.5 * (length - snake_len),
    )
    return result, samples


@pytest.mark.slow
def test_frictionless_straight_tube_makes_no_progress() -> None:
    result, _ = _arc_run(math.inf, 0.0, 0.0, cycles=3)
    assert result.cycles == 3
    assert abs(np.mean(result.cycle_progress_m)) < 0.005, result.cycle_progress_m


@pytest.mark.slow
def test_frictionless_arc_makes_no_progress() -> None:
    """Inside one R = 3 m arc (the whole snake), frictionless walls: < 2 cm per cycle."""
    result, samples = _arc_run(3.0, 0.0, 0.0, cycles=3)
    assert result.cycles == 3
    assert abs(np.mean(result.cycle_progress_m)) < 0.02, result.cycle_progress_m
    assert max(abs(p) for p in result.cycle_progress_m) < 0.03


@pytest.mark.slow
def test_anchored_segments_stay_still_at_paper_friction() -> None:
    """Straight W 0.42 tube, wall friction 0.9: progress per cycle and still anchors."""
    result, samples = _arc_run(math.inf, 0.9, 0.001, cycles=2)
    assert all(0.35 < p < 0.95 for p in result.cycle_progress_m), result.cycle_progress_m
    t, _, _, mask, poses = _collect(samples)
    slips = anchor_slip(t, mask, poses)
    assert len(slips) > 40
    assert np.median(slips) < 0.003, np.median(slips)
