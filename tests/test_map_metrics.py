"""Map metrics on a straight tube where every figure can be worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from proprioslam.evaluation.map_metrics import (
    MapMetricsConfig,
    evaluate_maps,
    map_metrics,
    to_frame,
    traversed_tube,
)

W = 0.42
X = np.linspace(0.0, 10.0, 101)
LEFT = np.column_stack([X, np.full_like(X, W / 2)])
RIGHT = np.column_stack([X, np.full_like(X, -W / 2)])
BODY = np.array([[2.0, 0.0], [8.0, 0.1], [5.0, -0.1]])  # the robot reached x in [2, 8]
NONE = np.zeros((0, 2))


def test_traversed_part_is_cut_at_the_robots_reach():
    poly, lsub, rsub = traversed_tube(LEFT, RIGHT, BODY)
    assert poly.area == pytest.approx(6.0 * W, rel=1e-3)
    assert lsub.length == pytest.approx(6.0, abs=0.01) and rsub.length == pytest.approx(
        6.0, abs=0.01
    )


def test_perfect_map():
    free = shapely.box(2.0, -W / 2, 8.0, W / 2)
    m = map_metrics(free, NONE, LEFT, RIGHT, BODY)
    assert m.free_space_iou == pytest.approx(1.0, abs=2e-3)
    assert m.area_outside_tube_m2 == pytest.approx(0.0, abs=1e-9)
    assert m.coverage == pytest.approx(1.0)
    # only the two end cross-sections are boundary away from the walls: (W - 2 tol) each
    tol = MapMetricsConfig().boundary_tol_m
    assert m.deviation == pytest.approx(2 * (W - 2 * tol) / (12.0 + 2 * W), abs=0.005)
    assert np.isnan(m.contact_precision) and m.contact_recall == 0.0


def test_shifted_map_by_hand():
    free = shapely.box(2.0, -W / 2 + 0.1, 8.0, W / 2 + 0.1)  # 10 cm into the left wall
    m = map_metrics(free, NONE, LEFT, RIGHT, BODY)
    assert m.free_space_iou == pytest.approx((W - 0.1) / (W + 0.1), abs=3e-3)
    assert m.area_outside_tube_m2 == pytest.approx(6.0 * 0.1, rel=1e-6)
    assert m.coverage == pytest.approx(0.0, abs=0.01)  # both boundaries 10 cm off the walls
    assert m.deviation > 0.95


def test_contact_precision_and_recall_by_hand():
    on_left = np.column_stack([[3.0, 5.0], [W / 2, W / 2]])
    in_middle = np.array([[4.0, 0.0]])  # 0.21 m from both walls: wrong, and finds nothing
    cfg = MapMetricsConfig(contact_tol_m=0.05, recall_radius_m=0.15)
    m = map_metrics(shapely.Polygon(), np.vstack([on_left, in_middle]), LEFT, RIGHT, BODY, cfg)
    assert m.n_contacts == 3
    assert m.contact_precision == pytest.approx(2 / 3)
    # each wall contact finds 0.3 m of left wall, out of 12 m of traversed wall
    assert m.contact_recall == pytest.approx(0.6 / 12.0, abs=0.003)
    # a contact just within tolerance counts, just outside does not
    edge = np.array([[4.0, W / 2 - 0.049], [6.0, W / 2 - 0.051]])
    assert map_metrics(shapely.Polygon(), edge, LEFT, RIGHT, BODY, cfg).contact_precision == 0.5
    # between wall samples the sampled distance overestimates by up to half a step: those
    # contacts are decided on the exact distance (0.1 mm either side of the tolerance)
    x = 4.0 + np.linspace(0.001, 0.009, 9)
    inside = np.column_stack([x, np.full(9, W / 2 - 0.0499)])
    outside = np.column_stack([x + 1.0, np.full(9, -W / 2 + 0.0501)])
    m = map_metrics(shapely.Polygon(), np.vstack([inside, outside]), LEFT, RIGHT, BODY, cfg)
    assert m.contact_precision == 0.5


def test_to_frame_and_report_keys():
    pose = np.array([1.0, -2.0, 0.7])
    free = shapely.box(2.0, -W / 2, 8.0, W / 2)
    pts = np.array([[3.0, W / 2]])
    moved, moved_pts = to_frame(pose, free, pts)
    inv = np.array([0.0, 0.0, -0.7])
    back = to_frame(inv, to_frame(-np.r_[pose[:2], 0.0], moved))  # undo: translate, rotate
    assert back.symmetric_difference(free).area < 1e-9
    c, s = np.cos(0.7), np.sin(0.7)
    assert np.allclose(moved_pts, [[1 + 3 * c - W / 2 * s, -2 + 3 * s + W / 2 * c]])
    out = evaluate_maps({"raw": (moved, moved_pts), "optimised": (free, pts)}, LEFT, RIGHT, BODY)
    assert out["free_space_iou_optimised"] == pytest.approx(1.0, abs=2e-3)
    assert out["free_space_iou_raw"] < 0.5
    assert out["contact_precision_optimised"] == 1.0
    assert {"coverage_raw", "deviation_raw", "area_outside_tube_m2_raw"} <= set(out)


def test_holes_are_unknown_pockets_not_claimed_walls():
    full = shapely.box(2.0, -W / 2, 8.0, W / 2)
    holed = full.difference(shapely.box(4.0, -0.05, 4.5, 0.05))
    a = map_metrics(full, NONE, LEFT, RIGHT, BODY)
    b = map_metrics(holed, NONE, LEFT, RIGHT, BODY)
    assert b.deviation == pytest.approx(a.deviation)
    assert b.coverage == pytest.approx(a.coverage)
    assert b.free_space_iou == pytest.approx(a.free_space_iou - 0.05 / (6 * W), abs=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_wall_range_of_many_points_equals_the_brute_force_projection(seed):
    # a winding wall (a U-bend, so the wall comes back near itself) and ~60k body points
    from scipy.spatial import cKDTree

    from proprioslam.evaluation.map_metrics import _line_points, _nearest_extremes, _wall_range
    from proprioslam.evaluation.nearest import NearestPoints

    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 3.0 * np.pi, 400)
    wall = np.column_stack([2.0 * np.cos(s), 2.0 * np.sin(s) + 0.3 * s])
    pts = wall[rng.integers(50, 300, 60_000)] + rng.normal(0.0, 0.15, (60_000, 2))
    line = shapely.LineString(wall)
    d = np.linspace(0.0, line.length, int(np.ceil(line.length / 0.005)) + 1)
    samples = _line_points(wall, d)
    # numpy interpolation = GEOS interpolation
    geos = shapely.get_coordinates(shapely.line_interpolate_point(line, d))
    assert np.abs(samples - geos).max() < 1e-9
    _, idx = cKDTree(samples).query(pts)  # the reference: every point queried
    assert _nearest_extremes(NearestPoints(samples), pts) == (idx.min(), idx.max())
    assert _wall_range(line, pts) == (d[idx.min()], d[idx.max()])
