"""kernels/self_occupancy.pyx held bit for bit to plain-Python transcriptions of the rules that
self_occupancy.py documents (the same operations in the same order, in Python floats, which
are IEEE doubles), on random footprints and edge cases; and the boundary test runs without
the GIL, so the strips' merge on the second thread keeps running beside it."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from proprioslam import self_occupancy as so
from proprioslam.kernels import self_occupancy as kernels
from proprioslam.robot import RobotModel, footprint_corners

ROBOT = RobotModel()
INF = math.inf


def _floor(x: float) -> float:
    """libm's floor as a float (inf stays inf), as the kernel uses it."""
    return float(np.floor(x))


def _ceil(x: float) -> float:
    return float(np.ceil(x))


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _footprints(seed: int, n: int, *, jitter: bool = False, snap: bool = False) -> np.ndarray:
    """Footprints of a body creeping along a wavy 2 m band (heavy overlap); ``jitter`` makes
    a quarter of them non-rectangles, ``snap`` puts the rest's corners on 1 cm lines."""
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0.0, 2.0, n))
    poses = np.column_stack(
        [x, 0.1 * np.sin(3.0 * x) + rng.normal(0, 0.03, n), rng.normal(0, 0.4, n)]
    )
    if snap:
        poses[:, 2] = rng.choice([0.0, np.pi / 2, np.pi], n)  # axis-aligned: vertical axes
    c = footprint_corners(poses, ROBOT.segment_length, ROBOT.segment_width)
    if snap:
        c = np.round(c / 0.01) * 0.01
    if jitter:
        c[: n // 4] += rng.normal(0, 1e-3, (n // 4, 4, 2))
    return np.ascontiguousarray(c)


# --- moved_kernel ------------------------------------------------------------------------


def _moved_reference(flat: np.ndarray, eps2: float) -> np.ndarray:
    m, n = flat.shape[:2]
    keep = np.ones((m, n), dtype=bool)
    last = [list(map(float, flat[0, j])) for j in range(n)]
    for i in range(1, m):
        for j in range(n):
            far = 0.0
            for c in range(4):
                dx = float(flat[i, j, 2 * c]) - last[j][2 * c]
                dy = float(flat[i, j, 2 * c + 1]) - last[j][2 * c + 1]
                far = max(far, dx * dx + dy * dy)
            keep[i, j] = far >= eps2
            if keep[i, j]:
                last[j] = list(map(float, flat[i, j]))
    return keep


@pytest.mark.parametrize("seed", range(4))
def test_moved_kernel_equals_the_plain_rule(seed):
    rng = np.random.default_rng(seed)
    m, n = 40, 6
    steps = rng.choice([0.0, 0.0005, 0.001, 0.02], size=(m, n, 1, 1)) * rng.normal(
        size=(m, n, 4, 2)
    )
    corners = np.cumsum(steps, axis=0)
    corners[rng.integers(0, m), rng.integers(0, n), rng.integers(0, 4), 0] = np.nan  # NaN
    flat = np.ascontiguousarray(corners).reshape(m, n, 8)
    for eps2 in (0.0, 4e-6, 1e-3):
        got = kernels.moved_kernel(flat, eps2)
        assert _same(got, _moved_reference(flat, eps2))
    assert 0.1 < kernels.moved_kernel(flat, 4e-6).mean() < 0.9  # both branches exercised


def test_moved_kernel_edge_shapes():
    assert _same(kernels.moved_kernel(np.zeros((0, 3, 8)), 1.0), np.ones((0, 3), dtype=bool))
    assert _same(kernels.moved_kernel(np.zeros((1, 2, 8)), 1.0), np.ones((1, 2), dtype=bool))
    same_place = np.zeros((3, 1, 8))  # a footprint that never moves is kept once
    assert kernels.moved_kernel(same_place, 1e-6)[:, 0].tolist() == [True, False, False]


# --- line_interval -----------------------------------------------------------------------


def _line_interval_reference(cx, cy, ux, uy, vx, vy, half_u, half_v, y):
    if half_u <= 0.0 or half_v <= 0.0:
        return INF, -INF
    dy = y - cy
    xmin, xmax = -INF, INF
    for ax_x, ax_y, hh in ((ux, uy, half_u), (vx, vy, half_v)):
        level = dy * ax_y
        if abs(ax_x) < 1e-12:
            if abs(level) > hh:
                return INF, -INF
            continue
        e0, e1 = (-hh - level) / ax_x, (hh - level) / ax_x
        xmin = max(xmin, min(e0, e1))
        xmax = min(xmax, max(e0, e1))
    return xmin + cx, xmax + cx


def test_line_interval_equals_the_plain_rule():
    rng = np.random.default_rng(5)
    for k in range(3000):
        ang = rng.uniform(-np.pi, np.pi) if k % 5 else rng.choice([0.0, np.pi / 2, np.pi])
        ux, uy = math.cos(ang), math.sin(ang)
        if k % 11 == 0:
            ux = float(rng.choice([0.0, -0.0, 1e-13, 1e-12]))
        half_u = float(rng.choice([rng.uniform(0, 0.1), 0.0, -1.0, np.nan]))
        args = (
            rng.normal(),
            rng.normal(),
            ux,
            uy,
            -uy,
            ux,
            half_u,
            rng.uniform(0, 0.05),
            rng.normal(),
        )
        got = kernels.line_interval(*args)
        want = _line_interval_reference(*args)
        assert np.array(got).tobytes() == np.array(want).tobytes(), args
    # a unit square around the origin, rotated 45 degrees: the line y = 0 crosses |x| <= sqrt 2
    s = math.sqrt(0.5)
    lo, hi = kernels.line_interval(0.0, 0.0, s, s, -s, s, 1.0, 1.0, 0.0)
    assert lo == pytest.approx(-math.sqrt(2)) and hi == pytest.approx(math.sqrt(2))


# --- scan_cells --------------------------------------------------------------------------


def _scan_reference(ctr, u, v, a, b, rect, box_lo, box_hi, lo, cell, nx, ny, band):
    """The two scanline passes, transcribed to Python (one footprint, one row at a time)."""
    n = ctr.shape[0]
    h = 0.5 * cell
    margin = 1e-9
    covered = np.zeros((ny, nx), dtype=bool)
    for f in range(n):
        if not rect[f]:
            continue
        su = h * (abs(u[f, 0]) + abs(u[f, 1]))
        sv = h * (abs(v[f, 0]) + abs(v[f, 1]))
        inner_u, inner_v = a[f] - su - margin, b[f] - sv - margin
        if inner_u <= 0.0 or inner_v <= 0.0:
            continue
        r0 = max(0, math.floor((box_lo[f, 1] - lo[1]) / cell) - 1)
        r1 = min(ny - 1, math.floor((box_hi[f, 1] - lo[1]) / cell) + 1)
        for r in range(r0, r1 + 1):
            y = lo[1] + (r + 0.5) * cell
            xmin, xmax = _line_interval_reference(
                ctr[f, 0], ctr[f, 1], u[f, 0], u[f, 1], v[f, 0], v[f, 1], inner_u, inner_v, y
            )
            if not xmin <= xmax:
                continue
            c0 = max(0.0, _ceil((xmin + margin - lo[0]) / cell - 0.5))
            c1 = min(nx - 1.0, _floor((xmax - margin - lo[0]) / cell - 0.5))
            covered[r, int(c0) : int(c1) + 1] = True
    prefix = np.zeros((ny, nx + 1), dtype=np.int64)
    prefix[:, 1:] = np.cumsum(covered, axis=1)
    # runs: where a row of covered cells starts and stops, row-major
    padded = np.zeros((ny, nx + 2), dtype=np.int8)
    padded[:, 1:-1] = covered
    d = np.diff(padded, axis=1)
    rs, cs = np.nonzero(d == 1)
    re, ce = np.nonzero(d == -1)
    assert np.array_equal(rs, re)
    runs = np.column_stack([rs, cs, ce]).astype(np.int64).reshape(-1, 3)
    redundant = np.zeros(n, dtype=bool)
    for f in range(n):
        if not rect[f] or a[f] <= band or b[f] <= band:
            continue
        su = h * (abs(u[f, 0]) + abs(u[f, 1]))
        sv = h * (abs(v[f, 0]) + abs(v[f, 1]))
        outer_u, outer_v = a[f] + su + margin - band, b[f] + sv + margin - band
        grow = h + margin - band
        y_lo, y_hi = box_lo[f, 1] - grow, box_hi[f, 1] + grow
        r0 = max(0, math.ceil((y_lo - lo[1]) / cell - 0.5))
        r1 = math.floor((y_hi - lo[1]) / cell - 0.5)
        if r1 >= ny:
            continue
        inside = True
        for r in range(r0, r1 + 1):
            y = lo[1] + (r + 0.5) * cell
            xmin, xmax = _line_interval_reference(
                ctr[f, 0], ctr[f, 1], u[f, 0], u[f, 1], v[f, 0], v[f, 1], outer_u, outer_v, y
            )
            xmin = max(xmin, box_lo[f, 0] - grow)
            xmax = min(xmax, box_hi[f, 0] + grow)
            c0 = _ceil((xmin - margin - lo[0]) / cell - 0.5)
            c1 = _floor((xmax + margin - lo[0]) / cell - 0.5)
            if not c0 <= c1:
                continue
            c0, c1 = max(c0, 0.0), min(c1, nx - 1.0)
            if c0 > c1:
                continue
            i0, i1 = int(c0), int(c1)
            if prefix[r, i1 + 1] - prefix[r, i0] != i1 - i0 + 1:
                inside = False
                break
        redundant[f] = inside
    return covered, redundant, runs


def _scan_args(corners: np.ndarray, cell: float, band: float) -> tuple:
    ctr, u, v, a, b, rect, box_lo, box_hi = so._footprint_geometry(corners)
    lo = box_lo.min(axis=0) - 2.0 * cell
    nx, ny = (np.floor((box_hi.max(axis=0) - lo) / cell).astype(np.int64) + 3).tolist()
    return (ctr, u, v, a, b, rect, box_lo, box_hi, lo, cell, int(nx), int(ny), band)


@pytest.mark.parametrize(
    ("seed", "n", "cell", "band", "jitter", "snap"),
    [
        (0, 60, 0.01, 0.0, False, False),
        (1, 60, 0.013, 0.002, True, False),
        (2, 40, 0.01, 0.0, False, True),  # corners on cell lines, vertical axes
        (3, 1, 0.01, 0.0, False, False),
        (4, 80, 0.02, 0.005, False, False),
    ],
)
def test_scan_cells_equals_the_plain_passes(seed, n, cell, band, jitter, snap):
    args = _scan_args(_footprints(seed, n, jitter=jitter, snap=snap), cell, band)
    got = kernels.scan_cells(*args)
    want = _scan_reference(*args)
    for g, w in zip(got, want, strict=True):
        assert _same(g, w)
    assert got[0].any()


def test_scan_cells_covers_the_cells_inside_a_footprint():
    # the documented rule: a cell is covered when its centre lies in the rectangle shrunk by
    # the cell's half-extents along the rectangle's axes (cells far from that edge only)
    corners = _footprints(7, 30)
    cell = 0.01
    args = _scan_args(corners, cell, 0.0)
    covered = kernels.scan_cells(*args)[0]
    ctr, u, v, a, b, rect, _, _, lo = args[:9]
    ny, nx = covered.shape
    cy, cx = np.meshgrid(
        lo[1] + (np.arange(ny) + 0.5) * cell, lo[0] + (np.arange(nx) + 0.5) * cell, indexing="ij"
    )
    depth = np.full(covered.shape, -np.inf)  # how far inside the deepest shrunk rectangle
    for f in range(ctr.shape[0]):
        su = 0.5 * cell * (abs(u[f, 0]) + abs(u[f, 1]))
        sv = 0.5 * cell * (abs(v[f, 0]) + abs(v[f, 1]))
        du = (a[f] - su) - np.abs((cx - ctr[f, 0]) * u[f, 0] + (cy - ctr[f, 1]) * u[f, 1])
        dv = (b[f] - sv) - np.abs((cx - ctr[f, 0]) * v[f, 0] + (cy - ctr[f, 1]) * v[f, 1])
        depth = np.maximum(depth, np.minimum(du, dv))
    clear = np.abs(depth) > 1e-6
    assert np.array_equal(covered[clear], depth[clear] > 0)
    assert covered.sum() > 100


def test_scan_cells_empty_and_zero_cell():
    e2, e1 = np.zeros((0, 2)), np.zeros(0)
    covered, redundant, runs = kernels.scan_cells(
        e2, e2, e2, e1, e1, np.zeros(0, bool), e2, e2, np.zeros(2), 0.01, 5, 4, 0.0
    )
    assert _same(covered, np.zeros((4, 5), bool)) and redundant.shape == (0,)
    assert runs.shape == (0, 3) and runs.dtype == np.int64
    args = list(_scan_args(_footprints(0, 20), 0.01, 0.0))
    args[9] = 0.0
    with pytest.raises(ZeroDivisionError):
        kernels.scan_cells(*args)
    args[5] = np.zeros_like(args[5])  # no rectangle: nothing is divided, as numba did
    assert not kernels.scan_cells(*args)[0].any()


# --- boundary_kernel ---------------------------------------------------------------------

SGN_U = (1.0, -1.0, -1.0, 1.0)
SGN_V = (1.0, 1.0, -1.0, -1.0)


def _boundary_reference(
    ctr, u, v, a, b, rect, covered, lo, cell, hlo, hcell, hnx, hny, keys, start, items, step, push
):
    n = ctr.shape[0]
    ny, nx = covered.shape
    marked = np.zeros(n, dtype=bool)
    for f in range(n):
        if not rect[f]:
            continue
        inside = True
        for e in range(4):
            e1 = (e + 1) % 4
            x0 = ctr[f, 0] + SGN_U[e] * a[f] * u[f, 0] + SGN_V[e] * b[f] * v[f, 0]
            y0 = ctr[f, 1] + SGN_U[e] * a[f] * u[f, 1] + SGN_V[e] * b[f] * v[f, 1]
            x1 = ctr[f, 0] + SGN_U[e1] * a[f] * u[f, 0] + SGN_V[e1] * b[f] * v[f, 0]
            y1 = ctr[f, 1] + SGN_U[e1] * a[f] * u[f, 1] + SGN_V[e1] * b[f] * v[f, 1]
            if SGN_U[e] == SGN_U[e1]:
                ox, oy = SGN_U[e] * u[f, 0], SGN_U[e] * u[f, 1]
            else:
                ox, oy = SGN_V[e] * v[f, 0], SGN_V[e] * v[f, 1]
            ns = max(2, int(_ceil(float(np.hypot(x1 - x0, y1 - y0)) / step)) + 1)  # libm hypot
            for k in range(ns):
                t = k / (ns - 1)
                qx = x0 + t * (x1 - x0) + push * ox
                qy = y0 + t * (y1 - y0) + push * oy
                if k == 0 or k == ns - 1:
                    cx, cy = qx - ctr[f, 0], qy - ctr[f, 1]
                    w = v[f] if SGN_U[e] == SGN_U[e1] else u[f]
                    s = 1.0 if cx * w[0] + cy * w[1] > 0 else -1.0
                    qx, qy = qx + push * s * w[0], qy + push * s * w[1]
                ci, ri = math.floor((qx - lo[0]) / cell), math.floor((qy - lo[1]) / cell)
                if 0 <= ri < ny and 0 <= ci < nx and covered[ri, ci]:
                    continue
                hi, hj = math.floor((qx - hlo[0]) / hcell), math.floor((qy - hlo[1]) / hcell)
                found = False
                h = hi * hny + hj
                at = int(np.searchsorted(keys, h))
                if 0 <= hi < hnx and 0 <= hj < hny and at < keys.size and keys[at] == h:
                    for g in items[start[at] : start[at + 1]]:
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


def _boundary_args(corners: np.ndarray, cell: float) -> tuple:
    """The arguments `_boundary_covered` hands the kernel (its spatial hash), captured."""
    args = _scan_args(corners, cell, 0.0)
    covered = kernels.scan_cells(*args)[0]
    seen = []

    class Capture:
        @staticmethod
        def boundary_kernel(*a):
            seen.append(a)
            return kernels.boundary_kernel(*a)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(so, "_kernels", Capture)
        so._boundary_covered(corners, covered, args[8], cell)
    return seen[0]


@pytest.mark.parametrize(
    ("seed", "n", "cell", "jitter"),
    [(0, 50, 0.01, False), (1, 150, 0.02, True), (2, 2, 0.01, False)],
)
def test_boundary_kernel_equals_the_plain_loop(seed, n, cell, jitter):
    corners = _footprints(seed, n, jitter=jitter)
    corners = np.concatenate([corners, corners[:3]])  # duplicates: only one of each marked
    args = _boundary_args(corners, cell)
    got = kernels.boundary_kernel(*args)
    assert _same(got, _boundary_reference(*args))
    if n > 2:
        assert got.any() and not got.all()
        assert not (got[:3] & got[-3:]).any()


def test_boundary_kernel_zero_divisors_raise():
    args = list(_boundary_args(_footprints(3, 20), 0.01))
    for i in (8, 10, 16):  # cell, hash cell, sample step
        bad = list(args)
        bad[i] = 0.0
        with pytest.raises(ZeroDivisionError):
            kernels.boundary_kernel(*bad)


def test_boundary_kernel_releases_the_gil():
    # while the kernel runs on a thread, this thread keeps running Python: with the GIL held
    # it would be stopped for the kernel's whole run (C code never hands the GIL over)
    corners = _footprints(4, 6000)
    args = list(_boundary_args(corners, 0.01))
    args[6] = np.zeros_like(args[6])  # nothing covered: every sample searches the hash
    t0 = time.perf_counter()
    kernels.boundary_kernel(*args)
    alone = time.perf_counter() - t0
    worker = threading.Thread(target=kernels.boundary_kernel, args=args)
    gaps, last = [], time.perf_counter()
    worker.start()
    while worker.is_alive():
        now = time.perf_counter()
        gaps.append(now - last)
        last = now
    worker.join()
    assert alone > 0.02
    assert len(gaps) > 10 and max(gaps) < 0.5 * alone
