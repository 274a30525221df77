# cython: language_level=3
"""Compiled loops of proprioslam/self_occupancy.py: the footprint dedup (`moved_kernel`), the
scanline raster of cells inside footprints (`scan_cells`, with `line_interval`) and the
boundary test (`boundary_kernel`, which runs without the GIL so that the strips' GEOS merge on
the second thread keeps its core).

The arithmetic is the one self_occupancy.py documents, in the same order; ``max``/``min`` are
Python's (`_pymax`, `_pymin`: the first argument unless the second is greater / smaller, so a
NaN second argument is ignored), floor/ceil/hypot are libm's, and float -> int conversions
truncate as C does (numba's too). Division by zero raises ZeroDivisionError where numba's
would: Cython's per-division check in `boundary_kernel` (raised from its GIL-free loop);
in `scan_cells`, whose every divisor is ``cell``, one check before each pass's first
division; none in `_line_interval`, whose divisor is never zero (|axis| >= 1e-12, or NaN).
tests/test_kernels_self_occupancy.py holds every kernel to a plain-Python transcription.
"""

cimport cython
from libc.math cimport INFINITY, ceil as _libm_ceil, fabs, floor as _libm_floor, hypot
from libc.stdint cimport int32_t, int64_t

import numpy as np


cdef inline double _pymax(double a, double b) noexcept nogil:
    """Python's ``max(a, b)``: b only if b > a."""
    return b if b > a else a


cdef inline double _pymin(double a, double b) noexcept nogil:
    """Python's ``min(a, b)``: b only if b < a."""
    return b if b < a else a


# libm's floor and ceil called, not inlined: GCC inlines them for x86-64's baseline (no
# rounding instruction) as a long dependent sequence; glibc's own pick SSE4.1's at load time
cdef double (*floor)(double) noexcept nogil
cdef double (*ceil)(double) noexcept nogil
floor = _libm_floor
ceil = _libm_ceil

cdef inline Py_ssize_t _imax(Py_ssize_t a, Py_ssize_t b) noexcept nogil:
    return b if b > a else a


cdef inline Py_ssize_t _imin(Py_ssize_t a, Py_ssize_t b) noexcept nogil:
    return b if b < a else a


def moved_kernel(const double[:, :, ::1] flat, double eps2):
    """(M, n) bool: keep footprint (i, j) unless every corner moved less than sqrt(eps2) since
    the last kept footprint of segment j (``flat`` is (M, n, 8): x, y of the 4 corners)."""
    cdef Py_ssize_t m = flat.shape[0], n = flat.shape[1]
    keep_arr = np.ones((m, n), dtype=np.bool_)
    if m == 0:
        return keep_arr
    cdef unsigned char[:, ::1] keep = keep_arr.view(np.uint8)
    cdef double[:, ::1] last = np.empty((n, 8))
    cdef Py_ssize_t i, j, c
    cdef double far, dx, dy
    cdef bint moved
    for j in range(n):
        for c in range(8):
            last[j, c] = flat[0, j, c]
    for i in range(1, m):
        for j in range(n):
            far = 0.0  # squared distance of the farthest-moved corner
            for c in range(4):
                dx = flat[i, j, 2 * c] - last[j, 2 * c]
                dy = flat[i, j, 2 * c + 1] - last[j, 2 * c + 1]
                far = _pymax(far, dx * dx + dy * dy)
            moved = far >= eps2
            keep[i, j] = moved
            if moved:
                for c in range(8):
                    last[j, c] = flat[i, j, c]
    return keep_arr


@cython.cdivision(True)  # the divisor ax_x is never 0 here: |ax_x| < 1e-12 is skipped
cdef inline void _line_interval(
    double cx, double cy, double ux, double uy, double vx, double vy,
    double half_u, double half_v, double y, double *out_min, double *out_max,
) noexcept nogil:
    """x-range where the horizontal line ``y`` crosses one rectangle (centre, unit axes u, v,
    half-extents): ``(xmin, xmax)``, xmin > xmax where it misses (self_occupancy.py)."""
    cdef double dy, xmin, xmax, ax_x, ax_y, hh, level, e0, e1
    cdef int k
    if half_u <= 0.0 or half_v <= 0.0:
        out_min[0] = INFINITY
        out_max[0] = -INFINITY
        return
    dy = y - cy
    xmin = -INFINITY
    xmax = INFINITY
    for k in range(2):
        if k == 0:
            ax_x, ax_y, hh = ux, uy, half_u
        else:
            ax_x, ax_y, hh = vx, vy, half_v
        level = dy * ax_y
        if fabs(ax_x) < 1e-12:  # the axis is vertical: the line is all in or all out
            if fabs(level) > hh:
                out_min[0] = INFINITY
                out_max[0] = -INFINITY
                return
            continue
        e0 = (-hh - level) / ax_x
        e1 = (hh - level) / ax_x
        xmin = _pymax(xmin, _pymin(e0, e1))
        xmax = _pymin(xmax, _pymax(e0, e1))
    out_min[0] = xmin + cx
    out_max[0] = xmax + cx


def line_interval(double cx, double cy, double ux, double uy, double vx, double vy,
                  double half_u, double half_v, double y):
    """`_line_interval` from Python (tests): ``(xmin, xmax)``."""
    cdef double xmin, xmax
    _line_interval(cx, cy, ux, uy, vx, vy, half_u, half_v, y, &xmin, &xmax)
    return xmin, xmax


@cython.cdivision(True)  # every divisor is ``cell``, checked where numba would divide first
def scan_cells(
    const double[:, ::1] ctr,
    const double[:, ::1] u,
    const double[:, ::1] v,
    const double[::1] a,
    const double[::1] b,
    rect_arr,
    const double[:, ::1] box_lo,
    const double[:, ::1] box_hi,
    const double[::1] lo,
    double cell,
    Py_ssize_t nx,
    Py_ssize_t ny,
    double band,
):
    """The two scanline passes of `_interior_cells`: ``(covered (ny, nx) bool, redundant (F,)
    bool, runs (R, 3) int64)``, runs being the covered cells as row strips (row, first column,
    column past the last), row-major; ``band`` shrinks footprints for the redundancy test."""
    cdef Py_ssize_t n = ctr.shape[0]
    cdef const unsigned char[::1] rect = np.ascontiguousarray(rect_arr, dtype=np.bool_).view(
        np.uint8
    )
    cdef double h = 0.5 * cell
    cdef double margin = 1e-9
    covered_arr = np.zeros((ny, nx), dtype=np.bool_)
    cdef unsigned char[:, ::1] covered = covered_arr.view(np.uint8)
    cdef Py_ssize_t f, r, r0, r1, c, i0, i1, k, n_runs, cstart
    cdef int64_t acc
    cdef double su, sv, inner_u, inner_v, outer_u, outer_v, y, xmin, xmax, c0, c1
    cdef double grow, y_lo, y_hi
    cdef bint inside
    for f in range(n):
        if not rect[f]:
            continue
        su = h * (fabs(u[f, 0]) + fabs(u[f, 1]))  # half-extent of a cell along u
        sv = h * (fabs(v[f, 0]) + fabs(v[f, 1]))
        inner_u = a[f] - su - margin
        inner_v = b[f] - sv - margin
        if inner_u <= 0.0 or inner_v <= 0.0:
            continue
        if cell == 0.0:  # the first division by ``cell`` of this pass
            raise ZeroDivisionError("float division by zero")
        r0 = _imax(0, <Py_ssize_t>floor((box_lo[f, 1] - lo[1]) / cell) - 1)
        r1 = _imin(ny - 1, <Py_ssize_t>floor((box_hi[f, 1] - lo[1]) / cell) + 1)
        for r in range(r0, r1 + 1):
            y = lo[1] + (r + 0.5) * cell
            _line_interval(
                ctr[f, 0], ctr[f, 1], u[f, 0], u[f, 1], v[f, 0], v[f, 1], inner_u, inner_v, y,
                &xmin, &xmax,
            )
            if not xmin <= xmax:
                continue
            c0 = _pymax(0.0, ceil((xmin + margin - lo[0]) / cell - 0.5))
            c1 = _pymin(nx - 1.0, floor((xmax - margin - lo[0]) / cell - 0.5))
            for c in range(<Py_ssize_t>c0, <Py_ssize_t>c1 + 1):
                covered[r, c] = 1
    prefix_arr = np.zeros((ny, nx + 1), dtype=np.int32)
    cdef int32_t[:, ::1] prefix = prefix_arr
    n_runs = 0
    for r in range(ny):
        acc = 0
        for c in range(nx):
            acc += covered[r, c]
            prefix[r, c + 1] = <int32_t>acc
            if covered[r, c] and (c == 0 or not covered[r, c - 1]):
                n_runs += 1
    # the covered cells as runs along rows, row-major: (row, first column, column past last)
    runs_arr = np.empty((n_runs, 3), dtype=np.int64)
    cdef int64_t[:, ::1] runs = runs_arr
    k = 0
    for r in range(ny):
        c = 0
        while c < nx:
            if covered[r, c]:
                cstart = c
                while c < nx and covered[r, c]:
                    c += 1
                runs[k, 0] = r
                runs[k, 1] = cstart
                runs[k, 2] = c
                k += 1
            else:
                c += 1
    redundant_arr = np.zeros(n, dtype=np.bool_)
    cdef unsigned char[::1] redundant = redundant_arr.view(np.uint8)
    for f in range(n):
        if not rect[f] or a[f] <= band or b[f] <= band:  # nothing left inside the band
            continue
        su = h * (fabs(u[f, 0]) + fabs(u[f, 1]))
        sv = h * (fabs(v[f, 0]) + fabs(v[f, 1]))
        outer_u = a[f] + su + margin - band
        outer_v = b[f] + sv + margin - band
        # every row whose cells the footprint's box (grown by half a cell) can reach
        grow = h + margin - band
        y_lo = box_lo[f, 1] - grow
        y_hi = box_hi[f, 1] + grow
        if cell == 0.0:  # the first division by ``cell`` of this pass
            raise ZeroDivisionError("float division by zero")
        r0 = _imax(0, <Py_ssize_t>ceil((y_lo - lo[1]) / cell - 0.5))
        r1 = <Py_ssize_t>floor((y_hi - lo[1]) / cell - 0.5)
        if r1 >= ny:  # reaches past the grid: cannot be proven inside
            continue
        inside = True
        for r in range(r0, r1 + 1):
            y = lo[1] + (r + 0.5) * cell
            _line_interval(
                ctr[f, 0], ctr[f, 1], u[f, 0], u[f, 1], v[f, 0], v[f, 1], outer_u, outer_v, y,
                &xmin, &xmax,
            )
            xmin = _pymax(xmin, box_lo[f, 0] - grow)
            xmax = _pymin(xmax, box_hi[f, 0] + grow)
            c0 = ceil((xmin - margin - lo[0]) / cell - 0.5)
            c1 = floor((xmax + margin - lo[0]) / cell - 0.5)
            if not c0 <= c1:
                continue
            c0 = _pymax(c0, 0.0)
            c1 = _pymin(c1, nx - 1.0)
            if c0 > c1:
                continue
            i0 = <Py_ssize_t>c0
            i1 = <Py_ssize_t>c1
            if prefix[r, i1 + 1] - prefix[r, i0] != i1 - i0 + 1:
                inside = False
                break
        redundant[f] = inside
    return covered_arr, redundant_arr, runs_arr


cdef inline Py_ssize_t _searchsorted_left(const int64_t[::1] keys, int64_t key) noexcept nogil:
    """``np.searchsorted(keys, key)`` (side left), the binary search numba and numpy use."""
    cdef Py_ssize_t lo = 0, hi = keys.shape[0], mid
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


cdef int _boundary_loop(
    const double[:, ::1] ctr,
    const double[:, ::1] u,
    const double[:, ::1] v,
    const double[::1] a,
    const double[::1] b,
    const unsigned char[::1] rect,
    const unsigned char[:, ::1] covered,
    const double[::1] lo,
    double cell,
    const double[::1] hlo,
    double hcell,
    int64_t hnx,
    int64_t hny,
    const int64_t[::1] keys,
    const int64_t[::1] start,
    const int64_t[::1] items,
    double step,
    double push,
    unsigned char[::1] marked,
) except -1 nogil:
    """`boundary_kernel`'s loop, without the GIL: per footprint, per edge, per sample."""
    cdef Py_ssize_t n = ctr.shape[0], ny = covered.shape[0], nx = covered.shape[1]
    cdef Py_ssize_t n_keys = keys.shape[0]
    # corners at centre + su a u + sv b v, counter-clockwise, and their outward directions
    cdef double sgn_u[4]
    cdef double sgn_v[4]
    sgn_u[0], sgn_u[1], sgn_u[2], sgn_u[3] = 1.0, -1.0, -1.0, 1.0
    sgn_v[0], sgn_v[1], sgn_v[2], sgn_v[3] = 1.0, 1.0, -1.0, -1.0
    cdef Py_ssize_t f, e, e1, k, ns, ci, ri, at, mm
    cdef int64_t hi, hj, hkey, g
    cdef double x0, y0, x1, y1, ox, oy, t, qx, qy, cx, cy, s, ex, ey
    cdef bint inside, found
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
                ox = sgn_u[e] * u[f, 0]
                oy = sgn_u[e] * u[f, 1]
            else:
                ox = sgn_v[e] * v[f, 0]
                oy = sgn_v[e] * v[f, 1]
            ns = _imax(2, <Py_ssize_t>ceil(hypot(x1 - x0, y1 - y0) / step) + 1)
            for k in range(ns):
                t = <double>k / <double>(ns - 1)
                qx = x0 + t * (x1 - x0) + push * ox
                qy = y0 + t * (y1 - y0) + push * oy
                if k == 0 or k == ns - 1:  # a corner: push out along the other axis too
                    cx = qx - ctr[f, 0]
                    cy = qy - ctr[f, 1]
                    if sgn_u[e] == sgn_u[e1]:
                        s = 1.0 if cx * v[f, 0] + cy * v[f, 1] > 0 else -1.0
                        qx, qy = qx + push * s * v[f, 0], qy + push * s * v[f, 1]
                    else:
                        s = 1.0 if cx * u[f, 0] + cy * u[f, 1] > 0 else -1.0
                        qx, qy = qx + push * s * u[f, 0], qy + push * s * u[f, 1]
                ci = <Py_ssize_t>floor((qx - lo[0]) / cell)
                ri = <Py_ssize_t>floor((qy - lo[1]) / cell)
                if 0 <= ri < ny and 0 <= ci < nx and covered[ri, ci]:
                    continue
                hi = <int64_t>floor((qx - hlo[0]) / hcell)
                hj = <int64_t>floor((qy - hlo[1]) / hcell)
                found = False
                hkey = hi * hny + hj
                at = _searchsorted_left(keys, hkey)
                if 0 <= hi < hnx and 0 <= hj < hny and at < n_keys and keys[at] == hkey:
                    for mm in range(start[at], start[at + 1]):
                        g = items[mm]
                        if g == f or marked[g] or not rect[g]:
                            continue
                        ex = qx - ctr[g, 0]
                        ey = qy - ctr[g, 1]
                        if (
                            fabs(ex * u[g, 0] + ey * u[g, 1]) < a[g]
                            and fabs(ex * v[g, 0] + ey * v[g, 1]) < b[g]
                        ):
                            found = True
                            break
                if not found:
                    inside = False
                    break
            if not inside:
                break
        marked[f] = inside
    return 0


def boundary_kernel(
    const double[:, ::1] ctr,
    const double[:, ::1] u,
    const double[:, ::1] v,
    const double[::1] a,
    const double[::1] b,
    rect_arr,
    covered_arr,
    const double[::1] lo,
    double cell,
    const double[::1] hlo,
    double hcell,
    int64_t hnx,
    int64_t hny,
    const int64_t[::1] keys,
    const int64_t[::1] start,
    const int64_t[::1] items,
    double step,
    double push,
):
    """(F,) bool: footprints whose boundary samples (every ``step``, pushed ``push`` outside)
    lie in covered cells or inside other unmarked footprints (`_boundary_covered`). Runs
    without the GIL."""
    cdef const unsigned char[::1] rect = np.ascontiguousarray(rect_arr, dtype=np.bool_).view(
        np.uint8
    )
    cdef const unsigned char[:, ::1] covered = np.ascontiguousarray(
        covered_arr, dtype=np.bool_
    ).view(np.uint8)
    marked_arr = np.zeros(ctr.shape[0], dtype=np.bool_)
    cdef unsigned char[::1] marked = marked_arr.view(np.uint8)
    with nogil:
        _boundary_loop(
            ctr, u, v, a, b, rect, covered, lo, cell, hlo, hcell, hnx, hny, keys, start, items,
            step, push, marked,
        )
    return marked_arr
