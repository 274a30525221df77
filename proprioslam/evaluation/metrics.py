"""Trajectory error metrics: the paper's termination error, ATE and RPE. No I/O.

Definitions follow the TUM RGB-D benchmark as implemented by evo (MichaelGrupp/evo,
``evo/core/metrics.py``, ``filters.py``, ``geometry.py``), restricted to the plane:

* Poses are ``(x, y, theta)`` rows; trajectories are ``(N, 3)`` arrays already associated
  sample by sample (see :func:`associate`).
* First-pose alignment (DESIGN.md): the estimator's world frame is the robot pose at the
  first sample, so each trajectory is expressed relative to its own first pose. This is
  evo's ``--align_origin`` (distances are the same either way).
* SE(2) alignment: the rigid motion minimising the summed squared position differences
  (Umeyama 1991 without scale, as evo's ``--align``), estimated onto ground truth.
* ATE: per-sample translation error ``|p_est - p_gt|`` after alignment; RMSE over samples.
* RPE: ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` for pairs ``(i, j)`` a fixed travelled distance
  apart (Q ground truth, P estimate); translation part ``|t(E)|``, rotation part
  ``|angle(E)|``. Pairs as evo's ``filter_pairs_by_path``.
* Termination error (Everist & Shen, Sec. VII): the distance between the actual and the
  estimated terminating position, in the first-pose-aligned frame.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from proprioslam.robot import compose, invert, relative, wrap_angle

__all__ = [
    "AbsoluteTrajectoryError",
    "Association",
    "MetricsError",
    "RelativePoseError",
    "TrajectoryErrors",
    "align_first_pose",
    "apply_transform",
    "associate",
    "ate",
    "evaluate_trajectory",
    "path_length",
    "pose_nees",
    "rpe",
    "rpe_pairs",
    "termination_error",
    "umeyama_se2",
]


class MetricsError(ValueError):
    """Inputs a metric cannot be computed from (one line, says what is wrong)."""


def _poses(a: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise MetricsError(f"{what} must be an (N, 3) array of (x, y, theta), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MetricsError(f"{what} contains non-finite values")
    return arr


def _pair(est: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    est = _poses(est, "estimated trajectory")
    gt = _poses(gt, "ground-truth trajectory")
    if len(est) != len(gt):
        raise MetricsError(
            f"trajectories must be associated first: {len(est)} estimated vs {len(gt)} true poses"
        )
    if len(est) == 0:
        raise MetricsError("no associated poses to compare")
    return est, gt


# ---------------------------------------------------------------------- association
@dataclass(frozen=True)
class Association:
    """Estimated samples that have ground truth, and the ground truth at their times."""

    index: np.ndarray  # (K,) indices into the estimated trajectory
    t: np.ndarray  # (K,) their timestamps
    gt: np.ndarray  # (K, 3) ground-truth poses interpolated at those timestamps


def associate(
    t_est: np.ndarray,
    t_gt: np.ndarray,
    gt_poses: np.ndarray,
    max_gap_s: float | None = None,
) -> Association:
    """Ground truth at the estimate's timestamps, by interpolation between GT samples.

    Ground truth is logged at its own (lower) rate, so each estimated sample gets the
    ground-truth pose linearly interpolated in x, y and in the *unwrapped* heading (so a
    crossing of +-pi does not swing the wrong way round). Samples outside the ground-truth
    time span, or between two ground-truth samples more than ``max_gap_s`` apart, are left
    out: ``index`` says which remain.
    """
    t_est = np.asarray(t_est, dtype=float)
    t_gt = np.asarray(t_gt, dtype=float)
    gt_poses = _poses(gt_poses, "ground-truth trajectory")
    if t_est.ndim != 1 or t_gt.ndim != 1 or len(t_gt) != len(gt_poses):
        raise MetricsError("timestamps must be 1-D, one per pose")
    if len(t_gt) == 0:
        raise MetricsError("ground truth has no samples")
    if not (np.all(np.isfinite(t_est)) and np.all(np.isfinite(t_gt))):
        raise MetricsError("timestamps contain non-finite values")
    if np.any(np.diff(t_gt) <= 0):
        raise MetricsError("ground-truth timestamps must be strictly increasing")
    inside = (t_est >= t_gt[0]) & (t_est <= t_gt[-1])
    idx = np.flatnonzero(inside)
    t = t_est[idx]
    hi = np.clip(np.searchsorted(t_gt, t, side="left"), 1, max(len(t_gt) - 1, 1))
    if len(t_gt) == 1:  # a single GT sample matches only estimates at exactly that time
        return Association(idx, t, np.repeat(gt_poses[:1], len(idx), axis=0))
    lo = hi - 1
    gap = t_gt[hi] - t_gt[lo]
    if max_gap_s is not None:
        # an exact hit on a GT sample needs no neighbour, whatever the gap
        exact = (t == t_gt[lo]) | (t == t_gt[hi])
        keep = (gap <= max_gap_s) | exact
        idx, t, lo, hi, gap = idx[keep], t[keep], lo[keep], hi[keep], gap[keep]
    w = ((t - t_gt[lo]) / gap)[:, None]
    unwrapped = gt_poses.copy()
    unwrapped[:, 2] = np.unwrap(gt_poses[:, 2])
    interp = (1.0 - w) * unwrapped[lo] + w * unwrapped[hi]
    interp[:, 2] = wrap_angle(interp[:, 2])
    return Association(idx, t, interp)


# ---------------------------------------------------------------------- alignment
def align_first_pose(poses: np.ndarray) -> np.ndarray:
    """Express a trajectory in the frame of its own first pose (DESIGN.md's world frame)."""
    poses = _poses(poses, "trajectory")
    if len(poses) == 0:
        return poses.copy()
    return relative(poses[0], poses)


def umeyama_se2(est_xy: np.ndarray, gt_xy: np.ndarray) -> np.ndarray:
    """The rigid motion ``T = (x, y, theta)`` minimising ``sum |gt - T(est)|^2`` over points.

    Umeyama (1991) without scale, as evo's ``umeyama_alignment(x=est, y=gt)``: SVD of the
    cross-covariance, with the sign fix that keeps a rotation rather than a reflection.
    """
    x = np.asarray(est_xy, dtype=float)
    y = np.asarray(gt_xy, dtype=float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 2:
        raise MetricsError("alignment needs two (N, 2) point sets of the same shape")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    cov = (y - my).T @ (x - mx) / len(x)
    u, d, vt = np.linalg.svd(cov)
    if np.count_nonzero(d > np.finfo(float).eps) < 1:
        raise MetricsError("SE(2) alignment is degenerate: the trajectory does not move")
    s = np.eye(2)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[1, 1] = -1.0
    r = u @ s @ vt
    t = my - r @ mx
    return np.array([t[0], t[1], math.atan2(r[1, 0], r[0, 0])])


def apply_transform(transform: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Move a whole trajectory by a rigid motion (left-multiply every pose)."""
    return compose(np.asarray(transform, dtype=float)[None, :], _poses(poses, "trajectory"))


# ---------------------------------------------------------------------- metrics
def termination_error(est: np.ndarray, gt: np.ndarray) -> float:
    """Paper's metric: distance between true and estimated final position, first-pose frame."""
    est, gt = _pair(est, gt)
    e = align_first_pose(est)[-1, :2]
    g = align_first_pose(gt)[-1, :2]
    return float(np.hypot(*(e - g)))


def pose_nees(est: np.ndarray, cov: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """Mean NEES of poses against their marginal covariances: (heading, position).

    Why: an estimator that knows how far its map may have drifted is as useful as one that
    drifts less; with honest marginals the heading figure is near 1 (1 dof) and the position
    figure near 2 (2 dof). ``cov`` is ``(N, 3, 3)`` in each pose's own frame (GTSAM's: x, y
    along and across the pose, then heading), so the error is the true pose seen from the
    estimate. ``est`` and ``gt`` are in one frame (e.g. both first-pose aligned).
    """
    est, gt = _pair(est, gt)
    cov = np.asarray(cov, dtype=float)
    if cov.shape != (len(est), 3, 3):
        raise MetricsError(f"covariances must be ({len(est)}, 3, 3), got {cov.shape}")
    if not np.all(np.isfinite(cov)) or np.any(cov[:, 2, 2] <= 0.0):
        raise MetricsError("covariances must be finite with a positive heading variance")
    err = relative(est, gt)
    heading = wrap_angle(err[:, 2]) ** 2 / cov[:, 2, 2]
    try:
        whitened = np.linalg.solve(cov[:, :2, :2], err[:, :2, None])[:, :, 0]
    except np.linalg.LinAlgError:
        raise MetricsError("a position covariance is singular") from None
    position = np.sum(err[:, :2] * whitened, axis=1)
    return float(np.mean(heading)), float(np.mean(position))


@dataclass(frozen=True)
class AbsoluteTrajectoryError:
    """ATE (translation part) under one alignment, with evo's summary statistics."""

    alignment: str  # "first_pose" | "se2" | "none"
    errors: np.ndarray  # (N,) metres
    transform: np.ndarray  # (3,) motion applied to the estimate (in the GT frame used)

    @property
    def rmse(self) -> float:
        return float(np.sqrt(np.mean(self.errors**2)))

    @property
    def mean(self) -> float:
        return float(np.mean(self.errors))

    @property
    def median(self) -> float:
        return float(np.median(self.errors))

    @property
    def max(self) -> float:
        return float(np.max(self.errors))


def ate(est: np.ndarray, gt: np.ndarray, alignment: str = "first_pose") -> AbsoluteTrajectoryError:
    """Absolute trajectory error of associated trajectories.

    ``"first_pose"``: both in their own first-pose frames (how the estimator sees the world).
    ``"se2"``: the estimate moved by the least-squares rigid fit onto ground truth, which
    forgives an early heading error and so isolates the shape of the trajectory.
    ``"none"``: compare as given.
    """
    est, gt = _pair(est, gt)
    if alignment == "first_pose":
        transform = compose(gt[0], invert(est[0]))  # evo's align_origin
    elif alignment == "se2":
        transform = umeyama_se2(est[:, :2], gt[:, :2])
    elif alignment == "none":
        transform = np.zeros(3)
    else:
        raise MetricsError(f"unknown alignment {alignment!r}: use first_pose, se2 or none")
    moved = apply_transform(transform, est)
    errors = np.hypot(moved[:, 0] - gt[:, 0], moved[:, 1] - gt[:, 1])
    return AbsoluteTrajectoryError(alignment, errors, transform)


def path_length(poses: np.ndarray) -> float:
    """Travelled distance along the positions of a trajectory."""
    xy = _poses(poses, "trajectory")[:, :2]
    return float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))


def rpe_pairs(
    poses: np.ndarray, delta_m: float, all_pairs: bool = False, rel_tol: float = 0.1
) -> np.ndarray:
    """Index pairs ``(i, j)`` a travelled distance ``delta_m`` apart (evo's filter_pairs_by_path).

    Consecutive mode (evo's default): start at sample 0, walk the path, emit an index each
    time the distance travelled since the last emitted one reaches ``delta_m``, and pair
    neighbouring indices (as evo 1.38; evo before 2024 did not start at 0). ``all_pairs``:
    for every ``i`` the ``j`` whose path distance from ``i`` is closest to ``delta_m``, kept if
    within ``rel_tol * delta_m``.
    """
    if not (math.isfinite(delta_m) and delta_m > 0):
        raise MetricsError(f"RPE distance must be a positive number of metres, got {delta_m!r}")
    xy = _poses(poses, "trajectory")[:, :2]
    steps = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(steps)])
    if all_pairs:
        # the path distance is monotonic, so the closest j brackets cum[i] + delta_m
        i = np.arange(len(cum) - 1)
        target = cum[i] + delta_m
        hi = np.clip(np.searchsorted(cum, target), i + 1, len(cum) - 1)
        # where the robot stood still below the target, take the first sample of the pause
        lo = np.maximum(np.searchsorted(cum, cum[np.maximum(hi - 1, 0)]), i + 1)
        j = np.where(np.abs(cum[lo] - target) <= np.abs(cum[hi] - target), lo, hi)
        keep = np.abs(cum[j] - target) <= rel_tol * delta_m
        return np.stack([i[keep], j[keep]], axis=1).astype(int).reshape(-1, 2)
    ids = [0]
    travelled = 0.0
    for k in range(1, len(cum)):  # sample 0 adds no distance
        travelled += steps[k - 1]
        if travelled >= delta_m:
            ids.append(k)
            travelled = 0.0
    return np.array(list(zip(ids, ids[1:], strict=False)), dtype=int).reshape(-1, 2)


@dataclass(frozen=True)
class RelativePoseError:
    """RPE over pairs ``delta_m`` of travel apart; ``*_per_m`` divide by ``delta_m``."""

    delta_m: float
    pairs: np.ndarray  # (K, 2)
    translation: np.ndarray  # (K,) metres
    rotation: np.ndarray  # (K,) radians

    @property
    def translation_rmse_m(self) -> float:
        return float(np.sqrt(np.mean(self.translation**2)))

    @property
    def rotation_rmse_rad(self) -> float:
        return float(np.sqrt(np.mean(self.rotation**2)))

    @property
    def translation_rmse_per_m(self) -> float:
        return self.translation_rmse_m / self.delta_m

    @property
    def rotation_rmse_rad_per_m(self) -> float:
        return self.rotation_rmse_rad / self.delta_m


def rpe(
    est: np.ndarray,
    gt: np.ndarray,
    delta_m: float = 1.0,
    pairs_from: str = "reference",
    all_pairs: bool = False,
    rel_tol: float = 0.1,
) -> RelativePoseError:
    """Relative pose error: drift per ``delta_m`` metres travelled (TUM RGB-D / evo).

    Pairs are chosen on the ground-truth path by default (the distance really travelled; a
    stalled odometry would otherwise choose long pairs), as evo's ``--pairs_from_reference``;
    ``pairs_from="estimate"`` gives evo's default. Invariant to any alignment.
    """
    est, gt = _pair(est, gt)
    if pairs_from not in ("reference", "estimate"):
        raise MetricsError(f"pairs_from must be 'reference' or 'estimate', got {pairs_from!r}")
    pairs = rpe_pairs(gt if pairs_from == "reference" else est, delta_m, all_pairs, rel_tol)
    if len(pairs) == 0:
        raise MetricsError(
            f"no pose pairs {delta_m} m of travel apart: the trajectory is too short for RPE"
        )
    i, j = pairs[:, 0], pairs[:, 1]
    e = relative(relative(gt[i], gt[j]), relative(est[i], est[j]))
    return RelativePoseError(
        float(delta_m), pairs, np.hypot(e[:, 0], e[:, 1]), np.abs(wrap_angle(e[:, 2]))
    )


# ---------------------------------------------------------------------- all in one
@dataclass(frozen=True)
class TrajectoryErrors:
    """The trajectory figures a report gives for one estimate against ground truth."""

    n_associated: int
    path_length_gt_m: float
    termination_error_m: float
    ate_rmse_m: float  # first-pose alignment
    ate_rmse_se2_m: float | None  # least-squares SE(2) alignment (None: no motion)
    rpe_delta_m: float
    rpe_translation_rmse_per_m: float | None  # None: path shorter than the RPE distance
    rpe_rotation_rmse_rad_per_m: float | None
    n_rpe_pairs: int

    def to_dict(self) -> dict:
        return asdict(self)


def evaluate_trajectory(
    t_est: np.ndarray,
    est: np.ndarray,
    t_gt: np.ndarray,
    gt: np.ndarray,
    rpe_delta_m: float = 1.0,
    max_gap_s: float | None = None,
) -> TrajectoryErrors:
    """Associate by time, then every trajectory metric of this module.

    ``gt`` is the ground-truth robot pose (the middle segment, ``segment_poses[:, n // 2]``)
    in the simulator's world frame; ``est`` is in the estimator's world frame. Both are
    compared in their first-pose frames, which is the only frame they share.
    """
    est = _poses(est, "estimated trajectory")
    t_est = np.asarray(t_est, dtype=float)
    if t_est.shape != (len(est),):
        raise MetricsError("estimated timestamps must be 1-D, one per pose")
    assoc = associate(t_est, t_gt, gt, max_gap_s)
    if len(assoc.index) == 0:
        raise MetricsError("no estimated sample falls within the ground truth's time span")
    e = est[assoc.index]
    g = assoc.gt
    try:
        se2 = ate(e, g, "se2").rmse
    except MetricsError:
        se2 = None
    try:
        r = rpe(e, g, rpe_delta_m)
        rpe_t, rpe_r, n_pairs = r.translation_rmse_per_m, r.rotation_rmse_rad_per_m, len(r.pairs)
    except MetricsError:
        rpe_t, rpe_r, n_pairs = None, None, 0
    return TrajectoryErrors(
        n_associated=len(assoc.index),
        path_length_gt_m=path_length(g),
        termination_error_m=termination_error(e, g),
        ate_rmse_m=ate(e, g, "first_pose").rmse,
        ate_rmse_se2_m=se2,
        rpe_delta_m=float(rpe_delta_m),
        rpe_translation_rmse_per_m=rpe_t,
        rpe_rotation_rmse_rad_per_m=rpe_r,
        n_rpe_pairs=n_pairs,
    )
