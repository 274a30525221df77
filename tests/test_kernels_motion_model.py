"""The compiled motion-model kernels (proprioslam/kernels/motion_model.pyx) bit for bit.

Each kernel is held to a plain-Python reference written here from the rule the module
documents, in the same arithmetic order (Python floats are IEEE doubles, no fused
multiply-add): `_ref_inv3` (LAPACK's dgetrf + dgetri as OpenBLAS orders them for n = 3),
`_ref_trace` (`motion_model._trace`: poses from established anchors, running-mean world
positions, slip rejection) and `_ref_propagate` (`motion_model._Propagator`'s step). Inputs are
synthetic with known structure (random-walk bodies, on/off activity runs) plus edge cases:
one sample, one joint, no anchors, coincident points, repeated values, NaN, zero time steps.
The end-to-end numbers of the earlier implementations are held by
tests/test_motion_model_golden.py and tests/test_motion_model_reference_numbers.py.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from proprioslam.kernels import motion_model as K
from proprioslam.motion_model import MotionModelConfig, _trace

INF_OR_NAN = "Array must not contain infs or NaNs."
SINGULAR = "Matrix is singular to machine precision."


# ------------------------------------------------------------------------------ references
def _ref_inv3(h: np.ndarray) -> np.ndarray:
    """3x3 inverse by partial-pivot LU (dgetrf) then inv(U) and the column solve (dgetri)."""
    h = [[float(h[r][c]) for c in range(3)] for r in range(3)]
    if not all(math.isfinite(v) for row in h for v in row):
        raise np.linalg.LinAlgError(INF_OR_NAN)
    a = [h[r][c] for c in range(3) for r in range(3)]  # column-major
    # LU, column 0: pivot = first largest magnitude; rows scaled by the pivot's reciprocal
    p0 = 0
    for r in (1, 2):
        if abs(a[r]) > abs(a[p0]):
            p0 = r
    if a[p0] == 0.0:
        raise np.linalg.LinAlgError(SINGULAR)
    rec = 1.0 / a[p0]
    a[0], a[p0] = a[p0], a[0]
    a[1], a[2] = rec * a[1], rec * a[2]
    # column 1: pivots so far, then minus L times the column (sums start from 0.0)
    a[3], a[3 + p0] = a[3 + p0], a[3]
    a[4] = a[4] + -1.0 * (0.0 + a[1] * a[3])
    a[5] = a[5] + -1.0 * (0.0 + a[2] * a[3])
    p1 = 2 if abs(a[5]) > abs(a[4]) else 1
    if a[3 + p1] == 0.0:
        raise np.linalg.LinAlgError(SINGULAR)
    rec = 1.0 / a[3 + p1]
    if p1 == 2:
        a[1], a[2], a[4], a[5] = a[2], a[1], a[5], a[4]
    a[5] = rec * a[5]
    # column 2
    a[6], a[6 + p0] = a[6 + p0], a[6]
    if p1 == 2:
        a[7], a[8] = a[8], a[7]
    a[7] = a[7] - ((0.0 + a[1] * a[6]) + 0.0)
    a[8] = a[8] + -1.0 * ((0.0 + a[2] * a[6]) + a[5] * a[7])
    if a[8] == 0.0:
        raise np.linalg.LinAlgError(SINGULAR)
    # inv(U), column by column: x = U_inv[:j, :j] @ u_j, times -1/u_jj
    a[0] = 1.0 / a[0]
    a[4] = 1.0 / a[4]
    a[3] = (-a[4]) * (a[3] * a[0])
    a[8] = 1.0 / a[8]
    x0 = a[6] * a[0] + a[7] * a[3]
    x1 = a[7] * a[4]
    a[6], a[7] = (-a[8]) * x0, (-a[8]) * x1
    # inv(A) L = inv(U), last column first, then undo the pivots on the columns
    w2 = a[5]
    a[5] = 0.0
    for r in range(3):
        a[3 + r] = a[3 + r] + -1.0 * (0.0 + a[6 + r] * w2)
    w1, w2 = a[1], a[2]
    a[1] = a[2] = 0.0
    for r in range(3):
        a[r] = a[r] + -1.0 * ((0.0 + a[3 + r] * w1) + a[6 + r] * w2)
    for j, p in ((1, p1), (0, p0)):
        for r in range(3):
            a[3 * j + r], a[3 * p + r] = a[3 * p + r], a[3 * j + r]
    return np.array([[a[r + 3 * c] for c in range(3)] for r in range(3)])


def _ref_still(b, i, pose, nj):
    """A gap's still body: Kabsch of sample i's joints onto where ``pose`` put sample i-1's."""
    c0, s0 = math.cos(pose[0][2]), math.sin(pose[0][2])
    x0, y0 = pose[0][0], pose[0][1]
    bx = by = wx = wy = 0.0
    for j in range(nj):
        bx += b[i][j][0]
        by += b[i][j][1]
        wx += c0 * b[i - 1][j][0] - s0 * b[i - 1][j][1] + x0
        wy += s0 * b[i - 1][j][0] + c0 * b[i - 1][j][1] + y0
    bx, by, wx, wy = bx / nj, by / nj, wx / nj, wy / nj
    sn = cs = 0.0
    for j in range(nj):
        ux, uy = b[i][j][0] - bx, b[i][j][1] - by
        vx = c0 * b[i - 1][j][0] - s0 * b[i - 1][j][1] + x0 - wx
        vy = s0 * b[i - 1][j][0] + c0 * b[i - 1][j][1] + y0 - wy
        sn += ux * vy - uy * vx
        cs += ux * vx + uy * vy
    th = math.atan2(sn, cs)
    c, s = math.cos(th), math.sin(th)
    return wx - (c * bx - s * by), wy - (s * bx + c * by), th


def _ref_turn_still(b, i, th0, nj, ja):
    """One anchor's still body: the heading turning sample i's joints about ``ja`` least."""
    c0, s0 = math.cos(th0), math.sin(th0)
    sn = cs = 0.0
    for j in range(nj):
        ux, uy = b[i][j][0] - b[i][ja][0], b[i][j][1] - b[i][ja][1]
        wx, wy = b[i - 1][j][0] - b[i - 1][ja][0], b[i - 1][j][1] - b[i - 1][ja][1]
        vx, vy = c0 * wx - s0 * wy, s0 * wx + c0 * wy
        sn += ux * vy - uy * vx
        cs += ux * vx + uy * vy
    return math.atan2(sn, cs)


def _ref_trace(body, active, max_average, slip_reject, still_body=False):
    """`_trace`'s rule, one sample at a time: returns the kernel's output arrays."""
    n, nj = active.shape
    n_events = int(active[0].sum() + (active[1:] & ~active[:-1]).sum()) if n else 0
    o = _outputs(n, nj, n_events)
    poses, gap, single, n_anchors, fit_rms, fit_set, update_count, est_all, reanchored = o[:9]
    ev_joint, ev_on, ev_off, ev_xy = o[9:]
    b = body.tolist()
    world = [[math.nan, math.nan] for _ in range(nj)]
    count = [0] * nj
    established = [False] * nj
    prev = [False] * nj
    open_ev = [-1] * nj
    n_ev = 0
    px = py = th = 0.0
    for i in range(n):
        act = [bool(v) for v in active[i]]
        est = [established[j] and act[j] for j in range(nj)]
        tent = [(not established[j]) and prev[j] and act[j] for j in range(nj)]
        dropped = any(established[j] and prev[j] and not act[j] for j in range(nj))
        if any(tent) and (dropped or sum(est) < 2):  # promote the tentative points
            for j in range(nj):
                if tent[j]:
                    est[j] = established[j] = True
                    count[j] = 0
                    tent[j] = False
        fit_set[i] = est
        k = sum(est)
        n_anchors[i] = k
        if i == 0:
            px = py = th = 0.0
        elif k >= 2:
            while True:
                js = [j for j in range(nj) if est[j]]
                bx = by = wx = wy = 0.0
                for j in js:
                    bx += b[i][j][0]
                    by += b[i][j][1]
                    wx += world[j][0]
                    wy += world[j][1]
                bx, by, wx, wy = bx / k, by / k, wx / k, wy / k
                sn = cs = 0.0
                for j in js:
                    ux, uy = b[i][j][0] - bx, b[i][j][1] - by
                    vx, vy = world[j][0] - wx, world[j][1] - wy
                    sn += ux * vy - uy * vx
                    cs += ux * vx + uy * vy
                th = math.atan2(sn, cs)
                c, s = math.cos(th), math.sin(th)
                px, py = wx - (c * bx - s * by), wy - (s * bx + c * by)
                r2, worst, worst_e2 = 0.0, -1, 0.0
                for j in js:
                    ex = c * b[i][j][0] - s * b[i][j][1] + px - world[j][0]
                    ey = s * b[i][j][0] + c * b[i][j][1] + py - world[j][1]
                    e2 = ex * ex + ey * ey
                    r2 += e2
                    if e2 > worst_e2:
                        worst, worst_e2 = j, e2
                if k < 3 or not worst_e2 > slip_reject * slip_reject:
                    break
                est[worst] = established[worst] = False
                count[worst] = 0
                fit_set[i, worst] = False
                k -= 1
                n_anchors[i] = k
                reanchored[i] += 1
            fit_rms[i] = math.sqrt(r2 / k)
        elif k == 1:
            th = float(poses[i - 1, 2])
            j = est.index(True)
            if still_body and nj >= 2:
                th = _ref_turn_still(b, i, th, nj, j)
            c, s = math.cos(th), math.sin(th)
            px = world[j][0] - (c * b[i][j][0] - s * b[i][j][1])
            py = world[j][1] - (s * b[i][j][0] + c * b[i][j][1])
            single[i] = True
        else:
            if still_body and nj >= 2:
                px, py, th = _ref_still(b, i, [[float(v) for v in poses[i - 1]]], nj)
            else:
                px, py, th = (float(v) for v in poses[i - 1])
            gap[i] = True
        th = (th + math.pi) % (2.0 * math.pi) - math.pi
        poses[i] = px, py, th
        c, s = math.cos(th), math.sin(th)
        for j in range(nj):
            a = act[j]
            if prev[j] and not a:
                e = open_ev[j]
                ev_off[e] = i - 1
                ev_xy[e] = world[j]
                open_ev[j] = -1
                world[j] = [math.nan, math.nan]
                established[j] = False
                count[j] = 0
            fresh = a and not prev[j]
            if fresh:
                world[j] = [0.0, 0.0]
                established[j] = k == 0
                ev_joint[n_ev], ev_on[n_ev] = j, i
                open_ev[j] = n_ev
                n_ev += 1
            if fresh or (tent[j] and count[j] < max_average):
                count[j] += 1
                cj = count[j]
                gx = c * b[i][j][0] - s * b[i][j][1] + px
                gy = s * b[i][j][0] + c * b[i][j][1] + py
                world[j][0] += (gx - world[j][0]) / cj
                world[j][1] += (gy - world[j][1]) / cj
                update_count[i, j] = cj
            est_all[i, j] = established[j] and a
            prev[j] = a
    for j in range(nj):
        if open_ev[j] >= 0:
            ev_xy[open_ev[j]] = world[j]
    return o


def _ref_rotated_jacobian(bi, j, middle, c, s):
    """R(theta) @ d(body position of joint j)/d(joint angles), rows x and y."""
    nj = len(bi)
    g = [[0.0] * nj, [0.0] * nj]
    for q in range(nj):
        if j < q < middle:
            sign = 1.0
        elif middle <= q < j:
            sign = -1.0
        else:
            continue
        dx = sign * (bi[j][0] - bi[q][0])
        dy = sign * (bi[j][1] - bi[q][1])
        g[0][q] = c * -dy - s * dx
        g[1][q] = s * -dy + c * dx
    return g


def _ref_propagate(cov, i, target, t, poses, body, active, fit_set, update_count, skippable,
                   noise, n_warmup, middle):  # fmt: skip
    """The covariance step x -> M x + L dq on the changed rows, from sample i to target."""
    nj = active.shape[1]
    dim = cov.shape[0]
    slip2, single2, gap_m2, gap_rad2, sigma2 = (float(v) for v in noise)
    P = cov.tolist()
    while i < target:
        i += 1
        dist = math.hypot(poses[i, 0] - poses[i - 1, 0], poses[i, 1] - poses[i - 1, 1])
        slip = slip2 * dist if (slip2 > 0.0 and dist > 0.0) else 0.0
        dropped = [j for j in range(nj) if active[i - 1, j] and not active[i, j]]
        if skippable[i] and i != target:
            for j in range(nj):
                if active[i, j]:
                    P[6 + 2 * j][6 + 2 * j] += slip
                    P[7 + 2 * j][7 + 2 * j] += slip
            _ref_drop(P, dropped)
            continue
        fit = []
        for j in range(nj):
            if active[i, j] and active[i - 1, j]:
                P[6 + 2 * j][6 + 2 * j] += slip
                P[7 + 2 * j][7 + 2 * j] += slip
            if fit_set[i, j]:
                fit.append(j)
        k = len(fit)
        dt = float(t[i] - t[i - 1])
        if k == 1:
            P[2][2] += single2 * dt
        elif k == 0 and i > n_warmup:
            P[0][0] += gap_m2 * dt
            P[1][1] += gap_m2 * dt
            P[2][2] += gap_rad2 * dt
        th = float(poses[i, 2])
        c, s = math.cos(th), math.sin(th)
        bi = body[i].tolist()
        M = [[0.0] * dim for _ in range(3)]  # rows: pose, then each averaged coordinate
        L = [[0.0] * nj for _ in range(3)]
        rows = [0, 1, 2]
        supp = []
        if k >= 2:
            vx = [-s * bi[j][0] - c * bi[j][1] for j in fit]
            vy = [c * bi[j][0] - s * bi[j][1] for j in fit]
            h02 = h12 = h22 = 0.0
            for f in range(k):
                h02 += vx[f]
                h12 += vy[f]
                h22 += vx[f] * vx[f] + vy[f] * vy[f]
            hinv = _ref_inv3([[float(k), 0.0, h02], [0.0, float(k), h12], [h02, h12, h22]])
            for f, j in enumerate(fit):
                r = 6 + 2 * j
                supp += [r, r + 1]
                g = _ref_rotated_jacobian(bi, j, middle, c, s)
                for a in range(3):
                    a0 = hinv[a, 0] + hinv[a, 2] * vx[f]
                    a1 = hinv[a, 1] + hinv[a, 2] * vy[f]
                    M[a][r], M[a][r + 1] = a0, a1
                    for q in range(nj):
                        L[a][q] -= a0 * g[0][q] + a1 * g[1][q]
        elif k == 1:
            j = fit[0]
            r = 6 + 2 * j
            M[2][2] = M[0][r] = M[1][r + 1] = 1.0
            M[0][2] = -(-s * bi[j][0] - c * bi[j][1])
            M[1][2] = -(c * bi[j][0] - s * bi[j][1])
            supp = [2, r, r + 1]
            g = _ref_rotated_jacobian(bi, j, middle, c, s)
            L[0], L[1] = [-v for v in g[0]], [-v for v in g[1]]
        else:
            M[0][0] = M[1][1] = M[2][2] = 1.0
            supp = [0, 1, 2]
        for j in range(nj):  # running mean: the cnt-th sample enters with weight 1/cnt
            cnt = int(update_count[i, j])
            if cnt == 0:
                continue
            r = 6 + 2 * j
            wf = 1.0 / cnt
            u_xy = (-s * bi[j][0] - c * bi[j][1], c * bi[j][0] - s * bi[j][1])
            g = _ref_rotated_jacobian(bi, j, middle, c, s)
            for d in range(2):
                m_row = [0.0] * dim
                for q in supp:
                    m_row[q] = (M[d][q] + u_xy[d] * M[2][q]) * wf
                if active[i - 1, j]:
                    m_row[r + d] += (cnt - 1.0) * wf
                M.append(m_row)
                L.append([(L[d][q] + u_xy[d] * L[2][q] + g[d][q]) * wf for q in range(nj)])
                rows.append(r + d)
            if active[i - 1, j]:
                supp += [r, r + 1]
        n_c = len(rows)
        MP = [[0.0] * dim for _ in range(n_c)]
        for a in range(n_c):
            for q in supp:
                w = M[a][q]
                if w != 0.0:
                    for x in range(dim):
                        MP[a][x] += w * P[q][x]
        block = [[0.0] * n_c for _ in range(n_c)]
        for a in range(n_c):
            for b in range(a, n_c):
                acc = 0.0
                for q in supp:
                    acc += MP[a][q] * M[b][q]
                nz = 0.0
                for q in range(nj):
                    nz += L[a][q] * L[b][q]
                acc += sigma2 * nz
                block[a][b] = block[b][a] = acc
        for a in range(n_c):
            for x in range(dim):
                P[rows[a]][x] = P[x][rows[a]] = MP[a][x]
        for a in range(n_c):
            for b in range(n_c):
                P[rows[a]][rows[b]] = block[a][b]
        _ref_drop(P, dropped)
    cov[:, :] = np.array(P).reshape(cov.shape)


def _ref_drop(P, joints):
    """Dropped reference points leave the state: their rows and columns are zero."""
    for j in joints:
        for r in (6 + 2 * j, 7 + 2 * j):
            for x in range(len(P)):
                P[r][x] = P[x][r] = 0.0


# ------------------------------------------------------------------------------ helpers
def _outputs(n, nj, n_events):
    return [
        np.zeros((n, 3)), np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, np.int64),
        np.full(n, np.nan), np.zeros((n, nj), bool), np.zeros((n, nj), np.int64),
        np.zeros((n, nj), bool), np.zeros(n, np.int64), np.zeros(n_events, np.int64),
        np.zeros(n_events, np.int64), np.full(n_events, n - 1, np.int64), np.zeros((n_events, 2)),
    ]  # fmt: skip


def _kernel_trace(body, active, max_average, slip_reject, still_body=False):
    n, nj = active.shape
    n_events = int(active[0].sum() + (active[1:] & ~active[:-1]).sum()) if n else 0
    o = _outputs(n, nj, n_events)
    K.trace(body, active, max_average, slip_reject, *o, still_body=still_body)
    return o


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _synthetic(rng, n: int, nj: int, flip: float):
    """Random-walk body-frame joint positions and activity in on/off runs."""
    active = np.zeros((n, nj), bool)
    state = rng.random(nj) < 0.6
    for i in range(n):
        state = state ^ (rng.random(nj) < flip)
        active[i] = state
    steps = rng.normal(scale=0.004, size=(n, nj, 2))
    body = np.cumsum(steps, axis=0) + np.arange(nj)[None, :, None] * np.array([0.1, 0.02])
    return np.ascontiguousarray(body), active


def _propagator_inputs(rng, body, active, max_average=6, slip_reject=math.inf):
    n, nj = active.shape
    o = _kernel_trace(body, active, max_average, slip_reject)
    poses, fit_set, update_count = o[0], o[5], o[6]
    t = np.cumsum(rng.uniform(0.01, 0.03, n))
    k_fit = fit_set.sum(axis=1)
    skippable = (update_count.max(axis=1, initial=0) == 0) & (k_fit >= 2)
    skippable[:-1] &= k_fit[1:] >= 2
    skippable[-1] = False
    noise = np.array([1.7e-6, 0.0025, 0.0025, 0.0025, 4e-6])
    first = np.flatnonzero(active.any(axis=1))
    n_warmup = int(first[0]) if first.size else n
    dim = 6 + 2 * nj
    a = rng.normal(size=(dim, dim)) * 1e-3
    return dict(
        cov=a @ a.T, t=t, poses=poses, body=body, active=active, fit_set=fit_set,
        update_count=update_count, skippable=skippable, noise=noise, n_warmup=n_warmup,
        middle=(nj + 1) // 2,
    )  # fmt: skip


def _both_propagate(inp, i0, i1):
    """(reference, kernel) results of one replay: each the stepped covariance or the error."""
    args = [inp[k] for k in ("t", "poses", "body", "active", "fit_set", "update_count")]
    args += [inp["skippable"], inp["noise"], inp["n_warmup"], inp["middle"]]
    out = []
    for fn in (_ref_propagate, K.propagate):
        cov = inp["cov"].copy()
        try:
            fn(cov, i0, i1, *args)
            out.append(cov)
        except np.linalg.LinAlgError as e:
            out.append(str(e))
    return out


# ------------------------------------------------------------------------------ inv3
def test_inv3_equals_the_lu_reference_bitwise_and_inverts() -> None:
    rng = np.random.default_rng(3)
    for it in range(3000):
        if it % 3 == 0:  # the pose-fit normal matrix: [[k, 0, h02], [0, k, h12], [., ., h22]]
            k = int(rng.integers(2, 9))
            v = rng.normal(size=(2, k)) * 10 ** rng.uniform(-2, 1.5)
            h02, h12 = v[0].sum(), v[1].sum()
            h = np.array([[k, 0.0, h02], [0.0, k, h12], [h02, h12, float((v * v).sum())]])
        elif it % 3 == 1:  # small integers: ties between pivots, exact zeros, signed zeros
            h = rng.integers(-3, 4, size=(3, 3)) * rng.choice([1e-3, 0.5, 7.0])
        else:
            h = rng.normal(size=(3, 3))
        h = np.ascontiguousarray(h, dtype=float)
        try:
            ref = _ref_inv3(h)
        except np.linalg.LinAlgError as e:
            with pytest.raises(np.linalg.LinAlgError, match=str(e)):
                K.inv3(h)
            continue
        out = K.inv3(h)
        assert _same(out, ref), h
        if np.linalg.cond(h) < 1e8:
            np.testing.assert_allclose(out @ h, np.eye(3), atol=1e-7)


def test_inv3_pivots_and_errors() -> None:
    # a leading zero forces row swaps; the exact inverse, with the signed zeros that
    # np.linalg.inv gave in the numba kernel (LAPACK's updates subtract +0 products)
    h = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 2.0], [4.0, 0.0, 0.0]])
    assert _same(K.inv3(h), np.array([[-0.0, -0.0, 0.25], [1.0, -0.0, 0.0], [0.0, 0.5, 0.0]]))
    for bad, msg in (
        (np.ones((3, 3)), SINGULAR),
        (np.zeros((3, 3)), SINGULAR),
        (np.diag([1.0, np.nan, 1.0]), INF_OR_NAN),
        (np.diag([1.0, 1.0, -np.inf]), INF_OR_NAN),
    ):
        with pytest.raises(np.linalg.LinAlgError, match=msg):
            K.inv3(bad)
    with pytest.raises(ValueError, match="3x3"):
        K.inv3(np.eye(2))


# ------------------------------------------------------------------------------ trace
@pytest.mark.parametrize(
    ("n", "nj", "flip", "max_average", "slip_reject"),
    [
        (1, 5, 0.1, 24, math.inf),  # one sample
        (40, 1, 0.1, 3, math.inf),  # one joint: never more than one anchor
        (200, 11, 0.03, 24, math.inf),  # the robot's joint count, long holds
        (200, 11, 0.03, 5, 0.004),  # slipped anchors leave the fit
        (150, 6, 0.3, 1, 0.0),  # rapid on/off, every third anchor rejected at once
        (60, 4, 0.0, 24, math.inf),  # activity never changes
    ],
)
@pytest.mark.parametrize("still_body", [False, True])
def test_trace_equals_the_reference_bitwise(
    n, nj, flip, max_average, slip_reject, still_body
) -> None:
    rng = np.random.default_rng(n * 100 + nj)
    body, active = _synthetic(rng, n, nj, flip)
    ref = _ref_trace(body, active, max_average, slip_reject, still_body)
    new = _kernel_trace(body, active, max_average, slip_reject, still_body)
    for k, (a, b) in enumerate(zip(ref, new, strict=True)):
        assert _same(a, b), k
    if slip_reject == 0.004:
        assert new[8].sum() > 0  # the rejection path ran
    if flip == 0.3:
        assert new[1][1:].any() and new[2].any()  # the gap and one-anchor paths ran


def test_trace_edge_inputs_bitwise() -> None:
    rng = np.random.default_rng(11)
    body, active = _synthetic(rng, 80, 7, 0.05)
    cases = {
        "coincident": np.zeros_like(body),  # every fit degenerate (atan2(0, 0))
        "repeated": np.round(body, 2),
        "nan": body.copy(),
    }
    cases["nan"][30, 3, 0] = np.nan
    for name, b in cases.items():
        ref = _ref_trace(b, active, 4, 0.002)
        new = _kernel_trace(b, active, 4, 0.002)
        for k, (x, y) in enumerate(zip(ref, new, strict=True)):
            assert _same(x, y), (name, k)
    none = np.zeros_like(active)  # no anchor at all: the pose is held at the origin
    new = _kernel_trace(body, none, 4, math.inf)
    assert not new[0].any() and new[1][1:].all() and len(new[9]) == 0
    for name, b in cases.items():  # the still body's fit on the same degenerate bodies
        ref = _ref_trace(b, none, 4, math.inf, True)
        new = _kernel_trace(b, none, 4, math.inf, True)
        for k, (x, y) in enumerate(zip(ref, new, strict=True)):
            assert _same(x, y), (name, k)


def test_a_gap_holds_the_body_still_while_its_shape_changes() -> None:
    """Known answer: a body lying still in the world while its joints move, seen in the frame
    of a middle segment that turns by up to 0.3 rad. With no anchor, the still-body rule
    recovers that turn and keeps every joint where it was; holding the pose keeps none of it."""
    n, nj, mid = 30, 9, 4
    rest = np.c_[np.linspace(-0.6, 0.6, nj), 0.05 * np.sin(np.linspace(0, 3, nj))]
    turn = np.linspace(0.0, 0.3, n)
    world = np.repeat(rest[None], n, axis=0)  # the truth: every joint still
    # the shape change is a rotation of the whole body about the middle joint
    pose_true = np.c_[np.repeat(rest[mid][None], n, axis=0), turn]
    body = np.empty((n, nj, 2))
    for i in range(n):
        c, s = math.cos(turn[i]), math.sin(turn[i])
        body[i] = (world[i] - pose_true[i, :2]) @ np.array([[c, -s], [s, c]])
    body = np.ascontiguousarray(body)
    none = np.zeros((n, nj), bool)
    still = _kernel_trace(body, none, 4, math.inf, True)[0]
    held = _kernel_trace(body, none, 4, math.inf, False)[0]
    rel = still[:, 2] - still[0, 2]
    np.testing.assert_allclose(rel, turn, atol=1e-12)
    placed = np.einsum("nij,nkj->nki", _rot(still[:, 2]), body) + still[:, None, :2]
    np.testing.assert_allclose(placed, placed[0][None].repeat(n, axis=0), atol=1e-12)
    assert np.all(held == 0.0)
    # One anchor (some joint, still in the world): the body turns about it as little as the
    # joints allow, so the turn is recovered again; held, the heading stays at 0.
    for anchor in (mid, 1):
        one = np.zeros((n, nj), bool)
        one[:, anchor] = True
        o = _kernel_trace(body, one, 4, math.inf, True)
        assert o[2][1:].all()  # every later sample is a one-anchor sample
        np.testing.assert_allclose(o[0][:, 2] - o[0][0, 2], turn, atol=1e-12)
        placed = np.einsum("nij,nkj->nki", _rot(o[0][:, 2]), body) + o[0][:, None, :2]
        np.testing.assert_allclose(placed, placed[0][None].repeat(n, axis=0), atol=1e-12)
        assert np.all(_kernel_trace(body, one, 4, math.inf, False)[0][:, 2] == 0.0)


def _rot(th: np.ndarray) -> np.ndarray:
    c, s = np.cos(th), np.sin(th)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def test_trace_through_the_module_keeps_its_outputs() -> None:
    """`motion_model._trace` (the caller) returns what the kernel wrote, as before."""
    rng = np.random.default_rng(5)
    body, active = _synthetic(rng, 120, 9, 0.04)
    t = np.arange(120) * 0.02
    tr = _trace(t, body, active, MotionModelConfig().max_average)
    ref = _ref_trace(body, active, MotionModelConfig().max_average, math.inf)
    assert _same(tr.poses, ref[0]) and _same(tr.fit_set, ref[5]) and _same(tr.gap, ref[1])
    assert [p.i_on for p in tr.reference_points] == ref[10].tolist()


# ------------------------------------------------------------------------------ propagate
@pytest.mark.parametrize(
    ("nj", "flip", "slip_reject"),
    [(11, 0.03, math.inf), (6, 0.15, 0.003), (1, 0.1, math.inf), (3, 0.3, math.inf)],
)
def test_propagate_equals_the_reference_bitwise(nj, flip, slip_reject) -> None:
    rng = np.random.default_rng(nj)
    body, active = _synthetic(rng, 90, nj, flip)
    inp = _propagator_inputs(rng, body, active, slip_reject=slip_reject)
    for i0, i1 in ((0, 89), (0, 0), (10, 11), (37, 64)):
        ref, new = _both_propagate(inp, i0, i1)
        assert isinstance(ref, np.ndarray), ref  # these inputs have well-posed fits
        assert _same(ref, new), (i0, i1)


def test_propagate_edge_inputs_bitwise() -> None:
    rng = np.random.default_rng(8)
    body, active = _synthetic(rng, 70, 7, 0.06)
    inp = _propagator_inputs(rng, body, active)
    inp["t"][20] = inp["t"][19]  # a zero time step
    inp["skippable"] = rng.random(70) < 0.5  # skipped steps anywhere
    inp["noise"] = np.array([0.0, 0.0025, 0.0025, 0.0025, 4e-6])  # no slip term
    ref, new = _both_propagate(inp, 0, 69)
    assert _same(ref, new)
    bad = dict(inp, body=body.copy())
    bad["body"][40:, :, :] = np.nan  # a non-finite pose fit raises as np.linalg.inv does
    assert _both_propagate(bad, 0, 69) == [INF_OR_NAN, INF_OR_NAN]
    same = dict(inp, body=np.zeros_like(body))  # coincident fit points: a singular fit
    assert _both_propagate(same, 0, 69) == [SINGULAR, SINGULAR]


def test_motion_model_imports_no_jit_compiler() -> None:
    """The point of the port: `proprioslam map`'s motion model loads neither numba nor
    scipy.linalg (which numba's LAPACK needed)."""
    code = "import sys, proprioslam.motion_model; print('numba' in sys.modules, 'scipy.linalg' in sys.modules)"  # noqa: E501
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
