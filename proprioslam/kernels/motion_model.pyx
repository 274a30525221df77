# cython: language_level=3
"""Per-sample loops of the self-posture motion model (proprioslam/motion_model.py).

`trace`: the poses from established anchors and the world positions of new reference points
(`_trace` documents the rule). `propagate`: the first-order covariance step (`_Propagator`
documents the state). `inv3`: the 3x3 inverse the pose fit's covariance needs, with the
operations of LAPACK's dgetrf + dgetri in the order OpenBLAS performs them for n = 3 (the
inverse the numba kernels called), so the numbers are those of the earlier implementation.
Bool arrays are read and written as bytes (numpy's bool is one byte, 0 or 1).

C division (``cdivision``) is on where every divisor is non-zero by construction, so it
changes no result, only drops the checks: the fit's point count (>= 2), the running-mean
count (>= 1), a non-zero update count, and pivots tested against zero first; ``%`` is
`_pymod` (Python's rule), not C's.
"""

cimport cython
from libc.math cimport atan2, cos, fabs, fmod, hypot, sin, sqrt, copysign, NAN
from libc.stdint cimport int64_t

import numpy as np

cdef double PI = 3.141592653589793


cdef inline double _pymod(double x, double y) noexcept nogil:
    """``x % y`` for floats as Python computes it (the sign of ``y``); ``y`` is not zero."""
    cdef double m = fmod(x, y)
    if m != 0.0 or m != m:
        if (y < 0.0) != (m < 0.0):
            m += y
    else:
        m = copysign(0.0, y)
    return m


@cython.cdivision(True)
cdef inline int _inv3(double* a) noexcept nogil:
    """Invert the column-major 3x3 ``a`` in place; returns LAPACK's info (> 0: singular).

    dgetrf (OpenBLAS getf2: pivot = first largest magnitude, rows scaled by the pivot's
    reciprocal, the updates as its gemv/dot kernels sum them, from 0.0, unfused), then dgetri
    (OpenBLAS trti2 on U, then LAPACK's unblocked column solve and column interchanges).
    Pivots below the smallest normal double are not modelled (the callers' matrices have a
    leading entry >= 2).
    """
    cdef int ipiv0, ipiv1, p, j, r
    cdef double t, piv, x0, x1, w1, w2
    # getf2, column 0
    p = 0
    if fabs(a[1]) > fabs(a[p]):
        p = 1
    if fabs(a[2]) > fabs(a[p]):
        p = 2
    ipiv0 = p
    if a[p] == 0.0:
        return 1
    piv = 1.0 / a[p]
    if p != 0:
        t = a[0]
        a[0] = a[p]
        a[p] = t
    a[1] = piv * a[1]
    a[2] = piv * a[2]
    # column 1
    if ipiv0 != 0:
        t = a[3]
        a[3] = a[3 + ipiv0]
        a[3 + ipiv0] = t
    a[4] = a[4] + -1.0 * (0.0 + a[1] * a[3])
    a[5] = a[5] + -1.0 * (0.0 + a[2] * a[3])
    p = 2 if fabs(a[5]) > fabs(a[4]) else 1
    ipiv1 = p
    if a[3 + p] == 0.0:
        return 2
    piv = 1.0 / a[3 + p]
    if p != 1:
        t = a[1]
        a[1] = a[2]
        a[2] = t
        t = a[4]
        a[4] = a[5]
        a[5] = t
    a[5] = piv * a[5]
    # column 2
    if ipiv0 != 0:
        t = a[6]
        a[6] = a[6 + ipiv0]
        a[6 + ipiv0] = t
    if ipiv1 != 1:
        t = a[7]
        a[7] = a[8]
        a[8] = t
    a[7] = a[7] - ((0.0 + a[1] * a[6]) + 0.0)
    a[8] = a[8] + -1.0 * ((0.0 + a[2] * a[6]) + a[5] * a[7])
    if a[8] == 0.0:
        return 3
    # trti2: inverse of the upper triangle U, column by column
    a[0] = 1.0 / a[0]
    a[4] = 1.0 / a[4]
    a[3] = a[3] * a[0]
    a[3] = (-a[4]) * a[3]
    a[8] = 1.0 / a[8]
    x0 = a[6] * a[0]
    x0 = x0 + a[7] * a[3]
    x1 = a[7] * a[4]
    a[6] = (-a[8]) * x0
    a[7] = (-a[8]) * x1
    # dgetri: solve inv(A) L = inv(U), last column first
    w2 = a[5]
    a[5] = 0.0
    for r in range(3):
        a[3 + r] = a[3 + r] + -1.0 * (0.0 + a[6 + r] * w2)
    w1 = a[1]
    w2 = a[2]
    a[1] = 0.0
    a[2] = 0.0
    for r in range(3):
        a[r] = a[r] + -1.0 * ((0.0 + a[3 + r] * w1) + a[6 + r] * w2)
    # column interchanges, last pivot first
    for j in range(1, -1, -1):
        p = ipiv1 if j == 1 else ipiv0
        if p != j:
            for r in range(3):
                t = a[3 * j + r]
                a[3 * j + r] = a[3 * p + r]
                a[3 * p + r] = t
    return 0


cdef int _inverse_or_raise(double* h, double* out) except -1:
    """``out`` (row-major) = inverse of the row-major 3x3 ``h``; raises as np.linalg.inv."""
    cdef double a[9]
    cdef int r, c
    for r in range(9):
        if not (fabs(h[r]) <= 1.7976931348623157e308):  # not finite (nan compares false)
            raise np.linalg.LinAlgError("Array must not contain infs or NaNs.")
    for r in range(3):
        for c in range(3):
            a[r + 3 * c] = h[3 * r + c]
    if _inv3(a) != 0:
        raise np.linalg.LinAlgError("Matrix is singular to machine precision.")
    for r in range(3):
        for c in range(3):
            out[3 * r + c] = a[r + 3 * c]
    return 0


def inv3(const double[:, ::1] h):
    """Inverse of a 3x3 matrix with the arithmetic `propagate` uses (see `_inv3`)."""
    if h.shape[0] != 3 or h.shape[1] != 3:
        raise ValueError(f"inv3 needs a 3x3 matrix, got {h.shape[0]}x{h.shape[1]}")
    cdef double hh[9]
    cdef int r, c
    for r in range(3):
        for c in range(3):
            hh[3 * r + c] = h[r, c]
    out_arr = np.empty((3, 3))
    cdef double[:, ::1] out = out_arr
    _inverse_or_raise(hh, &out[0, 0])
    return out_arr


@cython.cdivision(True)
cdef inline void _fit(
    const double[:, :, ::1] body, Py_ssize_t i, const double[:, ::1] world,
    const unsigned char[::1] est, Py_ssize_t nj, int64_t k, double* px, double* py,
    double* th,
) noexcept:
    """Least-squares SE(2) pose ``(px, py, th)`` carrying sample i's body points of the ``est``
    joints onto their world positions (2-D Kabsch; ``k`` of them, k >= 2)."""
    cdef Py_ssize_t j
    cdef double bx = 0.0, by = 0.0, wx = 0.0, wy = 0.0, sn = 0.0, cs = 0.0
    cdef double ux, uy, vx, vy, c, s
    for j in range(nj):
        if est[j]:
            bx += body[i, j, 0]
            by += body[i, j, 1]
            wx += world[j, 0]
            wy += world[j, 1]
    bx, by, wx, wy = bx / k, by / k, wx / k, wy / k
    for j in range(nj):
        if est[j]:
            ux, uy = body[i, j, 0] - bx, body[i, j, 1] - by
            vx, vy = world[j, 0] - wx, world[j, 1] - wy
            sn += ux * vy - uy * vx
            cs += ux * vx + uy * vy
    th[0] = atan2(sn, cs)
    c, s = cos(th[0]), sin(th[0])
    px[0], py[0] = wx - (c * bx - s * by), wy - (s * bx + c * by)


cdef inline void _place_previous(
    const double[:, :, ::1] body, Py_ssize_t i, const double[:, ::1] poses, Py_ssize_t nj,
    double[:, ::1] placed,
) noexcept:
    """Where sample i - 1's pose put its joints (world frame): what a gap holds still, so that
    `_fit` of ``body[i]`` onto them is the pose moving every joint least."""
    cdef Py_ssize_t j
    cdef double c0 = cos(poses[i - 1, 2]), s0 = sin(poses[i - 1, 2])
    cdef double x0 = poses[i - 1, 0], y0 = poses[i - 1, 1]
    for j in range(nj):
        placed[j, 0] = c0 * body[i - 1, j, 0] - s0 * body[i - 1, j, 1] + x0
        placed[j, 1] = s0 * body[i - 1, j, 0] + c0 * body[i - 1, j, 1] + y0


@cython.cdivision(True)
cdef inline double _turn_still(
    const double[:, :, ::1] body, Py_ssize_t i, const double[:, ::1] poses, Py_ssize_t nj,
    Py_ssize_t ja,
) noexcept:
    """The heading that turns sample i's body about joint ``ja`` (the one anchor) least away
    from sample i - 1's placement: Kabsch rotation of the joints relative to ``ja``."""
    cdef Py_ssize_t j
    cdef double c0 = cos(poses[i - 1, 2]), s0 = sin(poses[i - 1, 2])
    cdef double sn = 0.0, cs = 0.0, ux, uy, wx, wy, vx, vy
    for j in range(nj):
        ux, uy = body[i, j, 0] - body[i, ja, 0], body[i, j, 1] - body[i, ja, 1]
        wx, wy = body[i - 1, j, 0] - body[i - 1, ja, 0], body[i - 1, j, 1] - body[i - 1, ja, 1]
        vx, vy = c0 * wx - s0 * wy, s0 * wx + c0 * wy
        sn += ux * vy - uy * vx
        cs += ux * vx + uy * vy
    return atan2(sn, cs)


def trace(
    const double[:, :, ::1] body, const unsigned char[:, ::1] active, Py_ssize_t max_average,
    double slip_reject, double[:, ::1] poses, unsigned char[::1] gap, unsigned char[::1] single,
    int64_t[::1] n_anchors, double[::1] fit_rms, unsigned char[:, ::1] fit_set,
    int64_t[:, ::1] update_count, unsigned char[:, ::1] established_all,
    int64_t[::1] reanchored, int64_t[::1] ev_joint, int64_t[::1] ev_on, int64_t[::1] ev_off,
    double[:, ::1] ev_xy, bint continuous_handover=False, unsigned char[::1] handed_over=None,
    bint still_body=False,
):
    """`_trace`'s loop over samples: fills the output arrays and the activation events.

    ``continuous_handover``: when reference points leave the fit, the remaining ones' world
    positions are moved by the rigid motion that makes their fit at the previous sample equal
    the previous pose (see `MotionModelConfig.continuous_handover`); ``handed_over``, if given,
    is set at the samples where that happened (the covariance replay models them).
    ``still_body``: with fewer than two anchors the body as a whole is held, not the robot
    pose: in a gap by `_place_previous` and `_fit`, with one anchor the heading by
    `_turn_still` (see `MotionModelConfig.hold`)."""
    cdef Py_ssize_t n = active.shape[0], nj = active.shape[1]
    cdef double[:, ::1] world = np.full((nj, 2), np.nan)
    cdef double[:, ::1] placed = np.zeros((nj, 2))  # a gap's still body (`_place_previous`)
    cdef unsigned char[::1] every = np.ones(nj, dtype=np.uint8)
    cdef int64_t[::1] count = np.zeros(nj, dtype=np.int64)
    cdef unsigned char[::1] established = np.zeros(nj, dtype=np.uint8)
    cdef unsigned char[::1] prev = np.zeros(nj, dtype=np.uint8)
    cdef unsigned char[::1] est = np.zeros(nj, dtype=np.uint8)
    cdef unsigned char[::1] tent = np.zeros(nj, dtype=np.uint8)
    cdef int64_t[::1] open_ev = np.full(nj, -1, dtype=np.int64)
    cdef Py_ssize_t n_ev = 0, i, j, ja, worst, e
    cdef int64_t k, n_est, cj
    cdef bint a, any_tent, est_dropped, fresh
    cdef double px = 0.0, py = 0.0, th = 0.0, c, s
    cdef double r2, worst_e2, ex, ey, e2, gx, gy
    cdef double reject2 = slip_reject * slip_reject
    for i in range(n):
        any_tent = False
        est_dropped = False
        n_est = 0
        for j in range(nj):
            a = active[i, j] != 0
            est[j] = established[j] and a
            tent[j] = (not established[j]) and prev[j] and a
            any_tent = any_tent or tent[j]
            est_dropped = est_dropped or (established[j] and prev[j] and not a)
            n_est += est[j]
        if any_tent and (est_dropped or n_est < 2):  # promote: frozen from now on
            for j in range(nj):
                if tent[j]:
                    est[j] = True
                    established[j] = True
                    count[j] = 0
                    tent[j] = False
        k = 0
        for j in range(nj):
            fit_set[i, j] = est[j]
            k += est[j]
        n_anchors[i] = k
        if continuous_handover and i > 0 and k >= 2 and n_anchors[i - 1] >= 2:
            if _hand_over(body, world, est, fit_set, poses, i, nj, k) and handed_over is not None:
                handed_over[i] = True
        if i == 0:
            px, py, th = 0.0, 0.0, 0.0
        elif k >= 2:  # least-squares SE(2) fit of body onto world points (2-D Kabsch)
            while True:
                _fit(body, i, world, est, nj, k, &px, &py, &th)
                c, s = cos(th), sin(th)
                r2 = 0.0
                worst, worst_e2 = -1, 0.0
                for j in range(nj):
                    if est[j]:
                        ex = c * body[i, j, 0] - s * body[i, j, 1] + px - world[j, 0]
                        ey = s * body[i, j, 0] + c * body[i, j, 1] + py - world[j, 1]
                        e2 = ex * ex + ey * ey
                        r2 += e2
                        if e2 > worst_e2:
                            worst, worst_e2 = j, e2
                if k < 3 or not worst_e2 > reject2:
                    break
                # the worst point slipped: out of the fit, anchored again from the next sample
                est[worst] = False
                established[worst] = False
                count[worst] = 0
                fit_set[i, worst] = False
                k -= 1
                n_anchors[i] = k
                reanchored[i] += 1
            fit_rms[i] = sqrt(r2 / k)
        elif k == 1:  # hold the heading (or the body), fit the translation to the one anchor
            ja = 0
            while not est[ja]:
                ja += 1
            th = poses[i - 1, 2]
            if still_body and nj >= 2:
                th = _turn_still(body, i, poses, nj, ja)
            c, s = cos(th), sin(th)
            px = world[ja, 0] - (c * body[i, ja, 0] - s * body[i, ja, 1])
            py = world[ja, 1] - (s * body[i, ja, 0] + c * body[i, ja, 1])
            single[i] = True
        else:  # a gap: hold the body (or the pose)
            if still_body and nj >= 2:
                _place_previous(body, i, poses, nj, placed)
                _fit(body, i, placed, every, nj, nj, &px, &py, &th)
            else:
                px, py, th = poses[i - 1, 0], poses[i - 1, 1], poses[i - 1, 2]
            gap[i] = True
        th = _pymod(th + PI, 2.0 * PI) - PI
        poses[i, 0], poses[i, 1], poses[i, 2] = px, py, th
        c, s = cos(th), sin(th)
        for j in range(nj):
            a = active[i, j] != 0
            if prev[j] and not a:  # dropped
                e = open_ev[j]
                ev_off[e] = i - 1
                ev_xy[e, 0], ev_xy[e, 1] = world[j, 0], world[j, 1]
                open_ev[j] = -1
                world[j, 0] = NAN
                world[j, 1] = NAN
                established[j] = False
                count[j] = 0
            fresh = a and not prev[j]
            if fresh:
                world[j, 0] = 0.0
                world[j, 1] = 0.0
                established[j] = k == 0  # nothing to average against: use it at once
                ev_joint[n_ev], ev_on[n_ev] = j, i
                open_ev[j] = n_ev
                n_ev += 1
            if fresh or (tent[j] and count[j] < max_average):  # running mean of pose_i * body_i
                count[j] += 1
                cj = count[j]
                gx = c * body[i, j, 0] - s * body[i, j, 1] + px
                gy = s * body[i, j, 0] + c * body[i, j, 1] + py
                world[j, 0] += (gx - world[j, 0]) / cj
                world[j, 1] += (gy - world[j, 1]) / cj
                update_count[i, j] = cj
            established_all[i, j] = established[j] and a
            prev[j] = a
    for j in range(nj):
        e = open_ev[j]
        if e >= 0:
            ev_xy[e, 0], ev_xy[e, 1] = world[j, 0], world[j, 1]


cdef bint _hand_over(
    const double[:, :, ::1] body, double[:, ::1] world, const unsigned char[::1] est,
    const unsigned char[:, ::1] fit_set, const double[:, ::1] poses, Py_ssize_t i,
    Py_ssize_t nj, int64_t k,
) noexcept:
    """If reference points of sample i-1's fit are not in sample i's, move the world positions
    of sample i's fit set so that their fit to sample i-1's body is sample i-1's pose.

    Why: reference points creep relative to each other by ~0.5 mm per gait cycle; when the
    oldest leave, the fit snaps to the others and the pose jumps while the robot does not
    move. The mask runs head to tail, so those jumps have one sign and add up to a heading
    drift (+0.1 degrees per cycle at wall friction 0.9)."""
    cdef Py_ssize_t j
    cdef bint left = False
    cdef double tth, tx, ty, dth, dc, ds, qx, qy
    for j in range(nj):
        if fit_set[i - 1, j] and not est[j]:
            left = True
    if not left:
        return False
    _fit(body, i - 1, world, est, nj, k, &tx, &ty, &tth)  # the new set's fit at sample i-1
    # w' = P(T^-1(w)) = R(p_th - t_th) (w - t) + p
    dth = poses[i - 1, 2] - tth
    dc, ds = cos(dth), sin(dth)
    for j in range(nj):
        if est[j]:
            qx, qy = world[j, 0] - tx, world[j, 1] - ty
            world[j, 0] = dc * qx - ds * qy + poses[i - 1, 0]
            world[j, 1] = ds * qx + dc * qy + poses[i - 1, 1]
    return True


cdef inline void _rotated_jacobian(
    const double* bi, Py_ssize_t nj, Py_ssize_t j, Py_ssize_t middle, double c, double s,
    double* g0, double* g1,
) noexcept nogil:
    """``[g0; g1]`` = R(theta) @ joint_position_jacobian(body_i, [j], middle)[0], ``(2, J)``;
    ``bi`` is sample i's body-frame joint positions, ``(J, 2)`` row-major."""
    cdef Py_ssize_t q
    cdef double sign, dx, dy
    for q in range(nj):
        if j < q < middle:
            sign = 1.0
        elif middle <= q < j:
            sign = -1.0
        else:
            g0[q] = 0.0
            g1[q] = 0.0
            continue
        dx = sign * (bi[2 * j] - bi[2 * q])
        dy = sign * (bi[2 * j + 1] - bi[2 * q + 1])
        # S d = (-dy, dx), then rotate by theta
        g0[q] = c * -dy - s * dx
        g1[q] = s * -dy + c * dx


cdef void _apply_step(
    double[:, ::1] cov, const Py_ssize_t[::1] rows, Py_ssize_t n_c, const double[:, ::1] m_rows,
    const Py_ssize_t[::1] supp, Py_ssize_t n_s, const double[:, ::1] l_rows, Py_ssize_t nj,
    double sigma2, double[:, ::1] mp, double[:, ::1] block,
) noexcept:
    """The state's rows ``rows[:n_c]`` become ``M x + L dq`` (M on the support ``supp[:n_s]``,
    dq white with variance sigma2): their rows and columns of ``cov``, in place."""
    cdef Py_ssize_t dim = cov.shape[0]
    cdef Py_ssize_t aa, bb, col, q, x, r
    cdef double w, v, s0, s1, s2, s3, z0, z1, z2, z3, acc, nz
    # MP = M P (rows C, all columns), then the C x C block M P M^T + sigma^2 L L^T
    for aa in range(n_c):
        for x in range(dim):
            mp[aa, x] = 0.0
    for aa in range(n_c):
        for col in range(n_s):
            q = supp[col]
            w = m_rows[aa, q]
            if w != 0.0:
                for x in range(dim):
                    mp[aa, x] += w * cov[q, x]
    # Entry (a, b): the sum over the support of mp[a, q] m_rows[b, q], plus sigma^2 times
    # the sum over joints of l_rows[a, q] l_rows[b, q], each in that order from 0; four
    # entries of a row side by side (the same additions, four independent chains).
    for aa in range(n_c):
        bb = aa
        while bb + 4 <= n_c:
            s0 = s1 = s2 = s3 = 0.0
            for col in range(n_s):
                q = supp[col]
                v = mp[aa, q]
                s0 += v * m_rows[bb, q]
                s1 += v * m_rows[bb + 1, q]
                s2 += v * m_rows[bb + 2, q]
                s3 += v * m_rows[bb + 3, q]
            z0 = z1 = z2 = z3 = 0.0
            for q in range(nj):
                v = l_rows[aa, q]
                z0 += v * l_rows[bb, q]
                z1 += v * l_rows[bb + 1, q]
                z2 += v * l_rows[bb + 2, q]
                z3 += v * l_rows[bb + 3, q]
            s0 += sigma2 * z0
            s1 += sigma2 * z1
            s2 += sigma2 * z2
            s3 += sigma2 * z3
            block[aa, bb] = s0
            block[bb, aa] = s0
            block[aa, bb + 1] = s1
            block[bb + 1, aa] = s1
            block[aa, bb + 2] = s2
            block[bb + 2, aa] = s2
            block[aa, bb + 3] = s3
            block[bb + 3, aa] = s3
            bb += 4
        while bb < n_c:
            acc = 0.0
            for col in range(n_s):
                q = supp[col]
                acc += mp[aa, q] * m_rows[bb, q]
            nz = 0.0
            for q in range(nj):
                nz += l_rows[aa, q] * l_rows[bb, q]
            acc += sigma2 * nz
            block[aa, bb] = acc
            block[bb, aa] = acc
            bb += 1
    for aa in range(n_c):  # row and column of each changed state entry
        r = rows[aa]
        for x in range(dim):
            v = mp[aa, x]
            cov[r, x] = v
            cov[x, r] = v
    for aa in range(n_c):
        for bb in range(n_c):
            cov[rows[aa], rows[bb]] = block[aa, bb]


cdef int _fit_information_inverse(
    const double* bi, const Py_ssize_t[::1] fit, Py_ssize_t k, double c, double s,
    double[::1] vx, double[::1] vy, double* hinv,
) except -1:
    """For the pose fit to the joints ``fit[:k]`` of a body (``bi``, (J, 2) row-major) at
    heading (c, s): ``v_f`` = d(world position of joint fit[f])/d(theta) into vx, vy, and the
    inverse of the fit's information matrix [[k, 0, sum vx], [0, k, sum vy], [., ., sum |v|^2]]."""
    cdef Py_ssize_t f, j
    cdef double h02 = 0.0, h12 = 0.0, h22 = 0.0
    cdef double h[9]
    for f in range(k):
        j = fit[f]
        vx[f] = -s * bi[2 * j] - c * bi[2 * j + 1]
        vy[f] = c * bi[2 * j] - s * bi[2 * j + 1]
        h02 += vx[f]
        h12 += vy[f]
        h22 += vx[f] * vx[f] + vy[f] * vy[f]
    h[0] = <double>k
    h[1] = 0.0
    h[2] = h02
    h[3] = 0.0
    h[4] = <double>k
    h[5] = h12
    h[6] = h02
    h[7] = h12
    h[8] = h22
    _inverse_or_raise(h, hinv)
    return 0


cdef int _hand_over_step(
    double[:, ::1] cov, Py_ssize_t i, const double[:, ::1] poses, const double[:, :, ::1] body,
    const unsigned char[:, ::1] fit_set, Py_ssize_t middle, double sigma2,
    double[:, ::1] m_rows, double[:, ::1] l_rows, Py_ssize_t[::1] rows, Py_ssize_t[::1] supp,
    double[:, ::1] g, Py_ssize_t[::1] fit, double[::1] vx, double[::1] vy,
    double[:, ::1] dp, double[:, ::1] dl, double[:, ::1] mp, double[:, ::1] block,
) except -1:
    """The continuous hand-over at sample ``i`` (`_hand_over` of the trace), to first order.

    The remaining set R = fit_set[i] gets the world positions ``w' = P T^-1 (w)``, P the pose
    of sample i-1 (the fit of its set S = fit_set[i-1] to sample i-1's body) and T the fit of
    R to that body. So ``dw'_j = dw_j + G_j (dP - dT)`` with ``G_j = [I | perp(w_j - p)]``, and
    dP and dT are both linear in the world positions and in sample i-1's joint noise (the same
    dq in both: a hand-over with R = S changes nothing)."""
    cdef Py_ssize_t nj = fit_set.shape[1]
    cdef Py_ssize_t dim = cov.shape[0]
    cdef Py_ssize_t j, r, f, k, aa, q, col, n_c, n_s, e, sample
    cdef double th = poses[i - 1, 2]
    cdef double c = cos(th), s = sin(th)
    cdef double sign, a0, a1, ux, uy
    cdef double hinv[9]
    cdef const double* bi = &body[i - 1, 0, 0]
    cdef double* g0 = &g[0, 0]
    cdef double* g1 = &g[1, 0]
    for aa in range(3):
        for col in range(dim):
            dp[aa, col] = 0.0
        for q in range(nj):
            dl[aa, q] = 0.0
    for sample in range(i - 1, i + 1):  # + the fit of S (= dP), - the fit of R (= dT)
        sign = 1.0 if sample == i - 1 else -1.0
        k = 0
        for j in range(nj):
            if fit_set[sample, j]:
                fit[k] = j
                k += 1
        _fit_information_inverse(bi, fit, k, c, s, vx, vy, hinv)
        for f in range(k):
            j = fit[f]
            r = 6 + 2 * j
            _rotated_jacobian(bi, nj, j, middle, c, s, g0, g1)
            for aa in range(3):
                a0 = hinv[3 * aa + 0] + hinv[3 * aa + 2] * vx[f]
                a1 = hinv[3 * aa + 1] + hinv[3 * aa + 2] * vy[f]
                dp[aa, r] += sign * a0
                dp[aa, r + 1] += sign * a1
                for q in range(nj):
                    dl[aa, q] -= sign * (a0 * g0[q] + a1 * g1[q])
    n_s = 0
    for j in range(nj):
        if fit_set[i - 1, j] or fit_set[i, j]:
            supp[n_s], supp[n_s + 1] = 6 + 2 * j, 7 + 2 * j
            n_s += 2
    n_c = 0
    for f in range(k):  # the last fit above was R's: fit, vx, vy hold its joints
        j = fit[f]
        r = 6 + 2 * j
        ux, uy = vx[f], vy[f]  # perp(w_j - p), from sample i-1's body
        for e in range(2):
            rows[n_c + e] = r + e
            for col in range(dim):
                m_rows[n_c + e, col] = 0.0
            for col in range(n_s):
                q = supp[col]
                m_rows[n_c + e, q] = dp[e, q] + (ux if e == 0 else uy) * dp[2, q]
            m_rows[n_c + e, r + e] += 1.0
            for q in range(nj):
                l_rows[n_c + e, q] = dl[e, q] + (ux if e == 0 else uy) * dl[2, q]
        n_c += 2
    _apply_step(cov, rows, n_c, m_rows, supp, n_s, l_rows, nj, sigma2, mp, block)
    return 0


@cython.cdivision(True)
def propagate(
    double[:, ::1] cov, Py_ssize_t i, Py_ssize_t target, const double[::1] t,
    const double[:, ::1] poses, const double[:, :, ::1] body,
    const unsigned char[:, ::1] active, const unsigned char[:, ::1] fit_set,
    const int64_t[:, ::1] update_count, const unsigned char[::1] skippable,
    const double[::1] noise, Py_ssize_t n_warmup, Py_ssize_t middle,
    const unsigned char[::1] handed_over=None,
):
    """Propagate ``cov`` in place from sample ``i`` to ``target`` (pose rows valid there).

    ``noise`` = slip^2 (m^2 per m), single-anchor heading (rad^2/s), gap (m^2/s, rad^2/s) and
    joint-angle variances. A step maps the old state x to ``M x + L dq`` on the changed rows C
    (pose, averaged reference points) with dq the white joint noise; rows outside C are kept.
    """
    cdef Py_ssize_t nj = active.shape[1]
    cdef Py_ssize_t dim = cov.shape[0]
    cdef Py_ssize_t n_rows = 3 + 2 * nj
    cdef double slip2 = noise[0], single2 = noise[1], gap_m2 = noise[2], gap_rad2 = noise[3]
    cdef double sigma2 = noise[4]
    # M over all columns (only the support is non-zero), L, and MP, reused by every step
    cdef double[:, ::1] m_rows = np.zeros((n_rows, dim))
    cdef double[:, ::1] l_rows = np.zeros((n_rows, nj))
    cdef Py_ssize_t[::1] rows = np.zeros(n_rows, dtype=np.intp)  # state index of changed rows
    cdef Py_ssize_t[::1] supp = np.zeros(dim, dtype=np.intp)
    cdef double[:, ::1] g = np.zeros((2, nj))
    cdef Py_ssize_t[::1] fit = np.zeros(max(nj, 1), dtype=np.intp)
    cdef double[::1] vx = np.zeros(max(nj, 1))
    cdef double[::1] vy = np.zeros(max(nj, 1))
    cdef double[:, ::1] mp = np.zeros((n_rows, dim))
    cdef double[:, ::1] block = np.zeros((n_rows, n_rows))
    # the hand-over steps' own M and L (the main step relies on its rows' zeros), and dP - dT
    cdef bint any_handover = handed_over is not None
    cdef double[:, ::1] ho_m = np.zeros((n_rows, dim)) if any_handover else m_rows
    cdef double[:, ::1] ho_l = np.zeros((n_rows, nj)) if any_handover else l_rows
    cdef double[:, ::1] dp = np.zeros((3, dim))
    cdef double[:, ::1] dl = np.zeros((3, nj))
    cdef Py_ssize_t n_used = n_rows  # rows of m_rows / l_rows written by the last step
    cdef Py_ssize_t j, r, k, n_c, n_s, f, aa, q, col, x, d
    cdef int64_t cnt
    cdef double dist, slip, dt, th, c, s, a0, a1, v0x, v0y, wf, ux, uy, u
    cdef double hinv[9]
    cdef double* g0 = &g[0, 0] if nj > 0 else NULL
    cdef double* g1 = &g[1, 0] if nj > 0 else NULL
    cdef const double* bi
    while i < target:
        i += 1
        if any_handover and handed_over[i]:  # the world positions moved before this sample's fit
            _hand_over_step(
                cov, i, poses, body, fit_set, middle, sigma2, ho_m, ho_l, rows, supp, g, fit,
                vx, vy, dp, dl, mp, block,
            )
        dist = hypot(poses[i, 0] - poses[i - 1, 0], poses[i, 1] - poses[i - 1, 1])
        slip = slip2 * dist if (slip2 > 0.0 and dist > 0.0) else 0.0
        if skippable[i] and i != target:
            for j in range(nj):
                r = 6 + 2 * j
                if active[i, j]:
                    cov[r, r] += slip
                    cov[r + 1, r + 1] += slip
                elif active[i - 1, j]:
                    _zero_rows_cols(cov, r, dim)
            continue
        # process noise on the old state, before the map
        k = 0
        for j in range(nj):
            if active[i, j] and active[i - 1, j]:
                r = 6 + 2 * j
                cov[r, r] += slip
                cov[r + 1, r + 1] += slip
            if fit_set[i, j]:
                fit[k] = j
                k += 1
        dt = t[i] - t[i - 1]
        if k == 1:
            cov[2, 2] += single2 * dt
        elif k == 0 and i > n_warmup:  # before the first anchor the pose IS the origin
            cov[0, 0] += gap_m2 * dt
            cov[1, 1] += gap_m2 * dt
            cov[2, 2] += gap_rad2 * dt
        th = poses[i, 2]
        c, s = cos(th), sin(th)
        bi = &body[i, 0, 0]
        n_c = 3
        for aa in range(n_used):  # only the rows the last step wrote are not zero
            for x in range(dim):
                m_rows[aa, x] = 0.0
            for x in range(nj):
                l_rows[aa, x] = 0.0
        for aa in range(3):
            rows[aa] = aa
        n_s = 0
        # pose rows: v_j = d(world position of joint j)/d(theta) = R S p_j
        if k >= 2:
            _fit_information_inverse(bi, fit, k, c, s, vx, vy, hinv)
            for f in range(k):
                j = fit[f]
                r = 6 + 2 * j
                supp[n_s], supp[n_s + 1] = r, r + 1
                n_s += 2
                _rotated_jacobian(bi, nj, j, middle, c, s, g0, g1)
                for aa in range(3):
                    a0 = hinv[3 * aa + 0] + hinv[3 * aa + 2] * vx[f]
                    a1 = hinv[3 * aa + 1] + hinv[3 * aa + 2] * vy[f]
                    m_rows[aa, r] = a0
                    m_rows[aa, r + 1] = a1
                    for q in range(nj):
                        l_rows[aa, q] -= a0 * g0[q] + a1 * g1[q]
        elif k == 1:
            j = fit[0]
            r = 6 + 2 * j
            v0x = -s * bi[2 * j] - c * bi[2 * j + 1]
            v0y = c * bi[2 * j] - s * bi[2 * j + 1]
            m_rows[2, 2] = 1.0
            m_rows[0, r] = 1.0
            m_rows[1, r + 1] = 1.0
            m_rows[0, 2] = -v0x
            m_rows[1, 2] = -v0y
            supp[0], supp[1], supp[2] = 2, r, r + 1
            n_s = 3
            _rotated_jacobian(bi, nj, j, middle, c, s, g0, g1)
            for q in range(nj):
                l_rows[0, q] = -g0[q]
                l_rows[1, q] = -g1[q]
        else:
            for aa in range(3):
                m_rows[aa, aa] = 1.0
                supp[aa] = aa
            n_s = 3
        # running mean of pose_i * body_i: the c-th sample enters with weight 1/c
        for j in range(nj):
            cnt = update_count[i, j]
            if cnt == 0:
                continue
            r = 6 + 2 * j
            wf = 1.0 / cnt
            ux = -s * bi[2 * j] - c * bi[2 * j + 1]
            uy = c * bi[2 * j] - s * bi[2 * j + 1]
            _rotated_jacobian(bi, nj, j, middle, c, s, g0, g1)
            for d in range(2):
                u = ux if d == 0 else uy
                rows[n_c + d] = r + d
                for col in range(n_s):
                    q = supp[col]
                    m_rows[n_c + d, q] = (m_rows[d, q] + u * m_rows[2, q]) * wf
                for q in range(nj):
                    l_rows[n_c + d, q] = (l_rows[d, q] + u * l_rows[2, q] + g[d, q]) * wf
            if active[i - 1, j]:
                m_rows[n_c, r] += (cnt - 1.0) * wf
                m_rows[n_c + 1, r + 1] += (cnt - 1.0) * wf
                supp[n_s], supp[n_s + 1] = r, r + 1
                n_s += 2
            n_c += 2
        n_used = n_c
        _apply_step(cov, rows, n_c, m_rows, supp, n_s, l_rows, nj, sigma2, mp, block)
        for j in range(nj):  # dropped reference points leave the state
            if active[i - 1, j] and not active[i, j]:
                _zero_rows_cols(cov, 6 + 2 * j, dim)


cdef inline void _zero_rows_cols(double[:, ::1] cov, Py_ssize_t r, Py_ssize_t dim) noexcept:
    """Rows and columns ``r, r + 1`` of ``cov`` to zero (a reference point leaves the state)."""
    cdef Py_ssize_t x
    for x in range(dim):
        cov[r, x] = 0.0
        cov[r + 1, x] = 0.0
    for x in range(dim):
        cov[x, r] = 0.0
        cov[x, r + 1] = 0.0
