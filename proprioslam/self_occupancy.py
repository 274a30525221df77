"""Self-occupancy (paper VI-B): where the body has been, space is free.

At regular intervals every segment's footprint polygon is recorded. Each observation is stored
in the frame of the graph node (stable pose) nearest to it in time, using the raw relative pose
between that node's sample and the observation sample. The footprints are then rigid in their
node's frame, so re-placing the whole map after pose-graph optimisation is one SE(2) transform
per node, not a recomputation from joint angles (the paper's reason for keeping polygons).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from proprioslam.kernels import self_occupancy as _kernels
from proprioslam.robot import RobotModel, relative

__all__ = [
    "SelfOccupancy",
    "SelfOccupancyConfig",
    "collect_self_occupancy",
    "fill_small_holes",
    "free_space",
    "nearest_node",
    "observation_samples",
    "place_self_occupancy",
    "transform_corners",
    "union_footprints",
]


@dataclass(frozen=True)
class SelfOccupancyConfig:
    """How often the body's footprint is recorded and how the union is simplified."""

    interval_s: float = 0.1  # record every segment's footprint this often. Measured on a
    #   pybullet run (4 m tube): free-space IoU 0.78 / 0.86 / 0.91 / 0.92 at 0.5 / 0.25 / 0.1 /
    #   0.05 s, union CPU time roughly proportional; 0.1 s is the knee
    dedup_m: float = 0.002  # skip a footprint whose corners all moved less than this since
    #                         the last kept footprint of the same segment (anchored segments)
    simplify_m: float = 0.002  # tolerance for simplifying the free-space union (0: exact)
    min_hole_m2: float = 0.0025  # fill holes smaller than one 5 cm grid cell: gaps between
    #                              footprints sampled at intervals, below the map's resolution
    skip_band_m: float = 0.0  # > 0: skip a footprint when all of it but a band this wide
    #   along its edges lies in cells already covered (see union_footprints): the union then
    #   moves by at most this much (Hausdorff). 0.003 m cut the union's CPU by ~20 % before
    #   union_footprints set aside footprints with covered boundaries; since then ~3 %: exact

    def __post_init__(self) -> None:
        if not (np.isfinite(self.interval_s) and self.interval_s > 0):
            raise ValueError(f"self-occupancy interval_s must be > 0, got {self.interval_s!r}")
        if min(self.dedup_m, self.simplify_m, self.min_hole_m2, self.skip_band_m) < 0:
            raise ValueError(
                "self-occupancy dedup_m, simplify_m, min_hole_m2, skip_band_m must be >= 0"
            )


@dataclass
class SelfOccupancy:
    """Footprints of every segment at every observation, each in its node's frame."""

    node: np.ndarray  # (M,) int: index into the graph nodes (rows of node_poses)
    corners: np.ndarray  # (M, n, 4, 2) footprint corners in the node's frame
    t: np.ndarray  # (M,) observation times [s]
    sample: np.ndarray  # (M,) int: sample index of each observation

    def __len__(self) -> int:
        return int(self.node.shape[0])


def observation_samples(t: np.ndarray, interval_s: float) -> np.ndarray:
    """Sample indices at every ``interval_s`` from the first sample (first sample at or after).

    Why: the paper collects body positions "at frequent periodic intervals"; periodic in time,
    not per sample, keeps the polygon count independent of the control rate.
    """
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=int)
    span = (t[-1] - t[0]) / interval_s
    if span > 2 * t.size:
        # more ticks than samples (1e-12 s asked for 10^14 ticks): sample i is the first at or
        # after a tick when a tick falls in (t[i-1], t[i]], the same rule without the ticks
        last_tick = np.floor((t - t[0]) / interval_s + 1e-9)
        return np.flatnonzero(np.r_[True, np.diff(last_tick) > 0])
    ticks = t[0] + interval_s * np.arange(int(np.floor(span)) + 1)
    idx = np.searchsorted(t, ticks - 1e-9 * interval_s, side="left")
    idx = idx[idx < t.size]
    return np.unique(idx)


def nearest_node(t: np.ndarray, node_samples: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """For each sample, the index of the graph node nearest to it in time (ties: earlier)."""
    node_t = np.asarray(t, dtype=float)[np.asarray(node_samples, dtype=int)]
    st = np.asarray(t, dtype=float)[np.asarray(samples, dtype=int)]
    right = np.clip(np.searchsorted(node_t, st, side="left"), 0, node_t.size - 1)
    left = np.clip(right - 1, 0, node_t.size - 1)
    use_left = np.abs(st - node_t[left]) <= np.abs(node_t[right] - st)
    return np.where(use_left, left, right).astype(int)


def transform_corners(poses: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Map points ``(M, ..., 2)`` from frames ``poses`` ``(M, 3)`` to their parent frame."""
    poses = np.asarray(poses, dtype=float)
    pts = np.asarray(pts, dtype=float)
    extra = (1,) * (pts.ndim - 2)
    c = np.cos(poses[:, 2]).reshape((-1,) + extra)
    s = np.sin(poses[:, 2]).reshape((-1,) + extra)
    x = poses[:, 0].reshape((-1,) + extra) + c * pts[..., 0] - s * pts[..., 1]
    y = poses[:, 1].reshape((-1,) + extra) + s * pts[..., 0] + c * pts[..., 1]
    return np.stack([x, y], axis=-1)


def _check_inputs(t, measured, raw_poses, node_samples, robot: RobotModel):
    t = np.asarray(t, dtype=float)
    measured = np.asarray(measured, dtype=float)
    raw_poses = np.asarray(raw_poses, dtype=float)
    node_samples = np.asarray(node_samples, dtype=int)
    n = t.shape[0]
    if measured.shape != (n, robot.n_joints):
        raise ValueError(f"measured must be ({n}, {robot.n_joints}), got {measured.shape}")
    if raw_poses.shape != (n, 3):
        raise ValueError(f"raw_poses must be ({n}, 3), got {raw_poses.shape}")
    if node_samples.size == 0:
        raise ValueError("no graph nodes: cannot anchor the map to any stable pose")
    if np.any(np.diff(node_samples) < 0) or node_samples[0] < 0 or node_samples[-1] >= n:
        raise ValueError("node_samples must be sorted sample indices within the log")
    return t, measured, raw_poses, node_samples


def collect_self_occupancy(
    t: np.ndarray,
    measured: np.ndarray,
    raw_poses: np.ndarray,
    node_samples: np.ndarray,
    robot: RobotModel,
    cfg: SelfOccupancyConfig | None = None,
) -> SelfOccupancy:
    """Record every segment's footprint every ``cfg.interval_s``, in its nearest node's frame.

    ``raw_poses`` are the motion model's robot poses; only relative poses between an
    observation and its node are used, so the raw world drift does not enter the stored map.
    """
    cfg = cfg or SelfOccupancyConfig()
    t, measured, raw_poses, node_samples = _check_inputs(
        t, measured, raw_poses, node_samples, robot
    )
    samples = observation_samples(t, cfg.interval_s)
    node = nearest_node(t, node_samples, samples)
    body = robot.segment_corners(measured[samples])  # (M, n, 4, 2) in the body frame
    rel = relative(raw_poses[node_samples[node]], raw_poses[samples])  # obs in node frame
    corners = transform_corners(rel, body)
    return SelfOccupancy(node=node, corners=corners, t=t[samples], sample=samples)


def place_self_occupancy(occ: SelfOccupancy, node_poses: np.ndarray) -> np.ndarray:
    """World corners ``(M, n, 4, 2)`` of every stored footprint, given the node poses ``(K, 3)``.

    Call with the raw node poses for the raw map and the optimised ones for the optimised map.
    """
    node_poses = np.asarray(node_poses, dtype=float)
    if node_poses.ndim != 2 or node_poses.shape[1] != 3:
        raise ValueError(f"node_poses must be (K, 3), got {node_poses.shape}")
    if len(occ) and occ.node.max() >= node_poses.shape[0]:
        raise ValueError(
            f"self-occupancy refers to node {occ.node.max()} but only "
            f"{node_poses.shape[0]} node poses were given"
        )
    return transform_corners(node_poses[occ.node], occ.corners)


def _moved_mask(world_corners: np.ndarray, eps: float) -> np.ndarray:
    """(M, n) bool: keep a footprint unless it sits within ``eps`` of the last kept one.

    The loop over observations is compiled (`kernels/self_occupancy.pyx`, `moved_kernel`): a
    Python loop was ~25 us each; tests/test_kernels_self_occupancy.py holds it to this rule.
    """
    m, n = world_corners.shape[:2]
    if eps <= 0 or m == 0:
        return np.ones((m, n), dtype=bool)
    flat = np.ascontiguousarray(world_corners, dtype=float).reshape(m, n, 8)  # x, y x 4
    return _kernels.moved_kernel(flat, float(eps) * float(eps))


INTERIOR_CELL_M = 0.01  # cell of the interior raster in `union_footprints` (speed only:
#   the union is exact for any cell; measured on a 20 m run, 1-2 cm is the fastest)
_MAX_CELLS = 4e6  # raster size cap (memory): a wider map gets coarser cells


def _corner_min(corners: np.ndarray) -> np.ndarray:
    """Per footprint ``(F, 4, 2)``, the lowest x and y of its corners ``(F, 2)``.

    Why: ``corners.min(axis=1)`` reduces a short strided axis, ~5x slower than three
    element-wise minimums of contiguous ``(F, 2)`` slices; min and max are exact in any order.
    """
    return np.minimum(
        np.minimum(corners[:, 0], corners[:, 1]), np.minimum(corners[:, 2], corners[:, 3])
    )


def _corner_max(corners: np.ndarray) -> np.ndarray:
    """Per footprint ``(F, 4, 2)``, the highest x and y of its corners ``(F, 2)``."""
    return np.maximum(
        np.maximum(corners[:, 0], corners[:, 1]), np.maximum(corners[:, 2], corners[:, 3])
    )


def _norm2(e: np.ndarray) -> np.ndarray:
    """Length of each row of ``(F, 2)``: what ``np.linalg.norm(e, axis=1)`` gives, bit for
    bit (the same two products, one sum, one square root), without its reduction."""
    return np.sqrt(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1])


def _rectangles(corners: np.ndarray):
    """Centre, unit axes and half-extents of footprint rectangles ``(F, 4, 2)``, and which
    footprints really are rectangles (anything else is never taken as covering a cell)."""
    c0, c1, c2, c3 = corners[:, 0], corners[:, 1], corners[:, 2], corners[:, 3]
    ctr = (((c0 + c1) + c2) + c3) / 4.0  # = corners.mean(axis=1), same order of sums
    e_u = c0 - c1  # front-left minus back-left: along the segment
    e_v = c1 - c2  # back-left minus back-right: across it
    len_u = _norm2(e_u)
    len_v = _norm2(e_v)
    big = _corner_max(np.abs(corners))
    tol = 1e-9 * np.maximum(1.0, np.maximum(big[:, 0], big[:, 1]))
    dot = e_u[:, 0] * e_v[:, 0] + e_u[:, 1] * e_v[:, 1]
    rect = (
        (len_u > 0)
        & (len_v > 0)
        & (np.abs(dot) <= tol * (len_u + len_v))  # square corner
        & (_norm2(c3 - c2 - e_u) <= tol)  # parallelogram
    )
    safe_u, safe_v = np.where(rect, len_u, 1.0), np.where(rect, len_v, 1.0)
    return ctr, e_u / safe_u[:, None], e_v / safe_v[:, None], 0.5 * len_u, 0.5 * len_v, rect


def _interior_cells(corners: np.ndarray, cell: float, band: float = 0.0):
    """Cells lying wholly inside at least one footprint, and the footprints lying wholly in
    such cells.

    Returns ``(covered (H, W) bool, origin (2,), redundant (F,) bool)``. A cell lies inside a
    rectangle when its centre lies in the rectangle shrunk by the cell's half-extents along
    the rectangle's axes; a footprint is redundant when every cell whose centre lies in the
    rectangle grown by those half-extents and in its bounding box grown by half a cell (the
    cells it can touch, by separating axes) is covered. Covered cells lie inside the union and
    a redundant footprint lies in covered cells, so union(footprints) = union(covered cells,
    other footprints), exactly. Both tests run row by row of cells (scanlines), so the cost
    grows with the footprints' extent in cells, not its square. ``band`` > 0 runs the
    redundancy test on each footprint shrunk by ``band`` (see `union_footprints`).
    """
    covered, lo, redundant, _ = _interior(corners, cell, band, _footprint_geometry(corners))
    return covered, lo, redundant


def _footprint_geometry(corners: np.ndarray) -> tuple:
    """`_rectangles` of the footprints and their bounding boxes ``(F, 2)`` low and high:
    computed once per union and shared by the raster and the boundary test (row-wise, so a
    subset of footprints takes the same rows)."""
    return (*_rectangles(corners), _corner_min(corners), _corner_max(corners))


def _interior(corners: np.ndarray, cell: float, band: float, geom: tuple):
    """`_interior_cells` with the footprints' `_footprint_geometry`, plus the covered
    cells as row runs ``(R, 3)`` (row, first column, column past the last), row-major.

    The two scanline passes are one compiled loop over footprints and their rows of cells
    (`kernels/self_occupancy.pyx`, `scan_cells`), instead of (footprints x rows) temporaries
    and a dense difference array per chunk."""
    ctr, u, v, a, b, rect, box_lo, box_hi = geom
    lo = box_lo.min(axis=0) - 2.0 * cell
    nx, ny = (np.floor((box_hi.max(axis=0) - lo) / cell).astype(np.int64) + 3).tolist()
    covered, redundant, runs = _kernels.scan_cells(
        ctr, u, v, a, b, rect, box_lo, box_hi, lo, float(cell), int(nx), int(ny), float(band)
    )
    return covered, lo, redundant, runs


def union_footprints(
    corners: np.ndarray, cell: float = INTERIOR_CELL_M, band: float = 0.0
) -> BaseGeometry:
    """The exact union of footprint quadrilaterals ``(F, 4, 2)``, fast for heavy overlap.

    Why: tens of thousands of overlapping footprints make a plain ``union_all`` spend seconds
    on polygons deep inside the free space. Cells wholly inside some footprint are merged as
    row strips first, footprints wholly inside those cells are skipped (see
    `_interior_cells`), and only the strips and the remaining footprints near the free
    space's edges go to GEOS; of those, the ones whose boundary lies in what the others
    cover (`_boundary_covered`) are added only where a covers check finds the union of the
    others missing them. The same set, at a fraction of the cost.

    ``band`` > 0 also skips a footprint whose part deeper than ``band`` inside it lies in
    covered cells. What it alone covered lies within ``band`` of that deeper part, which
    stays in the union, so the result is within ``band`` of the exact union (Hausdorff) and
    never larger. Footprints near the edges of the free space overlap by far more than a few
    millimetres, so a small band drops many of the polygons GEOS would have to merge.
    """
    corners = np.asarray(corners, dtype=float).reshape(-1, 4, 2)
    if corners.shape[0] == 0:
        return shapely.Polygon()
    if cell <= 0 or corners.shape[0] < 64 or not np.all(np.isfinite(corners)):
        return shapely.union_all(shapely.polygons(corners))
    geom = _footprint_geometry(corners)
    span = geom[7].max(axis=0) - geom[6].min(axis=0)
    cell = max(cell, float(np.sqrt(span[0] * span[1] / _MAX_CELLS)))  # a spread-out map
    covered, lo, redundant, runs = _interior(corners, cell, band, geom)
    rows, start, stop = runs[:, 0], runs[:, 1], runs[:, 2]
    # stack strips with the same columns in consecutive rows into one rectangle
    order = np.lexsort((rows, stop, start))
    rows, start, stop = rows[order], start[order], stop[order]
    new = np.ones(rows.size, dtype=bool)
    new[1:] = (start[1:] != start[:-1]) | (stop[1:] != stop[:-1]) | (rows[1:] != rows[:-1] + 1)
    first = np.flatnonzero(new)
    last = np.append(first[1:], rows.size)[: first.size] - 1
    box = (
        lo[0] + start[first] * cell,
        lo[1] + rows[first] * cell,
        lo[0] + stop[first] * cell,
        lo[1] + (rows[last] + 1) * cell,
    )
    keep = ~redundant
    rest_corners = corners[keep]
    # The strips are merged on a second thread (GEOS releases the GIL) while the boundary
    # test below runs here. The GEOS calls and their inputs are exactly those of doing it in
    # turn, so the union is the same bit for bit. (Merging the edge footprints in two halves
    # on two threads gave the same set but moved its crossing points by ~1e-12 m, which the
    # topology-preserving simplification in `free_space` turned into a 1e-5 change of the
    # free-space area on a 40 m run: not done.)
    with _Pieces() as pieces:
        strips_u = pieces.submit(lambda: shapely.union_all(shapely.box(*box)))
        # Footprints whose whole boundary lies in covered cells or in other footprints are
        # merged last, and only if the union of the others does not already cover them (a
        # hole of the others inside one of them, or a gap between boundary samples): exact,
        # and GEOS merges a third of the polygons (on a 20 m run 6.4k of the 9.5k near the
        # edges are set aside, 236 of them re-added; only ~1.9k of the 9.5k have an edge on
        # the union)
        inner = _boundary_covered(rest_corners, covered, lo, cell, tuple(g[keep] for g in geom))
        check = pieces.submit(lambda: shapely.polygons(rest_corners[inner]))
        edge_u = shapely.union_all(shapely.polygons(rest_corners[~inner]))
        union = shapely.union(strips_u.result(), edge_u)
        check = check.result()
    if check.size:
        shapely.prepare(union)
        missing = check[~shapely.covers(union, check)]
        if missing.size:  # merged among themselves first: ~3x faster than all at once
            union = shapely.union(union, shapely.union_all(missing))
    return union


_WORKERS = min(2, os.cpu_count() or 1)  # 2: the strips are merged on a second thread


class _Pieces:
    """Runs independent pieces of work on one worker thread while the caller goes on
    (`_WORKERS` >= 2), or at once in the caller's thread; ``submit`` returns a future.

    Why: shapely releases the GIL inside GEOS, so a union overlaps the caller's numpy and
    compiled work on a second core; every piece's result is what running it in turn gives.
    """

    def __enter__(self) -> _Pieces:
        self._pool = ThreadPoolExecutor(max_workers=1) if _WORKERS >= 2 else None
        return self

    def submit(self, task: Callable[[], Any]) -> Future:
        if self._pool is not None:
            return self._pool.submit(task)
        done: Future = Future()
        try:
            done.set_result(task())
        except Exception as exc:  # raised again by result(), as a pool's future does
            done.set_exception(exc)
        return done

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


_HASH_CELL_M = 0.05  # spatial hash of `_boundary_covered` (about a footprint's width)
_SAMPLE_M = 0.002  # spacing of the boundary samples there
_PUSH_M = 1e-7  # samples are pushed this far out of their own footprint


def _boundary_covered(
    corners: np.ndarray, covered: np.ndarray, lo, cell: float, geom: tuple | None = None
) -> np.ndarray:
    """(F,) bool: footprints whose boundary, sampled every `_SAMPLE_M` and pushed just
    outside, lies in covered cells or inside other footprints not already marked.

    A candidate test only: marking is sequential, so two duplicates are never both marked,
    and `union_footprints` checks every marked footprint against the union of the rest.
    ``geom``: the footprints' `_footprint_geometry` when the caller has it. The loop per
    footprint, edge and sample is compiled (`kernels/self_occupancy.pyx`, `boundary_kernel`)
    and releases the GIL, so the strips' merge on `_Pieces`' thread keeps running beside it.
    """
    n = corners.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    ctr, u, v, a, b, rect, box_lo, box_hi = (
        geom if geom is not None else _footprint_geometry(corners)
    )
    hlo = box_lo.min(axis=0)
    i0 = np.floor((box_lo - hlo) / _HASH_CELL_M).astype(np.int64)
    i1 = np.floor((box_hi - hlo) / _HASH_CELL_M).astype(np.int64)
    hnx, hny = int(i1[:, 0].max()) + 1, int(i1[:, 1].max()) + 1
    keys, owners = [], []
    span = i1 - i0
    for di in range(int(span[:, 0].max()) + 1):  # a footprint spans a few hash cells
        for dj in range(int(span[:, 1].max()) + 1):
            sel = np.flatnonzero((span[:, 0] >= di) & (span[:, 1] >= dj))
            keys.append((i0[sel, 0] + di) * hny + i0[sel, 1] + dj)
            owners.append(sel)
    keys_a, owners_a = np.concatenate(keys), np.concatenate(owners)
    order = np.argsort(keys_a, kind="stable")
    keys_a, owners_a = keys_a[order], owners_a[order]
    uniq = np.unique(keys_a)  # sparse: a map spread over kilometres has few occupied cells
    start = np.searchsorted(keys_a, np.append(uniq, uniq[-1] + 1))
    return _kernels.boundary_kernel(
        ctr,
        u,
        v,
        a,
        b,
        rect,
        covered,
        np.asarray(lo, dtype=float),
        float(cell),
        hlo,
        _HASH_CELL_M,
        hnx,
        hny,
        uniq,
        start,
        owners_a,
        _SAMPLE_M,
        _PUSH_M,
    )


def fill_small_holes(geom: BaseGeometry, min_area: float) -> BaseGeometry:
    """Drop interior rings smaller than ``min_area`` from every polygon of ``geom``."""
    parts = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.is_empty or poly.geom_type != "Polygon":
            continue
        holes = [r for r in poly.interiors if shapely.Polygon(r).area >= min_area]
        parts.append(shapely.Polygon(poly.exterior, holes))
    if not parts:
        return shapely.Polygon()
    return parts[0] if len(parts) == 1 else shapely.MultiPolygon(parts)


def free_space(world_corners: np.ndarray, cfg: SelfOccupancyConfig | None = None) -> BaseGeometry:
    """The free space: the union of all footprint polygons (a shapely (Multi)Polygon).

    Footprints of segments that have not moved since their last recorded footprint (anchored
    segments) are skipped: they add nothing but cost union time.
    """
    cfg = cfg or SelfOccupancyConfig()
    world_corners = np.asarray(world_corners, dtype=float)
    if world_corners.ndim != 4 or world_corners.shape[2:] != (4, 2):
        raise ValueError(f"world corners must be (M, n, 4, 2), got {world_corners.shape}")
    if world_corners.shape[0] == 0:
        return shapely.Polygon()
    keep = _moved_mask(world_corners, cfg.dedup_m)
    union = union_footprints(world_corners[keep], band=cfg.skip_band_m)
    if cfg.min_hole_m2 > 0:
        union = fill_small_holes(union, cfg.min_hole_m2)
    if cfg.simplify_m > 0:
        union = shapely.simplify(union, cfg.simplify_m, preserve_topology=True)
    return union
