"""Self-occupancy: footprints stored per node, re-placed by transforms, union = free space."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from map_synthetic import ROBOT, make_run

from proprioslam.evaluation.map_metrics import map_metrics
from proprioslam.robot import compose, footprint_corners
from proprioslam.self_occupancy import (
    SelfOccupancyConfig,
    _interior_cells,
    _moved_mask,
    collect_self_occupancy,
    fill_small_holes,
    free_space,
    nearest_node,
    observation_samples,
    place_self_occupancy,
    union_footprints,
)


@pytest.fixture(scope="module")
def run():
    return make_run(n_obs=100, advance=3.0, wave_travel=6.0)


def _nodes(n: int, step: int = 10) -> np.ndarray:
    return np.arange(0, n, step)


def test_observation_samples_are_periodic():
    t = np.arange(0.0, 10.0, 0.02)
    idx = observation_samples(t, 0.5)
    assert idx[0] == 0
    assert np.allclose(np.diff(t[idx]), 0.5)
    assert observation_samples(np.zeros(0), 0.5).size == 0


@pytest.mark.parametrize("interval", [0.5, 0.0207, 0.003, 0.0005, 1e-6])
def test_observation_samples_follow_the_tick_rule_at_any_interval(interval: float):
    """Below the sample period the ticks outnumber the samples and are not built (a 1e-12 s
    interval asked for 10^14 of them); the samples chosen are those the ticks would choose:
    the first sample at or after each tick."""
    t = np.cumsum(np.random.default_rng(0).uniform(0.001, 0.05, 2000))
    ticks = t[0] + interval * np.arange(int(np.floor((t[-1] - t[0]) / interval)) + 1)
    expected = np.unique(np.searchsorted(t, ticks - 1e-9 * interval))
    np.testing.assert_array_equal(observation_samples(t, interval), expected[expected < t.size])


def test_an_interval_far_below_the_sample_period_takes_every_sample():
    t = np.arange(1000) / 48.0
    np.testing.assert_array_equal(observation_samples(t, 1e-12), np.arange(1000))


def test_nearest_node_in_time():
    t = np.arange(10.0)
    nodes = np.array([0, 4, 9])
    got = nearest_node(t, nodes, np.arange(10))
    assert got.tolist() == [0, 0, 0, 1, 1, 1, 1, 2, 2, 2]  # ties (t=2) go to the earlier


def test_exact_poses_give_the_true_footprints(run):
    nodes = _nodes(run.t.size)
    occ = collect_self_occupancy(
        run.t, run.measured, run.poses, nodes, ROBOT, SelfOccupancyConfig(interval_s=0.1)
    )
    assert len(occ) == run.t.size  # dt = 0.1 s: every sample is an observation
    world = place_self_occupancy(occ, run.poses[nodes])
    truth = footprint_corners(run.segment_poses, ROBOT.segment_length, ROBOT.segment_width)
    assert np.abs(world - truth).max() < 1e-7  # synthetic chords are exact to ~1e-9 m
    # each observation is stored in its nearest node's frame, not the world
    assert np.abs(occ.corners - truth).max() > 0.1


def test_replacing_with_a_shifted_trajectory_moves_every_polygon_by_that_transform(run):
    nodes = _nodes(run.t.size)
    occ = collect_self_occupancy(run.t, run.measured, run.poses, nodes, ROBOT)
    base = place_self_occupancy(occ, run.poses[nodes])
    shift = np.array([1.7, -0.4, 0.6])
    moved = place_self_occupancy(occ, compose(shift, run.poses[nodes]))
    c, s = np.cos(shift[2]), np.sin(shift[2])
    expected = base @ np.array([[c, s], [-s, c]]) + shift[:2]
    assert np.abs(moved - expected).max() < 1e-9
    # a correction of one node moves only the footprints stored with that node
    k = 5
    nudged = run.poses[nodes].copy()
    nudged[k, 1] += 0.3
    out = place_self_occupancy(occ, nudged)
    changed = np.abs(out - base).max(axis=(1, 2, 3)) > 1e-9
    assert np.array_equal(changed, occ.node == k)
    assert np.allclose(out[occ.node == k, ..., 1] - base[occ.node == k, ..., 1], 0.3)


def test_free_space_matches_the_swept_body_and_fills_the_tube(run):
    nodes = _nodes(run.t.size)
    occ = collect_self_occupancy(
        run.t, run.measured, run.poses, nodes, ROBOT, SelfOccupancyConfig(interval_s=0.1)
    )
    free = free_space(place_self_occupancy(occ, run.poses[nodes]))
    truth = footprint_corners(run.segment_poses, ROBOT.segment_length, ROBOT.segment_width)
    swept = shapely.union_all(shapely.polygons(truth.reshape(-1, 4, 2)))
    # the map is the swept body, up to simplification and sub-cell hole filling
    assert free.symmetric_difference(swept).area < 0.005 * swept.area
    m = map_metrics(free, np.zeros((0, 2)), run.left, run.right, truth)
    # the chain of straight segments only reaches the walls at joints, so a few cm of
    # scallops along each wall stay unmapped: IoU just above 0.9 is the right answer here
    assert m.free_space_iou > 0.9
    assert m.area_outside_tube_m2 < 1e-3
    assert m.coverage > 0.9


def test_dedup_skips_still_segments_without_changing_the_map():
    # a body that does not move at all: every later footprint is a duplicate
    q = np.tile(np.radians(30) * np.sin(np.arange(ROBOT.n_joints) * np.pi / 4), (50, 1))
    corners = np.broadcast_to(ROBOT.segment_corners(q[0]), (50, ROBOT.n_segments, 4, 2))
    a = free_space(corners, SelfOccupancyConfig(dedup_m=0.002, simplify_m=0.0))
    b = free_space(corners[:1], SelfOccupancyConfig(dedup_m=0.0, simplify_m=0.0))
    assert a.symmetric_difference(b).area < 1e-12


def test_fill_small_holes_keeps_large_ones():
    outer = shapely.box(0, 0, 10, 10)
    small, big = shapely.box(1, 1, 1.01, 1.01), shapely.box(5, 5, 6, 6)
    poly = outer.difference(small).difference(big)
    out = fill_small_holes(poly, 0.0025)
    assert len(out.interiors) == 1
    assert out.area == pytest.approx(99.0)


def test_bad_inputs_fail_clearly(run):
    with pytest.raises(ValueError, match="no graph nodes"):
        collect_self_occupancy(run.t, run.measured, run.poses, np.zeros(0, int), ROBOT)
    with pytest.raises(ValueError, match="measured"):
        collect_self_occupancy(run.t, run.measured[:, :5], run.poses, [0], ROBOT)
    occ = collect_self_occupancy(run.t, run.measured, run.poses, _nodes(run.t.size), ROBOT)
    with pytest.raises(ValueError, match="node poses"):
        place_self_occupancy(occ, run.poses[:2])


def _random_footprints(seed: int, n: int) -> np.ndarray:
    """Heavily overlapping rectangles along a band, like a body sweeping a tube."""
    rng = np.random.default_rng(seed)
    poses = np.column_stack(
        [rng.uniform(0.0, 3.0, n), rng.uniform(-0.15, 0.15, n), rng.uniform(-np.pi, np.pi, n)]
    )
    return footprint_corners(poses, ROBOT.segment_length, ROBOT.segment_width)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("cell", [0.01, 0.025])
def test_fast_union_equals_the_plain_union(seed, cell):
    corners = _random_footprints(seed, 1200)
    plain = shapely.union_all(shapely.polygons(corners))
    fast = union_footprints(corners, cell=cell)
    assert fast.symmetric_difference(plain).area < 1e-10
    assert fast.area == pytest.approx(plain.area, rel=1e-12)
    # the interior raster really skipped footprints (the point of it) ...
    _, _, redundant = _interior_cells(corners, cell)
    assert redundant.mean() > 0.15
    # ... and never one that reaches outside the covered cells
    covered, lo, _ = _interior_cells(corners, cell)
    rows, cols = np.nonzero(covered)
    cells = shapely.box(
        lo[0] + cols * cell,
        lo[1] + rows * cell,
        lo[0] + (cols + 1) * cell,
        lo[1] + (rows + 1) * cell,
    )
    inside = shapely.union_all(cells)
    assert shapely.difference(inside, plain).area < 1e-10  # covered cells lie in the union
    kept_out = shapely.polygons(corners[redundant])
    assert shapely.difference(shapely.union_all(kept_out), inside).area < 1e-10


def test_fast_union_of_a_known_square_and_of_non_rectangles():
    # four 1 x 1 squares tiling a 2 x 2 square, plus many small ones inside: area exactly 4
    big = np.array([[[1, 1], [0, 1], [0, 0], [1, 0]]], float)
    tiles = np.concatenate([big + [dx, dy] for dx in (0, 1) for dy in (0, 1)])
    small = footprint_corners(
        np.column_stack([np.linspace(0.2, 1.8, 200), np.full(200, 1.0), np.zeros(200)]), 0.1, 0.1
    )
    union = union_footprints(np.concatenate([tiles, small]), cell=0.05)
    assert union.area == pytest.approx(4.0, abs=1e-12)
    assert union.equals(shapely.box(0, 0, 2, 2))
    # a quadrilateral that is not a rectangle is never used as covering: still exact
    kite = np.array([[[1.0, 0.0], [0.0, 0.6], [-1.0, 0.0], [0.0, -0.2]]]) * 0.1
    mixed = np.concatenate([np.repeat(kite, 80, axis=0), small[:10]])
    plain = shapely.union_all(shapely.polygons(mixed))
    assert union_footprints(mixed, cell=0.005).symmetric_difference(plain).area < 1e-12


def test_fast_union_of_a_map_spread_over_kilometres_stays_small_and_exact():
    # a diverged trajectory: two clusters 5 km apart must not make a 5 km raster of 1 cm cells
    corners = _random_footprints(4, 400)
    far = np.concatenate([corners, corners + [5000.0, 3000.0]])
    plain = shapely.union_all(shapely.polygons(far))
    assert union_footprints(far).symmetric_difference(plain).area < 1e-8


def _moved_mask_reference(world_corners: np.ndarray, eps: float) -> np.ndarray:
    """The dedup rule written plainly: keep a footprint when its farthest corner moved at
    least ``eps`` since the last kept footprint of the same segment."""
    m, n = world_corners.shape[:2]
    keep = np.ones((m, n), dtype=bool)
    last = world_corners[0].copy()
    for i in range(1, m):
        for j in range(n):
            far = np.linalg.norm(world_corners[i, j] - last[j], axis=1).max()
            keep[i, j] = far >= eps
            if keep[i, j]:
                last[j] = world_corners[i, j]
    return keep


@pytest.mark.parametrize("seed", [0, 1])
def test_compiled_dedup_equals_the_plain_rule(seed):
    rng = np.random.default_rng(seed)
    # segments that creep by ~1 mm steps (anchored) or jump by cm (moving), mixed
    steps = rng.choice([0.0005, 0.001, 0.02], size=(60, 7, 1, 1)) * rng.normal(size=(60, 7, 1, 2))
    base = footprint_corners(np.zeros((7, 3)), ROBOT.segment_length, ROBOT.segment_width)
    corners = base[None] + np.cumsum(steps, axis=0)
    keep = _moved_mask(corners, 0.002)
    assert np.array_equal(keep, _moved_mask_reference(corners, 0.002))
    assert 0.1 < keep.mean() < 0.9  # both branches are exercised
    assert _moved_mask(corners, 0.0).all()


@pytest.mark.parametrize("band", [0.002, 0.005])
def test_skip_band_moves_the_union_by_at_most_the_band(band):
    corners = _random_footprints(2, 1500)
    exact = union_footprints(corners, cell=0.01)
    approx = union_footprints(corners, cell=0.01, band=band)
    assert approx.difference(exact).area < 1e-10  # never larger than the exact union
    assert exact.hausdorff_distance(approx) <= band + 1e-9
    assert exact.area - approx.area < 0.002 * exact.area
    # the band really lets more footprints be skipped
    assert _interior_cells(corners, 0.01, band)[2].sum() > _interior_cells(corners, 0.01)[2].sum()


def test_skip_band_changes_the_free_space_of_a_run_by_little(run):
    nodes = _nodes(run.t.size)
    occ = collect_self_occupancy(run.t, run.measured, run.poses, nodes, ROBOT)
    world = place_self_occupancy(occ, run.poses[nodes])
    exact = free_space(world, SelfOccupancyConfig(skip_band_m=0.0))
    fast = free_space(world, SelfOccupancyConfig(skip_band_m=0.003))
    assert abs(fast.area - exact.area) < 1e-3 * exact.area
    assert fast.symmetric_difference(exact).area < 1e-3 * exact.area


def _box(x0, y0, x1, y1):
    """Footprint corners of an axis-aligned box (front-left, back-left, back-right, ...)."""
    return np.array([[x1, y1], [x0, y1], [x0, y0], [x1, y0]], dtype=float)


def test_a_footprint_plugging_a_hole_is_kept_though_its_boundary_is_covered():
    # a frame of four boxes around a 8 x 3 cm hole, and a box over the hole whose boundary
    # lies wholly in the frame: it looks redundant from its edges, but the hole needs it
    frame = [
        _box(0.00, 0.00, 0.14, 0.03),
        _box(0.00, 0.06, 0.14, 0.09),
        _box(0.00, 0.00, 0.03, 0.09),
        _box(0.11, 0.00, 0.14, 0.09),
    ]
    plug = _box(0.02, 0.025, 0.12, 0.065)
    filler = _random_footprints(5, 100) + [5.0, 0.0]  # enough footprints for the fast path
    corners = np.concatenate([np.stack(frame + [plug]), filler])
    plain = shapely.union_all(shapely.polygons(corners))
    fast = union_footprints(corners, cell=0.01)
    assert fast.symmetric_difference(plain).area < 1e-12
    near = fast.intersection(shapely.box(-0.1, -0.1, 0.3, 0.2))
    assert near.geom_type == "Polygon" and len(near.interiors) == 0  # no hole reopened
    assert near.area == pytest.approx(0.14 * 0.09, rel=1e-9)
