"""Tube generator properties over many seeds (fast: no physics)."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import LineString

from sim.tube import TubeConfig, arc_tube, distance_to_polyline, generate_tube, paper_width

SEEDS = range(40)


@pytest.mark.parametrize("seed", SEEDS)
def test_paper_width_within_bounds_walls_never_cross_and_length(seed: int) -> None:
    cfg = TubeConfig(seed=seed)
    tube = generate_tube(cfg)
    from_left, from_right = paper_width(tube)
    width = np.concatenate([from_left, from_right])
    assert width.min() >= cfg.width_min
    assert width.max() <= cfg.width_max
    left, right = LineString(tube.left), LineString(tube.right)
    assert left.is_simple and right.is_simple
    assert not left.intersects(right)
    # Requested length: the random part after the canal, measured along the centreline.
    seg = np.linalg.norm(np.diff(tube.centreline, axis=0), axis=1).sum()
    assert seg == pytest.approx(cfg.entrance_canal_length + cfg.length, abs=1e-3)
    assert tube.arc_length == pytest.approx(cfg.entrance_canal_length + cfg.length)


def test_seed_reproducible_and_seeds_differ() -> None:
    a, b, c = (generate_tube(TubeConfig(seed=s)) for s in (3, 3, 4))
    np.testing.assert_array_equal(a.left, b.left)
    np.testing.assert_array_equal(a.right, b.right)
    assert np.abs(a.centreline - c.centreline).max() > 0.1


def test_canal_is_straight_with_constant_width() -> None:
    cfg = TubeConfig(seed=5)
    tube = generate_tube(cfg)
    canal = tube.s <= cfg.entrance_canal_length
    assert np.abs(tube.heading[canal]).max() < 1e-12
    mid = 0.5 * (cfg.width_min + cfg.width_max)
    np.testing.assert_allclose(tube.width[canal], mid, atol=1e-12)


def test_turning_respects_min_radius_and_turns() -> None:
    cfg = TubeConfig(seed=7, turn_max_deg=90.0, bend_length=1.0, min_radius=1.5)
    tube = generate_tube(cfg)
    curvature = np.abs(np.diff(tube.heading) / np.diff(tube.s))
    assert curvature.max() <= 1.0 / cfg.min_radius + 1e-9
    assert curvature.max() > 0.5 / cfg.min_radius  # sharp bends were requested


def test_straight_smooth_tube_has_exact_walls() -> None:
    cfg = TubeConfig(
        seed=1, turn_max_deg=0.0, roughness_amplitude=0.0, width_min=0.42, width_max=0.42
    )
    tube = generate_tube(cfg)
    np.testing.assert_allclose(tube.left[:, 1], 0.21, atol=1e-12)
    np.testing.assert_allclose(tube.right[:, 1], -0.21, atol=1e-12)


def test_progress_and_free_distance_on_known_points() -> None:
    cfg = TubeConfig(
        seed=1, turn_max_deg=0.0, roughness_amplitude=0.0, width_min=0.42, width_max=0.42
    )
    tube = generate_tube(cfg)
    pts = np.array([[1.0, 0.0], [2.5, 0.1], [3.0, -0.3], [-0.5, 0.0], [30.0, 0.0]])
    np.testing.assert_allclose(tube.progress(pts), [1.0, 2.5, 3.0, -0.5, 30.0], atol=1e-9)
    np.testing.assert_allclose(tube.free_distance(pts)[:3], [0.21, 0.11, -0.09], atol=1e-9)


def test_progress_in_a_bend_follows_the_centreline() -> None:
    tube = generate_tube(TubeConfig(seed=2, turn_max_deg=80.0))
    idx = np.arange(100, len(tube.s) - 100, 97)
    normal = np.stack([-np.sin(tube.heading[idx]), np.cos(tube.heading[idx])], axis=-1)
    pts = tube.centreline[idx] + 0.1 * normal  # 10 cm to the left of the centreline
    s, lat = tube.project(pts)
    np.testing.assert_allclose(s, tube.s[idx], atol=1e-6)
    np.testing.assert_allclose(lat, 0.1, atol=1e-6)


def test_field_gradient_has_no_tangential_part_in_an_arc() -> None:
    """Frictionless walls must push only along the normal: the field's gradient near the
    wall of an R = 3 m arc is radial (no polyline kinks)."""
    tube = arc_tube(12.0, 3.0, 0.42)
    ang = np.linspace(0.3, 3.5, 2000)
    for r in (3.0 - 0.21 + 0.003, 3.0 + 0.21 - 0.003):
        pts = np.stack([r * np.sin(ang), 3.0 - r * np.cos(ang)], axis=-1)
        h = 1e-6
        gx = (tube.free_distance(pts + [h, 0]) - tube.free_distance(pts - [h, 0])) / (2 * h)
        gy = (tube.free_distance(pts + [0, h]) - tube.free_distance(pts - [0, h])) / (2 * h)
        tangential = gx * np.cos(ang) + gy * np.sin(ang)
        assert np.abs(tangential).max() < 1e-6
        np.testing.assert_allclose(tube.free_distance(pts), 0.003, atol=1e-9)


def test_distance_to_polyline_exact() -> None:
    line = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 1.0]])
    pts = np.array([[0.5, 0.3], [-1.0, 0.0], [1.5, 0.0]])
    np.testing.assert_allclose(
        distance_to_polyline(pts, line), [0.3, 1.0, np.sqrt(2) / 4], atol=1e-12
    )


def test_metadata_carries_seed_parameters_and_walls() -> None:
    tube = generate_tube(TubeConfig(seed=11, length=3.0))
    meta = tube.to_metadata()
    assert meta["seed"] == 11 and meta["config"]["length"] == 3.0
    np.testing.assert_allclose(np.array(meta["walls"]["left"]), tube.left, atol=1e-6)
    np.testing.assert_allclose(np.array(meta["walls"]["right"]), tube.right, atol=1e-6)


def test_bad_config_is_rejected() -> None:
    with pytest.raises(ValueError, match="roughness"):
        TubeConfig(roughness_amplitude=0.03)
    with pytest.raises(ValueError, match="width_min"):
        TubeConfig(width_min=0.5, width_max=0.4)


def test_tube_never_comes_near_itself_even_with_heavy_turning() -> None:
    from scipy.spatial import cKDTree

    for seed in range(10):
        tube = generate_tube(TubeConfig(seed=seed, turn_max_deg=170.0, straight_max=0.2))
        pairs = cKDTree(tube.centreline).query_pairs(0.87, output_type="ndarray")
        gap = np.abs(tube.s[pairs[:, 0]] - tube.s[pairs[:, 1]]) if len(pairs) else np.zeros(1)
        assert gap.max() < 2 * 0.87 + np.pi * 0.87


# ------------------------------------------------------------------ blocky (piecewise) walls
def _wall_turns(wall: np.ndarray) -> np.ndarray:
    """Turning angle (rad) at every interior vertex of a polyline."""
    d = np.diff(wall, axis=0)
    return np.abs(np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0]))))


@pytest.mark.parametrize("seed", SEEDS)
def test_blocky_paper_width_within_bounds_walls_never_cross_and_length(seed: int) -> None:
    cfg = TubeConfig(seed=seed, wall_style="blocky")
    tube = generate_tube(cfg)
    width = np.concatenate(paper_width(tube))
    assert cfg.width_min <= width.min() and width.max() <= cfg.width_max
    left, right = LineString(tube.left), LineString(tube.right)
    assert left.is_simple and right.is_simple and not left.intersects(right)
    assert tube.arc_length == pytest.approx(cfg.entrance_canal_length + cfg.length)
    seg = np.linalg.norm(np.diff(tube.centreline, axis=0), axis=1).sum()
    assert seg == pytest.approx(tube.arc_length, abs=1e-3)


@pytest.mark.parametrize("seed", range(12))
def test_blocky_width_bounds_hold_in_sharp_bends_and_coarse_straight_blocks(seed: int) -> None:
    for cfg in (
        TubeConfig(seed=seed, wall_style="blocky", turn_max_deg=90.0, bend_length=1.0),
        TubeConfig(seed=seed, wall_style="blocky", turn_max_deg=0.0, block_length=0.6),
        TubeConfig(seed=seed, wall_style="blocky", length=3.0, block_length=0.2),
    ):
        width = np.concatenate(paper_width(generate_tube(cfg)))
        assert cfg.width_min <= width.min() and width.max() <= cfg.width_max, cfg


def test_blocky_walls_are_straight_pieces_with_corners() -> None:
    cfg = TubeConfig(seed=4, wall_style="blocky", block_length=0.25)
    tube = generate_tube(cfg)
    n_pieces = round(cfg.length / cfg.block_length)
    h = cfg.length / n_pieces
    for wall in tube.walls():
        turns = _wall_turns(wall)
        corner = np.flatnonzero(turns > 1e-7) + 1  # vertex indices where the wall bends
        # Straight between corners (to rounding), a real corner at (almost) every junction.
        assert np.abs(turns[turns <= 1e-7]).max() < 1e-9
        assert n_pieces - 3 <= len(corner) <= n_pieces
        assert np.degrees(turns[corner - 1]).max() > 2.0  # corners, not rounding
        # Pieces (between corners after the canal) are 3/4 to 5/4 of the nominal length.
        s_corner = tube.s[corner]
        pieces = np.diff(s_corner[s_corner >= cfg.entrance_canal_length - 1e-9])
        assert pieces.min() >= 0.75 * h - 1e-6 and pieces.max() <= 2.5 * h + 1e-6
        assert np.median(pieces) == pytest.approx(h, rel=0.15)
    # The two walls have their own corners.
    left_c = tube.s[np.flatnonzero(_wall_turns(tube.left) > 1e-7) + 1]
    right_c = tube.s[np.flatnonzero(_wall_turns(tube.right) > 1e-7) + 1]
    assert len(np.intersect1d(left_c, right_c)) <= 2
    # The SDF's field is zero on both blocky walls (they are its zero level) and the canal is
    # unchanged: straight, constant width.
    np.testing.assert_allclose(tube.free_distance(tube.left), 0.0, atol=1e-6)
    np.testing.assert_allclose(tube.free_distance(tube.right), 0.0, atol=1e-6)
    canal = tube.s <= cfg.entrance_canal_length
    np.testing.assert_allclose(tube.width[canal], 0.5 * (cfg.width_min + cfg.width_max))


def test_blocky_is_seeded_and_smooth_is_the_default() -> None:
    a, b = (generate_tube(TubeConfig(seed=6, wall_style="blocky")) for _ in range(2))
    np.testing.assert_array_equal(a.left, b.left)
    smooth = generate_tube(TubeConfig(seed=6))
    assert TubeConfig().wall_style == "smooth"
    # Same seed, same bends: the centreline is shared, only the walls differ.
    shared = np.isin(a.s, smooth.s)
    assert shared.sum() > 0.9 * len(smooth.s)
    np.testing.assert_allclose(
        a.centreline[shared], smooth.centreline[np.isin(smooth.s, a.s)], atol=1e-9
    )
    # Smooth walls bend at nearly every sample past the canal; blocky ones only at corners.
    past = smooth.s[1:-1] > smooth.canal_end + 1.0
    assert np.mean(_wall_turns(smooth.left)[past] > 1e-7) > 0.9
    assert np.mean(_wall_turns(a.left)[a.s[1:-1] > a.canal_end + 1.0] > 1e-7) < 0.1


def test_blocky_config_that_cannot_fit_the_width_range_is_rejected() -> None:
    with pytest.raises(ValueError, match="blocky walls"):
        TubeConfig(wall_style="blocky", block_length=0.6)  # chords in R 1.5 m bends
    TubeConfig(wall_style="blocky", block_length=0.6, turn_max_deg=0.0)  # straight: fits
    with pytest.raises(ValueError, match="wall_style"):
        TubeConfig(wall_style="bricks")
    with pytest.raises(ValueError, match="block_length"):
        TubeConfig(wall_style="blocky", block_length=0.0)
