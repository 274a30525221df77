# cython: language_level=3
"""Compiled loops of proprioslam/evaluation/nearest.py: the ring search of
`NearestPoints.query` (`query`) and the bucket scan of `index_range_within` (`index_range`).

Points are bucketed on a uniform grid (bucket ``bx * ny + by`` holds
``order[start[k]:start[k + 1]]``); the arithmetic is nearest.py's, in the same order, with
libm's floor and sqrt and C's truncating float -> int conversion. Float division keeps
Python's zero check.
"""

from libc.math cimport INFINITY, floor, sqrt
from libc.stdint cimport int64_t

import numpy as np


cdef inline Py_ssize_t _bucket_of(double x, double lo, double bucket, Py_ssize_t n) except? -1:
    """Bucket index of coordinate ``x`` (may lie outside 0..n-1 for queries)."""
    return <Py_ssize_t>floor((x - lo) / bucket) if n > 0 else 0


def bucket_of(double x, double lo, double bucket, Py_ssize_t n):
    """`_bucket_of` from Python (tests)."""
    return _bucket_of(x, lo, bucket, n)


cdef inline Py_ssize_t _imax(Py_ssize_t a, Py_ssize_t b) noexcept:
    return b if b > a else a


cdef inline Py_ssize_t _imin(Py_ssize_t a, Py_ssize_t b) noexcept:
    return b if b < a else a


cdef inline Py_ssize_t _iabs(Py_ssize_t a) noexcept:
    return -a if a < 0 else a


def query(
    const double[:, ::1] q,
    double max_distance,
    const double[:, ::1] pts,
    const int64_t[::1] order,
    const int64_t[::1] start,
    const double[::1] lo,
    double bucket,
    Py_ssize_t nx,
    Py_ssize_t ny,
):
    """Distance to and index of the nearest point of every query (inf and N beyond
    ``max_distance``); rings of buckets around the query's until no farther ring can hold a
    nearer point."""
    cdef Py_ssize_t m = q.shape[0], n_pts = pts.shape[0]
    dist_arr = np.empty(m)
    index_arr = np.empty(m, dtype=np.int64)
    cdef double[::1] dist = dist_arr
    cdef int64_t[::1] index = index_arr
    cdef Py_ssize_t i, cx, cy, r0, r_max, r, bx, by, step, k, s
    cdef int64_t j, best_j
    cdef double qx, qy, best, dx, dy, d2, d
    cdef bint edge_x
    for i in range(m):
        qx = q[i, 0]
        qy = q[i, 1]
        cx = _bucket_of(qx, lo[0], bucket, nx)
        cy = _bucket_of(qy, lo[1], bucket, ny)
        # rings that can hold buckets of the grid: from the grid's nearest to its farthest
        r0 = _imax(_imax(_imax(_imax(0, -cx), cx - (nx - 1)), -cy), cy - (ny - 1))
        r_max = _imax(
            _imax(_imax(_iabs(cx), _iabs(cx - (nx - 1))), _iabs(cy)), _iabs(cy - (ny - 1))
        )
        if max_distance < INFINITY:  # buckets beyond ring r lie at least r buckets away
            r_max = _imin(r_max, <Py_ssize_t>(max_distance / bucket) + 1)
        best = INFINITY
        best_j = -1
        for r in range(r0, r_max + 1):
            for bx in range(_imax(cx - r, 0), _imin(cx + r, nx - 1) + 1):
                edge_x = bx == cx - r or bx == cx + r
                step = 1 if edge_x else 2 * r  # inside columns: only the ring's two rows
                by = cy - r
                while by <= cy + r:
                    if 0 <= by < ny:
                        k = bx * ny + by
                        for s in range(start[k], start[k + 1]):
                            j = order[s]
                            dx = pts[j, 0] - qx
                            dy = pts[j, 1] - qy
                            d2 = dx * dx + dy * dy
                            if d2 < best or (d2 == best and j < best_j):
                                best = d2
                                best_j = j
                    by += step if step > 0 else 1
            # every point in a farther ring is at least r buckets away
            if best_j >= 0 and sqrt(best) <= r * bucket:
                break
        d = sqrt(best)
        if best_j < 0 or d > max_distance:
            dist[i] = INFINITY
            index[i] = n_pts
        else:
            dist[i] = d
            index[i] = best_j
    return dist_arr, index_arr


def index_range(
    const double[:, ::1] q,
    const double[::1] radius,
    const double[:, ::1] pts,
    const int64_t[::1] order,
    const int64_t[::1] start,
    const double[::1] lo,
    double bucket,
    Py_ssize_t nx,
    Py_ssize_t ny,
):
    """Smallest and largest index of the points within ``radius[i]`` of each query (-1, -1
    where there is none), scanning the buckets the query's box overlaps."""
    cdef Py_ssize_t m = q.shape[0]
    lo_arr = np.full(m, -1, dtype=np.int64)
    hi_arr = np.full(m, -1, dtype=np.int64)
    cdef int64_t[::1] lo_idx = lo_arr
    cdef int64_t[::1] hi_idx = hi_arr
    cdef Py_ssize_t i, bx0, bx1, by0, by1, bx, by, k, s
    cdef int64_t j
    cdef double qx, qy, rad, r2, dx, dy
    for i in range(m):
        qx = q[i, 0]
        qy = q[i, 1]
        rad = radius[i]
        r2 = rad * rad
        bx0 = _imax(_bucket_of(qx - rad, lo[0], bucket, nx), 0)
        bx1 = _imin(_bucket_of(qx + rad, lo[0], bucket, nx), nx - 1)
        by0 = _imax(_bucket_of(qy - rad, lo[1], bucket, ny), 0)
        by1 = _imin(_bucket_of(qy + rad, lo[1], bucket, ny), ny - 1)
        for bx in range(bx0, bx1 + 1):
            for by in range(by0, by1 + 1):
                k = bx * ny + by
                for s in range(start[k], start[k + 1]):
                    j = order[s]
                    dx = pts[j, 0] - qx
                    dy = pts[j, 1] - qy
                    if dx * dx + dy * dy <= r2:
                        if lo_idx[i] < 0 or j < lo_idx[i]:
                            lo_idx[i] = j
                        if j > hi_idx[i]:
                            hi_idx[i] = j
    return lo_arr, hi_arr
