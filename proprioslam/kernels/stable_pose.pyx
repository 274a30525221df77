# cython: language_level=3
"""Sliding-window variance of joint angles (proprioslam/stable_pose.py, `window_variance`)."""

import numpy as np


def window_variance(const double[:, ::1] q, Py_ssize_t window):
    """Centred window variance of every column; windows clip at the ends (see stable_pose.py)."""
    cdef Py_ssize_t n = q.shape[0], n_j = q.shape[1]
    out_arr = np.empty((n, n_j))
    cdef double[:, ::1] out = out_arr
    cdef double[::1] c1 = np.empty(n + 1)
    cdef double[::1] c2 = np.empty(n + 1)
    cdef Py_ssize_t i, j, lo, hi, half = window // 2
    cdef double x, cnt, mean, v
    for j in range(n_j):
        c1[0] = 0.0
        c2[0] = 0.0
        for i in range(n):  # as np.cumsum: the first sum is the first value itself
            x = q[i, j]
            if i == 0:
                c1[1] = x
                c2[1] = x * x
            else:
                c1[i + 1] = c1[i] + x
                c2[i + 1] = c2[i] + x * x
        for i in range(n):
            lo = min(max(i - half, 0), n)
            hi = min(max(lo + window, 0), n)
            cnt = <double>(hi - lo)
            mean = (c1[hi] - c1[lo]) / cnt
            v = (c2[hi] - c2[lo]) / cnt - mean * mean
            out[i, j] = v if (v >= 0.0 or v != v) else 0.0  # np.maximum(v, 0.0)
    return out_arr
