"""Self-posture motion model (paper, section IV): the raw trajectory from anchors alone.

How anchors are combined. Every active reference point keeps the world position it was given
when it was activated. At each sample the robot pose is the least-squares SE(2) fit (2-D Kabsch,
equal weights) between the body-frame positions of all reference points that were already active
at the previous sample and their stored world positions. A newly activated reference point gets
its world position from that fitted pose applied to its body-frame position, so it inherits the
information of every anchor active at that moment, not of one chosen neighbour. With a single
continuing reference point the heading is held and the translation fitted to that point; with
none the pose is held (a *gap*): the model never invents motion it cannot see.

Uncertainty. The estimate is a chain of linear-least-squares fits, so its errors are propagated
to first order along the same chain: the state is the error of the last pose plus the errors of
the stored world positions of the active reference points, driven by white joint-angle noise
(``joint_noise_rad``, estimated from the still joints when not given), a random-walk drift of each
anchor with the distance travelled (``slip_sigma_m``: anchors creep), and random walks of the
held pose during gaps / of the held heading with one anchor. Odometry between two samples clones
the pose error at the first one and propagates to the second, so the relative-pose covariance
grows with the hand-overs (distance) and with how few anchors carried them. The propagation
runs on demand (checkpoints every ``checkpoint_every`` samples; calls in time order cost one
pass over the log in all).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from proprioslam.anchors import detect_reference_points, window_variance
from proprioslam.robot import RobotModel, relative, transform_points, wrap_angle

__all__ = ["MotionModelConfig", "MotionEstimate", "ReferencePoint", "estimate_motion"]

_S = np.array([[0.0, -1.0], [1.0, 0.0]])  # d/dtheta R(theta) = R(theta) @ _S
_ein = np.einsum


@dataclass(frozen=True)
class MotionModelConfig:
    """Reference-point rule and noise model of the self-posture motion model."""

    window: int = 20  # samples in the sliding joint-variance window
    centred_window: bool = True  # offline: look both ways, so motion is seen as it starts
    variance_threshold: float = 1e-3  # rad^2, for every joint within +-neighbourhood
    neighbourhood: int = 4  # +-k joints that must be stable around a reference point
    mask_threshold: float = 0.98  # the control mask at the joint must be at least this
    min_hold: int = 5  # samples both conditions must hold before a joint is activated
    max_average: int = 24  # samples a new reference point's world position is averaged over
    joint_noise_rad: float | None = None  # white joint-angle noise; None: estimate from data
    joint_noise_floor_rad: float = 1e-4  # lower bound of the estimate (encoder resolution)
    # anchor creep, m per sqrt(m) travelled; odometry NEES between stable poses on three 20 m
    # runs: mean 2.9/3.0/3.4 at 0.0005 (1.6/1.7/2.2 at 0.001: too pessimistic, so the match
    # gate could not see wrong matches); bench/estimator_quality.py
    slip_sigma_m: float = 0.0005
    single_anchor_sigma_rad: float = 0.05  # held heading with one anchor, rad per sqrt(s)
    gap_sigma_m: float = 0.05  # held pose in a gap, metres per sqrt(s)
    gap_sigma_rad: float = 0.05  # held pose in a gap, rad per sqrt(s)
    checkpoint_every: int = 256  # samples between stored covariance states (odometry restarts)

    def __post_init__(self) -> None:
        if self.window < 2 or self.min_hold < 1 or self.neighbourhood < 0 or self.max_average < 1:
            raise ValueError(
                "window must be >= 2, min_hold and max_average >= 1, neighbourhood >= 0"
            )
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
    gap: np.ndarray  # (N,) bool: no continuing reference point, pose held
    n_gaps: int  # gap intervals after the first activation (the warm-up is not counted)
    single: np.ndarray  # (N,) bool: one continuing reference point, heading held
    n_anchors: np.ndarray  # (N,) continuing reference points used for the pose
    fit_rms: np.ndarray  # (N,) m, residual of the pose fit (nan with < 2 anchors): slip shows
    joint_noise_rad: float  # the joint-angle noise the covariance was propagated with
    n_warmup: int  # leading samples before the first reference point was active
    config: MotionModelConfig
    _propagator: _Propagator = field(repr=False)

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
        return rel, 0.5 * (cov + cov.T)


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

    tr = _trace(t, body, active, cfg.max_average)
    poses, gap = tr.poses, tr.gap
    any_active = np.flatnonzero(active.any(axis=1))
    n_warmup = int(any_active[0]) if any_active.size else len(t)
    n_gaps = _count_runs(gap[n_warmup + 1 :])  # the first activation ends the warm-up

    sigma = cfg.joint_noise_rad
    if sigma is None:
        sigma = estimate_joint_noise(q, active, cfg)
    prop = _Propagator(t, tr, body, float(sigma), cfg)
    prop.forward()
    return MotionEstimate(
        t=t, poses=poses, active=active, established=tr.established,
        reference_points=tr.reference_points, gap=gap, n_gaps=n_gaps, single=tr.single,
        n_anchors=tr.n_anchors, fit_rms=tr.fit_rms,
        joint_noise_rad=float(sigma), n_warmup=n_warmup, config=cfg, _propagator=prop,
    )  # fmt: skip


def estimate_joint_noise(q: np.ndarray, active: np.ndarray, cfg: MotionModelConfig) -> float:
    """Joint-angle noise from the windowed variance of anchored (still) joints, rad.

    A still joint's window variance is the sensor noise (times (W-1)/W); anchors that creep make
    this an overestimate, which errs on the safe side.
    """
    if not active.any():
        return cfg.joint_noise_floor_rad
    var = window_variance(q, cfg.window, centred=cfg.centred_window)[active]
    w = cfg.window
    return max(math.sqrt(float(np.mean(var)) * w / (w - 1)), cfg.joint_noise_floor_rad)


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


def _trace(t: np.ndarray, body: np.ndarray, active: np.ndarray, max_average: int) -> _Trace:
    """The sequential part: poses from established anchors, world positions for new ones.

    A reference point activated while others carry the pose is *tentative*: its world position
    is the running mean of ``pose_i * body_i`` over the first ``max_average`` samples it is
    active beside the established ones (the hold of a concertina cycle), which averages out
    joint noise; it is
    promoted to *established* (used in the fit, position frozen) as soon as an established point
    drops out or fewer than two remain. With no established anchor a new point is established
    at once.
    """
    n, nj = active.shape
    poses = np.zeros((n, 3))
    gap = np.zeros(n, dtype=bool)
    single = np.zeros(n, dtype=bool)
    n_anchors = np.zeros(n, dtype=int)
    fit_rms = np.full(n, np.nan)
    fit_set = np.zeros((n, nj), dtype=bool)
    update_count = np.zeros((n, nj), dtype=int)
    established_all = np.zeros((n, nj), dtype=bool)
    world = np.full((nj, 2), np.nan)
    count = np.zeros(nj, dtype=int)
    established = np.zeros(nj, dtype=bool)
    open_refs: dict[int, ReferencePoint] = {}
    refs: list[ReferencePoint] = []
    prev = np.zeros(nj, dtype=bool)
    for i in range(n):
        act = active[i]
        dropped = prev & ~act
        est = established & act
        tent = ~established & prev & act
        if tent.any() and ((established & dropped).any() or est.sum() < 2):
            for j in np.flatnonzero(tent):  # frozen from now on
                open_refs[int(j)].xy = world[j].copy()
            est |= tent
            established |= tent
            count[tent] = 0
            tent[:] = False
        k = int(est.sum())
        n_anchors[i] = k
        fit_set[i] = est
        if i == 0:
            pose = np.zeros(3)
        elif k >= 2:
            pose, fit_rms[i] = _fit_pose(body[i, est], world[est])
        elif k == 1:
            th = poses[i - 1, 2]
            j = int(np.flatnonzero(est)[0])
            xy = world[j] - _rot(th) @ body[i, j]
            pose = np.array([xy[0], xy[1], th])
            single[i] = True
        else:
            pose = poses[i - 1].copy()
            gap[i] = True
        pose[2] = wrap_angle(pose[2])
        poses[i] = pose
        for j in np.flatnonzero(dropped):
            ref = open_refs.pop(int(j))
            ref.i_off, ref.t_off = i - 1, float(t[i - 1])
            ref.xy = world[j].copy()
        world[dropped] = np.nan
        established[dropped] = False
        count[dropped] = 0
        fresh = act & ~prev
        if fresh.any():
            world[fresh] = 0.0
            established[fresh] = k == 0  # nothing to average against: use it at once
        for j in np.flatnonzero(fresh):
            ref = ReferencePoint(int(j), float(t[i]), float(t[-1]), np.zeros(2), i, n - 1)
            open_refs[int(j)] = ref
            refs.append(ref)
        upd = (tent & (count < max_average)) | fresh
        if upd.any():
            count[upd] += 1
            c = count[upd][:, None]
            world[upd] += (transform_points(pose, body[i, upd]) - world[upd]) / c
            update_count[i, upd] = count[upd]
        established_all[i] = established & act
        prev = act
    for j, ref in open_refs.items():
        ref.xy = world[j].copy()
    return _Trace(poses, gap, single, n_anchors, fit_rms, fit_set, update_count,
                  established_all, refs, active)  # fmt: skip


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

    State layout: pose error (3), optional clone of an earlier pose error (3), then 2 entries
    per active reference point in increasing joint order.
    """

    def __init__(self, t, trace: _Trace, body, sigma: float, cfg: MotionModelConfig) -> None:
        self.t, self.poses, self.body = t, trace.poses, body
        self.fit_set, self.update_count = trace.fit_set, trace.update_count
        self.active = trace.active
        self.sigma2 = sigma * sigma
        self.cfg = cfg
        k_fit = self.fit_set.sum(axis=1)
        # samples whose step only carries the anchors' errors forward (no new world position,
        # pose fitted from >= 2 anchors now and at the next sample): the pose rows may go stale
        self.skippable = (trace.update_count.max(axis=1, initial=0) == 0) & (k_fit >= 2)
        self.skippable[:-1] &= k_fit[1:] >= 2
        self.skippable[-1] = False
        first = np.flatnonzero(self.active.any(axis=1))
        self.n_warmup = int(first[0]) if first.size else len(t)
        self.middle = (body.shape[1] + 1) // 2  # n_segments // 2 for n - 1 joints
        self.checkpoints: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._cursor: tuple[int, np.ndarray, np.ndarray] | None = None

    # state: (i, cov, joints) with no clone; clone handled in joint_pose_covariance
    def _initial(self) -> tuple[np.ndarray, np.ndarray]:
        joints = np.flatnonzero(self.active[0])
        k = len(joints)
        lmat = np.zeros((3 + 2 * k, self.body.shape[1]))
        if k:
            g = joint_position_jacobian(self.body[0], joints, self.middle)  # R = I at sample 0
            lmat[3:] = g.reshape(2 * k, -1)
        return self.sigma2 * lmat @ lmat.T, joints

    def _step(self, i: int, cov: np.ndarray, joints: np.ndarray, base: int, need_pose: bool):
        """Propagate from sample i - 1 to i. ``base`` = 3 (no clone) or 6 (with clone)."""
        cfg = self.cfg
        act, prev = self.active[i], self.active[i - 1]
        if self.skippable[i] and not need_pose:
            rows = base + 2 * np.searchsorted(joints, np.flatnonzero(act))
            w = np.stack([rows, rows + 1], axis=1).ravel()
            dist = float(np.hypot(*(self.poses[i, :2] - self.poses[i - 1, :2])))
            if cfg.slip_sigma_m > 0 and dist > 0:
                cov = cov.copy()
                cov[w, w] += cfg.slip_sigma_m**2 * dist
            keep = np.r_[np.arange(base), w]
            return cov[np.ix_(keep, keep)], np.flatnonzero(act)
        counts = self.update_count[i]
        fit = np.flatnonzero(self.fit_set[i])
        upd = np.flatnonzero(counts > 0)
        keep = np.flatnonzero(act & prev & (counts == 0))
        cont = np.flatnonzero(act & prev)
        new_joints = np.flatnonzero(act)
        pose = self.poses[i]
        dt = float(self.t[i] - self.t[i - 1])
        dist = float(np.hypot(*(pose[:2] - self.poses[i - 1, :2])))
        rot = _rot(pose[2])
        rs = rot @ _S
        cov = cov.copy()
        # process noise on the old state, before the map
        if cont.size and cfg.slip_sigma_m > 0 and dist > 0:
            rows = base + 2 * np.searchsorted(joints, cont)
            diag = np.concatenate([rows, rows + 1])
            cov[diag, diag] += cfg.slip_sigma_m**2 * dist
        k = fit.size
        if k == 1:
            cov[2, 2] += cfg.single_anchor_sigma_rad**2 * dt
        elif k == 0 and i > self.n_warmup:  # before the first anchor the pose IS the origin
            cov[[0, 1, 2], [0, 1, 2]] += (
                np.array([cfg.gap_sigma_m**2, cfg.gap_sigma_m**2, cfg.gap_sigma_rad**2]) * dt
            )

        nj = self.body.shape[1]
        fmat = np.zeros((base + 2 * new_joints.size, cov.shape[0]))
        lmat = np.zeros((fmat.shape[0], nj))
        body = self.body[i]
        # v_j = d(world position of joint j)/d(theta) = R S p_j
        if k:
            old_rows = base + 2 * np.searchsorted(joints, fit)
            v = body[fit] @ rs.T  # (k, 2)
            rg = np.einsum("ab,kbj->kaj", rot, joint_position_jacobian(body, fit, self.middle))
        if k >= 2:
            hmat = np.zeros((3, 3))
            hmat[0, 0] = hmat[1, 1] = k
            hmat[:2, 2] = hmat[2, :2] = v.sum(axis=0)
            hmat[2, 2] = float(np.sum(v * v))
            hinv = np.linalg.inv(hmat)
            amat = hinv[None, :, :2] + hinv[None, :, 2, None] * v[:, None, :]  # (k, 3, 2)
            cols = (old_rows[:, None] + np.arange(2)[None, :]).ravel()
            fmat[:3, cols] = amat.transpose(1, 0, 2).reshape(3, 2 * k)
            lmat[:3] = -np.einsum("kab,kbj->aj", amat, rg)
        elif k == 1:
            a = int(old_rows[0])
            fmat[2, 2] = 1.0
            fmat[:2, a : a + 2] = np.eye(2)
            fmat[:2] -= np.outer(v[0], fmat[2])
            lmat[:2] = -rg[0]
        else:
            fmat[:3, :3] = np.eye(3)
        if base == 6:
            fmat[3:6, 3:6] = np.eye(3)
        if keep.size:  # established reference points keep their world-position errors
            new_rows = base + 2 * np.searchsorted(new_joints, keep)
            old_rows = base + 2 * np.searchsorted(joints, keep)
            fmat[new_rows, old_rows] = 1.0
            fmat[new_rows + 1, old_rows + 1] = 1.0
        if upd.size:  # running mean of pose_i * body_i: the c-th sample enters with weight 1/c
            c = counts[upd].astype(float)
            rows = base + 2 * np.searchsorted(new_joints, upd)
            vf = body[upd] @ rs.T
            rgf = np.einsum("ab,kbj->kaj", rot, joint_position_jacobian(body, upd, self.middle))
            for d in range(2):
                fmat[rows + d] = (fmat[d] + vf[:, d, None] * fmat[2]) / c[:, None]
                lmat[rows + d] = (lmat[d] + vf[:, d, None] * lmat[2] + rgf[:, d]) / c[:, None]
            was = prev[upd]
            if was.any():
                old_rows = base + 2 * np.searchsorted(joints, upd[was])
                keepw = (c[was] - 1.0) / c[was]
                fmat[rows[was], old_rows] += keepw
                fmat[rows[was] + 1, old_rows + 1] += keepw
        # c_einsum, not BLAS: for these small matrices OpenBLAS's threads only cost time (4x
        # slower on a loaded 2-core machine, measured)
        cov = _ein("ik,jk->ij", _ein("ij,jk->ik", fmat, cov), fmat)
        cov += self.sigma2 * _ein("ik,jk->ij", lmat, lmat)
        return 0.5 * (cov + cov.T), new_joints

    def forward(self) -> None:
        """Start the replay: the state at sample 0. Later states are computed on demand."""
        self.checkpoints[0] = self._initial()

    def _advance(self, i: int, cov: np.ndarray, joints: np.ndarray, base: int, target: int):
        """Step from sample ``i`` to ``target``, storing checkpoints passed on the way."""
        every = self.cfg.checkpoint_every
        while i < target:
            i += 1
            at_checkpoint = i % every == 0 and i not in self.checkpoints
            cov, joints = self._step(i, cov, joints, base, need_pose=i == target or at_checkpoint)
            if at_checkpoint:
                rest = np.r_[0:3, base : cov.shape[0]]  # without a clone
                self.checkpoints[i] = (cov[np.ix_(rest, rest)], joints)
        return cov, joints

    def _state_at(self, i0: int) -> tuple[np.ndarray, np.ndarray]:
        """The state after sample ``i0`` with its pose block computed."""
        start = max(c for c in self.checkpoints if c <= i0)
        cur = self._cursor
        if cur is not None and start <= cur[0] <= i0:
            i, cov, joints = cur
        else:
            i = start
            cov, joints = self.checkpoints[start]
        cov, joints = self._advance(i, cov, joints, 3, i0)
        self._cursor = (i0, cov, joints)
        return cov, joints

    def pose_covariance(self, i: int) -> np.ndarray:
        return self._state_at(i)[0][:3, :3].copy()

    def joint_pose_covariance(self, i0: int, i1: int) -> np.ndarray:
        """Covariance of the stacked pose errors ``[T_i0, T_i1]``, ``(6, 6)``."""
        cov, joints = self._state_at(i0)
        d = cov.shape[0]
        order = np.r_[0:3, 0:3, 3:d]  # duplicate the pose block as the clone
        cov, joints = self._advance(i0, cov[np.ix_(order, order)], joints, 6, i1)
        rest = np.r_[0:3, 6 : cov.shape[0]]  # drop the clone: the state at i1, for the next call
        self._cursor = (i1, cov[np.ix_(rest, rest)], joints)
        idx = np.r_[3:6, 0:3]
        return cov[np.ix_(idx, idx)]
