"""Map reconstruction from one run log: the paper's steps, in order.

``run(log, config)`` replays the log and returns a `Result`; ``write_outputs`` puts the fixed
output files of DESIGN.md into a folder atomically. Ground truth is read only when the caller
asks for evaluation, and only through `proprioslam.evaluation`.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from proprioslam import __version__
from proprioslam.atomic import temp_folder_beside
from proprioslam.config import MapConfig
from proprioslam.contact import Contacts, detect_contacts, place_contacts
from proprioslam.match import Match, contour_bend, gate_against_odometry, match_stable_poses
from proprioslam.motion_model import MotionEstimate, estimate_motion
from proprioslam.occupancy_grid import OccupancyGrid, build_grid
from proprioslam.parallel import Background, Inbox
from proprioslam.pose_graph import PoseGraph
from proprioslam.robot import compose, invert, relative, wrap_angle
from proprioslam.runlog import Run, read_run
from proprioslam.self_occupancy import (
    SelfOccupancy,
    collect_self_occupancy,
    free_space,
    place_self_occupancy,
)
from proprioslam.stable_pose import StablePose, detect_stable_poses

Progress = Callable[[str], None]


class MapError(ValueError):
    """The run cannot be mapped as configured (e.g. no reference point ever); one line."""


@dataclass
class Result:
    """Everything one reconstruction produced, in the estimator's world frame."""

    run: Run
    config: MapConfig
    motion: MotionEstimate
    stable_poses: list[StablePose]
    matches: list[Match]
    node_samples: np.ndarray  # (K,) sample index of every graph node
    node_poses_raw: np.ndarray  # (K, 3)
    node_poses_optimised: np.ndarray  # (K, 3)
    node_covariances: np.ndarray  # (K, 3, 3) marginals of the optimised graph
    trajectory_raw: np.ndarray  # (N, 3) robot pose at every sample
    trajectory_optimised: np.ndarray  # (N, 3)
    self_occupancy: SelfOccupancy
    contacts: Contacts
    free_space_raw: Any  # shapely geometry
    free_space_optimised: Any
    grid: OccupancyGrid
    graph: PoseGraph
    timing_s: dict[str, float] = field(default_factory=dict)
    evaluation: dict[str, float] = field(default_factory=dict)
    # (t, poses) true robot poses in this frame, set by evaluation code when the log has ground
    # truth (for trajectory_ground_truth.tum); no estimator stage reads it
    trajectory_ground_truth: tuple[np.ndarray, np.ndarray] | None = None
    # an evaluation still running in a worker process (`run(..., background_evaluation=True)`)
    pending_evaluation: Background | None = field(default=None, repr=False)

    @property
    def contacts_raw(self) -> np.ndarray:
        return place_contacts(self.contacts, self.node_poses_raw)

    @property
    def contacts_optimised(self) -> np.ndarray:
        return place_contacts(self.contacts, self.node_poses_optimised)

    def wait_evaluation(self) -> None:
        """Collect an evaluation that runs in a worker: `evaluation`, `trajectory_ground_truth`
        and its time. Does nothing when none is pending; raises what the evaluation raised."""
        job, self.pending_evaluation = self.pending_evaluation, None
        if job is not None:
            self.evaluation, self.trajectory_ground_truth = job.result()
            self.timing_s["evaluation"] = job.elapsed_s

    def report(self) -> dict[str, Any]:
        """The figures of report.json (DESIGN.md fixed keys, plus a few more)."""
        self.wait_evaluation()
        t = self.run.t
        steps = np.diff(self.trajectory_raw[:, :2], axis=0)
        accepted = [m for m in self.matches if m.accepted]
        rejected: dict[str, int] = {}
        for m in self.matches:
            if not m.accepted:
                key = m.reason.split()[0]  # the category ("overlap", "residual", ...)
                rejected[key] = rejected.get(key, 0) + 1
        chi2: dict[str, float] = {}
        residuals = self.graph.residuals()
        for r in residuals:
            chi2[r.tag] = chi2.get(r.tag, 0.0) + r.chi2
        report: dict[str, Any] = {
            "n_samples": int(t.size),
            "duration_s": float(t[-1] - t[0]) if t.size else 0.0,
            "n_reference_points": len(self.motion.reference_points),
            "n_gaps": int(self.motion.n_gaps),
            # what the odometry's covariance was built with (estimated unless the config
            # fixes them): the first thing to look at when its NEES is off
            "joint_noise_rad": float(self.motion.joint_noise_rad),
            "slip_sigma_m": float(self.motion.slip_sigma_m),
            "common_slide_sigma_m": float(self.motion.common_slide_sigma_m),
            "n_stable_poses": len(self.stable_poses),
            "n_nodes": int(self.node_samples.size),
            "n_matches": len(accepted),
            "n_matches_rejected": len(self.matches) - len(accepted),
            "matches_rejected_by_reason": rejected,
            "n_matches_cycle_confirmed": sum(1 for m in accepted if m.cycle_confirmed),
            # odometry steps those matches showed to have slipped (robust in the graph)
            "n_odometry_slipped": len(
                slipped_steps(self.matches, self.stable_poses, self.node_samples, self.config)
            ),
            "path_length_raw_m": float(np.linalg.norm(steps, axis=1).sum()),
            "path_length_optimised_m": float(
                np.linalg.norm(np.diff(self.trajectory_optimised[:, :2], axis=0), axis=1).sum()
            ),
            # Consistency without ground truth: the optimum's chi2 (before robust kernels) by
            # factor kind, and the graph's degrees of freedom (3 per factor, less 3 per node).
            # With honest, independent covariances the total is near graph_dof; far below, the
            # covariances are cautious or the measurements share errors (bench/wall_information)
            "graph_chi2_by_factor": {k: float(v) for k, v in chi2.items()},
            "graph_dof": 3 * len(residuals) - 3 * int(self.node_samples.size),
            # The optimised graph's own 1-sigma for where the map's far end is (its last node,
            # first-pose frame): drift that no factor could see shows here, without ground
            # truth. With it, nees_*_optimised say whether these sigmas are honest
            "final_node_position_sigma_m": _sigma(np.trace(self.node_covariances[-1][:2, :2])),
            "final_node_heading_sigma_rad": _sigma(self.node_covariances[-1][2, 2]),
            "n_contacts": int(self.contacts.points.shape[0]),
            "truncated_log": bool(self.run.truncated),
            "warnings": list(self.run.warnings),
            "timing_s": {k: round(v, 4) for k, v in self.timing_s.items()},
            "proprioslam_version": __version__,
            "log_path": str(self.run.path),
        }
        report.update(self.evaluation)
        return report


def _sigma(variance: float) -> float | None:
    """A standard deviation for report.json: None where the variance is not a usable one."""
    variance = float(variance)
    return math.sqrt(variance) if math.isfinite(variance) and variance >= 0.0 else None


@contextmanager
def _stage(timing: dict[str, float], name: str, progress: Progress | None) -> Iterator[None]:
    if progress is not None:
        progress(name)
    start = time.perf_counter()
    yield
    timing[name] = timing.get(name, 0.0) + time.perf_counter() - start


def choose_nodes(n_samples: int, stable_poses: list[StablePose]) -> np.ndarray:
    """Graph nodes: the first sample (the world frame), every stable pose, the last sample.

    The first and last samples are nodes so that the termination position is optimised too.
    """
    idx = [0] + [p.index for p in stable_poses] + [n_samples - 1]
    return np.unique(np.asarray(idx, dtype=int))


def compose_with_covariance(
    a: np.ndarray, cov_a: np.ndarray, b: np.ndarray, cov_b: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``a ⊕ b`` and its covariance for independent errors, in GTSAM's Pose2 tangent convention.

    Covariances are of body-frame (right) perturbations, so ``a``'s error is carried into the
    frame of the result by the adjoint of ``b^-1``.
    """
    inv_b = invert(b)
    c, s = np.cos(inv_b[2]), np.sin(inv_b[2])
    adj = np.array([[c, -s, inv_b[1]], [s, c, -inv_b[0]], [0.0, 0.0, 1.0]])
    cov = adj @ cov_a @ adj.T + cov_b
    return compose(a, b), 0.5 * (cov + cov.T)


class NodeOdometry:
    """Self-posture odometry between consecutive graph nodes, computed once in time order.

    The motion model's covariance replay costs one pass per span it is asked for, so asking
    for every match's span separately (i to i+1 and i to i+2) would replay the log about four
    times. Consecutive spans are computed once; a longer span is composed from them, with the
    same independence between consecutive odometry factors that the pose graph assumes.
    """

    def __init__(self, motion: MotionEstimate, node_samples: np.ndarray) -> None:
        self.node_samples = node_samples
        self._node = {int(s): k for k, s in enumerate(node_samples)}
        self.steps = [
            motion.odometry(int(node_samples[k]), int(node_samples[k + 1]))
            for k in range(node_samples.size - 1)
        ]

    def between(self, sample_a: int, sample_b: int) -> tuple[np.ndarray, np.ndarray]:
        """Relative pose of node sample ``sample_b`` in ``sample_a``'s frame, and covariance."""
        rel, cov = np.zeros(3), np.zeros((3, 3))
        for k in range(self._node[int(sample_a)], self._node[int(sample_b)]):
            rel, cov = compose_with_covariance(rel, cov, *self.steps[k])
        return rel, cov


def match_candidates(
    stable_poses: list[StablePose],
    motion: MotionEstimate,
    odometry: NodeOdometry,
    cfg: MapConfig,
) -> list[Match]:
    """Match every stable pose with the next `max_match_span` ones, from the odometry guess,
    and reject fits in bends or that the odometry contradicts (`gate_against_odometry`)."""
    matches = []
    for a in range(len(stable_poses)):
        for b in range(a + 1, min(a + 1 + cfg.graph.max_match_span, len(stable_poses))):
            pa, pb = stable_poses[a], stable_poses[b]
            guess = relative(motion.poses[pa.index], motion.poses[pb.index])
            m = match_stable_poses(pa, pb, guess, cfg.match)
            bend = max(contour_bend(pa.contours.centre), contour_bend(pb.contours.centre))
            odo_cov = odometry.between(pa.index, pb.index)[1]
            m = gate_against_odometry(m, odo_cov, cfg.match, bend)
            m.i, m.j = a, b
            matches.append(m)
    if cfg.graph.cycle_confirmation:
        confirm_by_cycles(matches, cfg.match.max_innovation_chi2)
    return matches


def confirm_by_cycles(matches: list[Match], max_chi2: float) -> int:
    """Take back matches the odometry gates rejected when other matches close a triangle with
    them consistently; returns how many were taken back.

    Why: the gate assumes the odometry is right within its covariance, but a slip (an anchor
    that slides) breaks that for one step. Then every match across the slip disagrees with
    the odometry, and they all agree with each other: for stable poses a < b < c with matches
    (a, b), (b, c) and (a, c) whose fits passed every other check, ``m_ab ⊕ m_bc`` and ``m_ac``
    are compared under their covariances (chi-square, 3 dof, the gate's bound). On a 20 m run
    (seed 9) the three matches across a 43 mrad, 80 mm slip fitted to 3-8 mm and 1 mrad of the
    truth and were all rejected; the optimised map then kept the slip's heading error. The
    shift and rotation gates are odometry gates too: on seed 11 at friction 0.9 a 21 deg
    odometry turn in one 9 cm step had its three matches rejected as "turned 20.5 deg from the
    guess"; taken back, the termination error went 0.207 -> 0.042 m.
    """
    fit_ok = {(m.i, m.j): m for m in matches if m.accepted or m.odometry_rejected}
    taken = 0
    for (a, b), m_ab in fit_ok.items():
        for (b2, c), m_bc in fit_ok.items():
            m_ac = fit_ok.get((a, c))
            if b2 != b or m_ac is None:
                continue
            trio = (m_ab, m_bc, m_ac)
            if not any(m.odometry_rejected and not m.accepted for m in trio):
                continue
            via, cov_via = compose_with_covariance(m_ab.rel, m_ab.cov, m_bc.rel, m_bc.cov)
            e = relative(m_ac.rel, via)
            try:
                chi2 = float(e @ np.linalg.solve(cov_via + m_ac.cov, e))
            except np.linalg.LinAlgError:
                continue
            if chi2 <= max_chi2:
                for m in trio:
                    if not m.accepted:
                        m.accepted, m.cycle_confirmed = True, True
                        m.reason = f"ok (odometry disagreed, a match cycle agrees: chi2 {chi2:.1f})"
                        taken += 1
    return taken


def slipped_steps(
    matches: list[Match], stable_poses: list[StablePose], node_samples: np.ndarray, cfg: MapConfig
) -> set[int]:
    """Odometry steps (``k``: node k to k + 1) that a cycle-confirmed match measures directly
    (consecutive stable poses on consecutive nodes): the odometry gate had rejected that match,
    so the step disagrees with contours that other matches confirm: it slipped. They get the
    robust kernel in the graph (none when ``graph.robust_slipped_odometry`` is off or there is
    no ``graph.robust`` kernel: then the set is empty).

    Why: the matches carry a robust kernel and the odometry does not, so without this the
    slipped step wins over the confirmed matches. Friction 0.9 seed 22: a step 24 mrad and
    42 mm off, its span-1 match 1 mrad off; the optimiser weighted the match 0.11 and kept
    14.5 mrad of the slip.
    """
    out: set[int] = set()
    if not (cfg.graph.robust_slipped_odometry and cfg.graph.robust):
        return out
    node_of_sample = {int(s): k for k, s in enumerate(node_samples)}
    for m in matches:
        if not (m.accepted and m.cycle_confirmed):
            continue
        ka = node_of_sample[stable_poses[m.i].index]
        kb = node_of_sample[stable_poses[m.j].index]
        if kb == ka + 1:
            out.add(ka)
    return out


def build_graph(
    motion: MotionEstimate,
    odometry: NodeOdometry,
    stable_poses: list[StablePose],
    matches: list[Match],
    cfg: MapConfig,
) -> PoseGraph:
    """Odometry between consecutive nodes, accepted matches as between factors, a prior."""
    graph = PoseGraph()
    node_samples = odometry.node_samples
    node_of_sample = {int(s): k for k, s in enumerate(node_samples)}
    for k, s in enumerate(node_samples):
        graph.add_pose(k, motion.poses[s])
    g = cfg.graph
    prior_cov = np.diag([g.prior_sigma_xy**2, g.prior_sigma_xy**2, g.prior_sigma_theta**2])
    graph.add_prior(0, motion.poses[node_samples[0]], prior_cov)
    slipped = slipped_steps(matches, stable_poses, node_samples, cfg)
    for k, (rel, cov) in enumerate(odometry.steps):
        kernel = g.robust if k in slipped else None
        graph.add_between(k, k + 1, rel, cov, robust=kernel, robust_k=g.robust_k, tag="odometry")
    for m in matches:
        if not m.accepted:
            continue
        ka = node_of_sample[stable_poses[m.i].index]
        kb = node_of_sample[stable_poses[m.j].index]
        graph.add_between(ka, kb, m.rel, m.cov, robust=g.robust, robust_k=g.robust_k, tag="match")
    return graph


def replace_trajectory(
    raw: np.ndarray, node_samples: np.ndarray, node_optimised: np.ndarray
) -> np.ndarray:
    """The full-rate optimised trajectory: raw odometry re-placed between optimised nodes.

    Each node k has a world correction ``C_k = opt_k ⊕ raw_k^-1``. A sample between nodes k
    and k+1 gets the correction interpolated by its share of the raw path length between them,
    so the trajectory passes through every optimised node and stays continuous.
    """
    raw_nodes = raw[node_samples]
    corr = compose(node_optimised, invert(raw_nodes))
    out = raw.copy()
    before = slice(0, int(node_samples[0]))
    out[before] = compose(corr[0], raw[before])
    after = slice(int(node_samples[-1]), raw.shape[0])
    out[after] = compose(corr[-1], raw[after])
    for k in range(node_samples.size - 1):
        s0, s1 = int(node_samples[k]), int(node_samples[k + 1])
        seg = raw[s0 : s1 + 1]
        d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(seg[:, :2], axis=0), axis=1))]
        alpha = d / d[-1] if d[-1] > 1e-12 else np.linspace(0.0, 1.0, seg.shape[0])
        a = alpha[:, None]
        c = np.empty((seg.shape[0], 3))
        c[:, :2] = (1.0 - a) * corr[k, :2] + a * corr[k + 1, :2]
        c[:, 2] = corr[k, 2] + alpha * wrap_angle(corr[k + 1, 2] - corr[k, 2])
        out[s0 : s1 + 1] = compose(c, seg)
    return out


def raw_self_occupancy(
    run_: Run, raw_poses: np.ndarray, node_samples: np.ndarray, cfg: Any
) -> tuple[SelfOccupancy, Any]:
    """The self-occupancy, stored per node, and the raw map's free space (its union placed
    with the raw node poses): everything of section VI that needs no optimised pose."""
    occ = collect_self_occupancy(run_.t, run_.measured, raw_poses, node_samples, run_.robot, cfg)
    return occ, free_space(place_self_occupancy(occ, raw_poses[node_samples]), cfg)


def _evaluate(result: Result, ground_truth: Any, inbox: Inbox | None = None) -> tuple:
    """`proprioslam.evaluation.report.evaluation_of`, imported here (in a worker: there).

    ``inbox``: the optimised map's free space arrives there once it is merged; the figures
    that do not need it are computed first.
    """
    from proprioslam.evaluation.report import evaluation_of

    def optimised_free_space() -> Any:
        if result.free_space_optimised is None and inbox is not None:
            result.free_space_optimised = inbox.get()
        return result.free_space_optimised

    return evaluation_of(result, ground_truth, optimised_free_space=optimised_free_space)


def run(
    log: str | Path | Run,
    config: MapConfig | None = None,
    *,
    allow_truncated: bool = False,
    evaluate: bool = True,
    progress: Progress | None = None,
    ground_truth: Any = None,
    background_evaluation: bool = False,
) -> Result:
    """Reconstruct the map of one run: the paper's steps, in order.

    ``ground_truth``: the log's ground truth (`proprioslam.evaluation.ground_truth`) when the
    caller has read it already, or a function that reads it (with ``background_evaluation``
    called in a worker while the first stages run, else when the evaluation starts); None
    reads it from the log if the map is evaluated.
    ``background_evaluation``: score the map in a worker process while the caller goes on
    (writing the outputs); `Result.wait_evaluation` (called by `report` and `write_outputs`)
    collects it.
    """
    cfg = config or MapConfig()
    timing: dict[str, float] = {}
    with _stage(timing, "read_log", progress):
        if isinstance(log, str | os.PathLike):
            run_ = read_run(log, allow_truncated=allow_truncated)
        else:  # an in-memory run (a `Run`, or any object with its fields, as in tests)
            run_ = log
    truth_job = None
    if evaluate and background_evaluation and callable(ground_truth):
        # read on the second core while the motion model and the stable poses are computed
        # here: the evaluation needs it only later
        truth_job = Background(ground_truth)
    with _stage(timing, "motion_model", progress):
        motion = estimate_motion(run_, cfg.motion_model)
    if motion.n_reference_points == 0:
        # without an anchor there is no odometry: every pose would be the first one, with no
        # uncertainty, and the pose graph would fail on it
        if truth_job is not None:
            truth_job.cancel()
        mm = cfg.motion_model
        raise MapError(
            "no reference points in the log: no joint was still (window variance < "
            f"{mm.variance_threshold:g} rad^2 over {mm.window} samples, +-{mm.neighbourhood} "
            f"joints) with its mask >= {mm.mask_threshold:g} for {mm.min_hold} samples"
        )
    with _stage(timing, "stable_poses", progress):
        stable_poses = detect_stable_poses(run_, motion, cfg.stable_pose, cfg.contour)
    with _stage(timing, "odometry", progress):
        node_samples = choose_nodes(run_.t.size, stable_poses)
        odometry = NodeOdometry(motion, node_samples)
    node_raw = motion.poses[node_samples]
    # The raw map's self-occupancy needs only the raw poses: it is merged on a second core
    # (a forked worker, `proprioslam.parallel`) while the contours are matched and the graph
    # is optimised here.
    raw_map = Background(raw_self_occupancy, run_, motion.poses, node_samples, cfg.self_occupancy)
    try:
        with _stage(timing, "contour_matching", progress):
            matches = match_candidates(stable_poses, motion, odometry, cfg)
        with _stage(timing, "pose_graph", progress):
            graph = build_graph(motion, odometry, stable_poses, matches, cfg)
            optimised = graph.optimise(method=cfg.graph.method)
            node_opt = np.array([optimised[k] for k in range(node_samples.size)])
            marg = graph.marginals()
            node_cov = np.array([marg[k] for k in range(node_samples.size)])
            traj_opt = replace_trajectory(motion.poses, node_samples, node_opt)
    except BaseException:
        for job in (raw_map, truth_job):
            if job is not None:
                job.cancel()
        raise
    with _stage(timing, "contacts", progress):
        contacts = detect_contacts(
            run_.t,
            run_.measured,
            run_.commanded,
            motion.active,
            motion.poses,
            node_samples,
            run_.robot,
            cfg.contact,
        )
    with _stage(timing, "self_occupancy", progress):
        occ, free_raw = raw_map.result()
    # the stage's work: the worker's part, and below the optimised map's union done here
    timing["self_occupancy"] += raw_map.elapsed_s
    result = Result(
        run=run_,
        config=cfg,
        motion=motion,
        stable_poses=stable_poses,
        matches=matches,
        node_samples=node_samples,
        node_poses_raw=node_raw,
        node_poses_optimised=node_opt,
        node_covariances=node_cov,
        trajectory_raw=motion.poses,
        trajectory_optimised=traj_opt,
        self_occupancy=occ,
        contacts=contacts,
        free_space_raw=free_raw,
        free_space_optimised=None,  # merged next
        grid=None,
        graph=graph,
        timing_s=timing,
    )
    if truth_job is not None:
        ground_truth = truth_job.result()
    elif evaluate and callable(ground_truth):
        ground_truth = ground_truth()
    if evaluate and background_evaluation:
        # Everything but the optimised map's figures is scored on the second core while the
        # optimised map is merged here; the worker is sent that map when it is ready.
        result.pending_evaluation = Background(_evaluate, result, ground_truth, inbox=True)
    try:
        with _stage(timing, "self_occupancy", progress):
            result.free_space_optimised = free_space(
                place_self_occupancy(occ, node_opt), cfg.self_occupancy
            )
        with _stage(timing, "occupancy_grid", progress):
            try:
                result.grid = build_grid(
                    result.free_space_optimised, place_contacts(contacts, node_opt), cfg.grid
                )
            except ValueError as exc:  # a grid too large for max_cells: say it in one line
                raise MapError(str(exc)) from None
    except BaseException:
        if result.pending_evaluation is not None:
            result.pending_evaluation.cancel()
        raise
    if result.pending_evaluation is not None:
        result.pending_evaluation.send(result.free_space_optimised)
    elif evaluate:
        with _stage(timing, "evaluation", progress):
            result.evaluation, result.trajectory_ground_truth = _evaluate(result, ground_truth)
    return result


def write_outputs(result: Result, out_dir: str | Path, *, force: bool = False) -> Path:
    """Write every output file into `out_dir`, atomically: a temp folder, then a rename."""
    from proprioslam import export

    out_dir = Path(out_dir)
    if out_dir.exists() and not force:
        raise FileExistsError(f"output folder exists: {out_dir} (use --force to replace it)")
    tmp = temp_folder_beside(out_dir)
    try:
        start = time.perf_counter()
        export.write_result_layers(tmp, result, trajectories=True)
        result.graph.write_g2o(tmp / "pose_graph.g2o")
        (tmp / "config.json").write_text(json.dumps(result.config.to_dict(), indent=2) + "\n")
        written = time.perf_counter() - start
        result.wait_evaluation()  # the ground truth's files need the evaluation's result
        start = time.perf_counter()
        if result.trajectory_ground_truth is not None:
            export.write_tum(tmp / "trajectory_ground_truth.tum", *result.trajectory_ground_truth)
        result.timing_s["write_outputs"] = written + time.perf_counter() - start
        report = result.report()
        (tmp / "report.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n")
        if out_dir.exists():
            old = out_dir.with_name(f".{out_dir.name}.old-{os.getpid()}")
            os.replace(out_dir, old)
            os.replace(tmp, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out_dir)
    except BaseException:
        if result.pending_evaluation is not None:
            result.pending_evaluation.cancel()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir
