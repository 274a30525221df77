# cython: language_level=3
"""Cubic-spline loops of proprioslam/contour.py (`CubicSpline`): the slopes' tridiagonal
system, the piece coefficients and the evaluation, element for element in the order of the
numpy expressions they replaced (tests/test_contour_spline_kernel.py holds them to that code,
tests/test_kernels_contour.py to numpy formulas).

Raw buffers rather than typed memoryviews for the arrays, as in kernels/match.pyx: a map
builds a few hundred splines on a handful of knots, where acquiring memoryviews (~1 us per
array) would cost more than the loops. Inputs must be C-contiguous float64.
"""

from proprioslam.kernels.buffers cimport _acquire, _Buffers, _dim, _release

import numpy as np

cdef object _empty = np.empty
cdef object _zeros = np.zeros


# ------------------------------------------------------------------------ splines
def spline_system(h_obj, flat_obj, bint natural, sq_obj):
    """The slopes' system ``a s = b`` and the chord slopes ``delta`` of knot steps ``h``
    (n-1,) and values ``flat`` (n, m); ``sq``: h[0]**2, h[-1]**2 as numpy computes them.
    Returns (a (n, n), b (n, m), delta (n-1, m))."""
    cdef _Buffers bufs
    bufs.n = 0
    cdef const double* h
    cdef const double* flat
    cdef const double* sq
    cdef double* delta
    cdef double* a
    cdef double* b
    cdef Py_ssize_t n, m, i, c
    cdef double d0, d1, w0, w1
    try:
        _acquire(&bufs, flat_obj, b"d", 2, False, <void**>&flat)
        n, m = _dim(&bufs, 0), _dim(&bufs, 1)
        if n < (2 if natural else 3):
            raise ValueError(f"spline system needs n >= {2 if natural else 3} knots, got {n}")
        _acquire(&bufs, h_obj, b"d", 1, False, <void**>&h)
        if _dim(&bufs, 0) != n - 1:
            raise ValueError("spline system: h must be (n-1,) for values (n, m)")
        _acquire(&bufs, sq_obj, b"d", 1, False, <void**>&sq)
        if _dim(&bufs, 0) < 2:
            raise ValueError("spline system: sq must hold h[0]**2 and h[-1]**2")
        a_out = _zeros((n, n))
        b_out = _empty((n, m))
        delta_out = _empty((n - 1, m))
        _acquire(&bufs, a_out, b"d", 2, True, <void**>&a)
        _acquire(&bufs, b_out, b"d", 2, True, <void**>&b)
        _acquire(&bufs, delta_out, b"d", 2, True, <void**>&delta)
        for i in range(n - 1):
            for c in range(m):
                delta[i * m + c] = (flat[(i + 1) * m + c] - flat[i * m + c]) / h[i]
        for i in range(1, n - 1):
            a[i * n + i - 1] = h[i]
            a[i * n + i] = 2.0 * (h[i - 1] + h[i])
            a[i * n + i + 1] = h[i - 1]
            for c in range(m):
                b[i * m + c] = 3.0 * (h[i] * delta[(i - 1) * m + c] + h[i - 1] * delta[i * m + c])
        if natural:  # second derivative zero at both ends
            a[0] = 2.0
            a[1] = 1.0
            a[(n - 1) * n + n - 2] = 1.0
            a[(n - 1) * n + n - 1] = 2.0
            for c in range(m):
                b[c] = 3.0 * delta[c]
                b[(n - 1) * m + c] = 3.0 * delta[(n - 2) * m + c]
        else:  # third derivative continuous at the second and last-but-one knots
            d0 = h[0] + h[1]
            a[0] = h[1]
            a[1] = d0
            d1 = h[n - 2] + h[n - 3]
            a[(n - 1) * n + n - 2] = d1
            a[(n - 1) * n + n - 1] = h[n - 3]
            w0 = (h[0] + 2.0 * d0) * h[1]
            w1 = (2.0 * d1 + h[n - 2]) * h[n - 3]
            for c in range(m):
                b[c] = (w0 * delta[c] + sq[0] * delta[m + c]) / d0
                b[(n - 1) * m + c] = (sq[1] * delta[(n - 3) * m + c] + w1 * delta[(n - 2) * m + c]) / d1
    finally:
        _release(&bufs)
    return a_out, b_out, delta_out


def spline_pieces(h_obj, flat_obj, slopes_obj, delta_obj):
    """Piece coefficients ``(4, n-1, m)``: c3, c2, c1, c0 of every piece, from the knot steps
    ``h`` (n-1,), values ``flat`` (n, m), slopes (n, m) and chord slopes ``delta`` (n-1, m)."""
    cdef _Buffers bufs
    bufs.n = 0
    cdef const double* h
    cdef const double* flat
    cdef const double* slopes
    cdef const double* delta
    cdef double* out
    cdef Py_ssize_t n1, m, i, c, i0
    cdef double t
    try:
        _acquire(&bufs, delta_obj, b"d", 2, False, <void**>&delta)
        n1, m = _dim(&bufs, 0), _dim(&bufs, 1)
        _acquire(&bufs, h_obj, b"d", 1, False, <void**>&h)
        if _dim(&bufs, 0) != n1:
            raise ValueError("spline pieces: h must be (n-1,) for delta (n-1, m)")
        _acquire(&bufs, flat_obj, b"d", 2, False, <void**>&flat)
        if _dim(&bufs, 0) != n1 + 1 or _dim(&bufs, 1) != m:
            raise ValueError("spline pieces: values must be (n, m) for delta (n-1, m)")
        _acquire(&bufs, slopes_obj, b"d", 2, False, <void**>&slopes)
        if _dim(&bufs, 0) != n1 + 1 or _dim(&bufs, 1) != m:
            raise ValueError("spline pieces: slopes must be (n, m) for delta (n-1, m)")
        out_arr = _empty((4, n1, m))
        _acquire(&bufs, out_arr, b"d", 3, True, <void**>&out)
        for i in range(n1):
            for c in range(m):
                i0 = i * m + c
                t = (slopes[i0] + slopes[i0 + m] - 2.0 * delta[i0]) / h[i]
                out[i0] = t / h[i]
                out[n1 * m + i0] = (delta[i0] - slopes[i0]) / h[i] - t
                out[2 * n1 * m + i0] = slopes[i0]
                out[3 * n1 * m + i0] = flat[i0]
    finally:
        _release(&bufs)
    return out_arr


def spline_eval(x_obj, coef_obj, xi_obj):
    """The spline with knots ``x`` (n,) and coefficients ``coef`` (4, n-1, m) at ``xi``
    (p,): the piece of the last knot <= xi (end pieces extrapolate; a NaN takes the first
    piece, as a plain ``<=`` bisection puts it). Returns (p, m)."""
    cdef _Buffers bufs
    bufs.n = 0
    cdef const double* x
    cdef const double* coef
    cdef const double* xi
    cdef double* out
    cdef Py_ssize_t n, m, n_p, n1, p, c, lo, hi, mid, k, i0
    cdef double v, d
    cdef bint right
    try:
        _acquire(&bufs, x_obj, b"d", 1, False, <void**>&x)
        n = _dim(&bufs, 0)
        if n < 2:
            raise ValueError("spline evaluation needs at least 2 knots")
        _acquire(&bufs, coef_obj, b"d", 3, False, <void**>&coef)
        n1, m = _dim(&bufs, 1), _dim(&bufs, 2)
        if _dim(&bufs, 0) != 4 or n1 != n - 1:
            raise ValueError("spline evaluation needs (4, n-1, m) coefficients for n knots")
        _acquire(&bufs, xi_obj, b"d", 1, False, <void**>&xi)
        n_p = _dim(&bufs, 0)
        out_arr = _empty((n_p, m))
        _acquire(&bufs, out_arr, b"d", 2, True, <void**>&out)
        for p in range(n_p):
            v = xi[p]
            lo = 0
            hi = n  # searchsorted(x, v, "right"): the first knot > v
            while lo < hi:  # branch-free halving: the same lo, hi as if/else
                mid = (lo + hi) >> 1
                right = x[mid] <= v
                lo = mid + 1 if right else lo
                hi = hi if right else mid
            k = min(max(lo - 1, 0), n - 2)
            d = v - x[k]
            for c in range(m):
                i0 = k * m + c
                out[p * m + c] = (
                    (coef[i0] * d + coef[n1 * m + i0]) * d + coef[2 * n1 * m + i0]
                ) * d + coef[3 * n1 * m + i0]
    finally:
        _release(&bufs)
    return out_arr
