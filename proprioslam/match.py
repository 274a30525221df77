"""Contour matching of two stable poses (paper, Section V: Algorithm 2, f_cost, Fig. 7).

Two stable poses that overlap in the tube see the same walls. Their contours (peaks, troughs,
centreline; ``contour.py``) are compared by ``f_match`` (Algorithm 2) and summed into
``f_cost``; minimising f_cost over the relative pose ``(x, y, theta)`` of the later pose in the
earlier one's frame, from the odometry guess, measures the odometry's error.

* ``f_match_paper`` is Algorithm 2 written literally (Python loops, one point at a time); it
  is the reference. ``f_match`` is the same function, vectorised (closed-form point-to-segment
  distances over the whole polyline at once); a test shows they agree.
* The match optimiser is either the paper's Nelder-Mead on f_cost or (default) a
  Levenberg-Marquardt least-squares fit of the 2k signed distances of each curve, with an
  analytic Jacobian, restarted from a few offsets only if the first fit is bad.
* The paper gives no uncertainty. Here the covariance is the Gauss-Newton one at the minimum:
  information ``J^T W J / sigma^2`` with sigma^2 the weighted residual variance (floored), the
  weights making it independent of k (the samples of one section count as ``length / l_c``
  independent measurements), plus a weak prior so that a direction the contours cannot see
  (along a straight tube) gets a huge variance instead of none: the odometry wins there.
  Two model-error terms cover what the residuals cannot show: the contours' control points
  (apexes, inflections) misplaced by a few millimetres, carried through the splines into
  the fit (mostly a slide along a bend), and the rotation centre of that slide known only
  to ~0.5 m (a sideways error that comes with it). Calibrated against ground truth on three
  simulated 20 m runs (bench/estimator_quality.py), again on 40 in session 13: see
  ``MatchConfig``. The fit's covariance is of its parameters (b's translation in a's frame);
  the match hands it over in the local frame of the fitted pose, which is how GTSAM's
  between-factor, the odometry gate and the match cycles read it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from proprioslam.contour import Contours, CubicSpline, end_condition
from proprioslam.kernels import match as _kernels
from proprioslam.robot import relative, transform_points, wrap_angle

__all__ = [
    "Match",
    "MatchConfig",
    "contour_bend",
    "covariance_in_local_frame",
    "f_cost",
    "f_cost_paper",
    "f_match",
    "f_match_paper",
    "gate_against_odometry",
    "levenberg_marquardt",
    "match_consecutive",
    "match_stable_poses",
]


@dataclass(frozen=True)
class MatchConfig:
    """Contour matching settings (paper: k = 10, Nelder-Mead)."""

    k: int = 10  # uniform points per section (Algorithm 2)
    optimiser: str = "lsq"  # "lsq" (Levenberg-Marquardt, analytic Jacobian) | "nelder-mead"
    paper_cost: bool = False  # Nelder-Mead only: evaluate the literal Algorithm 2 (slow)
    # Restarts of the least-squares fit, tried only when the fit from the guess is rejected
    # for its residual: offsets (dx, dy, dtheta) added to the guess.
    restarts: tuple[tuple[float, float, float], ...] = (
        (0.15, 0.0, 0.0),
        (-0.15, 0.0, 0.0),
        (0.0, 0.0, math.radians(6.0)),
        (0.0, 0.0, -math.radians(6.0)),
    )
    lsq_max_nfev: int = 200
    nm_initial_step: tuple[float, float, float] = (0.05, 0.05, math.radians(3.0))
    nm_xatol: float = 1e-5
    nm_fatol: float = 1e-7
    nm_max_fev: int = 3000
    # Rejection of bad fits.
    max_rms_m: float = 0.03  # residual RMS over all 6k distances
    # Shortest compared section over the three curves. 0.8 until session 12; the
    # stride-matched gait (sim.stride_matching) steps ~0.8 m instead of 0.66, so stable poses
    # two apart overlap by only 0.6-0.8 m of wall. Without those matches no match triangle can
    # take back a span-1 match the odometry gate rejected at a slip (friction 0.9 seed 12: a
    # 28 mrad slip stayed, termination error 0.35 m). 0.6 on 24 stride-matched 20 m logs:
    # termination error 0.076 -> 0.053 m, IoU 0.881 -> 0.907, precision 0.916 -> 0.959; on
    # the 40 paper-gait logs the same maps (0.067 m, goal 23/40 both).
    min_overlap_m: float = 0.6
    max_shift_m: float = 0.6  # distance of the fit from the odometry guess
    max_rotation_rad: float = math.radians(20.0)
    # Gates of gate_against_odometry (the pipeline's, on contours estimated from postures).
    # Optionally, contours that bend more than this (total turning of either centreline) are
    # not used: on three 20 m runs every bend bin above 0.2 rad gave fits worse than their
    # odometry guess (median 4-38 mm vs 2-6 mm; the splines through ~4 apexes cut a bend
    # differently from pose to pose). But dropping them (0.2) left the bends' heading drift
    # uncorrected: node RMSE 0.100/0.113/0.211 m vs 0.095/0.121/0.036 m with the chi2 gate
    # alone (bench/estimator_quality.py), so it is off by default.
    max_bend_rad: float = math.inf
    # Consistency with the odometry: chi-square (3 dof) of the fit's difference from the guess
    # under the sum of both covariances; 11.34 is the 99% bound. Contours in a bend can slide
    # along it and fit at a wrong pose with a small residual and a too-small covariance.
    max_innovation_chi2: float = 11.34
    # Covariance. Defaults chosen on simulated 20 m runs against ground truth
    # (bench/estimator_quality.py; tube seeds 1-3 at 50 solver iterations, then six more at
    # the sim defaults). With the spline walls: accepted-match NEES mean 1.5 (was 8). With
    # the offset walls (contour.offset_contour) the matches got better and that was too
    # cautious (NEES median 0.47, mean 1.35 over nine runs): control_point_sigma_m 0.006 ->
    # 0.002 gives mean 2.99 (3 = honest, median 1.07, 5.5 % above 11.34, a heavy tail) and
    # mean node RMSE 0.077 -> 0.065 m. The trajectory is sensitive to these sizes.
    # Session 13: those NEES were taken with the covariance in the wrong frame (see
    # covariance_frame). In the local frame the accepted matches' normalised squared errors (e_c^2
    # / C_cc, 1 = honest) were 0.33-0.36 per component on 40 stride-matched logs (seeds 40-79);
    # correlation_length_m 0.5 -> 0.25 and control_point_sigma_m 0.002 -> 0.001 bring them to
    # 0.80-1.05 (span 1 and 2; still 0.0-0.24 in straight tube, 1.1-1.9 in sharp bends; on seeds
    # 0-39 0.42-0.53 -> 1.02-1.40). Maps, old -> new (termination error, IoU, precision, goal
    # met): stride-matched friction 0.9 seeds 0-39 0.056 -> 0.052 m, 0.902 -> 0.906, 0.943 ->
    # 0.944, 32 -> 32; seeds 40-79 0.059 -> 0.054 m, 0.902 -> 0.907, 0.923 -> 0.927, 26 -> 25;
    # paper gait 0.067 -> 0.067 m, 0.887 -> 0.891, 0.881 -> 0.892, 23 -> 27; friction 0.1-0.6,
    # both gaits (18 logs) 0.081 -> 0.070 m, 0.891 -> 0.897, 0.896 -> 0.927, 12 -> 13, but within
    # them the six paper-gait logs at 0.3/0.6 got worse: 0.042 -> 0.054 m, precision 0.977 ->
    # 0.935, 5 -> 4 (issue 8's note).
    # The price: tighter matches disagree with the odometry more often, and more correct odometry
    # steps are marked as slips (estimator_quality's slip audit, marked / of them wrongly: seeds
    # 0-39 16 / 3 -> 39 / 13, seeds 40-79 17 / 1 -> 32 / 9).
    sigma_floor_m: float = 0.003  # the contours' residual noise is not better than this
    correlation_length_m: float = 0.25  # samples closer than this are not independent
    # Normals over chords of +-this for the covariance (0: exact). The control-point term
    # below now models what smoothing stood for (contour wiggles); with it, exact normals
    # gave the lower node RMSE on four of the seven runs (sum 0.770 m vs 0.797 m at 0.45).
    normal_smoothing_m: float = 0.0
    degenerate_sigma: float = 0.1  # directions the contours fix worse than this keep the guess
    degenerate_normal_smoothing_m: float = 0.45  # that test: normals over chords of +-this
    refit_degenerate: bool = True  # then fit the other directions again (else: project)
    weak_prior_sigma: tuple[float, float, float] = (10.0, 10.0, math.pi)
    # Model error: each contour control point (apex, inflection) misplaced by this much
    # (isotropic, independent), carried through the splines into the fit (0: off); see
    # _model_covariance.
    control_point_sigma_m: float = 0.001
    # ... scaled by a curve's total turning (contour_bend) over this, up to 1: on a straight
    # wall the apexes lie on the line; in a bend the splines cut it (inf: no scaling).
    control_point_bend_rad: float = 0.6
    # Model error: the centre of the rotation the contours leave free (a slide along a bend)
    # is known to this much (m); see _with_rotation_centre_error (0: off).
    rotation_centre_sigma_m: float = 0.5
    # The frame of ``Match.cov``. The fit's own covariance is of its parameters: b's
    # translation in a's frame and its heading ("fit"). GTSAM's between-factor, the odometry
    # gate (whose innovation is ``relative(guess, rel)``) and the match cycles all read a
    # covariance in the local frame of the measured pose: the translation rotated by the
    # match's own heading ("local", `covariance_in_local_frame`). Until session 13 the fit's
    # covariance went to them as it was. In a straight tube that changes nothing; in a bend
    # it turns the covariance by the bend: on 40 stride-matched friction-0.9 20 m logs, the
    # accepted matches turning more than 0.2 rad had a NEES median of 0.70 in a consistent
    # frame and 2.09 as the graph read them. The gate then rejected correct bend matches, the
    # match cycles took them back and marked the correct odometry step as a slip: 6 of the 19
    # steps marked as slips were off by < 3 mm and < 2.5 mrad (three in bends of 0.4-0.6 rad,
    # where the optimised step then was 7-9 mrad or 25 mm off); with "local", 3 of 16, and
    # the 13 real slips (odometry 12-182 mm or 7-53 mrad off) are marked either way. On seeds
    # 40-79 the frame changed nothing there (17 marked, 1 wrongly, both). With the old sizes
    # the frame alone left the maps about as they were (termination error, goal met): seeds
    # 0-39 0.056 -> 0.057 m, 32 -> 34 of 40; 40-79 0.059 -> 0.063 m, 26 -> 27; paper gait
    # 0.067 -> 0.068 m, 23 -> 22; the sizes above were then calibrated in this frame.
    covariance_frame: str = "local"

    def __post_init__(self) -> None:
        if self.optimiser not in ("lsq", "nelder-mead"):
            raise ValueError(f"unknown match optimiser {self.optimiser!r}: 'lsq' or 'nelder-mead'")
        if self.covariance_frame not in ("fit", "local"):
            raise ValueError(
                f"unknown match covariance_frame {self.covariance_frame!r}: 'fit' or 'local'"
            )
        for name in ("k", "lsq_max_nfev", "nm_max_fev"):
            if getattr(self, name) < 1:
                raise ValueError(f"match {name} must be at least 1, got {getattr(self, name)}")
        for name in ("correlation_length_m", "degenerate_sigma", "control_point_bend_rad"):
            if not getattr(self, name) > 0:  # each divides; inf is allowed where it means "off"
                raise ValueError(f"match {name} must be > 0, got {getattr(self, name)!r}")
        if self.k > 1000:
            # a compared section is 1-3 m of contour at 2 cm spacing: more points per section
            # only repeat those, and the cost grows with k (k = 10**6 ran for minutes)
            raise ValueError(f"match k must be at most 1000, got {self.k}")


@dataclass
class Match:
    """A contour match: the pose of stable pose ``j`` in stable pose ``i``'s frame."""

    i: int
    j: int
    rel: np.ndarray
    cov: np.ndarray  # of rel; in rel's local frame by default (MatchConfig.covariance_frame)
    cost: float  # f_cost at rel (sum of the 6k distances, paper's definition)
    accepted: bool
    reason: str  # "ok" or why the fit was rejected
    rms_m: float = math.nan
    overlap_m: float = math.nan
    n_evals: int = 0
    degenerate: int = 0  # directions (eigenvectors) the contours could not see
    guess: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    innovation_chi2: float = math.nan  # fit vs odometry guess (see gate_against_odometry)
    # rejected only because the odometry disagreed: the innovation gate, or a fit farther
    # from the odometry guess than max_shift_m / max_rotation_rad (a match cycle may take it
    # back, `pipeline.confirm_by_cycles`)
    odometry_rejected: bool = False
    cycle_confirmed: bool = False  # taken back: other matches agree with it (a slip)


# ------------------------------------------------------------------------ reference version
def _closest_ref(p: tuple[float, float], poly: list[tuple[float, float]]) -> tuple[float, float]:
    """closest(): the point of a polyline nearest to ``p``, one segment at a time."""
    if len(poly) == 1:
        return poly[0]
    best, best_d = poly[0], math.inf
    for (ax, ay), (bx, by) in zip(poly[:-1], poly[1:], strict=True):
        dx, dy = bx - ax, by - ay
        dd = dx * dx + dy * dy
        t = 0.0 if dd == 0.0 else ((p[0] - ax) * dx + (p[1] - ay) * dy) / dd
        t = min(1.0, max(0.0, t))
        cx, cy = ax + t * dx, ay + t * dy
        d = math.hypot(p[0] - cx, p[1] - cy)
        if d < best_d:
            best, best_d = (cx, cy), d
    return best


def _arc_of_ref(p: tuple[float, float], poly: list[tuple[float, float]]) -> float:
    """Arc length along ``poly`` of the point nearest to ``p``."""
    best_s, best_d, s = 0.0, math.inf, 0.0
    for (ax, ay), (bx, by) in zip(poly[:-1], poly[1:], strict=True):
        dx, dy = bx - ax, by - ay
        seg = math.hypot(dx, dy)
        t = 0.0 if seg == 0.0 else ((p[0] - ax) * dx + (p[1] - ay) * dy) / (seg * seg)
        t = min(1.0, max(0.0, t))
        d = math.hypot(p[0] - ax - t * dx, p[1] - ay - t * dy)
        if d < best_d:
            best_s, best_d = s + t * seg, d
        s += seg
    return best_s


def _point_at_ref(poly: list[tuple[float, float]], s: float) -> tuple[float, float]:
    acc = 0.0
    for (ax, ay), (bx, by) in zip(poly[:-1], poly[1:], strict=True):
        seg = math.hypot(bx - ax, by - ay)
        if acc + seg >= s and seg > 0.0:
            t = (s - acc) / seg
            return ax + t * (bx - ax), ay + t * (by - ay)
        acc += seg
    return poly[-1]


def _cut_ref(poly: list[tuple[float, float]], s0: float, s1: float) -> list[tuple[float, float]]:
    """The piece of a polyline between arc lengths s0 <= s1, as a polyline."""
    out = [_point_at_ref(poly, s0)]
    acc = 0.0
    for (ax, ay), (bx, by) in zip(poly[:-1], poly[1:], strict=True):
        acc += math.hypot(bx - ax, by - ay)
        if s0 < acc < s1:
            out.append((bx, by))
    out.append(_point_at_ref(poly, s1))
    return out


def _length_ref(poly: list[tuple[float, float]]) -> float:
    return sum(
        math.hypot(bx - ax, by - ay) for (ax, ay), (bx, by) in zip(poly[:-1], poly[1:], strict=True)
    )


def _uniform_points_ref(k: int, poly: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """uniformPoints(): k points evenly spaced in arc length, both ends included."""
    length = _length_ref(poly)
    if k == 1:
        return [_point_at_ref(poly, 0.5 * length)]
    return [_point_at_ref(poly, length * i / (k - 1)) for i in range(k)]


def _find_sections_ref(front: list, back: list) -> tuple[list, list]:
    """findSections() with the front/back rule of Fig. 7 (curves run tail to head).

    Front section: from the front curve's origin o1 to its point closest to the back curve's
    terminus t2. Back section: from its point closest to o1 to its terminus t2.
    """
    o1, t2 = front[0], back[-1]
    b1 = _arc_of_ref(t2, front)
    a2 = _arc_of_ref(o1, back)
    return _cut_ref(front, 0.0, b1), _cut_ref(back, a2, _length_ref(back))


def f_match_paper(front: np.ndarray, back: np.ndarray, k: int = 10) -> float:
    """Algorithm 2, literally: sections, k uniform points on each, closest distances summed."""
    g1 = [(float(x), float(y)) for x, y in np.asarray(front, dtype=float)]
    g2 = [(float(x), float(y)) for x, y in np.asarray(back, dtype=float)]
    s1, s2 = _find_sections_ref(g1, g2)
    xs = _uniform_points_ref(k, s1)
    ys = _uniform_points_ref(k, s2)
    c1 = sum(math.dist(x, _closest_ref(x, s2)) for x in xs)
    c2 = sum(math.dist(y, _closest_ref(y, s1)) for y in ys)
    return c1 + c2


# ------------------------------------------------------------------------ fast version
class _Polylines:
    """Several polylines padded to one length, so that one numpy call handles them all."""

    def __init__(self, curves: list[np.ndarray]) -> None:
        curves = [np.asarray(c, dtype=float).reshape(-1, 2) for c in curves]
        if any(len(c) < 2 for c in curves):
            raise ValueError("a contour needs at least 2 points")
        n = max(len(c) for c in curves)
        self.pts = np.stack([np.vstack([c, np.repeat(c[-1:], n - len(c), 0)]) for c in curves])
        seg = np.diff(self.pts, axis=1)  # (B, S, 2); padding gives zero-length segments
        self.length = np.hypot(seg[..., 0], seg[..., 1])
        self.u = seg / np.where(self.length > 0.0, self.length, np.inf)[..., None]
        self.arc = np.concatenate([np.zeros((len(curves), 1)), np.cumsum(self.length, 1)], 1)
        self.total = self.arc[:, -1]
        self.last = np.array([len(c) - 1 for c in curves])
        # For one np.interp over all curves: arcs shifted apart so they stay increasing.
        self.shift = (np.arange(len(curves)) * (self.total.max() + 1.0))[:, None]
        self.flat_arc = (self.arc + self.shift).ravel()

    def tangent_at(self, s: np.ndarray) -> np.ndarray:
        """Unit tangents (own frame) of the segments holding arc lengths ``s`` (B, m)."""
        j = np.stack([np.searchsorted(self.arc[i], s[i], "right") - 1 for i in range(len(s))])
        j = np.clip(j, 0, (self.last - 1)[:, None])
        return self.u[np.arange(len(s))[:, None], j]

    def at(self, s: np.ndarray) -> np.ndarray:
        """Points at arc lengths ``s`` (B, m), own frame; shape (B, m, 2)."""
        q = (s + self.shift).ravel()
        x = np.interp(q, self.flat_arc, self.pts[..., 0].ravel())
        y = np.interp(q, self.flat_arc, self.pts[..., 1].ravel())
        return np.stack([x, y], -1).reshape(s.shape + (2,))


def _closest(x, a, u, arc, length, s0, s1):
    """Closest points of queries ``x`` (B, m, 2) on polylines (vertices ``a`` (B, S+1, 2),
    unit tangents ``u`` (B, S, 2)) restricted to the arc-length pieces ``s0..s1`` (B,).

    Closed-form point-to-segment distances over all segments; the loop (the match's inner
    loop, ~60 % of its time in numpy) lives in ``kernels/match.pyx`` (`closest`), which skips
    runs of segments that cannot hold the minimum and still returns the plain scan's answer
    bit for bit (tests/test_match_closest.py, tests/test_kernels_match.py). Returns the
    closest points (B, m, 2), their arc lengths (B, m) and their segments' left normals
    (B, m, 2).
    """
    return _kernels.closest(
        np.ascontiguousarray(x, dtype=float),
        np.ascontiguousarray(a, dtype=float),
        np.ascontiguousarray(u, dtype=float),
        np.ascontiguousarray(arc, dtype=float),
        np.ascontiguousarray(length, dtype=float),
        np.ascontiguousarray(s0, dtype=float),
        np.ascontiguousarray(s1, dtype=float),
    )


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b (z component) = b . J a: the rate of b . p when p turns about the origin."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


class _Problem:
    """f_match over several curve pairs at once: 2k signed distances per pair, the Jacobian
    with respect to the pose (x, y, theta) of b's curves in a's frame, and the weights."""

    def __init__(self, curves_a: list, curves_b: list, k: int, b_front: bool) -> None:
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        self.k = k
        self.b_front = b_front
        self.n = len(curves_a)
        # Own-frame polylines stacked as [front; back] so that findSections is one call.
        front, back = (curves_b, curves_a) if b_front else (curves_a, curves_b)
        self.stack = _Polylines(list(front) + list(back))
        st = self.stack
        n = self.n
        self.on_b = np.concatenate((np.full(n, b_front), np.full(n, not b_front)))  # rows of b
        self.swap = np.concatenate((np.arange(n, 2 * n), np.arange(n)))  # [back; front]
        self.end_idx = np.concatenate((st.last[n:], np.zeros(n, dtype=int)))  # t2 of back, o1
        self.full0 = np.zeros(2 * self.n)
        self.frac = np.linspace(0.0, 1.0, k) if k > 1 else np.array([0.5])
        self._total = np.ascontiguousarray(st.total)  # the compiled kernel reads contiguous
        self.n_evals = 0
        self._key: bytes | None = None
        self._val: tuple | None = None
        self._theta = 0.0  # heading of the last evaluation
        self._aux_arrays: tuple | None = None

    @property
    def _aux(self) -> tuple:
        """(foot arc lengths, moving points, row signs, rotation, unit residual directions)
        of the last evaluation; the rotation and signs only built when asked for."""
        foot_arc, moving, e = self._aux_arrays
        c, s = math.cos(self._theta), math.sin(self._theta)
        rot = np.array([[c, -s], [s, c]])
        sign = np.where(self.on_b, 1.0, -1.0)[:, None]
        return foot_arc, moving, sign, rot, e

    def evaluate(self, xi: np.ndarray):
        """Residuals (2kn,), Jacobian (2kn, 3), weights (2kn,), shortest section length.

        The loop lives in ``kernels/match.pyx`` (`evaluate`); `_evaluate_numpy` is its
        readable reference (tests/test_match_kernel.py)."""
        xi = np.asarray(xi, dtype=float)
        key = xi.tobytes()
        if key == self._key:
            return self._val
        self.n_evals += 1
        st, n, k = self.stack, self.n, self.k
        r, jac, lengths, foot_arc, moving, e, s_samp = _kernels.evaluate(
            st.pts, st.u, st.arc, st.length, self._total, st.last, self.on_b, self.swap,
            self.end_idx, self.frac, n, xi,
        )  # fmt: skip
        w = np.repeat(lengths / (2.0 * k), k)
        val = (r.ravel(), jac.reshape(-1, 3), w, float(lengths.min()))
        self._key, self._val, self._theta = key, val, float(xi[2])
        self._aux_arrays = (foot_arc, moving, e)
        self._s_samp = s_samp
        return val

    def _evaluate_numpy(self, xi: np.ndarray):
        """``evaluate`` in numpy, the readable reference of the compiled kernel (tests)."""
        xi = np.asarray(xi, dtype=float)
        st, n, k = self.stack, self.n, self.k
        t = xi[:2]
        c, s = math.cos(xi[2]), math.sin(xi[2])
        rot = np.array([[c, -s], [s, c]])
        mask = self.on_b[:, None, None]
        pts = np.where(mask, st.pts @ rot.T + t, st.pts)  # all curves in a's frame
        u = np.where(mask, st.u @ rot.T, st.u)
        # findSections: b1 = front's arc closest to t2 (back's end), a2 = back's arc closest
        # to o1 (front's start); queries in rows [front; back] look at the other curve.
        ends = pts[self.swap, self.end_idx][:, None, :]  # row i: the other curve's end point
        _, arc_end, n_end = _closest(ends, pts, u, st.arc, st.length, self.full0, st.total)
        arc_end = arc_end[:, 0]
        b1, a2 = arc_end[:n], arc_end[n:]
        # How the section bounds slide with the pose: the foot's arc moves by u . (dp - dC)
        # (p the query, C the curve; whichever of them belongs to b moves rigidly).
        u_end = np.stack([n_end[:, 0, 1], -n_end[:, 0, 0]], -1)
        lever = ends[:, 0, :] - t
        d_bound = np.stack([u_end[:, 0], u_end[:, 1], _cross(lever, u_end)], -1)
        d_bound *= np.where(self.on_b[self.swap], 1.0, -1.0)[:, None]
        inside = (arc_end > 1e-12) & (arc_end < st.total - 1e-12)
        d_bound *= inside[:, None]  # a foot stuck at a curve's end does not slide
        s0 = np.r_[np.zeros(n), a2]  # sections: front [0, b1], back [a2, end]
        s1 = np.r_[b1, st.total[n:]]
        # uniformPoints: k points on each section (own frame, then placed).
        s_samp = s0[:, None] + (s1 - s0)[:, None] * self.frac
        samples = st.at(s_samp)
        samples = np.where(mask, samples @ rot.T + t, samples)
        # closest: each section's samples against the other curve's section.
        o = self.swap
        foot, foot_arc, normal = _closest(
            samples, pts[o], u[o], st.arc[o], st.length[o], s0[o], s1[o]
        )
        v = samples - foot
        d = np.hypot(v[..., 0], v[..., 1])
        side = np.where(np.sum(v * normal, -1) < 0.0, -1.0, 1.0)
        r = side * d
        e = np.where((d > 1e-12)[..., None], v / np.maximum(d, 1e-300)[..., None], normal)
        e = e * np.where(d > 1e-12, side, 1.0)[..., None]
        # dr = e . (dx - dc); a point of b moves rigidly: d/dt = I, d/dtheta = J (p - t).
        moving = np.where(mask, samples, foot) - t
        sign = np.where(self.on_b, 1.0, -1.0)[:, None]
        jac = np.stack([e[..., 0], e[..., 1], _cross(moving, e)], -1)
        jac = jac * sign[..., None]
        # The samples slide along their own curve as the section bounds move (front samples
        # with b1, back samples with a2), and a foot clamped at a sliding bound slides too.
        rows = np.arange(2 * n)[:, None]
        u_s = st.tangent_at(s_samp)
        u_s = np.where(mask, u_s @ rot.T, u_s)
        share = np.where(rows < n, self.frac, 1.0 - self.frac)
        jac += (np.sum(e * u_s, -1) * share)[..., None] * d_bound[:, None, :]
        u_foot = np.stack([normal[..., 1], -normal[..., 0]], -1)
        clamped = np.where(
            rows < n,
            np.abs(foot_arc - s0[o][:, None]) < 1e-12,  # front samples: back section start a2
            np.abs(foot_arc - s1[o][:, None]) < 1e-12,  # back samples: front section end b1
        )
        jac -= (np.sum(e * u_foot, -1) * clamped)[..., None] * d_bound[o][:, None, :]
        # Each section's k samples stand for (length / l_c) independent measurements; the two
        # directions of one pair measure the same overlap, hence the half.
        lengths = s1 - s0
        w = np.repeat(lengths / (2.0 * k), k)
        return r.ravel(), jac.reshape(-1, 3), w, float(lengths.min()), foot_arc, moving, e, s_samp

    def smoothed_jacobian(self, xi: np.ndarray, h: float) -> np.ndarray:
        """The Jacobian with each foot's normal taken over a chord of +-h along its curve.

        A contour is only as good as its control points: wiggles of a few millimetres (apex
        placement) would tell the exact Jacobian that a straight tube has structure along
        its length. Over a chord of +-h those wiggles average out, the walls' real bends stay.
        """
        self.evaluate(xi)
        foot_arc, moving, sign, rot, e = self._aux
        st, o = self.stack, self.swap
        total = st.total[o][:, None]
        plus = st.at(np.minimum(foot_arc + h, total)[o])[o]
        minus = st.at(np.maximum(foot_arc - h, 0.0)[o])[o]
        d = plus - minus
        d = np.where(self.on_b[o][:, None, None], d @ rot.T, d)
        nrm = np.stack([-d[..., 1], d[..., 0]], -1) / np.hypot(d[..., 0], d[..., 1])[..., None]
        nrm *= np.where(np.sum(nrm * e, -1) < 0.0, -1.0, 1.0)[..., None]
        jac = np.stack([nrm[..., 0], nrm[..., 1], _cross(moving, nrm)], -1) * sign[..., None]
        return jac.reshape(-1, 3)

    def cost(self, xi: np.ndarray) -> float:
        """f_cost (the sum of distances of Algorithm 2) at ``xi``."""
        return float(np.sum(np.abs(self.evaluate(xi)[0])))


def f_match(front: np.ndarray, back: np.ndarray, k: int = 10) -> float:
    """Algorithm 2, vectorised; the same value as ``f_match_paper``."""
    return _Problem([back], [front], k, b_front=True).cost(np.zeros(3))


def _front_is_b(a: Contours, b: Contours, guess: np.ndarray) -> bool:
    """Fig. 7's front curve: the one that starts further along the tube (curves run tail to
    head), judged on the centrelines with b placed at the guess. With no overlap at all, the
    pose further along its own heading (+x) is in front."""
    ca = np.asarray(a.centre, dtype=float).reshape(-1, 2)
    cb = transform_points(guess, np.asarray(b.centre, dtype=float)).reshape(-1, 2)
    if len(ca) < 2 or len(cb) < 2:
        raise ValueError("a contour needs at least 2 points")
    # b's start on a, a's start on b: one polyline each (the closest point on one does not
    # depend on the other, so this is what one padded call of both would give)
    start_a = np.ascontiguousarray(ca[None, :1], dtype=float)
    start_b = np.ascontiguousarray(cb[None, :1], dtype=float)
    on_a = _kernels.closest(start_b, *_one_line(ca))[1][0, 0]
    on_b = _kernels.closest(start_a, *_one_line(cb))[1][0, 0]
    if on_a == on_b:
        return bool(guess[0] >= 0.0)
    return bool(on_a > on_b)


def _one_line(c: np.ndarray) -> tuple[np.ndarray, ...]:
    """A polyline's arrays for `kernels.match.closest` (vertices, unit tangents, arc lengths,
    segment lengths, the piece 0..total), as `_Polylines` computes them."""
    c = np.ascontiguousarray(c)
    seg = np.diff(c, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    u = seg / np.where(length > 0.0, length, np.inf)[:, None]
    arc = np.concatenate(([0.0], np.cumsum(length)))
    return c[None], u[None], arc[None], length[None], np.zeros(1), arc[-1:]


def f_cost(a: Contours, b: Contours, rel: np.ndarray, k: int = 10, b_front: bool = True) -> float:
    """f_cost = f_match(peaks) + f_match(troughs) + f_match(centreline), b placed at ``rel``."""
    return _Problem(a.curves(), b.curves(), k, b_front).cost(np.asarray(rel, dtype=float))


def f_cost_paper(
    a: Contours, b: Contours, rel: np.ndarray, k: int = 10, b_front: bool = True
) -> float:
    """f_cost with the literal Algorithm 2 (the reference; slow)."""
    total = 0.0
    for ca, cb in zip(a.curves(), b.curves(), strict=True):
        cb = transform_points(rel, cb)
        total += f_match_paper(cb, ca, k) if b_front else f_match_paper(ca, cb, k)
    return total


def levenberg_marquardt(
    fun,
    x0: np.ndarray,
    max_nfev: int = 200,
    xtol: float = 1e-10,
    ftol: float = 1e-10,
    gtol: float = 1e-8,
) -> np.ndarray:
    """Minimise ``|r(x)|^2`` for a few parameters; ``fun(x) -> (r, J)`` with its Jacobian.

    Why not scipy.optimize.least_squares: the match solves ~300 problems of 2-3 unknowns
    per 20 m run, and scipy.optimize costs ~0.4 s to import and a few hundred microseconds
    of set-up per call, a fifth of ``proprioslam map``'s time budget. This is the textbook
    method (Marquardt's diagonal scaling, a step accepted only if it lowers the cost; the
    stopping rules of MINPACK's xtol/ftol/gtol); on the match problems it stops where
    least_squares(method="lm") does (test: tests/test_match_lm.py).
    """
    x = np.array(x0, dtype=float)
    r, jac = fun(x)
    cost = float(r @ r)
    nfev, lam, nu = 1, None, 2.0
    while nfev < max_nfev and cost > 0.0:
        jtj = jac.T @ jac
        g = jac.T @ r
        diag = np.maximum(jtj.diagonal(), 1e-12)
        if (np.abs(g) / np.sqrt(diag)).max() <= gtol * math.sqrt(cost):
            return x  # the residuals are orthogonal to every column of J: a minimum
        if lam is None:
            lam = 1e-6 * float(diag.max())  # start close to Gauss-Newton
        try:
            step = -np.linalg.solve(jtj + lam * np.diag(diag), g)
        except np.linalg.LinAlgError:
            lam, nu = lam * nu, nu * 2.0
            if lam > 1e20:
                return x
            continue
        predicted = -float(step @ (2.0 * g + jtj @ step))  # decrease of |r|^2, linear model
        x_new = x + step
        r_new, jac_new = fun(x_new)
        nfev += 1
        cost_new = float(r_new @ r_new)
        rho = (cost - cost_new) / predicted if predicted > 0.0 else -1.0
        if math.isfinite(cost_new) and rho > 0.0:  # Nielsen's damping update
            rel_drop, rel_predicted = (cost - cost_new) / cost, predicted / cost
            small_step = math.sqrt(float(step @ (diag * step))) <= xtol * (
                math.sqrt(float(x @ (diag * x))) + xtol
            )
            x, r, jac, cost = x_new, r_new, jac_new, cost_new
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if (rel_drop <= ftol and rel_predicted <= ftol) or small_step:
                return x
        else:
            lam, nu = lam * nu, nu * 2.0
            if lam > 1e20:
                return x
    return x


def _fit_lsq(problem: _Problem, x0: np.ndarray, cfg: MatchConfig) -> np.ndarray:
    def fun(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, jac, _, _ = problem.evaluate(x)
        return r, jac

    return levenberg_marquardt(fun, x0, cfg.lsq_max_nfev)


def _fit_nelder_mead(
    problem: _Problem, a: Contours, b: Contours, x0: np.ndarray, cfg: MatchConfig
) -> np.ndarray:
    if cfg.paper_cost:

        def fun(x: np.ndarray) -> float:
            problem.n_evals += 1
            return f_cost_paper(a, b, x, cfg.k, problem.b_front)
    else:
        fun = problem.cost
    from scipy.optimize import minimize  # the paper's optimiser only: a slow import

    simplex = np.vstack([x0] + [x0 + np.eye(3)[i] * cfg.nm_initial_step[i] for i in range(3)])
    res = minimize(
        fun,
        x0,
        method="Nelder-Mead",
        options={
            "initial_simplex": simplex,
            "xatol": cfg.nm_xatol,
            "fatol": cfg.nm_fatol,
            "maxfev": cfg.nm_max_fev,
        },
    )
    return res.x


def _rms(problem: _Problem, xi: np.ndarray) -> float:
    r = problem.evaluate(xi)[0]
    return float(np.sqrt(np.mean(r * r)))


def _fit(
    problem: _Problem, a: Contours, b: Contours, guess: np.ndarray, cfg: MatchConfig
) -> tuple[np.ndarray, float]:
    """Minimise f_cost from the guess with the configured optimiser; (pose, residual rms)."""
    if cfg.optimiser == "nelder-mead":
        xi = _fit_nelder_mead(problem, a, b, guess, cfg)
        return xi, _rms(problem, xi)
    xi = _fit_lsq(problem, guess, cfg)
    rms = _rms(problem, xi)
    if rms > cfg.max_rms_m:  # multi-start, only when the fit from the guess is bad
        for off in cfg.restarts:
            cand = _fit_lsq(problem, guess + np.asarray(off, dtype=float), cfg)
            rms_c = _rms(problem, cand)
            if rms_c < rms:
                xi, rms = cand, rms_c
            if rms <= cfg.max_rms_m:
                break
    return xi, rms


def _information_weights(r: np.ndarray, w: np.ndarray, cfg: MatchConfig) -> np.ndarray:
    """Per-residual information weights ``w / (l_c sigma^2)``, independent of k."""
    w = w / cfg.correlation_length_m
    dof = max(float(np.sum(w)) - 3.0, 1.0)
    sigma2 = max(float(np.sum(w * r * r)) / dof, cfg.sigma_floor_m**2)
    return w / sigma2


def _information(r: np.ndarray, jac: np.ndarray, w: np.ndarray, cfg: MatchConfig) -> np.ndarray:
    """Gauss-Newton information of the contours at the minimum, independent of k."""
    return (jac * _information_weights(r, w, cfg)[:, None]).T @ jac


def _total_covariance(
    problem: _Problem,
    xi: np.ndarray,
    a: Contours,
    b: Contours,
    cfg: MatchConfig,
    smoothing: float,
    packed: tuple | None = None,
) -> np.ndarray:
    """The match covariance at ``xi``: residual noise, control-point error, centre error;
    normals over chords of +-``smoothing`` (0: exact). ``packed``: `_pack_control_points`
    of (a, b), when the caller has it."""
    r, jac, w = _jacobian_at(problem, xi, smoothing)
    cov = _covariance(_information(r, jac, w, cfg), cfg)
    weights = _information_weights(r, w, cfg)
    cov = cov + _model_covariance(problem, xi, cov, weights, jac, a, b, cfg, packed)
    return _with_rotation_centre_error(cov, cfg.rotation_centre_sigma_m)


def _with_rotation_centre_error(cov: np.ndarray, sigma_m: float) -> np.ndarray:
    """Add the translation error of rotating about an uncertain centre.

    In a bend the contours fix the relative pose well except for a slide along the arc, a
    rotation about the bend's centre; the information matrix puts that centre where the
    estimated contours' curvature says, which on three simulated 20 m runs was ~1 m off
    along the tube (bench/estimator_quality.py), so the fit's slide came with a sideways
    error its covariance called impossible (NEES up to 1000). A rotation error
    ``dtheta`` about a centre misplaced by ``d`` is a translation error ``dtheta * d``:
    with ``d`` isotropic, sd ``sigma_m``, that adds ``sigma_m^2 var(theta)`` to x and y.
    Where the contours fix the heading well (straight tube) the term is small.
    """
    if not sigma_m > 0.0:
        return cov
    out = np.array(cov, dtype=float)
    extra = sigma_m**2 * out[2, 2]
    out[0, 0] += extra
    out[1, 1] += extra
    return out


def control_point_basis(
    points: np.ndarray, polyline: np.ndarray, n_grid: int = 256
) -> tuple[np.ndarray, np.ndarray] | None:
    """How a contour moves with its control points: ``contour(s) = basis(s) @ points``.

    A cubic spline is linear in its values for fixed knots, so the spline through the
    identity matrix gives every control point's weight along the curve (the same
    chord-length knots and end conditions as ``contour.fit_contour``). For the walls of
    ``contour.offset_contour`` it is the apexes' influence across the wall (the offset is
    the same kind of spline through them), an approximation that leaves out the
    centreline's share. Returns the arc
    lengths of a grid along ``polyline`` and the weights there, (G,) and (G, m); None when
    the control points do not reproduce the polyline's ends (e.g. synthetic contours).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    poly = np.asarray(polyline, dtype=float).reshape(-1, 2)
    m = len(points)
    if m < 2 or len(poly) < 2:
        return None
    steps = np.hypot(*np.diff(points, axis=0).T)
    if np.any(steps < 1e-9):
        return None
    u = np.r_[0.0, np.cumsum(steps)]
    uu = np.linspace(0.0, u[-1], n_grid)
    if m == 2:
        basis = np.c_[1.0 - uu / u[-1], uu / u[-1]]
    else:
        basis = CubicSpline(u, np.eye(m), bc_type=end_condition(m))(uu)
    curve = basis @ points
    if max(np.hypot(*(curve[0] - poly[0])), np.hypot(*(curve[-1] - poly[-1]))) > 1e-3:
        return None
    arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(curve, axis=0).T))]
    total = float(np.sum(np.hypot(*np.diff(poly, axis=0).T)))
    return arc * (total / arc[-1]), basis


def _curve_basis(
    points: np.ndarray, curve: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float] | None:
    """``control_point_basis`` and ``contour_bend`` of one curve, cached by content: a
    stable pose takes part in up to four matches, each asking twice."""
    return _curve_basis_cached(points.tobytes(), points.shape, curve.tobytes(), curve.shape)


@functools.lru_cache(maxsize=512)
def _curve_basis_cached(
    points: bytes, points_shape: tuple, curve: bytes, curve_shape: tuple
) -> tuple[np.ndarray, np.ndarray, float] | None:
    pts = np.frombuffer(points).reshape(points_shape)
    poly = np.frombuffer(curve).reshape(curve_shape)
    basis = control_point_basis(pts, poly)
    if basis is None:
        return None
    for a in basis:
        a.setflags(write=False)
    return basis[0], basis[1], contour_bend(poly)


def _control_points(c: Contours) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The control points of ``Contours.curves()``, in the same order."""
    return c.peak_points, c.trough_points, c.centre_points


def _model_covariance(
    problem: _Problem,
    xi: np.ndarray,
    cov: np.ndarray,
    weights: np.ndarray,
    jac: np.ndarray,
    a: Contours,
    b: Contours,
    cfg: MatchConfig,
    packed: tuple | None = None,
) -> np.ndarray:
    """Covariance of the fit caused by errors of the contours' control points.

    The residual term of the covariance treats the misfit as noise that averages out over
    the overlap. But a contour is a spline through ~4 apexes: an apex misplaced by a few
    millimetres bends the whole curve smoothly, and in a bend of nearly constant curvature
    the best fit then slides along the arc (there the contours hardly fix that direction).
    Each control point (peaks, troughs, inflections, of both poses) gets an independent
    isotropic error ``control_point_sigma_m``; its effect on every residual is carried
    through the spline weights and the fit's linear response ``cov J^T W``. The result is
    largest along the arc and scales with how little the curvature changes over the overlap.
    """
    eps = cfg.control_point_sigma_m
    if not eps > 0.0:
        return np.zeros((3, 3))
    g = _control_point_design(problem, xi, a, b, cfg, packed)
    if g is None:
        return np.zeros((3, 3))
    response = cov @ (jac * weights[:, None]).T  # d xi / d r, (3, 2nk)
    sens = response @ g.reshape(g.shape[0] * g.shape[1], g.shape[2])
    model = eps**2 * sens @ sens.T
    return 0.5 * (model + model.T)


def _control_point_bases(a: Contours, b: Contours, cfg: MatchConfig) -> tuple[dict, dict, int]:
    """Per (pose, curve): the grid and bend-scaled spline weights of its control points, its
    first column in the design matrix; and the number of columns."""
    bases, cols, ncols = {}, {}, 0
    for pose, contours in ((0, a), (1, b)):
        for c, (pts, curve) in enumerate(
            zip(_control_points(contours), contours.curves(), strict=True)
        ):
            cached = _curve_basis(np.asarray(pts, dtype=float), np.asarray(curve, dtype=float))
            if cached is not None:
                grid, basis, bend = cached
                ref = cfg.control_point_bend_rad
                scale = min(1.0, bend / ref) if math.isfinite(ref) else 1.0
                bases[pose, c] = (grid, basis * scale)
                cols[pose, c] = ncols
                ncols += 2 * basis.shape[1]
    return bases, cols, ncols


def _pack_control_points(a: Contours, b: Contours, cfg: MatchConfig) -> tuple | None:
    """`_control_point_bases` of (a, b) packed into arrays for `_design_kernel` (None: no
    usable control points). A match asks for its covariance twice with the same contours."""
    bases, cols, ncols = _control_point_bases(a, b, cfg)
    if ncols == 0:
        return None
    keys = list(bases)
    n_grid = max(bases[key][0].shape[0] for key in keys)
    width = max(bases[key][1].shape[1] for key in keys)
    grids = np.zeros((len(keys), n_grid))
    weights = np.zeros((len(keys), n_grid, width))
    key_len = np.zeros(len(keys), dtype=np.int64)
    key_m = np.zeros(len(keys), dtype=np.int64)
    key_col = np.zeros(len(keys), dtype=np.int64)
    for q, key in enumerate(keys):
        grid, basis = bases[key]
        grids[q, : grid.shape[0]] = grid
        weights[q, : grid.shape[0], : basis.shape[1]] = basis
        key_len[q], key_m[q], key_col[q] = grid.shape[0], basis.shape[1], cols[key]
    index = {key: q for q, key in enumerate(keys)}
    return index, ncols, grids, weights, key_len, key_m, key_col


def _control_point_design(
    problem: _Problem,
    xi: np.ndarray,
    a: Contours,
    b: Contours,
    cfg: MatchConfig,
    packed: tuple | None = None,
) -> np.ndarray | None:
    """d residual / d control points, ``(2n, k, columns)`` (None: no usable control points).

    The spline weights at every sample's and foot's arc length are interpolated by a compiled
    kernel (``kernels/match.pyx``, `design`) that computes exactly what ``np.interp``
    computes, column by column (the same bracketing knot, the same slope and formula):
    `_control_point_design_numpy` is the readable reference, and a test holds the two equal
    bit for bit.
    """
    problem.evaluate(xi)
    foot_arc, _, _, rot, e = problem._aux
    s_samp = problem._s_samp
    n, k = problem.n, problem.k
    if packed is None:
        packed = _pack_control_points(a, b, cfg)
        if packed is None:
            return None
    index, ncols, grids, weights, key_len, key_m, key_col = packed
    n_entries = 4 * n
    entry_key = np.full(n_entries, -1, dtype=np.int64)
    entry_arc = np.zeros((n_entries, k))
    entry_sign = np.zeros(n_entries)
    entry_er = np.zeros((n_entries, k, 2))
    eye = np.eye(2)
    for row in range(2 * n):
        c = row % n
        other = problem.swap[row]
        # dr = e . (d sample - d foot): the sample moves with its own curve, the foot with
        # the other one; each displacement is rotated into a's frame if it belongs to b.
        for side, (pose_is_b, arc, sign) in enumerate(
            (
                (bool(problem.on_b[row]), s_samp[row], 1.0),
                (bool(problem.on_b[other]), foot_arc[row], -1.0),
            )
        ):
            key = (int(pose_is_b), c)
            if key not in index:
                continue
            ent = 2 * row + side
            entry_key[ent] = index[key]
            entry_arc[ent] = arc
            entry_sign[ent] = sign
            entry_er[ent] = e[row] @ (rot if pose_is_b else eye)  # e in the curve's own frame
    g = np.zeros((2 * n, k, ncols))
    _design_kernel(
        g, entry_key, entry_arc, entry_sign, entry_er, grids, weights, key_len, key_m, key_col
    )
    return g


def _design_kernel(
    g: np.ndarray,
    entry_key: np.ndarray,
    entry_arc: np.ndarray,
    entry_sign: np.ndarray,
    entry_er: np.ndarray,
    grids: np.ndarray,
    weights: np.ndarray,
    key_len: np.ndarray,
    key_m: np.ndarray,
    key_col: np.ndarray,
) -> None:
    """Fill ``g`` in place as `_control_point_design_numpy` does, ``np.interp``'s arithmetic
    exactly; the loop lives in ``kernels/match.pyx`` (`design`). ``g`` must be C-contiguous
    float64 (it is written in place); the other arrays are made so."""
    _kernels.design(
        g,
        np.ascontiguousarray(entry_key, dtype=np.int64),
        np.ascontiguousarray(entry_arc, dtype=float),
        np.ascontiguousarray(entry_sign, dtype=float),
        np.ascontiguousarray(entry_er, dtype=float),
        np.ascontiguousarray(grids, dtype=float),
        np.ascontiguousarray(weights, dtype=float),
        np.ascontiguousarray(key_len, dtype=np.int64),
        np.ascontiguousarray(key_m, dtype=np.int64),
        np.ascontiguousarray(key_col, dtype=np.int64),
    )


def _control_point_design_numpy(
    problem: _Problem, xi: np.ndarray, a: Contours, b: Contours, cfg: MatchConfig
) -> np.ndarray | None:
    """`_control_point_design` in numpy, one ``np.interp`` per weight column (tests)."""
    problem.evaluate(xi)
    foot_arc, _, _, rot, e = problem._aux
    s_samp = problem._s_samp
    n, k = problem.n, problem.k
    bases, cols, ncols = _control_point_bases(a, b, cfg)
    if ncols == 0:
        return None
    g = np.zeros((2 * n, k, ncols))
    eye = np.eye(2)
    for row in range(2 * n):
        c = row % n
        other = problem.swap[row]
        for pose_is_b, arc, sign in (
            (bool(problem.on_b[row]), s_samp[row], 1.0),
            (bool(problem.on_b[other]), foot_arc[row], -1.0),
        ):
            key = (int(pose_is_b), c)
            if key not in bases:
                continue
            grid, basis = bases[key]
            w_cp = np.stack([np.interp(arc, grid, basis[:, j]) for j in range(basis.shape[1])], 1)
            er = e[row] @ (rot if pose_is_b else eye)  # (k, 2): e in the curve's own frame
            c0 = cols[key]
            g[row, :, c0 : c0 + 2 * w_cp.shape[1] : 2] += sign * er[:, :1] * w_cp
            g[row, :, c0 + 1 : c0 + 2 * w_cp.shape[1] : 2] += sign * er[:, 1:] * w_cp
    return g


def _covariance(info: np.ndarray, cfg: MatchConfig) -> np.ndarray:
    """The match covariance: contour information plus the weak prior, inverted."""
    prior = np.diag(1.0 / np.square(np.asarray(cfg.weak_prior_sigma, dtype=float)))
    cov = np.linalg.inv(info + prior)
    return 0.5 * (cov + cov.T)


def _degenerate_directions(info: np.ndarray, cfg: MatchConfig) -> np.ndarray:
    """Orthonormal eigen-directions (3, d) the contours fix worse than degenerate_sigma."""
    lam, vec = np.linalg.eigh(info)
    return vec[:, lam < 1.0 / cfg.degenerate_sigma**2]


def _remap_degenerate(xi: np.ndarray, guess: np.ndarray, bad: np.ndarray) -> tuple[np.ndarray, int]:
    """Keep the guess along directions the contours cannot see (solution remapping).

    Along a straight tube the fit would wander on millimetre wiggles of the contours; its
    covariance is huge there anyway, but the reported pose should not move where nothing was
    measured. The correction is projected on the well-determined eigen-directions.
    """
    if bad.shape[1] == 0:
        return xi, 0
    delta = xi - guess
    delta[2] = float(wrap_angle(delta[2]))
    delta = delta - bad @ (bad.T @ delta)
    return guess + delta, int(bad.shape[1])


def _refit_in_subspace(
    problem: _Problem, guess: np.ndarray, xi: np.ndarray, bad: np.ndarray, cfg: MatchConfig
) -> np.ndarray:
    """Fit again with the degenerate directions held at the guess.

    Projecting the free fit drops its slide but keeps the turn that came with it: in a
    gentle bend a fit that wandered 0.4 m along the tube turned ~40 mrad with it, and the
    projection left 12 mrad of that (three 20 m runs). Minimising over the well-determined
    directions only, from the projected pose, gives the heading that fits the contours
    where the guess puts them along the tube.
    """
    if bad.shape[1] >= 3:
        # nothing is determined (poses far apart, overlap on a straight stretch): the
        # projection already put every direction back at the guess
        return np.array(xi, dtype=float)
    q, _ = np.linalg.qr(np.c_[bad, np.eye(3)])
    good = q[:, bad.shape[1] : 3]  # orthonormal complement of the degenerate directions
    z0 = good.T @ (xi - guess)

    def fun(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r, jac, _, _ = problem.evaluate(guess + good @ z)
        return r, jac @ good

    out = guess + good @ levenberg_marquardt(fun, z0, cfg.lsq_max_nfev)
    return np.array([out[0], out[1], float(wrap_angle(out[2]))])


def match_contours(
    a: Contours, b: Contours, guess: np.ndarray, cfg: MatchConfig | None = None
) -> tuple[np.ndarray, np.ndarray, float, bool, str, dict]:
    """Fit the pose of b's contours in a's frame from ``guess``; see ``match_stable_poses``."""
    cfg = cfg or MatchConfig()
    guess = np.asarray(guess, dtype=float).copy()
    if cfg.optimiser not in ("lsq", "nelder-mead"):
        raise ValueError(f"unknown match optimiser {cfg.optimiser!r}: use 'lsq' or 'nelder-mead'")
    # Fig. 7's front/back roles are judged at the guess; if the fit lands where the roles
    # swap (a poor guess), fit again with the swapped roles and keep the better fit.
    b_front = _front_is_b(a, b, guess)
    problem = _Problem(a.curves(), b.curves(), cfg.k, b_front)
    xi, rms = _fit(problem, a, b, guess, cfg)
    n_evals = problem.n_evals
    if _front_is_b(a, b, xi) != b_front:
        other = _Problem(a.curves(), b.curves(), cfg.k, not b_front)
        xi2, rms2 = _fit(other, a, b, xi, cfg)
        n_evals += other.n_evals
        if rms2 < rms:
            problem, xi = other, xi2
    xi = np.array([xi[0], xi[1], float(wrap_angle(xi[2]))])
    if np.all(np.isfinite(xi)):
        # Directions the contours fix worse than degenerate_sigma, model error included,
        # keep the guess (judged with smoothed normals, blind to millimetre wiggles); the
        # covariance is then taken where the pose ends up.
        packed = _pack_control_points(a, b, cfg) if cfg.control_point_sigma_m > 0.0 else None
        smooth = _total_covariance(
            problem, xi, a, b, cfg, cfg.degenerate_normal_smoothing_m, packed
        )
        bad = _degenerate_directions(np.linalg.inv(smooth), cfg)
        xi, n_degenerate = _remap_degenerate(xi, guess, bad)
        if n_degenerate and _front_is_b(a, b, xi) != problem.b_front:
            problem = _Problem(a.curves(), b.curves(), cfg.k, not problem.b_front)
        if n_degenerate and cfg.refit_degenerate:
            xi = _refit_in_subspace(problem, guess, xi, bad, cfg)
        # A remapped direction carries no measurement: exact normals would read one into
        # the contours' wiggles, so the covariance then keeps the smoothed normals.
        smoothing = cfg.degenerate_normal_smoothing_m if n_degenerate else cfg.normal_smoothing_m
        cov = _total_covariance(problem, xi, a, b, cfg, smoothing, packed)
    else:
        n_degenerate, cov = 0, np.diag(np.square(np.asarray(cfg.weak_prior_sigma, dtype=float)))
    r, _, _, overlap = (
        problem.evaluate(xi) if np.all(np.isfinite(xi)) else (np.full(1, np.nan), None, None, 0.0)
    )
    rms = float(np.sqrt(np.mean(r * r)))
    cost = float(np.sum(np.abs(r)))
    shift = float(np.hypot(*(xi[:2] - guess[:2])))
    turn = abs(float(wrap_angle(xi[2] - guess[2])))
    if not (np.all(np.isfinite(xi)) and math.isfinite(cost)):
        accepted, reason = False, "optimiser failed: non-finite result"
    elif overlap < cfg.min_overlap_m:
        accepted, reason = False, f"overlap {overlap:.2f} m < {cfg.min_overlap_m:.2f} m"
    elif rms > cfg.max_rms_m:
        accepted, reason = False, f"residual rms {rms:.3f} m > {cfg.max_rms_m:.3f} m"
    elif shift > cfg.max_shift_m:
        accepted, reason = False, f"moved {shift:.2f} m from the guess > {cfg.max_shift_m:.2f} m"
    elif turn > cfg.max_rotation_rad:
        accepted, reason = (
            False,
            f"turned {math.degrees(turn):.1f} deg from the guess "
            f"> {math.degrees(cfg.max_rotation_rad):.1f} deg",
        )
    else:
        accepted, reason = True, "ok"
    # The shift and rotation gates measure the fit against the odometry guess, not against
    # the contours: a fit that fails only these is one the odometry disagrees with.
    far_from_guess = reason.startswith(("moved", "turned"))
    extra = {
        "rms_m": rms,
        "overlap_m": overlap,
        "n_evals": n_evals,
        "degenerate": n_degenerate,
        "far_from_guess": far_from_guess,
    }
    return xi, cov, cost, accepted, reason, extra


def contour_bend(curve: np.ndarray) -> float:
    """Total absolute turning of a contour polyline (rad): how much of a bend it spans.

    Cached by content: the pipeline asks for every stable pose's centreline in each of its
    matches."""
    curve = np.ascontiguousarray(curve, dtype=float).reshape(-1, 2)
    return _contour_bend_cached(curve.tobytes(), curve.shape[0])


@functools.lru_cache(maxsize=512)
def _contour_bend_cached(data: bytes, n_points: int) -> float:
    d = np.diff(np.frombuffer(data).reshape(n_points, 2), axis=0)
    d = d[np.hypot(d[:, 0], d[:, 1]) > 1e-9]
    if len(d) < 2:
        return 0.0
    h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return float(abs(h[-1] - h[0]))


def _jacobian_at(problem: _Problem, xi: np.ndarray, smoothing: float):
    """Residuals, the Jacobian used for the covariance, and weights at ``xi``."""
    r, jac, w, _ = problem.evaluate(xi)
    if smoothing > 0.0:
        jac = problem.smoothed_jacobian(xi, smoothing)
    return r, jac, w


def match_stable_poses(a, b, guess: np.ndarray, cfg: MatchConfig | None = None) -> Match:
    """Match stable pose ``b`` against ``a`` (paper Section V) from the odometry guess.

    ``guess`` is b's pose in a's frame from the motion model; the result's ``rel`` is the
    contour fit, ``cov`` its covariance, ``accepted``/``reason`` the rejection verdict.
    """
    cfg = cfg or MatchConfig()
    guess = np.asarray(guess, dtype=float)
    rel, cov, cost, accepted, reason, info = match_contours(a.contours, b.contours, guess, cfg)
    if cfg.covariance_frame == "local":
        cov = covariance_in_local_frame(rel, cov)
    return Match(
        i=int(a.index),
        j=int(b.index),
        rel=rel,
        cov=cov,
        cost=cost,
        accepted=accepted,
        reason=reason,
        rms_m=info["rms_m"],
        overlap_m=info["overlap_m"],
        n_evals=info["n_evals"],
        degenerate=info["degenerate"],
        guess=guess.copy(),
        odometry_rejected=info["far_from_guess"],
    )


def covariance_in_local_frame(rel: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """A fit's covariance ``cov`` of ``rel = (x, y, theta)`` (translation in the first pose's
    frame) in the local frame of the pose ``rel``, as GTSAM's ``Pose2`` tangent has it: a
    translation error ``dt`` is ``R(theta)^T dt`` there, the heading error is unchanged."""
    c, s = math.cos(float(rel[2])), math.sin(float(rel[2]))
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    out = rot @ np.asarray(cov, dtype=float) @ rot.T
    return 0.5 * (out + out.T)


def gate_against_odometry(
    m: Match, odometry_cov: np.ndarray, cfg: MatchConfig, bend_rad: float = 0.0
) -> Match:
    """Reject a match the odometry contradicts (chi-square gate on the innovation), or whose
    contours span a bend (``bend_rad`` > ``max_bend_rad``, see `contour_bend`).

    The innovation is the fit's pose in the guess's frame; if the fit and the odometry were
    both right within their covariances it would be ~N(0, C_match + C_odometry). A fit far
    outside that (wrong contour correspondence, e.g. sliding along a bend) is rejected before
    it reaches the graph, where a robust kernel would still give it some weight.
    """
    innov = relative(m.guess, m.rel)
    cov = np.asarray(m.cov, dtype=float) + np.asarray(odometry_cov, dtype=float)
    try:
        chi2 = float(innov @ np.linalg.solve(cov, innov))
    except np.linalg.LinAlgError:
        chi2 = math.inf
    m.innovation_chi2 = chi2
    if m.accepted and bend_rad > cfg.max_bend_rad:
        m.accepted = False
        m.reason = f"contours bend {bend_rad:.2f} rad > {cfg.max_bend_rad:.2f} rad"
    elif m.accepted and not chi2 <= cfg.max_innovation_chi2:
        m.accepted = False
        m.odometry_rejected = True
        m.reason = f"odometry disagrees: chi2 {chi2:.1f} > {cfg.max_innovation_chi2:.1f}"
    return m


def match_consecutive(stable_poses: list, motion, cfg: MatchConfig | None = None) -> list[Match]:
    """Match every stable pose with the next one, the guess taken from the raw trajectory."""
    out = []
    for a, b in zip(stable_poses[:-1], stable_poses[1:], strict=True):
        guess = relative(motion.poses[a.index], motion.poses[b.index])
        out.append(match_stable_poses(a, b, guess, cfg))
    return out
