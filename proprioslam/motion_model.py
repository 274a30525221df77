"""Self-posture motion model (paper, section IV): the raw trajectory from anchors alone.

How anchors are combined. Every active reference point keeps the world position it was given
when it was activated. At each sample the robot pose is the least-squares SE(2) fit (2-D Kabsch,
equal weights) between the body-frame positions of all reference points that were already active
at the previous sample and their stored world positions. A newly activated reference point gets
its world position from that fitted pose applied to its body-frame position, so it inherits the
information of every anchor active at that moment, not of one chosen neighbour. With a single
continuing reference point the translation is fitted to that point and the body turned about it
as little as the joints allow; with none (a *gap*) the body as a whole is held where it was,
its shape following the joints: the model never invents motion it cannot see
(`MotionModelConfig.hold`).

Uncertainty. The estimate is a chain of linear-least-squares fits, so its errors are propagated
to first order along the same chain: the state is the error of the last pose plus the errors of
the stored world positions of the active reference points, driven by white joint-angle noise
(``joint_noise_rad``, estimated from the still joints when not given), a random-walk drift of each
anchor with the distance travelled (``slip_sigma_m``: anchors creep), and random walks of the
unanchored pose during gaps / heading with one anchor. Odometry between two samples clones
the pose error at the first one and propagates to the second, so the relative-pose covariance
grows with the hand-overs (distance) and with how few anchors carried them. The propagation
runs on demand (checkpoints every ``checkpoint_every`` samples; calls in time order cost one
pass over the log in all).

Speed. Both per-sample loops (the trace and the covariance step) live in
``kernels/motion_model.pyx``, compiled ahead of time with Cython (no just-in-time compiler to
import or set up in a short `proprioslam map` process); in plain Python a 20 m log of 15k
samples would take ~10 s. `tests/test_motion_model_golden.py` and
`tests/test_motion_model_reference_numbers.py` hold them to the numbers of the earlier
implementations.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from proprioslam.anchors import detect_reference_points
from proprioslam.kernels import motion_model as _kernels
from proprioslam.robot import RobotModel, relative

__all__ = [
    "MotionEstimate",
    "MotionModelConfig",
    "ReferencePoint",
    "common_slide_covariance",
    "estimate_motion",
    "slip_sigma",
]

_S = np.array([[0.0, -1.0], [1.0, 0.0]])  # d/dtheta R(theta) = R(theta) @ _S


@dataclass(frozen=True)
class MotionModelConfig:
    """Reference-point rule and noise model of the self-posture motion model."""

    window: int = 20  # samples in the sliding joint-variance window
    centred_window: bool = True  # offline: look both ways, so motion is seen as it starts
    variance_threshold: float = 1e-3  # rad^2, for every joint within +-neighbourhood
    # +-k joints that must be stable around a reference point. 3 (was 4): more anchors per
    # fit, per-node heading error rms 3.6 -> 2.2 mrad and optimised ATE -11..-19 % on three
    # sets of 20 m runs (session 4, issue 8's note); 0 lets moving joints in (worse)
    neighbourhood: int = 3
    mask_threshold: float = 0.98  # the control mask at the joint must be at least this
    min_hold: int = 5  # samples both conditions must hold before a joint is activated
    max_average: int = 24  # samples a new reference point's world position is averaged over
    joint_noise_rad: float | None = None  # white joint-angle noise; None: estimate from data
    joint_noise_floor_rad: float = 1e-4  # lower bound of the estimate (encoder resolution)
    # anchor creep, m per sqrt(m) travelled, calibrated by the odometry NEES between stable
    # poses (bench/estimator_quality.py; 3 = honest). Six 20 m runs at the current sim defaults
    # (20 solver iterations): NEES mean 4.5/5.4/5.7/2.9/7.7/3.4 at 0.001, 7.3/11.9/13.4/4.8/
    # 15.0/5.6 at 0.0005 (the value fitted to older 50-iteration runs, NEES ~3 there, ~1.8
    # at 0.001). Mean over nine runs at 0.001 vs 0.0005: node RMSE 0.099 vs 0.107 m, IoU
    # 0.747 vs 0.736 (five runs better, four worse); bench/results/estimator_quality_slip.json.
    # With the offset wall contours (session 3), pooled over the nine runs' 313 odometry
    # edges: NEES mean 3.90 at 0.001, 2.84 at 0.0013, 2.36 at 0.0015 (median 2.41/1.88/1.54);
    # 0.0013 is the honest mean, node RMSE 0.065 -> 0.061 m
    slip_sigma_m: float = 0.0013
    # The calibration above is for the gait's anchoring at wall friction 0.3-0.9. Where anchors
    # slip more, their disagreement in the pose fit shows it: the slip term is at least this
    # many times the run's 90th-percentile fit residual (m), per sqrt(m) travelled. 1.5 keeps
    # 0.0013 on 21 of 30 runs at friction 0.3-0.9 (residual p90 ~0.9 mm; the others get
    # 0.0014-0.0023; IoU means within 0.001) and gives 0.0075-0.011 at friction 0.1, where the
    # fixed term gated correct matches: IoU 0.554 -> 0.716, ATE 0.324 -> 0.260 m (five runs;
    # session 4, issue 8's note). 0 turns it off.
    slip_sigma_per_fit_residual: float = 1.5
    # The slip term is independent per anchor, so the pose fit averages it over the anchors;
    # but they also creep together, the whole body sliding along the tube (the odometry
    # overstates progress by ~1 mm a 0.65 m cycle at friction 0.9, 2.8-3.5 mm at 0.3, and on
    # straight walls the matches cannot see it; session 8). This common-mode slide, m per
    # sqrt(m) of the odometry's chord, along the direction of travel and, in a bend, along
    # the arc (the heading turning with it), is added to every `odometry()` covariance (not to
    # `pose_covariance`). Without it the optimised nodes' position NEES (2 if honest) was
    # 5.9-8.8 at friction 0.9 and 8-42 at 0.3/0.6 (medians of five-run sets); at 0.004 (chosen
    # on friction 0.9 seeds 0-4: 2.1) 0.7-2.1 at 0.9, 4.7 at 0.3, 0.6 at 0.6, and issue 8's
    # map goal was met on 19 of 25 runs (18 without; session 9, issue 8's note). 0: off.
    common_slide_sigma_m: float = 0.004
    # ... times the run's slip term over `slip_sigma_m` (>= 1; see slip_sigma_per_fit_residual):
    # where anchors slip more the body slides more. It changes only runs whose fit residual
    # raised the slip term: friction 0.1 (three 20 m runs) IoU 0.667 -> 0.790, precision
    # 0.597 -> 0.683, TE 0.379 -> 0.248 m, node position NEES median 81 -> 3.9; 0.3 (five) NEES
    # 4.7 -> 3.1, maps within 0.006; 0.6-0.9 (20) 8 runs move, IoU within 0.002 (session 9)
    common_slide_follows_slip: bool = True
    # an established reference point whose fit residual exceeds this (with >= 3 in the fit)
    # has slipped: it leaves the fit and is anchored again where it now is. Off by default:
    # at 5 mm, optimised ATE 0.324 -> 0.299 m (friction 0.1) and 0.037 -> 0.032 m (0.3/0.6,
    # ten runs), nine dev runs unchanged, but contact precision 0.935 -> 0.909 on the ten,
    # all without the residual-scaled slip term above; with it, friction 0.1 gains nothing
    # (IoU 0.716 -> 0.695; session 4, issue 8's note)
    slip_reject_m: float = math.inf
    # When reference points leave the pose fit, move the remaining ones' world positions so
    # that the pose does not jump at the hand-over (their fit at the previous sample is the
    # previous pose). Reference points creep ~0.5 mm per cycle relative to each other, and the
    # jumps at hand-overs had one sign (the mask runs head to tail): +0.10 deg of heading and
    # +3 mm per cycle on five friction-0.9 runs (with it: -0.04 deg, +0.7 mm). On since
    # session 7, with the joint noise estimated from second differences (estimate_joint_noise):
    # alone it left the first-pose map figures mixed (session 6, 30 runs,
    # bench/results/motion_model_handover.json), because the odometry's heading was claimed
    # 4x too uncertain for the graph to use it; with an honest heading the graph does, and the
    # hand-over bias then matters. On 25 20 m runs at friction 0.3-0.9 issue 8's goal was met
    # on 14 -> 18; at 0.9 (15 runs) optimised TE 0.092 -> 0.048 m, IoU 0.852 -> 0.900
    # (bench/results/map_products_session7.json).
    # The covariance replay models the moved positions (`_hand_over_step` in the kernel):
    # synthetic concertina, white joint noise only, pose NEES mean 2.30 with it (2.37 without;
    # 5.3 before it was modelled); ten 20 m runs, odometry NEES median 2.0-3.9 per run.
    continuous_handover: bool = True
    single_anchor_sigma_rad: float = 0.05  # heading with one anchor, rad per sqrt(s)
    # What is held when fewer than two anchors fix the pose: "body", the body as a whole (in
    # a gap the pose that moves every joint least from the previous sample's placement; with
    # one anchor the heading that turns the body least about it), or "pose", the robot pose
    # (the middle segment; the rest of the body then swings about it as the joints move). On
    # 26 20 m runs (session 10) the only two gaps, 0.19 and 0.25 s long (friction 0.9 seeds
    # 19, 11), turned the middle segment 234 and 317 mrad; "pose" kept all of it in the
    # odometry, "body" was 2.9 mrad off: raw termination error 1.867 -> 0.292 and 0.268 ->
    # 0.072 m, optimised IoU 0.858 -> 0.898 and 0.879 -> 0.944. The four one-anchor spells
    # (0.25 s in all; seeds 0, 11, 14, 16) held the heading 82 mrad rms off, turned about the
    # anchor 6.3 mrad: raw termination error 0.895 -> 0.338, 0.583 -> 0.196, 1.471 -> 0.275 m,
    # optimised IoU +0.007 to +0.016. The other runs moved by at most 0.002. On 20 further
    # runs (seeds 20-39): one gap, 329 -> 1.7 mrad; four one-anchor spells, 63 -> 2.6 mrad rms.
    hold: str = "body"
    gap_sigma_m: float = 0.05  # pose in a gap, metres per sqrt(s)
    gap_sigma_rad: float = 0.05  # pose in a gap, rad per sqrt(s)
    checkpoint_every: int = 256  # samples between stored covariance states (odometry restarts)

    def __post_init__(self) -> None:
        if not (
            self.slip_sigma_per_fit_residual >= 0
            and math.isfinite(self.slip_sigma_per_fit_residual)
        ):
            raise ValueError(
                "slip_sigma_per_fit_residual must be a finite number >= 0, got "
                f"{self.slip_sigma_per_fit_residual!r}"
            )
        slide = self.common_slide_sigma_m
        if not (slide >= 0 and math.isfinite(slide)):
            raise ValueError(f"common_slide_sigma_m must be a finite number >= 0, got {slide!r}")
        if not self.slip_reject_m > 0:
            raise ValueError(f"slip_reject_m must be > 0 (inf: never), got {self.slip_reject_m!r}")
        if self.window < 2 or self.min_hold < 1 or self.neighbourhood < 0 or self.max_average < 1:
            raise ValueError(
                "window must be >= 2, min_hold and max_average >= 1, neighbourhood >= 0"
            )
        if self.hold not in ("body", "pose"):
            raise ValueError(f"motion model hold must be 'body' or 'pose', got {self.hold!r}")
        for name in ("variance_threshold", "checkpoint_every"):
            if not getattr(self, name) > 0:
                raise ValueError(f"motion model {name} must be positive")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ReferencePoint:
    """One activation of a joint as a reference point (one dot of the paper's Fig. 9a)."""

    joint: int
    t_on: float
    t_off: float  # time of the last sample it was active
    xy: np.ndarray  # world position given at activation
    i_on: int
    i_off: int


@dataclass
class MotionEstimate:
    """Raw trajectory, reference-point history and uncertainty of the self-posture model."""

    t: np.ndarray  # (N,)
    poses: np.ndarray  # (N, 3) raw robot pose; world = robot pose at sample 0
    active: np.ndarray  # (N, n - 1) bool: active reference points
    established: np.ndarray  # (N, n - 1) bool: active and past the averaging (tentative) phase
    reference_points: list[ReferencePoint]
    gap: np.ndarray  # (N,) bool: no continuing reference point (see `MotionModelConfig.hold`)
    n_gaps: int  # gap intervals after the first activation (the warm-up is not counted)
    single: np.ndarray  # (N,) bool: one continuing reference point, heading not anchored
    n_anchors: np.ndarray  # (N,) continuing reference points used for the pose
    fit_rms: np.ndarray  # (N,) m, residual of the pose fit (nan with < 2 anchors): slip shows
    reanchored: np.ndarray  # (N,) int: reference points that slipped (left the fit) there
    handed_over: np.ndarray  # (N,) bool: the continuous hand-over moved world positions there
    joint_noise_rad: float  # the joint-angle noise the covariance was propagated with
    slip_sigma_m: float  # the anchor-slip term it was propagated with (`slip_sigma`)
    n_warmup: int  # leading samples before the first reference point was active
    config: MotionModelConfig
    _propagator: _Propagator = field(repr=False)

    @property
    def common_slide_sigma_m(self) -> float:
        """This run's common slide (`common_slide_sigma_m`), grown as its slip term was."""
        cfg = self.config
        if not cfg.common_slide_follows_slip or cfg.slip_sigma_m <= 0:
            return cfg.common_slide_sigma_m
        return cfg.common_slide_sigma_m * max(1.0, self.slip_sigma_m / cfg.slip_sigma_m)

    @property
    def n_reference_points(self) -> int:
        return len(self.reference_points)

    def pose_covariance(self, i: int) -> np.ndarray:
        """Covariance of the raw pose at sample ``i``: world-frame ``(x, y, theta)`` errors."""
        if not 0 <= i < len(self.t):
            raise ValueError(f"sample {i} outside 0..{len(self.t) - 1}")
        return self._propagator.pose_covariance(i)

    def odometry(self, i0: int, i1: int) -> tuple[np.ndarray, np.ndarray]:
        """Pose of sample ``i1`` in the frame of sample ``i0`` and its 3x3 covariance.

        The covariance is of ``relative(rel_estimated, rel_true)`` as ``(x, y, theta)``, i.e. in
        the frame of the measured relative pose: what a GTSAM BetweenFactorPose2 expects.
        """
        n = len(self.t)
        if not (0 <= i0 <= i1 < n):
            raise ValueError(f"odometry needs 0 <= i0 <= i1 < {n}, got ({i0}, {i1})")
        rel = relative(self.poses[i0], self.poses[i1])
        if i0 == i1:
            return rel, np.zeros((3, 3))
        joint_cov = self._propagator.joint_pose_covariance(i0, i1)  # (6, 6): [T_i0, T_i1]
        jac = _relative_error_jacobian(self.poses[i0], self.poses[i1])
        cov = jac @ joint_cov @ jac.T
        cov = 0.5 * (cov + cov.T) + common_slide_covariance(rel, self.common_slide_sigma_m)
        return rel, cov


# Bends sharper than this (1/m) do not couple a slide into the heading more: a short chord
# with some turning (e.g. a hand-over's jitter) must not claim a huge heading slide.
_MAX_SLIDE_CURVATURE = 5.0


def common_slide_covariance(rel: np.ndarray, sigma_m: float) -> np.ndarray:
    """Covariance of the whole body sliding along its path by ``sigma_m`` per sqrt(m) of the
    chord of ``rel`` (the relative pose of an odometry span): the slide is along the chord
    and, where the span turns, along the arc, so the heading turns with it by the chord's mean
    curvature. Written, like `odometry`'s covariance, in the frame of the span's end pose."""
    rel = np.asarray(rel, dtype=float)
    chord = math.hypot(rel[0], rel[1])
    if sigma_m == 0.0 or chord == 0.0:
        return np.zeros((3, 3))
    c, s = math.cos(rel[2]), math.sin(rel[2])
    ux, uy = rel[0] / chord, rel[1] / chord
    kappa = min(max(rel[2] / chord, -_MAX_SLIDE_CURVATURE), _MAX_SLIDE_CURVATURE)
    v = np.array([c * ux + s * uy, -s * ux + c * uy, kappa])
    return sigma_m**2 * chord * np.outer(v, v)


def estimate_motion(run, cfg: MotionModelConfig | None = None) -> MotionEstimate:
    """Run the self-posture motion model over a run log (fields t, measured, mask, robot)."""
    cfg = cfg or MotionModelConfig()
    robot: RobotModel = run.robot
    t = np.asarray(run.t, dtype=float)
    q = np.asarray(run.measured, dtype=float)
    if len(t) == 0:
        raise ValueError("the run has no joint-state samples")
    if q.ndim != 2 or q.shape != (len(t), robot.n_joints):
        raise ValueError(
            f"measured angles {q.shape} do not match {len(t)} samples x {robot.n_joints} joints"
        )
    active = detect_reference_points(q, run.mask, cfg)
    body = robot.joint_positions(q)  # (N, J, 2)

    tr = _trace(
        t, body, active, cfg.max_average, cfg.slip_reject_m, cfg.continuous_handover,
        still_body=cfg.hold == "body",
    )  # fmt: skip
    poses, gap = tr.poses, tr.gap
    any_active = np.flatnonzero(active.any(axis=1))
    n_warmup = int(any_active[0]) if any_active.size else len(t)
    n_gaps = _count_runs(gap[n_warmup + 1 :])  # the first activation ends the warm-up

    sigma = cfg.joint_noise_rad
    if sigma is None:
        sigma = estimate_joint_noise(q, active, cfg)
    slip = slip_sigma(tr.fit_rms, cfg)
    prop = _Propagator(t, tr, body, float(sigma), replace(cfg, slip_sigma_m=slip))
    prop.forward()
    return MotionEstimate(
        t=t, poses=poses, active=active, established=tr.established,
        reference_points=tr.reference_points, gap=gap, n_gaps=n_gaps, single=tr.single,
        n_anchors=tr.n_anchors, fit_rms=tr.fit_rms, reanchored=tr.reanchored,
        handed_over=tr.handed_over,
        joint_noise_rad=float(sigma), slip_sigma_m=slip, n_warmup=n_warmup, config=cfg,
        _propagator=prop,
    )  # fmt: skip


def slip_sigma(fit_rms: np.ndarray, cfg: MotionModelConfig) -> float:
    """The anchor-slip term of the odometry covariance for this run, m per sqrt(m).

    ``cfg.slip_sigma_m`` is calibrated where the gait anchors well; anchors that slip more also
    disagree more with each other in the pose fit, so the term grows with the run's
    90th-percentile fit residual (`MotionModelConfig.slip_sigma_per_fit_residual`).
    """
    r = np.asarray(fit_rms, dtype=float)
    r = r[np.isfinite(r)]
    k = cfg.slip_sigma_per_fit_residual
    if not (k > 0 and r.size):
        return float(cfg.slip_sigma_m)
    return max(float(cfg.slip_sigma_m), k * float(np.percentile(r, 90)))


def estimate_joint_noise(q: np.ndarray, active: np.ndarray, cfg: MotionModelConfig) -> float:
    """White joint-angle noise from the second differences of anchored joints, rad.

    ``q[i+1] - 2 q[i] + q[i-1]`` of white noise has variance ``6 sigma^2``, while the slow
    motion an anchored joint still makes (a servo settling, a body that gives a little: up to
    the anchor test's variance threshold) hardly enters it at 48 Hz. The window variance used
    before took that motion for noise: 1.5 mrad on simulated runs whose sensors are exact
    (second differences: 0.14 mrad), which made the odometry's heading 4x too uncertain
    (per-edge heading error 1.0-1.9 mrad against a claimed 9-10 mrad on ten 20 m runs;
    bench/estimator_quality.py). Samples count where the joint is a reference point at all
    three.
    """
    q = np.asarray(q, dtype=float)
    still = active[:-2] & active[1:-1] & active[2:]
    if not still.any():
        return cfg.joint_noise_floor_rad
    d2 = q[2:] - 2.0 * q[1:-1] + q[:-2]
    return max(math.sqrt(float(np.mean(d2[still] ** 2)) / 6.0), cfg.joint_noise_floor_rad)


# ----------------------------------------------------------------------------- estimate
def _fit_pose(body: np.ndarray, world: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares SE(2) pose mapping body points onto world points (2-D Kabsch)."""
    pb, pw = body.mean(axis=0), world.mean(axis=0)
    b, w = body - pb, world - pw
    s = float(np.sum(b[:, 0] * w[:, 1] - b[:, 1] * w[:, 0]))
    c = float(np.sum(b[:, 0] * w[:, 0] + b[:, 1] * w[:, 1]))
    th = math.atan2(s, c)
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    xy = pw - rot @ pb
    resid = body @ rot.T + xy - world
    return np.array([xy[0], xy[1], th]), float(np.sqrt(np.mean(np.sum(resid**2, axis=1))))


@dataclass
class _Trace:
    poses: np.ndarray
    gap: np.ndarray
    single: np.ndarray
    n_anchors: np.ndarray
    fit_rms: np.ndarray
    fit_set: np.ndarray  # (N, J) bool: established reference points the pose was fitted to
    update_count: np.ndarray  # (N, J) int: c > 0 where a world position took its c-th sample
    established: np.ndarray  # (N, J) bool
    reference_points: list[ReferencePoint]
    active: np.ndarray  # (N, J) bool: the reference points the trace ran on
    reanchored: np.ndarray  # (N,) int: established points that slipped and left the fit
    handed_over: np.ndarray  # (N,) bool: the continuous hand-over moved world positions here


def _trace(
    t: np.ndarray,
    body: np.ndarray,
    active: np.ndarray,
    max_average: int,
    slip_reject_m: float = math.inf,
    continuous_handover: bool = False,
    still_body: bool = False,
) -> _Trace:
    """The sequential part: poses from established anchors, world positions for new ones.

    A reference point activated while others carry the pose is *tentative*: its world position
    is the running mean of ``pose_i * body_i`` over the first ``max_average`` samples it is
    active beside the established ones (the hold of a concertina cycle), which averages out
    joint noise; it is promoted to *established* (used in the fit, position frozen) as soon as
    an established point drops out or fewer than two remain. With no established anchor a new
    point is established at once. An established point that disagrees with the fit of the
    others by more than ``slip_reject_m`` (three or more in the fit) has slipped: it leaves
    the fit and becomes tentative again, re-averaged from where it now is. In a gap (no
    established point) the pose is held, with one its heading; with ``still_body`` the body
    as a whole stays where the previous sample put it instead (about the one anchor). The
    loop itself is compiled (`trace` in ``kernels/motion_model.pyx``).
    """
    n, nj = active.shape
    active = np.ascontiguousarray(active, dtype=np.bool_)
    n_events = int(active[0].sum() + (active[1:] & ~active[:-1]).sum())
    out = _Trace(
        poses=np.zeros((n, 3)), gap=np.zeros(n, dtype=bool), single=np.zeros(n, dtype=bool),
        n_anchors=np.zeros(n, dtype=np.int64), fit_rms=np.full(n, np.nan),
        fit_set=np.zeros((n, nj), dtype=bool), update_count=np.zeros((n, nj), dtype=np.int64),
        established=np.zeros((n, nj), dtype=bool), reference_points=[], active=active,
        reanchored=np.zeros(n, dtype=np.int64), handed_over=np.zeros(n, dtype=bool),
    )  # fmt: skip
    ev_joint = np.zeros(n_events, dtype=np.int64)
    ev_on = np.zeros(n_events, dtype=np.int64)
    ev_off = np.full(n_events, n - 1, dtype=np.int64)
    ev_xy = np.zeros((n_events, 2))
    _kernels.trace(
        np.ascontiguousarray(body, dtype=float), active, int(max_average), float(slip_reject_m),
        out.poses, out.gap, out.single, out.n_anchors, out.fit_rms, out.fit_set,
        out.update_count, out.established, out.reanchored, ev_joint, ev_on, ev_off, ev_xy,
        bool(continuous_handover), out.handed_over, bool(still_body),
    )  # fmt: skip
    t = np.asarray(t, dtype=float)
    out.reference_points = [
        ReferencePoint(int(j), float(t[a]), float(t[b]), xy.copy(), int(a), int(b))
        for j, a, b, xy in zip(ev_joint, ev_on, ev_off, ev_xy, strict=True)
    ]
    return out


def _count_runs(flags: np.ndarray) -> int:
    f = np.asarray(flags, dtype=int)
    return int(np.sum(np.diff(np.concatenate([[0], f])) == 1))


# --------------------------------------------------------------------------- uncertainty
def _rot(th: float) -> np.ndarray:
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s], [s, c]])


def joint_position_jacobian(body: np.ndarray, joints: np.ndarray, middle: int) -> np.ndarray:
    """d(body-frame position of each joint in ``joints``)/d(all joint angles): ``(k, 2, J)``.

    With the middle segment fixed, angle ``q_k`` on the head side rotates the joints beyond it
    about joint ``k``; on the tail side it rotates them by ``-q_k``.
    """
    nj = body.shape[0]
    sel = np.asarray(joints, dtype=int)
    d = body[sel, None, :] - body[None, :, :]  # (k, J, 2): p_j - p_k
    sd = np.stack([-d[..., 1], d[..., 0]], axis=1)  # (k, 2, J): S (p_j - p_k)
    jj = sel[:, None]
    kk = np.arange(nj)[None, :]
    sign = np.where((jj < kk) & (kk < middle), 1.0, 0.0) - np.where(
        (middle <= kk) & (kk < jj), 1.0, 0.0
    )
    return sd * sign[:, None, :]


def _relative_error_jacobian(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """d relative(rel_est, rel_true) / d [world errors of pose 0, pose 1], ``(3, 6)``."""
    r0t = _rot(p0[2]).T
    rrel_t = _rot(p1[2] - p0[2]).T
    u = p1[:2] - p0[:2]
    jac = np.zeros((3, 6))
    jac[:2, 0:2] = -rrel_t @ r0t
    jac[:2, 2] = -rrel_t @ (_S @ r0t @ u)
    jac[:2, 3:5] = rrel_t @ r0t
    jac[2, 2], jac[2, 5] = -1.0, 1.0
    return jac


class _Propagator:
    """First-order error propagation along the estimate; replays from stored checkpoints.

    The state covariance has a fixed layout: pose error (3), a clone of an earlier pose error
    (3, used by odometry), then 2 entries per joint; rows of joints that are not active
    reference points are zero. Each step is compiled (`propagate` in
    ``kernels/motion_model.pyx``) and touches only the rows that change (the pose and the
    reference points being averaged), so a step costs microseconds; checkpoints every
    ``checkpoint_every`` samples let any span restart nearby.
    """

    def __init__(self, t, trace: _Trace, body, sigma: float, cfg: MotionModelConfig) -> None:
        self.t = np.ascontiguousarray(t, dtype=float)
        self.poses = np.ascontiguousarray(trace.poses, dtype=float)
        self.body = np.ascontiguousarray(body, dtype=float)
        self.fit_set = np.ascontiguousarray(trace.fit_set, dtype=np.bool_)
        self.update_count = np.ascontiguousarray(trace.update_count, dtype=np.int64)
        self.active = np.ascontiguousarray(trace.active, dtype=np.bool_)
        self.sigma2 = sigma * sigma
        self.cfg = cfg
        k_fit = self.fit_set.sum(axis=1)
        # samples whose step only carries the anchors' errors forward (no new world position,
        # pose fitted from >= 2 anchors now and at the next sample): the pose rows may go stale
        self.skippable = (self.update_count.max(axis=1, initial=0) == 0) & (k_fit >= 2)
        self.skippable[:-1] &= k_fit[1:] >= 2
        self.skippable[-1] = False
        # a hand-over's moved world positions are a step of their own (`_hand_over_step`)
        self.handed_over = np.ascontiguousarray(trace.handed_over, dtype=np.bool_)
        self.skippable &= ~self.handed_over
        first = np.flatnonzero(self.active.any(axis=1))
        self.n_warmup = int(first[0]) if first.size else len(t)
        self.middle = (self.body.shape[1] + 1) // 2  # n_segments // 2 for n - 1 joints
        self.noise = np.array(
            [cfg.slip_sigma_m**2, cfg.single_anchor_sigma_rad**2, cfg.gap_sigma_m**2,
             cfg.gap_sigma_rad**2, self.sigma2]
        )  # fmt: skip
        self.checkpoints: dict[int, np.ndarray] = {}
        self._cursor: tuple[int, np.ndarray] | None = None

    def _initial(self) -> np.ndarray:
        nj = self.body.shape[1]
        joints = np.flatnonzero(self.active[0])
        lmat = np.zeros((6 + 2 * nj, nj))
        if joints.size:
            g = joint_position_jacobian(self.body[0], joints, self.middle)  # R = I at sample 0
            rows = 6 + 2 * joints
            lmat[rows], lmat[rows + 1] = g[:, 0], g[:, 1]
        return self.sigma2 * lmat @ lmat.T

    def forward(self) -> None:
        """Start the replay: the state at sample 0. Later states are computed on demand."""
        self.checkpoints[0] = self._initial()

    def _advance(self, i: int, cov: np.ndarray, target: int) -> np.ndarray:
        """Step ``cov`` in place from sample ``i`` to ``target``, storing checkpoints passed."""
        every = self.cfg.checkpoint_every
        while i < target:
            stop = min(target, (i // every + 1) * every)
            _kernels.propagate(
                cov, i, stop, self.t, self.poses, self.body, self.active, self.fit_set,
                self.update_count, self.skippable, self.noise, self.n_warmup, self.middle,
                self.handed_over if self.handed_over.any() else None,
            )  # fmt: skip
            i = stop
            if i % every == 0 and i not in self.checkpoints:
                self.checkpoints[i] = cov.copy()
        return cov

    def _state_at(self, i0: int) -> np.ndarray:
        """The state after sample ``i0`` with its pose block computed (owned by the cursor)."""
        start = max(c for c in self.checkpoints if c <= i0)
        cur = self._cursor
        if cur is not None and start <= cur[0] <= i0:
            i, cov = cur
        else:
            i, cov = start, self.checkpoints[start].copy()
        cov = self._advance(i, cov, i0)
        self._cursor = (i0, cov)
        return cov

    def pose_covariance(self, i: int) -> np.ndarray:
        return self._state_at(i)[:3, :3].copy()

    def joint_pose_covariance(self, i0: int, i1: int) -> np.ndarray:
        """Covariance of the stacked pose errors ``[T_i0, T_i1]``, ``(6, 6)``."""
        cov = self._state_at(i0)
        cov[3:6, :] = cov[0:3, :]  # clone the pose error at i0
        cov[:, 3:6] = cov[:, 0:3]
        cov = self._advance(i0, cov, i1)
        self._cursor = (i1, cov)  # the clone rows are ignored by later calls
        idx = np.r_[3:6, 0:3]
        return cov[np.ix_(idx, idx)]
