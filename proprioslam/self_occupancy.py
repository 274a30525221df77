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
from numba import njit
from shapely.geometry.base import BaseGeometry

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
    ticks = t[0] + interval_s * np.arange(int(np.floor((t[-1] - t[0]) / interval_s)) + 1)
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
    """(M, n) bool: keep a footprint unless it sits within ``eps`` of the last kept one."""
    m, n = world_corners.shape[:2]
    if eps <= 0 or m == 0:
        return np.ones((m, n), dtype=bool)
    flat = np.ascontiguousarray(world_corners, dtype=float).reshape(m, n, 8)  # x, y x 4
    return _moved_kernel(flat, float(eps) * float(eps))


@njit(cache=True)
def _moved_kernel(flat: np.ndarray, eps2: float) -> np.ndarray:
    """`_moved_mask`'s loop over observations, compiled (a Python loop was ~25 us each)."""
    m, n = flat.shape[0], flat.shape[1]
    keep = np.ones((m, n), dtype=np.bool_)
    last = flat[0].copy()
    for i in range(1, m):
        for j in range(n):
            far = 0.0  # squared distance of the farthest-moved corner
            for c in range(4):
                dx = flat[i, j, 2 * c] - last[j, 2 * c]
                dy = flat[i, j, 2 * c + 1] - last[j, 2 * c + 1]
                far = max(far, dx * dx + dy * dy)
            moved = far >= eps2
            keep[i, j] = moved
            if moved:
                last[j] = flat[i, j]
    return keep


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


@njit(cache=True)
def _line_interval(cx, cy, ux, uy, vx, vy, half_u, half_v, y):
    """x-range where the horizontal line ``y`` crosses one rectangle (centre ``cx, cy``, unit
    axes ``u``, ``v``, half-extents): ``(xmin, xmax)``, xmin > xmax where it misses.

    On a line, ``|(p - c) . u| <= half_u`` is an interval of x (or all or nothing when u is
    vertical), and so is the v condition: the crossing is their intersection.
    """
    if half_u <= 0.0 or half_v <= 0.0:
        return np.inf, -np.inf
    dy = y - cy
    xmin, xmax = -np.inf, np.inf
    for k in range(2):
        ax_x, ax_y, hh = (ux, uy, half_u) if k == 0 else (vx, vy, half_v)
        level = dy * ax_y
        if abs(ax_x) < 1e-12:  # the axis is vertical: the line is all in or all out
            if abs(level) > hh:
                return np.inf, -np.inf
            continue
        e0, e1 = (-hh - level) / ax_x, (hh - level) / ax_x
        xmin = max(xmin, min(e0, e1))
        xmax = min(xmax, max(e0, e1))
    return xmin + cx, xmax + cx


@njit(cache=True)
def _scan_cells(ctr, u, v, a, b, rect, box_lo, box_hi, lo, cell, nx, ny, band):
    """The two scanline passes of `_interior_cells` (compiled: one loop over footprints and
    their rows of cells, instead of (footprints x rows) temporaries and a dense difference
    array per chunk). Returns ``(covered (ny, nx) bool, redundant (F,) bool, runs (R, 3))``,
    runs being the covered cells as row strips (row, first column, column past the last). ``band``
    shrinks the footprint for the redundancy test only (see `union_footprints`)."""
    n = ctr.shape[0]
    h = 0.5 * cell
    margin = 1e-9
    covered = np.zeros((ny, nx), dtype=np.bool_)
    for f in range(n):
        if not rect[f]:
            continue
        su = h * (abs(u[f, 0]) + abs(u[f, 1]))  # half-extent of a cell along u
        sv = h * (abs(v[f, 0]) + abs(v[f, 1]))
        inner_u, inner_v = a[f] - su - margin, b[f] - sv - margin
        if inner_u <= 0.0 or inner_v <= 0.0:
            continue
        r0 = max(0, int(np.floor((box_lo[f, 1] - lo[1]) / cell)) - 1)
        r1 = min(ny - 1, int(np.floor((box_hi[f, 1] - lo[1]) / cell)) + 1)
        for r in range(r0, r1 + 1):
            y = lo[1] + (r + 0.5) * cell
            xmin, xmax = _line_interval(
                ctr[f, 0], ctr[f, 1], u[f, 0], u[f, 1], v[f, 0], v[f, 1], inner_u, inner_v, y
            )
            if not xmin <= xmax:
                continue
            c0 = max(0.0, np.ceil((xmin + margin - lo[0]) / cell - 0.5))
            c1 = min(nx - 1.0, np.floor((xmax - margin - lo[0]) / cell - 0.5))
            for c in range(int(c0), int(c1) + 1):
                covered[r, c] = True
    prefix = np.zeros((ny, nx + 1), dtype=np.int32)
    n_runs = 0
    for r in range(ny):
        acc = 0
        for c in range(nx):
            acc += covered[r, c]
            prefix[r, c + 1] = acc
            if covered[r, c] and (c == 0 or not covered[r, c - 1]):
                n_runs += 1
    # the covered cells as runs along rows, row-major: (row, first column, column past last)
    runs = np.empty((n_runs, 3), dtype=np.int64)
    k = 0
    for r in range(ny):
        c = 0
        while c < nx:
            if covered[r, c]:
                c0 = c
                while c < nx and covered[r, c]:
                    c += 1
                runs[k, 0], runs[k, 1], runs[k, 2] = r, c0, c
                k += 1
            else:
                c += 1
    redundant = np.zeros(n, dtype=np.bool_)
    for f in range(n):
        if not rect[f] or a[f] <= band or b[f] <= band:  # nothing left inside the band
            continue
        su = h * (abs(u[f, 0]) + abs(u[f, 1]))
        sv = h * (abs(v[f, 0]) + abs(v[f, 1]))
        outer_u, outer_v = a[f] + su + margin - band, b[f] + sv + margin - band
        # every row whose cells the footprint's box (grown by half a cell) can reach
        grow = h + margin - band
        y_lo, y_hi = box_lo[f, 1] - grow, box_hi[f, 1] + grow
        r0 = max(0, int(np.ceil((y_lo - lo[1]) / cell - 0.5)))
        r1 = int(np.floor((y_hi - lo[1]) / cell - 0.5))
        if r1 >= ny:  # reaches past the grid: cannot be proven inside
            continue
        inside = True
        for r in range(r0, r1 + 1):
            y = lo[1] + (r + 0.5) * cell
            xmin, xmax = _line_interval(
                ctr[f, 0], ctr[f, 1], u[f, 0], u[f, 1], v[f, 0], v[f, 1], outer_u, outer_v, y
            )
            xmin = max(xmin, box_lo[f, 0] - grow)
            xmax = min(xmax, box_hi[f, 0] + grow)
            c0 = np.ceil((xmin - margin - lo[0]) / cell - 0.5)
            c1 = np.floor((xmax + margin - lo[0]) / cell - 0.5)
            if not c0 <= c1:
                continue
            c0 = max(c0, 0.0)
            c1 = min(c1, nx - 1.0)
            if c0 > c1:
                continue
            i0, i1 = int(c0), int(c1)
            if prefix[r, i1 + 1] - prefix[r, i0] != i1 - i0 + 1:
                inside = False
                break
        redundant[f] = inside
    return covered, redundant, runs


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
    cells as row runs ``(R, 3)`` (row, first column, column past the last), row-major."""
    ctr, u, v, a, b, rect, box_lo, box_hi = geom
    lo = box_lo.min(axis=0) - 2.0 * cell
    nx, ny = (np.floor((box_hi.max(axis=0) - lo) / cell).astype(np.int64) + 3).tolist()
    covered, redundant, runs = _scan_cells(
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
    numba work on a second core; every piece's result is what running it in turn gives.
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
    ``geom``: the footprints' `_footprint_geometry` when the caller has it.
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
    return _boundary_kernel(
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


@njit(cache=True, nogil=True)
def _boundary_kernel(
    ctr, u, v, a, b, rect, covered, lo, cell, hlo, hcell, hnx, hny, keys, start, items, step, push
):
    """`_boundary_covered`'s loop, compiled: per footprint, per edge, per sample."""
    n = ctr.shape[0]
    ny, nx = covered.shape
    marked = np.zeros(n, dtype=np.bool_)
    # corners at centre + su a u + sv b v, counter-clockwise, and their outward directions
    sgn_u = np.array([1.0, -1.0, -1.0, 1.0])
    sgn_v = np.array([1.0, 1.0, -1.0, -1.0])
    for f in range(n):
        if not rect[f]:
            continue
        inside = True
        for e in range(4):
            e1 = (e + 1) % 4
            x0 = ctr[f, 0] + sgn_u[e] * a[f] * u[f, 0] + sgn_v[e] * b[f] * v[f, 0]
            y0 = ctr[f, 1] + sgn_u[e] * a[f] * u[f, 1] + sgn_v[e] * b[f] * v[f, 1]
            x1 = ctr[f, 0] + sgn_u[e1] * a[f] * u[f, 0] + sgn_v[e1] * b[f] * v[f, 0]
            y1 = ctr[f, 1] + sgn_u[e1] * a[f] * u[f, 1] + sgn_v[e1] * b[f] * v[f, 1]
            # the edge's outward normal is the axis whose sign both its corners share
            if sgn_u[e] == sgn_u[e1]:
                ox, oy = sgn_u[e] * u[f, 0], sgn_u[e] * u[f, 1]
            else:
                ox, oy = sgn_v[e] * v[f, 0], sgn_v[e] * v[f, 1]
            ns = max(2, int(np.ceil(np.hypot(x1 - x0, y1 - y0) / step)) + 1)
            for k in range(ns):
                t = k / (ns - 1)
                qx = x0 + t * (x1 - x0) + push * ox
                qy = y0 + t * (y1 - y0) + push * oy
                if k == 0 or k == ns - 1:  # a corner: push out along the other axis too
                    cx, cy = qx - ctr[f, 0], qy - ctr[f, 1]
                    if sgn_u[e] == sgn_u[e1]:
                        s = 1.0 if cx * v[f, 0] + cy * v[f, 1] > 0 else -1.0
                        qx, qy = qx + push * s * v[f, 0], qy + push * s * v[f, 1]
                    else:
                        s = 1.0 if cx * u[f, 0] + cy * u[f, 1] > 0 else -1.0
                        qx, qy = qx + push * s * u[f, 0], qy + push * s * u[f, 1]
                ci = int(np.floor((qx - lo[0]) / cell))
                ri = int(np.floor((qy - lo[1]) / cell))
                if 0 <= ri < ny and 0 <= ci < nx and covered[ri, ci]:
                    continue
                hi = int(np.floor((qx - hlo[0]) / hcell))
                hj = int(np.floor((qy - hlo[1]) / hcell))
                found = False
                h = hi * hny + hj
                at = np.searchsorted(keys, h)
                if 0 <= hi < hnx and 0 <= hj < hny and at < keys.size and keys[at] == h:
                    for m in range(start[at], start[at + 1]):
                        g = items[m]
                        if g == f or marked[g] or not rect[g]:
                            continue
                        ex, ey = qx - ctr[g, 0], qy - ctr[g, 1]
                        if (
                            abs(ex * u[g, 0] + ey * u[g, 1]) < a[g]
                            and abs(ex * v[g, 0] + ey * v[g, 1]) < b[g]
                        ):
                            found = True
                            break
                if not found:
                    inside = False
                    break
            if not inside:
                break
        marked[f] = inside
    return marked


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
