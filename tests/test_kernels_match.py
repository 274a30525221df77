"""The compiled match kernels (proprioslam/kernels/match.pyx) equal plain numpy / Python
references bit for bit (issue 7: moving them off numba must not move any output).

The references are written from the formulas match.py documents: a closest-point scan over
every segment (no pruning), f_match's residuals and Jacobian one sample at a time, and
np.interp of every spline-weight column. Python floats and libm (math.cos/sin, np.hypot)
round exactly as the C loops do, so equality is exact, not a tolerance.
"""

from __future__ import annotations

import bisect
import math

import numpy as np
import pytest
from match_reference import closest_numpy as _closest_numpy
from synthetic_postures import s_bend, snake_in_tube, straight

from proprioslam.contour import extract_contours
from proprioslam.kernels import match as kernels
from proprioslam.match import _Problem
from proprioslam.robot import RobotModel, relative

ROBOT = RobotModel()


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _polylines(rng, b: int, s: int, step: float = 0.05):
    """Random walks as `_Polylines` stores them: vertices, unit tangents, arcs, lengths."""
    a = np.cumsum(rng.normal(0.0, step, (b, s + 1, 2)), axis=1)
    return (a, *_arrays(a))


def _arrays(a):
    seg = np.diff(a, axis=1)
    length = np.hypot(seg[..., 0], seg[..., 1])
    u = seg / np.where(length > 0.0, length, np.inf)[..., None]
    arc = np.concatenate([np.zeros((a.shape[0], 1)), np.cumsum(length, 1)], 1)
    return u, arc, length


def _closest_python(x, a, u, arc, length, s0, s1, rows=None):
    """The same scan in plain Python, any input (NaN compares false: such a query keeps
    segment 0 as when no segment lies in the piece). ``rows[b]``: the polyline of batch b."""
    n_b, n_m = x.shape[0], x.shape[1]
    foot, foot_arc, normal = np.empty((n_b, n_m, 2)), np.empty((n_b, n_m)), np.empty((n_b, n_m, 2))
    for b in range(n_b):
        r = b if rows is None else int(rows[b])
        av, uv, arcv, lv = a[r].tolist(), u[r].tolist(), arc[r].tolist(), length[r].tolist()
        lo = [max(float(s0[b]) - arcv[j], 0.0) for j in range(len(lv))]
        hi = [min(float(s1[b]) - arcv[j], lv[j]) for j in range(len(lv))]
        for i in range(n_m):
            px, py = float(x[b, i, 0]), float(x[b, i, 1])
            best, best_d2, best_tau = 0, math.inf, 0.0
            for j in range(len(lv)):
                if not (lv[j] > 0.0 and hi[j] >= lo[j]):
                    continue
                rx, ry = px - av[j][0], py - av[j][1]
                proj = rx * uv[j][0] + ry * uv[j][1]
                tau = min(max(proj, lo[j]), hi[j])
                d2 = rx * rx + ry * ry + tau * (tau - 2.0 * proj)
                if d2 < best_d2:
                    best, best_d2, best_tau = j, d2, tau
            if best_d2 == math.inf:
                rx, ry = px - av[0][0], py - av[0][1]
                best_tau = min(max(rx * uv[0][0] + ry * uv[0][1], lo[0]), hi[0])
            ux, uy = uv[best]
            foot[b, i] = av[best][0] + best_tau * ux, av[best][1] + best_tau * uy
            foot_arc[b, i] = arcv[best] + best_tau
            normal[b, i] = -uy, ux
    return foot, foot_arc, normal


def test_closest_equals_a_plain_scan_bitwise():
    rng = np.random.default_rng(31)
    for case in range(120):
        b, m, s = (int(v) for v in rng.integers(1, [6, 12, 80]))
        if case % 20 == 0:
            m = 0  # no queries
        if case % 9 == 0:
            s = 1  # one segment
        a, u, arc, length = _polylines(rng, b, s)
        if case % 5 == 0 and s > 2:
            a[:, s // 2 + 1] = a[:, s // 2]  # a zero-length segment (padding does this)
            u, arc, length = _arrays(a)
        s0 = rng.uniform(-0.1, 0.5, b) * arc[:, -1]
        s1 = s0 + rng.uniform(-0.1, 1.0, b) * arc[:, -1]  # some pieces are empty
        # near queries and far ones (far: whole chunks of segments are skipped)
        x = a[:, :1] + rng.normal(0.0, 0.3 if case % 2 else 3.0, (b, m, 2))
        got = kernels.closest(x, a, u, arc, length, s0, s1)
        for g, w in zip(got, _closest_numpy(x, a, u, arc, length, s0, s1), strict=True):
            assert _same(g, w), case


def test_closest_on_long_curves_with_ties_and_nan_equals_plain_python_bitwise():
    rng = np.random.default_rng(32)
    for case in range(12):
        a, u, arc, length = _polylines(rng, 2, 300, step=0.02)
        if case % 3 == 0:
            a = np.round(a, 1)  # many equal distances: the first minimum must win
            u, arc, length = _arrays(a)
        s0 = np.array([0.0, 0.2]) * arc[:, -1]
        s1 = np.array([1.0, 0.7]) * arc[:, -1]
        x = a[:, rng.integers(0, 300, 15)] + rng.normal(0.0, 0.05, (2, 15, 2))
        x[0, 3] = np.nan, 0.0  # NaN query
        x[1, 5] = np.inf, 1.0
        if case % 4 == 1:
            s1[1] = np.nan  # a NaN piece: no segment inside it
        got = kernels.closest(x, a, u, arc, length, s0, s1)
        want = _closest_python(x, a, u, arc, length, s0, s1)
        for g, w in zip(got, want, strict=True):
            assert _same(g, w), case


def _evaluate_python(pts0, u0, arc, length, total, last, on_b, swap, end_idx, frac, n, xi):
    """f_match's residuals and Jacobian from the formulas of `_Problem.evaluate`, one sample
    at a time in plain Python (no pruning in the closest search)."""
    rows, k = pts0.shape[0], frac.shape[0]
    c, s = math.cos(float(xi[2])), math.sin(float(xi[2]))
    tx, ty = float(xi[0]), float(xi[1])

    def place(i, x, y, shift=True):
        if not on_b[i]:
            return x, y
        return (c * x - s * y + tx, s * x + c * y + ty) if shift else (c * x - s * y, s * x + c * y)

    pts = np.array([[place(i, *p) for p in pts0[i].tolist()] for i in range(rows)])
    u = np.array([[place(i, *p, shift=False) for p in u0[i].tolist()] for i in range(rows)])
    ends = pts[swap, end_idx][:, None, :]
    _, arc_end, n_end = _closest_python(ends, pts, u, arc, length, np.zeros(rows), total)
    d_bound = np.zeros((rows, 3))
    for i in range(rows):
        ux, uy = float(n_end[i, 0, 1]), -float(n_end[i, 0, 0])
        lx, ly = float(ends[i, 0, 0]) - tx, float(ends[i, 0, 1]) - ty
        if 1e-12 < arc_end[i, 0] < total[i] - 1e-12:
            sg = 1.0 if on_b[swap[i]] else -1.0
            d_bound[i] = ux * sg, uy * sg, (lx * uy - ly * ux) * sg
    s0 = np.r_[np.zeros(n), arc_end[n:, 0]]  # sections: front [0, b1], back [a2, end]
    s1 = np.r_[arc_end[:n, 0], total[n:]]
    s_samp, samples, u_s = np.empty((rows, k)), np.empty((rows, k, 2)), np.empty((rows, k, 2))
    for i in range(rows):
        row_arc = arc[i, : last[i] + 1].tolist()
        for m in range(k):
            sm = float(s0[i]) + (float(s1[i]) - float(s0[i])) * float(frac[m])
            s_samp[i, m] = sm
            if sm <= 0.0:
                px, py = pts0[i, 0].tolist()
            elif sm >= total[i]:
                px, py = pts0[i, last[i]].tolist()
            else:
                j = bisect.bisect_right(row_arc, sm) - 1
                f = (sm - row_arc[j]) / (row_arc[j + 1] - row_arc[j])
                (x0, y0), (x1, y1) = pts0[i, j].tolist(), pts0[i, j + 1].tolist()
                px, py = x0 + f * (x1 - x0), y0 + f * (y1 - y0)
            jt = min(max(bisect.bisect_right(arc[i].tolist(), sm) - 1, 0), int(last[i]) - 1)
            samples[i, m] = place(i, px, py)
            u_s[i, m] = u[i, jt]
    foot, foot_arc, normal = _closest_python(samples, pts, u, arc, length, s0[swap], s1[swap], swap)
    r, jac = np.empty((rows, k)), np.empty((rows, k, 3))
    e, moving = np.empty((rows, k, 2)), np.empty((rows, k, 2))
    for i in range(rows):
        o, sign = int(swap[i]), (1.0 if on_b[i] else -1.0)
        for m in range(k):
            vx, vy = (samples[i, m] - foot[i, m]).tolist()
            nx, ny = normal[i, m].tolist()
            d = float(np.hypot(vx, vy))  # libm's hypot (math.hypot is CPython's own)
            side = -1.0 if vx * nx + vy * ny < 0.0 else 1.0
            r[i, m] = side * d
            ex, ey = (vx / d * side, vy / d * side) if d > 1e-12 else (nx, ny)
            e[i, m] = ex, ey
            p = samples[i, m] if on_b[i] else foot[i, m]
            mx, my = float(p[0]) - tx, float(p[1]) - ty
            moving[i, m] = mx, my
            share = float(frac[m]) if i < n else 1.0 - float(frac[m])
            slide = (ex * float(u_s[i, m, 0]) + ey * float(u_s[i, m, 1])) * share
            jrow = [ex * sign, ey * sign, (mx * ey - my * ex) * sign]
            jrow = [jv + slide * float(db) for jv, db in zip(jrow, d_bound[i], strict=True)]
            bound = s0[o] if i < n else s1[o]
            if abs(float(foot_arc[i, m]) - float(bound)) < 1e-12:  # foot clamped at a bound
                along = ex * ny - ey * nx
                jrow = [jv - along * float(db) for jv, db in zip(jrow, d_bound[o], strict=True)]
            jac[i, m] = jrow
    return r, jac, s1 - s0, foot_arc, moving, e, s_samp


def _kernel_args(problem: _Problem, xi: np.ndarray) -> tuple:
    """The arguments `_Problem.evaluate` passes to the kernel."""
    st = problem.stack
    return (
        st.pts, st.u, st.arc, st.length, problem._total, st.last, problem.on_b,
        problem.swap, problem.end_idx, problem.frac, problem.n, xi,
    )  # fmt: skip


def _problems():
    """Contour pairs of snakes in a straight tube and an S-bend, both front/back roles."""
    for tube, u_a, du in ((straight(), 7.0, 0.5), (s_bend(), 8.0, 0.4), (s_bend(), 10.0, 0.7)):
        pa, pb = snake_in_tube(tube, ROBOT, u_a), snake_in_tube(tube, ROBOT, u_a + du)
        a, b = extract_contours(pa.q, ROBOT), extract_contours(pb.q, ROBOT)
        yield a, b, relative(pa.pose, pb.pose)


def test_evaluate_equals_plain_python_bitwise_on_contour_problems():
    rng = np.random.default_rng(33)
    checked = 0
    for a, b, truth in _problems():
        for b_front in (True, False):
            for k in (10, 1):
                problem = _Problem(a.curves(), b.curves(), k, b_front)
                for sd in (0.0, 0.05, 0.4):
                    xi = truth + rng.normal(0.0, sd, 3)
                    args = _kernel_args(problem, xi)
                    got = kernels.evaluate(*args)
                    want = _evaluate_python(*args)
                    for g, w in zip(got, want, strict=True):
                        assert _same(g, w), (b_front, k, sd)
                    checked += 1
    assert checked == 36


def test_evaluate_of_a_nan_pose_raises_zero_division_as_before():
    """A NaN pose makes every sample's arc length NaN; on a padded (shorter) curve the
    interpolation then divides by a zero-length padding segment. The numba kernel raised
    ZeroDivisionError there (Python division semantics); the compiled one does the same."""
    a, b, truth = next(_problems())
    problem = _Problem(a.curves(), b.curves(), 10, True)
    assert len(set(problem.stack.last.tolist())) > 1  # some curves are padded
    with pytest.raises(ZeroDivisionError):
        kernels.evaluate(*_kernel_args(problem, np.array([np.nan, 0.0, 0.0])))


def test_design_equals_np_interp_per_column_bitwise():
    rng = np.random.default_rng(34)
    n_rows, k, n_grid, width = 4, 7, 40, 5
    grids = np.sort(rng.uniform(0.0, 2.0, (3, n_grid)), axis=1)
    grids[1, 20] = grids[1, 19]  # a repeated knot
    weights = rng.normal(size=(3, n_grid, width))
    weights[2, 5:9, 1] = 0.5  # a flat piece
    key_len = np.array([n_grid, 30, n_grid])  # key 1 uses only the first 30 knots
    key_m = np.array([5, 3, 2])
    key_col = np.array([0, 10, 16])
    n_cols = 20
    entry_key = np.array([0, 1, -1, 2, 1, 0, 2, -1])  # entry 2 row + side; -1: skipped
    entry_arc = rng.uniform(-0.2, 2.2, (8, k))  # outside the grids too
    entry_arc[0, :3] = grids[0, [0, 7, -1]]  # on knots
    entry_arc[1, 0] = grids[1, 19]  # on the repeated knot
    entry_arc[3, 1] = np.nan
    entry_sign = np.array([1.0, -1.0, 1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
    entry_er = rng.normal(size=(8, k, 2))
    g0 = rng.normal(size=(n_rows, k, n_cols))  # the kernel adds into g
    g = g0.copy()
    kernels.design(
        g, entry_key, entry_arc, entry_sign, entry_er, grids, weights, key_len, key_m, key_col
    )
    want = g0.copy()
    for ent, q in enumerate(entry_key):
        if q < 0:
            continue
        xp = grids[q, : key_len[q]]
        ex = entry_sign[ent] * entry_er[ent, :, 0]
        ey = entry_sign[ent] * entry_er[ent, :, 1]
        for col in range(key_m[q]):
            w = np.interp(entry_arc[ent], xp, weights[q, : key_len[q], col])
            want[ent // 2, :, key_col[q] + 2 * col] += ex * w
            want[ent // 2, :, key_col[q] + 2 * col + 1] += ey * w
    assert _same(g, want)


def test_bad_inputs_raise_instead_of_reading_out_of_bounds():
    rng = np.random.default_rng(35)
    a, u, arc, length = _polylines(rng, 2, 5)
    x, s = np.zeros((2, 3, 2)), np.zeros(2)
    with pytest.raises(ValueError):
        kernels.closest(x, a, u[:, :-1], arc, length, s, s)  # tangents one short
    with pytest.raises(ValueError):
        kernels.closest(x[:1], a, u, arc, length, s, s)  # batch sizes differ
    with pytest.raises(ValueError):
        kernels.closest(x, a[:, :1], u[:, :0], arc[:, :1], length[:, :0], s, s)  # one vertex
    with pytest.raises(TypeError):
        kernels.closest(x.astype(np.float32), a, u, arc, length, s, s)
    with pytest.raises(ValueError):  # not C-contiguous
        kernels.closest(np.zeros((2, 2, 3))[..., :2], a, u, arc, length, s, s)
    a_, b_, truth = next(_problems())
    args = list(_kernel_args(_Problem(a_.curves(), b_.curves(), 10, True), truth))
    bad = args.copy()
    bad[7] = args[7] + 10  # swap points past the curves
    with pytest.raises(ValueError):
        kernels.evaluate(*bad)
    bad = args.copy()
    bad[6] = args[6].astype(np.int64)  # on_b must be bool
    with pytest.raises(TypeError):
        kernels.evaluate(*bad)
    g = np.zeros((1, 2, 2))
    with pytest.raises(ValueError):  # key 0's columns do not fit g
        kernels.design(
            g, np.array([0]), np.zeros((1, 2)), np.ones(1), np.zeros((1, 2, 2)),
            np.zeros((1, 4)), np.zeros((1, 4, 2)), np.array([4]), np.array([2]), np.array([0]),
        )  # fmt: skip
