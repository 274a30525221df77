"""Wall contours of a stable sinusoid pose (paper, Section V, Fig. 6).

In a stable pose every peak and trough of the body's sinusoid presses on a wall, so cubic
splines through the peaks and through the troughs approximate the two walls, and a spline
through the inflection points approximates the tube's centreline. The authors' code took
every 4th joint as a peak or trough; here they are found from the posture itself, so other
gaits, tube widths and segment counts work:

* the joint angle ``q[j]`` is the body's turning at joint ``j`` (a discrete curvature), so a
  half-wave of the sinusoid is a run of joints whose angle has one sign (outside a small dead
  band), and an inflection point is where the angle changes sign between two runs;
* the apex of a half-wave (its peak or trough) is the point of the body curve farthest from
  the chord between the half-wave's two inflection points. It lies on the outer side of the
  bend: a run with ``q > 0`` bends left towards the head, so its apex is on the right.

In a bend the inflections lie inside the centreline (`bend_corrected_inflections` moves them
back). Peaks are the apexes on the body's left (the +y side when looking towards the head),
troughs those on its right. Every curve runs from the tail end to the head end (the direction of
travel), which the front/back rule of the match (Fig. 7) relies on. All points are in the
stable pose's body frame (the robot pose of ``robot.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from proprioslam.kernels import contour as _kernels
from proprioslam.robot import RobotModel, wrap_angle

__all__ = [
    "ContourConfig",
    "ContourError",
    "Contours",
    "CubicSpline",
    "SinusoidFeatures",
    "extract_contours",
    "bend_corrected_inflections",
    "find_sinusoid_features",
    "end_condition",
    "fit_contour",
    "offset_contour",
]


class ContourError(ValueError):
    """The posture is not a usable stable sinusoid (too few peaks, troughs or inflections)."""


@dataclass(frozen=True)
class ContourConfig:
    """How contours are extracted from a posture."""

    dead_band_rad: float = 0.08  # |q| below this is neither bending left nor right
    min_run_joints: int = 1  # a half-wave needs at least this many bent joints
    min_points: int = 3  # fewest control points per curve (peaks, troughs, inflections)
    include_end_halfwaves: bool = False  # the body ends are not bounded by two inflections
    apex: str = "spline"  # "corners": outermost footprint corner (the contact point);
    # "spline": farthest point of the smooth body curve through the joints
    wall_offset: bool = True  # "spline" only: move the apex outwards by half the segment width
    centre: str = "inflections"  # centreline through the "inflections" (paper) or through the
    # "midpoints" of consecutive peak-trough pairs (exact in a straight tube, see module doc)
    walls: str = "offset"  # wall contours: "offset" from the centreline through the apexes
    # (see offset_contour) or "spline" through the apexes (the paper). On a 2 m bend four
    # apexes 1.2 m apart give a spline up to 9 mm off the wall, differently for every pose,
    # and matches then slid along the bend (seed 9: 60-150 mm, heading 35-70 mrad)
    # Move each inflection out of the bend by this times kappa / k^2 (where it lies inside the
    # centreline: bend_corrected_inflections); 0: the paper's raw inflections. Maps were best
    # at 1 (friction 0.1: TE 0.25 -> 0.15 m; 0.5 gave 0.20); on the default rough walls the
    # bend matches' heading rms was 5.0 mrad at 0, 4.8 at 0.5, 5.5 at 1 (bench/match_slide.py)
    # with the maps as good at 1 as at 0.5; on smooth walls 6.4 -> 4.5 mrad at 1
    bend_offset_gain: float = 1.0
    spacing_m: float = 0.02  # spacing of the dense polylines
    body_samples_per_segment: int = 8  # resolution of the smooth body curve used for apexes

    def __post_init__(self) -> None:
        # A config file's typo must fail when the config is read, in one line, not mid-run.
        # Below 1 mm the dense polylines outgrow memory (1e-12 m asked for terabytes); above
        # 0.5 m a 2-3 m contour is a handful of points.
        if not 0.001 <= self.spacing_m <= 0.5:
            raise ValueError(f"contour spacing_m must be 0.001-0.5 m, got {self.spacing_m!r}")
        if not 0.0 <= self.bend_offset_gain <= 3.0:
            g = self.bend_offset_gain
            raise ValueError(f"contour bend_offset_gain must be 0-3, got {g!r}")
        if self.body_samples_per_segment < 1:
            n = self.body_samples_per_segment
            raise ValueError(f"contour body_samples_per_segment must be >= 1, got {n}")
        for name, allowed in (
            ("apex", ("spline", "corners")),
            ("centre", ("inflections", "midpoints")),
            ("walls", ("offset", "spline")),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"unknown contour {name} {getattr(self, name)!r}: one of {', '.join(allowed)}"
                )


@dataclass
class Contours:
    """Dense polylines ``(K, 2)`` in the stable pose's body frame, tail end first."""

    peaks: np.ndarray  # left wall
    troughs: np.ndarray  # right wall
    centre: np.ndarray  # centreline, through the inflection points moved out of bends
    peak_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    trough_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    centre_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def curves(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The three curves f_cost compares, in its order: peaks, troughs, centreline."""
        return self.peaks, self.troughs, self.centre


@dataclass
class SinusoidFeatures:
    """Control points found on one posture; joint indices are fractional (0 = head joint)."""

    peak_points: np.ndarray  # (P, 2), tail end first
    trough_points: np.ndarray  # (T, 2)
    inflection_points: np.ndarray  # (I, 2)
    peak_index: np.ndarray  # (P,) fractional joint index of each apex
    trough_index: np.ndarray
    inflection_index: np.ndarray


class CubicSpline:
    """Interpolating cubic spline with natural or not-a-knot ends (numpy only).

    Why not scipy's: importing scipy.interpolate costs ~0.5 s of every `proprioslam map`
    start, for splines through a few dozen points. Same construction as
    ``scipy.interpolate.CubicSpline(x, y, bc_type=bc_type)`` (first derivatives from the
    continuity of the second, the same end conditions, the same piecewise cubics and
    extrapolation by the end pieces); values agree to ~1e-12 (tests compare the two).
    ``y`` is ``(n, ...)``: every trailing column is its own spline over the same knots.

    Speed: a map builds a few hundred of these on a handful of knots each, so numpy's
    per-call overhead was most of their cost; the element-wise parts (the tridiagonal
    system, the piece coefficients, the evaluation) are compiled ahead of time in
    ``kernels/contour.pyx`` (`spline_system`, `spline_pieces`, `spline_eval`) with the numpy
    expressions' operations in the same order, and the system is still solved by
    ``np.linalg.solve``: the same numbers, bit for bit (tests/test_contour_spline_kernel.py
    holds them to the former numpy code, tests/test_kernels_contour.py to numpy formulas).
    """

    def __init__(self, x: np.ndarray, y: np.ndarray, bc_type: str = "not-a-knot") -> None:
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        n = x.shape[0]
        if x.ndim != 1 or y.shape[0] != n or n < 2:
            raise ValueError(f"spline needs x (n,) and y (n, ...) with n >= 2, got {y.shape}")
        h = np.diff(x)
        if not np.all(h > 0):
            raise ValueError("spline knots must increase strictly")
        if bc_type not in ("natural", "not-a-knot"):
            raise ValueError(f"unknown spline end condition {bc_type!r}")
        flat = np.ascontiguousarray(y.reshape(n, -1))
        if n == 2 or (n == 3 and bc_type == "not-a-knot"):
            delta = np.diff(flat, axis=0) / h[:, None]
            slopes = self._low_order_slopes(x, h, delta, n)
        else:
            # The end rows' squares as numpy computes them (a float64 scalar's ** is pow()).
            sq = np.array([h[0] ** 2, h[-1] ** 2]) if bc_type != "natural" else np.zeros(2)
            a, b, delta = _kernels.spline_system(h, flat, bc_type == "natural", sq)
            slopes = np.linalg.solve(a, b)
        self.x = x
        self._knots = np.ascontiguousarray(x)  # the kernel reads contiguous knots
        self._shape = y.shape[1:]
        # piece i on [x_i, x_i+1]: c0 + c1 d + c2 d^2 + c3 d^3 with d = x - x_i
        self._c = _kernels.spline_pieces(h, flat, np.ascontiguousarray(slopes, dtype=float), delta)

    @staticmethod
    def _low_order_slopes(x, h, delta, n):
        """Two knots: the straight line; three with not-a-knot: the parabola through them."""
        if n == 2:
            return np.vstack([delta, delta])
        c = (delta[1] - delta[0]) / (x[2] - x[0])  # leading coefficient of the parabola
        s0 = delta[0] - c * h[0]
        return np.vstack([s0, s0 + 2.0 * c * h[0], s0 + 2.0 * c * (h[0] + h[1])])

    def __call__(self, xi: np.ndarray | float) -> np.ndarray:
        xi = np.asarray(xi, dtype=float)
        out = _kernels.spline_eval(self._knots, self._c, np.ascontiguousarray(xi.ravel()))
        return out.reshape(xi.shape + self._shape)


def _bent_runs(q: np.ndarray, dead_band: float, min_run: int) -> list[tuple[int, int, int]]:
    """Maximal runs ``(first, last, sign)`` of joints bent one way, dead-band joints skipped."""
    sign = np.where(q > dead_band, 1, np.where(q < -dead_band, -1, 0))
    runs: list[list[int]] = []
    for j, s in enumerate(sign):
        if s == 0:
            continue
        if runs and runs[-1][2] == s:
            runs[-1][1] = j  # same bend across dead-band joints: one half-wave
        else:
            runs.append([j, j, int(s)])
    # Drop runs too short to be a half-wave, then merge neighbours that now share a sign.
    merged: list[list[int]] = []
    for r in runs:
        if int(np.count_nonzero(sign[r[0] : r[1] + 1] == r[2])) < min_run:
            continue
        if merged and merged[-1][2] == r[2]:
            merged[-1][1] = r[1]
        else:
            merged.append(list(r))
    return [(a, b, s) for a, b, s in merged]


def find_sinusoid_features(
    q: np.ndarray, robot: RobotModel, cfg: ContourConfig | None = None
) -> SinusoidFeatures:
    """Peaks, troughs and inflection points of one posture, detected from its joint angles."""
    cfg = cfg or ContourConfig()
    q = np.asarray(q, dtype=float)
    if q.shape != (robot.n_joints,):
        raise ContourError(f"posture has {q.shape} joint angles, robot has {robot.n_joints}")
    if not np.all(np.isfinite(q)):
        raise ContourError("posture has non-finite joint angles")
    joints = robot.joint_positions(q)  # (n-1, 2), head joint first
    idx = np.arange(robot.n_joints, dtype=float)
    body = CubicSpline(idx, joints, bc_type="natural")  # smooth body curve over joint index
    corners = robot.segment_corners(q) if cfg.apex == "corners" else None  # (n, 4, 2)

    runs = _bent_runs(q, cfg.dead_band_rad, cfg.min_run_joints)
    # Inflection between consecutive opposite runs: linear zero crossing of q.
    inflections = []
    for (_, a_last, _), (b_first, _, _) in zip(runs[:-1], runs[1:], strict=True):
        # Sign changes of q between the two runs (dead-band joints may hold several when
        # noisy): interpolate the middle one linearly.
        ks = [k for k in range(a_last, b_first) if q[k] * q[k + 1] <= 0.0 and q[k] != q[k + 1]]
        if not ks:  # cannot happen for opposite runs; kept so the index stays defined
            ks = [a_last]
        k = ks[len(ks) // 2]
        inflections.append(k + q[k] / (q[k] - q[k + 1]))

    peaks: list[tuple[float, np.ndarray]] = []
    troughs: list[tuple[float, np.ndarray]] = []
    last = float(robot.n_joints - 1)
    halfwaves = []  # (sign, lo, hi, samples of the body curve's parameter)
    for r, (_, _, sgn) in enumerate(runs):
        lo = inflections[r - 1] if r > 0 else None
        hi = inflections[r] if r < len(runs) - 1 else None
        if (lo is None or hi is None) and not cfg.include_end_halfwaves:
            continue
        lo = 0.0 if lo is None else lo
        hi = last if hi is None else hi
        if hi - lo < 1e-9:
            continue
        s = np.linspace(lo, hi, max(3, int(np.ceil((hi - lo) * cfg.body_samples_per_segment))))
        halfwaves.append((sgn, lo, hi, s))
    infl_idx = np.sort(np.asarray(inflections, dtype=float))[::-1]
    # The body curve at every half-wave's samples and the inflections in one evaluation (a
    # spline is evaluated point by point: the same values as one call per half-wave).
    all_s = np.concatenate([hw[3] for hw in halfwaves] + [infl_idx])
    all_pts = body(all_s).reshape(-1, 2)
    start = 0
    for sgn, lo, hi, s in halfwaves:
        pts = all_pts[start : start + s.size]
        start += s.size
        chord = pts[-1] - pts[0]
        length = float(np.hypot(*chord))
        if length < 1e-9:
            continue
        # The chord runs from the head-side end to the tail-side end; signed distance > 0
        # means the point is on the chord's left, i.e. on the body's right looking headwards.
        rel = pts - pts[0]
        signed = (chord[0] * rel[:, 1] - chord[1] * rel[:, 0]) / length
        k = int(np.argmax(signed * sgn))
        if signed[k] * sgn <= 0.0 or k in (0, len(s) - 1):
            continue  # no apex strictly inside the half-wave: not a peak or trough
        normal = np.array([-chord[1], chord[0]]) / length * sgn  # outwards, away from chord
        if cfg.apex == "corners":
            # The wall touches the outermost footprint corner of the half-wave's segments.
            seg = np.arange(int(np.floor(lo)), min(int(np.ceil(hi)) + 1, robot.n_segments))
            cand = corners[seg].reshape(-1, 2)
            out = (cand - pts[0]) @ normal
            apex = cand[int(np.argmax(out))]
        else:
            apex = pts[k]
            if cfg.wall_offset:
                apex = apex + 0.5 * robot.segment_width * normal
        # q > 0 bends left towards the head: apex on the body's right, the trough wall.
        (troughs if sgn > 0 else peaks).append((float(s[k]), apex))

    def _tail_first(items: list[tuple[float, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
        items = sorted(items, key=lambda it: -it[0])
        index = np.array([it[0] for it in items], dtype=float)
        pts = np.array([it[1] for it in items], dtype=float).reshape(-1, 2)
        return pts, index

    peak_pts, peak_idx = _tail_first(peaks)
    trough_pts, trough_idx = _tail_first(troughs)
    infl_pts = all_pts[start:] if infl_idx.size else np.zeros((0, 2))
    return SinusoidFeatures(peak_pts, trough_pts, infl_pts, peak_idx, trough_idx, infl_idx)


def end_condition(n_points: int) -> str:
    """The contours' spline end condition: not-a-knot (no forced straight ends) from 4
    control points, natural below. One rule, so that every spline of a contour (and the
    match's control-point basis, which must reproduce them) ends the same way."""
    return "natural" if n_points < 4 else "not-a-knot"


def fit_contour(points: np.ndarray, spacing: float) -> np.ndarray:
    """Cubic spline through control points (chord-length parameter), as a dense polyline."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        raise ContourError(f"a contour needs at least 2 control points, got {len(points)}")
    steps = np.hypot(*np.diff(points, axis=0).T)
    if np.any(steps < 1e-9):
        raise ContourError("contour control points coincide")
    u = np.concatenate([[0.0], np.cumsum(steps)])
    n = max(2, int(np.ceil(u[-1] / spacing)) + 1)
    uu = np.union1d(np.linspace(0.0, u[-1], n), u)  # the polyline passes the control points
    if len(points) == 2:
        return points[0] + (points[1] - points[0]) * (uu / u[-1])[:, None]
    return CubicSpline(u, points, bc_type=end_condition(len(points)))(uu)


def offset_contour(centre: np.ndarray, points: np.ndarray, spacing: float = 0.02) -> np.ndarray:
    """A wall contour that follows the centreline, through the wall's apexes.

    Why: an apex touches a wall every ~1.2 m (one wavelength), the inflections come twice as
    often, so the centreline knows the bend's shape far better than a spline through ~4 apexes
    (interpolation error grows as spacing^4 * curvature^3). Each apex is written as (arc
    length ``s_k`` along the centreline, signed offset ``d_k`` along its left normal); the
    offset, which changes slowly (tube width, the inflections' slight shift to the inside of a
    bend), is interpolated by a cubic spline in ``s``, and the wall is ``centre(s) + d(s) n(s)``
    between the first and last apex, passing through every apex, with points ``spacing``
    apart or closer. ``centre`` is a dense polyline and both run tail end first.
    """
    centre = np.asarray(centre, dtype=float).reshape(-1, 2)
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(points) < 2 or len(centre) < 2:
        raise ContourError("an offset contour needs 2 apexes and a centreline")
    seg = np.diff(centre, axis=0)
    length = np.hypot(seg[:, 0], seg[:, 1])
    keep = length > 1e-12
    seg, length = seg[keep], length[keep]
    start = centre[:-1][keep]
    u = seg / length[:, None]
    arc = np.concatenate(([0.0], np.cumsum(length)))
    # Closest point of every apex on the centreline (all segments at once).
    rel = points[:, None, :] - start[None]
    tau = np.clip(np.einsum("psk,sk->ps", rel, u), 0.0, length)
    foot = start[None] + tau[..., None] * u[None]
    j = np.argmin(np.hypot(*(points[:, None, :] - foot).transpose(2, 0, 1)), axis=1)
    s_k = arc[j] + tau[np.arange(len(points)), j]
    normal = np.column_stack((-u[:, 1], u[:, 0]))
    d_k = np.einsum("pk,pk->p", points - foot[np.arange(len(points)), j], normal[j])
    if np.any(np.diff(s_k) <= 1e-6):
        raise ContourError("apexes do not follow the centreline from tail to head")
    if len(points) == 2:
        offset = lambda s: np.interp(s, s_k, d_k)  # noqa: E731
    else:
        offset = CubicSpline(s_k, d_k, bc_type=end_condition(len(points)))
    # Vertex normals of the centreline (mean of the adjacent segments' directions).
    tv = np.vstack([u[:1], u[:-1] + u[1:], u[-1:]])
    tv /= np.hypot(tv[:, 0], tv[:, 1])[:, None]
    nv = np.column_stack((-tv[:, 1], tv[:, 0]))
    inner = (arc > s_k[0]) & (arc < s_k[-1])
    ss = np.union1d(arc[inner], s_k)
    cx = np.interp(ss, arc, np.concatenate((start[:, 0], centre[-1:, 0])))
    cy = np.interp(ss, arc, np.concatenate((start[:, 1], centre[-1:, 1])))
    nx, ny = np.interp(ss, arc, nv[:, 0]), np.interp(ss, arc, nv[:, 1])
    nn = np.hypot(nx, ny)
    d = offset(ss)
    out = np.column_stack((cx + d * nx / nn, cy + d * ny / nn))
    at = np.searchsorted(ss, s_k)
    out[at] = points  # exactly through the apexes
    # Outside a bend the wall is longer than the centreline: resample to the spacing.
    arc_w = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(out, axis=0).T))))
    n = max(2, int(np.ceil(arc_w[-1] / spacing)) + 1)
    sw = np.union1d(np.linspace(0.0, arc_w[-1], n), arc_w[at])
    return np.column_stack((np.interp(sw, arc_w, out[:, 0]), np.interp(sw, arc_w, out[:, 1])))


def extract_contours(
    q: np.ndarray, robot: RobotModel, cfg: ContourConfig | None = None
) -> Contours:
    """The three contours of a stable sinusoid pose; raises ContourError if it is not one."""
    cfg = cfg or ContourConfig()
    f = find_sinusoid_features(q, robot, cfg)
    for name, pts in (("peaks", f.peak_points), ("troughs", f.trough_points)):
        if len(pts) < max(2, cfg.min_points):
            raise ContourError(
                f"posture has {len(pts)} {name}, a stable sinusoid pose needs {cfg.min_points}"
            )
    if cfg.centre == "inflections":
        centre_pts = bend_corrected_inflections(f.inflection_points, cfg.bend_offset_gain)
    elif cfg.centre == "midpoints":
        centre_pts = apex_midpoints(f)
    else:
        raise ValueError(f"unknown contour centre {cfg.centre!r}: 'inflections' or 'midpoints'")
    if len(centre_pts) < max(2, cfg.min_points):
        raise ContourError(
            f"posture has {len(centre_pts)} centreline points, needs {cfg.min_points}"
        )
    centre = fit_contour(centre_pts, cfg.spacing_m)
    if cfg.walls == "offset":
        peaks = offset_contour(centre, f.peak_points, cfg.spacing_m)
        troughs = offset_contour(centre, f.trough_points, cfg.spacing_m)
    elif cfg.walls == "spline":
        peaks = fit_contour(f.peak_points, cfg.spacing_m)
        troughs = fit_contour(f.trough_points, cfg.spacing_m)
    else:
        raise ValueError(f"unknown contour walls {cfg.walls!r}: 'offset' or 'spline'")
    return Contours(
        peaks=peaks,
        troughs=troughs,
        centre=centre,
        peak_points=f.peak_points,
        trough_points=f.trough_points,
        centre_points=centre_pts,
    )


def apex_midpoints(f: SinusoidFeatures) -> np.ndarray:
    """Midpoints of consecutive apexes along the body (a peak and a trough), tail end first.

    A point on one wall and one on the other straddle the centreline: in a straight tube the
    midpoint is on it exactly, in a bend off by about kappa * spacing^2 / 8.
    """
    idx = np.r_[f.peak_index, f.trough_index]
    pts = np.vstack([f.peak_points, f.trough_points])
    order = np.argsort(-idx)
    idx, pts = idx[order], pts[order]
    is_peak = np.r_[np.ones(len(f.peak_index), bool), np.zeros(len(f.trough_index), bool)][order]
    pair = is_peak[:-1] != is_peak[1:]  # only mix walls; two apexes on one wall are skipped
    return (0.5 * (pts[:-1] + pts[1:]))[pair].reshape(-1, 2)


def bend_corrected_inflections(points: np.ndarray, gain: float = 1.0) -> np.ndarray:
    """Inflection points moved back onto the tube's centreline where the tube bends.

    Why: an inflection is where the body's curvature changes sign, not where it crosses the
    centreline. A wave ``y = A sin(k s)`` about a centreline of curvature ``kappa`` has the
    body curvature ``kappa - A k^2 sin(k s)`` (to first order), zero at ``y = kappa / k^2``:
    every inflection lies about that far inside the bend, whatever the amplitude. On 40
    friction-0.9 runs the inflections' offset from the true centreline was 1.15 kappa / k^2
    (4.1 mm rms, 2.0 mm once that is taken out), and matches of uncorrected contours slid
    along bends (+3.7 mm median) and turned with the slide.

    ``k = pi / (spacing of consecutive inflections)`` (half a wavelength along the tube);
    ``kappa`` at inflection m is the turn between the chords to m - 2 and to m + 2 over their
    mean length (m - 1 and m + 1 with fewer than five points), the end points taking the
    nearest value. Each point moves by ``gain * kappa / k^2`` along its right normal (the
    outside of a left bend). ``points`` (I, 2) run tail end first; fewer than three, two that
    coincide (the contour's spline refuses them), or ``gain == 0`` come back unchanged.
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    n = len(p)
    step = np.diff(p, axis=0)
    if n < 3 or gain == 0.0 or not np.all(np.hypot(step[:, 0], step[:, 1]) > 1e-9):
        return p
    reach = 2 if n >= 5 else 1
    back = p[reach:-reach] - p[: -2 * reach]
    ahead = p[2 * reach :] - p[reach:-reach]
    turn = wrap_angle(np.arctan2(ahead[:, 1], ahead[:, 0]) - np.arctan2(back[:, 1], back[:, 0]))
    kappa = turn / (0.5 * (np.hypot(back[:, 0], back[:, 1]) + np.hypot(ahead[:, 0], ahead[:, 1])))
    kappa = np.interp(np.arange(n), np.arange(reach, n - reach), kappa)
    spacing = np.interp(np.arange(n), np.arange(n - 1) + 0.5, np.hypot(step[:, 0], step[:, 1]))
    k2 = (np.pi / spacing) ** 2
    tangent = np.gradient(p, axis=0)
    tangent /= np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
    left = np.column_stack((-tangent[:, 1], tangent[:, 0]))
    return p - (gain * kappa / k2)[:, None] * left
