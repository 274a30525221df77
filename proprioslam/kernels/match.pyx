# cython: language_level=3
"""Inner loops of the contour match (proprioslam/match.py): the closest-point search,
f_match's residuals and Jacobian (`_Problem.evaluate`), and the control-point design matrix
of the match covariance.

Every operation is the one the former loops did, in the same order: ``min``/``max`` as
Python's (the first argument is kept unless the second is strictly smaller/larger, so NaN
stays where it was), searchsorted with numpy's NaN-last order, libm's cos/sin/hypot. The
readable references are `_Problem._evaluate_numpy` and `_control_point_design_numpy` in
match.py and the numpy formulas of tests/test_kernels_match.py.

Why raw buffers and not typed memoryviews: the kernels are called a few thousand times per
map on small arrays, and acquiring a typed memoryview costs ~1 us per array (a Python object
each), more than some of the loops; the buffer protocol gives the same pointer for ~0.1 us.
Inputs must be C-contiguous with the dtypes below (the callers in match.py make them so).
"""

from proprioslam.kernels.buffers cimport _acquire, _Buffers, _dim, _release
from libc.math cimport INFINITY, NAN, cos, fabs, hypot, sin
from libc.stdint cimport int64_t
from libc.stdlib cimport free, malloc

import numpy as np

CHUNK = 8  # segments per bounding box of the closest-point search

cdef enum:
    _CHUNK = 8

cdef object _empty = np.empty
cdef object _zeros = np.zeros


# ------------------------------------------------------------------------ scalar helpers
cdef inline double _max(double acc, double v) noexcept nogil:
    """Python's max(acc, v): v only if it is strictly larger."""
    return v if v > acc else acc


cdef inline double _min(double acc, double v) noexcept nogil:
    """Python's min(acc, v): v only if it is strictly smaller."""
    return v if v < acc else acc


cdef inline Py_ssize_t _search_right(const double* a, Py_ssize_t n, double v) noexcept nogil:
    """np.searchsorted(a[:n], v, "right"): the first index whose value is > v (NaN sorts
    last, so a NaN ``v`` gives n), numpy's bisection."""
    cdef Py_ssize_t lo = 0, hi = n, mid
    cdef bint right
    while lo < hi:  # branch-free halving: the same lo, hi as if/else, no mispredictions
        mid = lo + ((hi - lo) >> 1)
        right = v != v or a[mid] <= v
        lo = mid + 1 if right else lo
        hi = hi if right else mid
    return lo


# ------------------------------------------------------------------------ closest points
cdef struct _Scratch:
    int64_t* valid  # (S,) the segments inside the piece, in order
    double* seg_lo  # (S,) the part of each segment inside the piece
    double* seg_hi
    double* box  # (chunks, 4) x min, x max, y min, y max of a chunk's segments
    double* box_size  # (chunks,) largest |coordinate| in it (for the margin)


cdef void* _scratch_alloc(_Scratch* sc, Py_ssize_t n_s, Py_ssize_t extra) noexcept:
    """One block for the closest search of ``n_s``-segment polylines plus ``extra``
    doubles; returns the extra part (NULL when out of memory)."""
    cdef Py_ssize_t n_c = (n_s + _CHUNK - 1) // _CHUNK
    cdef char* block = <char*>malloc(sizeof(double) * (3 * n_s + 5 * n_c + extra + 1))
    if block == NULL:
        sc.valid = NULL
        return NULL
    sc.valid = <int64_t*>block
    sc.seg_lo = <double*>block + n_s
    sc.seg_hi = sc.seg_lo + n_s
    sc.box = sc.seg_hi + n_s
    sc.box_size = sc.box + 4 * n_c
    return <void*>(sc.box_size + n_c)


cdef void _closest_core(
    const double* x, Py_ssize_t n_b, Py_ssize_t n_m,
    const double* a, const double* u, const double* arc, const double* length, Py_ssize_t n_s,
    const double* s0, const double* s1, const int64_t* rows,
    double* foot, double* foot_arc, double* normal, _Scratch* sc,
) noexcept nogil:
    """Closest points of the queries ``x[b]`` (m, 2) on polyline ``rows[b]`` (``b`` itself
    when ``rows`` is NULL) of ``a`` (R, S+1, 2), restricted to its arc-length piece
    ``s0[b]..s1[b]``; see `closest`."""
    cdef Py_ssize_t b, r, j, e, c, v, i, n_valid, n_chunk, v_end, best, prev, q
    cdef const double* ar
    cdef const double* ur
    cdef const double* arcr
    cdef const double* lr
    cdef double lo, hi, x0, x1, y0, y1, px, py, best_d2, best_tau, bound, rx, ry, proj, tau
    cdef double p_size, dx, dy, scale, margin, d2, ux, uy
    cdef int64_t* valid = sc.valid
    cdef double* seg_lo = sc.seg_lo
    cdef double* seg_hi = sc.seg_hi
    cdef double* box = sc.box
    cdef double* box_size = sc.box_size
    for b in range(n_b):
        r = b if rows == NULL else rows[b]
        ar = a + r * (n_s + 1) * 2
        ur = u + r * n_s * 2
        arcr = arc + r * (n_s + 1)
        lr = length + r * n_s
        # The segments inside the piece do not depend on the query: list them once, in
        # order, so that each query visits only them (the others could never be chosen).
        n_valid = 0
        for j in range(n_s):
            lo = _max(s0[b] - arcr[j], 0.0)  # the part of the segment inside the piece
            hi = _min(s1[b] - arcr[j], lr[j])
            seg_lo[j] = lo
            seg_hi[j] = hi
            if lr[j] > 0.0 and hi >= lo:
                valid[n_valid] = j
                n_valid += 1
        n_chunk = (n_valid + _CHUNK - 1) // _CHUNK
        for c in range(n_chunk):
            x0, x1, y0, y1 = INFINITY, -INFINITY, INFINITY, -INFINITY
            v_end = min((c + 1) * _CHUNK, n_valid)
            for v in range(c * _CHUNK, v_end):
                j = valid[v]
                for e in range(j, j + 2):  # both ends of segment j
                    x0 = _min(x0, ar[2 * e])
                    x1 = _max(x1, ar[2 * e])
                    y0 = _min(y0, ar[2 * e + 1])
                    y1 = _max(y1, ar[2 * e + 1])
            box[4 * c] = x0
            box[4 * c + 1] = x1
            box[4 * c + 2] = y0
            box[4 * c + 3] = y1
            box_size[c] = _max(_max(fabs(x0), fabs(x1)), _max(fabs(y0), fabs(y1)))
        prev = valid[0] if n_valid else 0
        for i in range(n_m):
            q = b * n_m + i
            px = x[2 * q]
            py = x[2 * q + 1]
            best = 0
            best_d2 = INFINITY
            best_tau = 0.0
            # an upper bound of the minimum: the previous query's segment (queries are in
            # order along a curve, so it is usually near)
            bound = INFINITY
            if n_valid:
                rx = px - ar[2 * prev]
                ry = py - ar[2 * prev + 1]
                proj = rx * ur[2 * prev] + ry * ur[2 * prev + 1]
                tau = _min(_max(proj, seg_lo[prev]), seg_hi[prev])
                bound = rx * rx + ry * ry + tau * (tau - 2.0 * proj)
            p_size = _max(fabs(px), fabs(py))
            for c in range(n_chunk):
                dx = _max(_max(box[4 * c] - px, 0.0), px - box[4 * c + 1])
                dy = _max(_max(box[4 * c + 2] - py, 0.0), py - box[4 * c + 3])
                scale = _max(p_size, box_size[c]) + 1.0
                margin = 1e-9 * scale * scale  # rounding of these sums is ~1e-15 scale^2
                if dx * dx + dy * dy > _min(bound, best_d2) + margin:
                    continue
                v_end = min((c + 1) * _CHUNK, n_valid)
                for v in range(c * _CHUNK, v_end):
                    j = valid[v]
                    rx = px - ar[2 * j]
                    ry = py - ar[2 * j + 1]
                    proj = rx * ur[2 * j] + ry * ur[2 * j + 1]
                    tau = _min(_max(proj, seg_lo[j]), seg_hi[j])
                    d2 = rx * rx + ry * ry + tau * (tau - 2.0 * proj)  # |r - tau u|^2
                    if d2 < best_d2:
                        best = j
                        best_d2 = d2
                        best_tau = tau
            if best_d2 == INFINITY:  # no segment inside the piece: as numpy's argmin, the first
                rx = px - ar[0]
                ry = py - ar[1]
                proj = rx * ur[0] + ry * ur[1]
                best_tau = _min(_max(proj, seg_lo[0]), seg_hi[0])
            else:
                prev = best
            ux = ur[2 * best]
            uy = ur[2 * best + 1]
            foot[2 * q] = ar[2 * best] + best_tau * ux
            foot[2 * q + 1] = ar[2 * best + 1] + best_tau * uy
            foot_arc[q] = arcr[best] + best_tau
            normal[2 * q] = -uy
            normal[2 * q + 1] = ux


cdef int _polylines(
    _Buffers* bufs, object a_obj, object u_obj, object arc_obj, object length_obj,
    const double** a, const double** u, const double** arc, const double** length,
    Py_ssize_t* n_r, Py_ssize_t* n_s,
) except -1:
    """Acquire a batch of polylines: vertices (R, S+1, 2), unit tangents (R, S, 2), arc
    lengths (R, S+1), segment lengths (R, S); S >= 1."""
    _acquire(bufs, a_obj, b"d", 3, False, <void**>a)
    n_r[0] = _dim(bufs, 0)
    n_s[0] = _dim(bufs, 1) - 1
    if n_s[0] < 1 or _dim(bufs, 2) != 2:
        raise ValueError("polylines need at least 2 vertices of 2 coordinates, (R, S+1, 2)")
    _acquire(bufs, u_obj, b"d", 3, False, <void**>u)
    if _dim(bufs, 0) != n_r[0] or _dim(bufs, 1) != n_s[0] or _dim(bufs, 2) != 2:
        raise ValueError("tangents must be (R, S, 2) for vertices (R, S+1, 2)")
    _acquire(bufs, arc_obj, b"d", 2, False, <void**>arc)
    if _dim(bufs, 0) != n_r[0] or _dim(bufs, 1) != n_s[0] + 1:
        raise ValueError("arc lengths must be (R, S+1) for vertices (R, S+1, 2)")
    _acquire(bufs, length_obj, b"d", 2, False, <void**>length)
    if _dim(bufs, 0) != n_r[0] or _dim(bufs, 1) != n_s[0]:
        raise ValueError("segment lengths must be (R, S) for vertices (R, S+1, 2)")
    return 0


def closest(x_obj, a_obj, u_obj, arc_obj, length_obj, s0_obj, s1_obj):
    """Closest points of queries ``x`` (B, m, 2) on polylines ``a`` (B, S+1, 2) with unit
    tangents ``u`` (B, S, 2), arc lengths ``arc`` (B, S+1) and segment lengths (B, S),
    restricted to the arc-length pieces ``s0..s1`` (B,); float64, C-contiguous.

    The search visits the segments in order and keeps the first strict minimum of the
    computed squared distance, as a plain scan does, but skips runs of `CHUNK` segments whose
    bounding box is farther than a distance already reached (the previous query's segment or
    the best so far), by a margin far above rounding: a skipped segment's computed distance
    exceeds the final minimum, so the result is the plain scan's, bit for bit. Returns the
    closest points (B, m, 2), their arc lengths (B, m) and their segments' left normals."""
    cdef _Buffers bufs
    bufs.n = 0
    cdef _Scratch sc
    sc.valid = NULL
    cdef const double* x
    cdef const double* a
    cdef const double* u
    cdef const double* arc
    cdef const double* length
    cdef const double* s0
    cdef const double* s1
    cdef double* foot
    cdef double* foot_arc
    cdef double* normal
    cdef Py_ssize_t n_b, n_m, n_r, n_s
    try:
        _acquire(&bufs, x_obj, b"d", 3, False, <void**>&x)
        n_b, n_m = _dim(&bufs, 0), _dim(&bufs, 1)
        if _dim(&bufs, 2) != 2:
            raise ValueError("queries must be (B, m, 2)")
        _polylines(&bufs, a_obj, u_obj, arc_obj, length_obj, &a, &u, &arc, &length, &n_r, &n_s)
        _acquire(&bufs, s0_obj, b"d", 1, False, <void**>&s0)
        if _dim(&bufs, 0) != n_b:
            raise ValueError("s0 must be (B,)")
        _acquire(&bufs, s1_obj, b"d", 1, False, <void**>&s1)
        if _dim(&bufs, 0) != n_b or n_r != n_b:
            raise ValueError("queries, polylines and pieces disagree in their batch size")
        foot_out = _empty((n_b, n_m, 2))
        foot_arc_out = _empty((n_b, n_m))
        normal_out = _empty((n_b, n_m, 2))
        _acquire(&bufs, foot_out, b"d", 3, True, <void**>&foot)
        _acquire(&bufs, foot_arc_out, b"d", 2, True, <void**>&foot_arc)
        _acquire(&bufs, normal_out, b"d", 3, True, <void**>&normal)
        _scratch_alloc(&sc, n_s, 0)
        if sc.valid == NULL:
            raise MemoryError()
        _closest_core(
            x, n_b, n_m, a, u, arc, length, n_s, s0, s1, NULL, foot, foot_arc, normal, &sc
        )
    finally:
        free(sc.valid)
        _release(&bufs)
    return foot_out, foot_arc_out, normal_out


# ------------------------------------------------------------------------ f_match residuals
def evaluate(pts0_obj, u0_obj, arc_obj, length_obj, total_obj, last_obj, on_b_obj, swap_obj,
             end_idx_obj, frac_obj, Py_ssize_t n, xi):
    """``_Problem.evaluate``'s residuals and Jacobian, one row (curve) and sample at a time.

    Rows are the [front; back] curves (vertices ``pts0`` (2n, P, 2) in their own frames,
    tangents, arc lengths, segment lengths, totals (2n,), last vertices (2n,) int64); rows
    with ``on_b`` (bool) are pose b's, placed at ``xi`` = (x, y, theta); ``swap`` (int64)
    pairs each row with the other curve, ``end_idx`` (int64) its end point; ``frac`` (k,)
    the sample fractions. Returns (r (2n, k), jac (2n, k, 3), section lengths (2n,), foot
    arc lengths (2n, k), moving points (2n, k, 2), unit residual directions (2n, k, 2),
    sample arc lengths (2n, k))."""
    cdef _Buffers bufs
    bufs.n = 0
    cdef _Scratch sc
    sc.valid = NULL
    cdef const double* pts0
    cdef const double* u0
    cdef const double* arc
    cdef const double* length
    cdef const double* total
    cdef const int64_t* last
    cdef const unsigned char* on_b
    cdef const int64_t* swap
    cdef const int64_t* end_idx
    cdef const double* frac
    cdef double* r
    cdef double* jac
    cdef double* lengths
    cdef double* foot_arc
    cdef double* moving
    cdef double* e
    cdef double* s_samp
    cdef double* work
    cdef double* pts
    cdef double* u
    cdef double* ends
    cdef double* end_foot
    cdef double* arc_end
    cdef double* n_end
    cdef double* d_bound
    cdef double* s0
    cdef double* s1
    cdef double* o_s0
    cdef double* o_s1
    cdef double* samples
    cdef double* u_s
    cdef double* foot
    cdef double* normal
    cdef Py_ssize_t rows, n_pts, n_s, k, i, j, m, o, jt, idx, q
    cdef double c, s, tx, ty, theta, px, py, x, y, sm, f, denom, next_x, next_y, ux, uy, lx, ly, sg
    cdef double vx, vy, nx, ny, d, side, ex, ey, mx, my, j0, j1, j2, share, slide, along, sign
    cdef bint clamped
    try:
        _polylines(&bufs, pts0_obj, u0_obj, arc_obj, length_obj, &pts0, &u0, &arc, &length,
                   &rows, &n_s)
        n_pts = n_s + 1
        if rows != 2 * n:
            raise ValueError("evaluate needs 2n curves")
        _acquire(&bufs, total_obj, b"d", 1, False, <void**>&total)
        if _dim(&bufs, 0) != rows:
            raise ValueError("total must be (2n,)")
        _acquire(&bufs, last_obj, b"i", 1, False, <void**>&last)
        if _dim(&bufs, 0) != rows:
            raise ValueError("last must be (2n,)")
        _acquire(&bufs, on_b_obj, b"?", 1, False, <void**>&on_b)
        if _dim(&bufs, 0) != rows:
            raise ValueError("on_b must be (2n,)")
        _acquire(&bufs, swap_obj, b"i", 1, False, <void**>&swap)
        if _dim(&bufs, 0) != rows:
            raise ValueError("swap must be (2n,)")
        _acquire(&bufs, end_idx_obj, b"i", 1, False, <void**>&end_idx)
        if _dim(&bufs, 0) != rows:
            raise ValueError("end_idx must be (2n,)")
        _acquire(&bufs, frac_obj, b"d", 1, False, <void**>&frac)
        k = _dim(&bufs, 0)
        for i in range(rows):
            if not (1 <= last[i] < n_pts and 0 <= swap[i] < rows and 0 <= end_idx[i] < n_pts):
                raise ValueError("a curve's last vertex, swap or end index is out of range")
        tx, ty, theta = xi[0], xi[1], xi[2]
        c, s = cos(theta), sin(theta)
        r_out = _empty((rows, k))
        jac_out = _empty((rows, k, 3))
        lengths_out = _empty(rows)
        foot_arc_out = _empty((rows, k))
        moving_out = _empty((rows, k, 2))
        e_out = _empty((rows, k, 2))
        s_samp_out = _empty((rows, k))
        _acquire(&bufs, r_out, b"d", 2, True, <void**>&r)
        _acquire(&bufs, jac_out, b"d", 3, True, <void**>&jac)
        _acquire(&bufs, lengths_out, b"d", 1, True, <void**>&lengths)
        _acquire(&bufs, foot_arc_out, b"d", 2, True, <void**>&foot_arc)
        _acquire(&bufs, moving_out, b"d", 3, True, <void**>&moving)
        _acquire(&bufs, e_out, b"d", 3, True, <void**>&e)
        _acquire(&bufs, s_samp_out, b"d", 2, True, <void**>&s_samp)
        work = <double*>_scratch_alloc(
            &sc, n_s, rows * (2 * n_pts + 2 * n_s + 2 + 2 + 1 + 2 + 3 + 4 + 2 * k + 2 * k + 2 * k
                              + 2 * k)
        )
        if work == NULL:
            raise MemoryError()
        pts = work  # (rows, P, 2): every curve in a's frame
        u = pts + rows * n_pts * 2  # (rows, S, 2)
        ends = u + rows * n_s * 2  # (rows, 2): the other curve's end point
        end_foot = ends + rows * 2
        arc_end = end_foot + rows * 2  # (rows,)
        n_end = arc_end + rows  # (rows, 2)
        d_bound = n_end + rows * 2  # (rows, 3)
        s0 = d_bound + rows * 3
        s1 = s0 + rows
        o_s0 = s1 + rows
        o_s1 = o_s0 + rows
        samples = o_s1 + rows  # (rows, k, 2)
        u_s = samples + rows * k * 2
        foot = u_s + rows * k * 2
        normal = foot + rows * k * 2
        for i in range(rows):
            for j in range(n_pts):
                idx = 2 * (i * n_pts + j)
                x = pts0[idx]
                y = pts0[idx + 1]
                if on_b[i]:
                    pts[idx] = c * x - s * y + tx
                    pts[idx + 1] = s * x + c * y + ty
                else:
                    pts[idx] = x
                    pts[idx + 1] = y
            for j in range(n_s):
                idx = 2 * (i * n_s + j)
                x = u0[idx]
                y = u0[idx + 1]
                if on_b[i]:
                    u[idx] = c * x - s * y
                    u[idx + 1] = s * x + c * y
                else:
                    u[idx] = x
                    u[idx + 1] = y
        # findSections: each row's arc closest to the other curve's end point.
        for i in range(rows):
            idx = 2 * (swap[i] * n_pts + end_idx[i])
            ends[2 * i] = pts[idx]
            ends[2 * i + 1] = pts[idx + 1]
            s0[i] = 0.0
        _closest_core(
            ends, rows, 1, pts, u, arc, length, n_s, s0, total, NULL, end_foot, arc_end, n_end,
            &sc,
        )
        for i in range(rows):
            ux = n_end[2 * i + 1]
            uy = -n_end[2 * i]
            lx = ends[2 * i] - tx
            ly = ends[2 * i + 1] - ty
            d_bound[3 * i] = 0.0
            d_bound[3 * i + 1] = 0.0
            d_bound[3 * i + 2] = 0.0
            if arc_end[i] > 1e-12 and arc_end[i] < total[i] - 1e-12:
                sg = 1.0 if on_b[swap[i]] else -1.0
                d_bound[3 * i] = ux * sg
                d_bound[3 * i + 1] = uy * sg
                d_bound[3 * i + 2] = (lx * uy - ly * ux) * sg
        for i in range(n):
            s1[i] = arc_end[i]  # front section [0, b1]
            s0[n + i] = arc_end[n + i]  # back section [a2, end]
            s1[n + i] = total[n + i]
        # uniformPoints: k samples per section, in a's frame.
        for i in range(rows):
            for m in range(k):
                sm = s0[i] + (s1[i] - s0[i]) * frac[m]
                s_samp[i * k + m] = sm
                if sm <= 0.0:
                    idx = 2 * (i * n_pts)
                    px = pts0[idx]
                    py = pts0[idx + 1]
                elif sm >= total[i]:
                    idx = 2 * (i * n_pts + last[i])
                    px = pts0[idx]
                    py = pts0[idx + 1]
                else:
                    # The segment of sm among the row's own vertices 0..last. Only a NaN sm
                    # gets j = last, whose "next" vertex is the one after it in memory (the
                    # row's padding, or the next row), as the former kernel read it.
                    j = _search_right(arc + i * n_pts, last[i] + 1, sm) - 1
                    idx = i * n_pts + j
                    if idx + 1 < rows * n_pts:
                        denom = arc[idx + 1] - arc[idx]
                        next_x = pts0[2 * idx + 2]
                        next_y = pts0[2 * idx + 3]
                    else:  # past the last row (a NaN sm only): NaN
                        denom = NAN
                        next_x = pts0[2 * idx]
                        next_y = pts0[2 * idx + 1]
                    f = (sm - arc[idx]) / denom
                    px = pts0[2 * idx] + f * (next_x - pts0[2 * idx])
                    py = pts0[2 * idx + 1] + f * (next_y - pts0[2 * idx + 1])
                jt = _search_right(arc + i * n_pts, n_pts, sm) - 1
                jt = min(max(jt, 0), last[i] - 1)
                q = i * k + m
                if on_b[i]:
                    samples[2 * q] = c * px - s * py + tx
                    samples[2 * q + 1] = s * px + c * py + ty
                else:
                    samples[2 * q] = px
                    samples[2 * q + 1] = py
                idx = 2 * (i * n_s + jt)
                u_s[2 * q] = u[idx]
                u_s[2 * q + 1] = u[idx + 1]
        # closest: each section's samples against the other curve's section.
        for i in range(rows):
            o_s0[i] = s0[swap[i]]
            o_s1[i] = s1[swap[i]]
        _closest_core(
            samples, rows, k, pts, u, arc, length, n_s, o_s0, o_s1, swap, foot, foot_arc,
            normal, &sc,
        )
        for i in range(rows):
            o = swap[i]
            sign = 1.0 if on_b[i] else -1.0
            for m in range(k):
                q = i * k + m
                vx = samples[2 * q] - foot[2 * q]
                vy = samples[2 * q + 1] - foot[2 * q + 1]
                nx = normal[2 * q]
                ny = normal[2 * q + 1]
                d = hypot(vx, vy)
                side = -1.0 if vx * nx + vy * ny < 0.0 else 1.0
                r[q] = side * d
                if d > 1e-12:
                    ex = vx / d * side
                    ey = vy / d * side
                else:
                    ex = nx
                    ey = ny
                e[2 * q] = ex
                e[2 * q + 1] = ey
                if on_b[i]:
                    mx = samples[2 * q] - tx
                    my = samples[2 * q + 1] - ty
                else:
                    mx = foot[2 * q] - tx
                    my = foot[2 * q + 1] - ty
                moving[2 * q] = mx
                moving[2 * q + 1] = my
                j0 = ex * sign
                j1 = ey * sign
                j2 = (mx * ey - my * ex) * sign
                share = frac[m] if i < n else 1.0 - frac[m]
                slide = (ex * u_s[2 * q] + ey * u_s[2 * q + 1]) * share
                j0 += slide * d_bound[3 * i]
                j1 += slide * d_bound[3 * i + 1]
                j2 += slide * d_bound[3 * i + 2]
                if i < n:
                    clamped = fabs(foot_arc[q] - s0[o]) < 1e-12
                else:
                    clamped = fabs(foot_arc[q] - s1[o]) < 1e-12
                if clamped:
                    along = ex * ny - ey * nx  # e . (n_y, -n_x), the foot's tangent
                    j0 -= along * d_bound[3 * o]
                    j1 -= along * d_bound[3 * o + 1]
                    j2 -= along * d_bound[3 * o + 2]
                jac[3 * q] = j0
                jac[3 * q + 1] = j1
                jac[3 * q + 2] = j2
        for i in range(rows):
            lengths[i] = s1[i] - s0[i]
    finally:
        free(sc.valid)
        _release(&bufs)
    return r_out, jac_out, lengths_out, foot_arc_out, moving_out, e_out, s_samp_out


# ------------------------------------------------------------------------ design matrix
cdef int _design_core(
    double* g, Py_ssize_t g_k, Py_ssize_t g_cols,
    const int64_t* entry_key, Py_ssize_t n_ent, const double* entry_arc, Py_ssize_t k,
    const double* entry_sign, const double* entry_er,
    const double* grids, Py_ssize_t n_grid_max, const double* weights, Py_ssize_t width,
    const int64_t* key_len, const int64_t* key_m, const int64_t* key_col,
) except -1 nogil:
    """The loop of `design` on checked arrays (a function of its own: plain C locals)."""
    cdef Py_ssize_t ent, q, n_grid, m, c0, i, j, lo, hi, mid, col
    cdef double sign, x, ex, ey, w, y0, y1, slope, span, dx0, dx1
    cdef bint below
    cdef const double* xp
    cdef const double* wq
    cdef const double* wj
    cdef double* gr
    for ent in range(n_ent):
        q = entry_key[ent]
        if q < 0:
            continue
        n_grid = key_len[q]
        m = key_m[q]
        c0 = key_col[q]
        xp = grids + q * n_grid_max
        wq = weights + q * n_grid_max * width
        sign = entry_sign[ent]
        for i in range(k):
            x = entry_arc[ent * k + i]
            ex = sign * entry_er[2 * (ent * k + i)]
            ey = sign * entry_er[2 * (ent * k + i) + 1]
            gr = g + ((ent >> 1) * g_k + i) * g_cols + c0
            # np.interp: the knot j with xp[j] <= x < xp[j + 1]
            if x != x:
                j = -2
            elif x > xp[n_grid - 1]:
                j = n_grid
            elif x < xp[0]:
                j = -1
            else:
                lo = 0
                hi = n_grid - 1  # xp[lo] <= x, and x < xp[hi] unless x == xp[-1]
                if x >= xp[hi]:
                    lo = hi
                while hi - lo > 1:  # branch-free halving (the same lo, hi as if/else)
                    mid = (lo + hi) >> 1
                    below = xp[mid] <= x
                    lo = mid if below else lo
                    hi = hi if below else mid
                j = lo
            # the case does not depend on the column: one loop per case
            if j == -2:
                for col in range(m):
                    gr[2 * col] += ex * x
                    gr[2 * col + 1] += ey * x
            elif j == -1 or j >= n_grid - 1 or xp[j] == x:
                wj = wq + (0 if j == -1 else (n_grid - 1 if j >= n_grid - 1 else j)) * width
                for col in range(m):
                    w = wj[col]
                    gr[2 * col] += ex * w
                    gr[2 * col + 1] += ey * w
            else:
                wj = wq + j * width
                span = xp[j + 1] - xp[j]
                dx0 = x - xp[j]
                dx1 = x - xp[j + 1]
                for col in range(m):
                    y0 = wj[col]
                    y1 = wj[width + col]
                    slope = (y1 - y0) / span
                    w = slope * dx0 + y0
                    if w != w:
                        w = slope * dx1 + y1
                        if w != w and y0 == y1:
                            w = y0
                    gr[2 * col] += ex * w
                    gr[2 * col + 1] += ey * w
    return 0


def design(g_obj, entry_key_obj, entry_arc_obj, entry_sign_obj, entry_er_obj, grids_obj,
           weights_obj, key_len_obj, key_m_obj, key_col_obj):
    """Add every entry's spline weights, times its residual direction, into ``g`` (2n, k,
    columns) in place, as `_control_point_design_numpy` does: the weights at the entry's arc
    lengths (``entry_arc`` (E, k)) are np.interp's arithmetic exactly (the same bracketing
    knot, slope, formula and NaN fallbacks). Entry ``2 row + side`` with key -1 is skipped;
    key ``q`` has the grid ``grids[q, :key_len[q]]`` and ``key_m[q]`` weight columns."""
    cdef _Buffers bufs
    bufs.n = 0
    cdef double* g
    cdef const int64_t* entry_key
    cdef const double* entry_arc
    cdef const double* entry_sign
    cdef const double* entry_er
    cdef const double* grids
    cdef const double* weights
    cdef const int64_t* key_len
    cdef const int64_t* key_m
    cdef const int64_t* key_col
    cdef Py_ssize_t g_rows, g_k, g_cols, n_ent, k, n_keys, n_grid_max, width, ent, q
    try:
        _acquire(&bufs, g_obj, b"d", 3, True, <void**>&g)
        g_rows, g_k, g_cols = _dim(&bufs, 0), _dim(&bufs, 1), _dim(&bufs, 2)
        _acquire(&bufs, entry_key_obj, b"i", 1, False, <void**>&entry_key)
        n_ent = _dim(&bufs, 0)
        _acquire(&bufs, entry_arc_obj, b"d", 2, False, <void**>&entry_arc)
        k = _dim(&bufs, 1)
        if _dim(&bufs, 0) != n_ent:
            raise ValueError("entry_arc must be (E, k)")
        _acquire(&bufs, entry_sign_obj, b"d", 1, False, <void**>&entry_sign)
        if _dim(&bufs, 0) != n_ent:
            raise ValueError("entry_sign must be (E,)")
        _acquire(&bufs, entry_er_obj, b"d", 3, False, <void**>&entry_er)
        if _dim(&bufs, 0) != n_ent or _dim(&bufs, 1) != k or _dim(&bufs, 2) != 2:
            raise ValueError("entry_er must be (E, k, 2)")
        _acquire(&bufs, grids_obj, b"d", 2, False, <void**>&grids)
        n_keys, n_grid_max = _dim(&bufs, 0), _dim(&bufs, 1)
        _acquire(&bufs, weights_obj, b"d", 3, False, <void**>&weights)
        width = _dim(&bufs, 2)
        if _dim(&bufs, 0) != n_keys or _dim(&bufs, 1) != n_grid_max:
            raise ValueError("weights must be (keys, G, width) for grids (keys, G)")
        _acquire(&bufs, key_len_obj, b"i", 1, False, <void**>&key_len)
        if _dim(&bufs, 0) != n_keys:
            raise ValueError("key_len must be (keys,)")
        _acquire(&bufs, key_m_obj, b"i", 1, False, <void**>&key_m)
        if _dim(&bufs, 0) != n_keys:
            raise ValueError("key_m must be (keys,)")
        _acquire(&bufs, key_col_obj, b"i", 1, False, <void**>&key_col)
        if _dim(&bufs, 0) != n_keys:
            raise ValueError("key_col must be (keys,)")
        for ent in range(n_ent):
            q = entry_key[ent]
            if q < 0:
                continue
            if (q >= n_keys or ent // 2 >= g_rows or k > g_k
                    or not 1 <= key_len[q] <= n_grid_max or not 0 <= key_m[q] <= width
                    or key_col[q] < 0 or key_col[q] + 2 * key_m[q] > g_cols):
                raise ValueError("an entry's key, row or columns are out of range")
        _design_core(
            g, g_k, g_cols, entry_key, n_ent, entry_arc, k, entry_sign, entry_er, grids,
            n_grid_max, weights, width, key_len, key_m, key_col,
        )
    finally:
        _release(&bufs)
