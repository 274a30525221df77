"""The self-posture motion model on simulated runs, scored against ground truth.

Usage: .venv/bin/python bench/motion_model_sim.py LOG [LOG ...] [--sweep] [--out FILE.json]

For every log: raw termination error (first-pose frame, the paper's metric) and its ratio to
the distance the robot pose travelled, reference points, gaps, one-anchor samples, the
predicted termination uncertainty, odometry NEES over fixed windows, the true slip of the
reference points while active, and the precision / recall of reference-point detection
against ground-truth stillness (a joint is still when its world speed, from the ground-truth
segment poses, is below ``--still-speed`` on both sides of the sample). ``--sweep`` repeats the
scores over a grid of the rule's parameters (one changed at a time from the defaults), which is
what the defaults in MotionModelConfig were chosen by. Reads ground truth: bench only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from proprioslam.atomic import atomic_write_text
from proprioslam.evaluation.ground_truth import read_ground_truth
from proprioslam.evaluation.metrics import associate, path_length, termination_error
from proprioslam.motion_model import MotionModelConfig, estimate_motion
from proprioslam.robot import relative, wrap_angle
from proprioslam.runlog import read_run

SWEEP = {
    "window": [10, 20, 40],
    "variance_threshold": [1e-4, 3e-4, 1e-3, 3e-3],
    "neighbourhood": [2, 4, 6],
    "mask_threshold": [0.9, 0.98, 0.999],
    "min_hold": [1, 5, 15],
    "centred_window": [False],
    "max_average": [1, 96],
    "slip_sigma_m": [0.0005, 0.001, 0.002],
}


def joint_world_positions(segment_poses: np.ndarray, length: float) -> np.ndarray:
    """World position of every joint (back edge of segment j), ``(M, n - 1, 2)``."""
    th = segment_poses[:, :-1, 2]
    back = np.stack([np.cos(th), np.sin(th)], axis=-1) * (0.5 * length)
    return segment_poses[:, :-1, :2] - back


def score(run, gt, cfg: MotionModelConfig, still_speed: float, windows_s: float) -> dict:
    t0 = time.perf_counter()
    est = estimate_motion(run, cfg)
    elapsed = time.perf_counter() - t0
    robot = run.robot
    gt_pose = gt.segment_poses[:, robot.middle, :]
    assoc = associate(run.t, gt.t, gt_pose)
    idx = assoc.index
    term = termination_error(est.poses[idx], assoc.gt)
    dist = path_length(assoc.gt)
    # predicted termination uncertainty (world frame = first pose: both start at the origin)
    cov_end = est.pose_covariance(int(idx[-1]))
    # odometry NEES over windows of `windows_s`
    step = max(int(round(windows_s / np.median(np.diff(run.t)))), 1)
    gt0 = relative(assoc.gt[0], assoc.gt)  # truth in the first-pose frame
    nees = []
    for a in range(0, len(idx) - 1, max(step // 2, 1)):
        b = np.searchsorted(idx, idx[a] + step)
        if b >= len(idx):
            break
        rel, cov = est.odometry(int(idx[a]), int(idx[b]))
        e = relative(rel, relative(gt0[a], gt0[b]))
        nees.append(float(e @ np.linalg.solve(cov, e)))
    # ground-truth stillness at the ground-truth samples, compared at the same times
    jw = joint_world_positions(gt.segment_poses, robot.segment_length)
    speed = np.linalg.norm(np.diff(jw, axis=0), axis=-1) / np.diff(gt.t)[:, None]
    still = np.zeros(jw.shape[:2], dtype=bool)
    still[1:-1] = (speed[:-1] < still_speed) & (speed[1:] < still_speed)
    gi = np.arange(1, len(gt.t) - 1)
    si = np.clip(np.searchsorted(run.t, gt.t[gi]), 0, len(run.t) - 1)
    ok = np.abs(run.t[si] - gt.t[gi]) < 1e-6
    gi, si = gi[ok], si[ok]
    act = est.active[si]
    st = still[gi]
    masked = run.mask[si] >= cfg.mask_threshold
    tp = float(np.sum(act & st))
    # true slip of each reference point while active (world motion of its joint, GT rate)
    slips = []
    gt_index = np.clip(np.searchsorted(gt.t, run.t), 0, len(gt.t) - 1)
    for ref in est.reference_points:
        a, b = gt_index[ref.i_on], gt_index[ref.i_off]
        if b > a:
            slips.append(float(np.linalg.norm(jw[b, ref.joint] - jw[a, ref.joint])))
    e_end = est.poses[idx[-1]] - gt0[-1]
    e_end[2] = wrap_angle(e_end[2])
    return {
        "n_samples": int(len(run.t)),
        "duration_s": float(run.t[-1] - run.t[0]),
        "distance_m": dist,
        "termination_error_raw_m": term,
        "termination_error_per_m": term / dist if dist > 0 else math.nan,
        "heading_error_end_deg": math.degrees(abs(float(e_end[2]))),
        "predicted_termination_std_m": math.sqrt(float(np.trace(cov_end[:2, :2]))),
        "termination_nees": float(e_end @ np.linalg.solve(cov_end, e_end)),
        "odometry_window_s": windows_s,
        "odometry_nees_mean": float(np.mean(nees)) if nees else math.nan,
        "odometry_nees_median": float(np.median(nees)) if nees else math.nan,
        "n_odometry_windows": len(nees),
        "n_reference_points": est.n_reference_points,
        "n_gaps": est.n_gaps,
        "gap_samples": int(est.gap[est.n_warmup + 1 :].sum()),
        "single_anchor_samples": int(est.single.sum()),
        "n_warmup": est.n_warmup,
        "mean_established_anchors": float(np.mean(est.n_anchors[est.n_warmup + 1 :])),
        "joint_noise_rad_estimated": est.joint_noise_rad,
        "detection_precision": tp / max(float(act.sum()), 1.0),
        "detection_recall_vs_still": tp / max(float(st.sum()), 1.0),
        "detection_recall_vs_still_and_masked": float(np.sum(act & st & masked))
        / max(float(np.sum(st & masked)), 1.0),
        "still_fraction": float(st.mean()),
        "reference_point_slip_mm_median": 1e3 * float(np.median(slips)) if slips else math.nan,
        "reference_point_slip_mm_p90": 1e3 * float(np.percentile(slips, 90)) if slips else math.nan,
        "estimate_time_s": elapsed,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+", type=Path)
    ap.add_argument("--sweep", action="store_true", help="also score a grid of rule parameters")
    ap.add_argument("--still-speed", type=float, default=0.005, help="m/s (default 0.005)")
    ap.add_argument("--window-s", type=float, default=10.0, help="odometry NEES window (s)")
    ap.add_argument("--out", type=Path, default=Path("bench/results/motion_model_sim.json"))
    args = ap.parse_args(argv)
    base = MotionModelConfig()
    results: dict = {"config": base.to_dict(), "still_speed_m_s": args.still_speed, "logs": {}}
    for log in args.logs:
        run = read_run(log)
        gt = read_ground_truth(log)
        if gt is None:
            print(f"{log}: no ground truth", file=sys.stderr)
            return 2
        entry = {"default": score(run, gt, base, args.still_speed, args.window_s)}
        print(log, json.dumps(entry["default"], indent=1))
        if args.sweep:
            entry["sweep"] = []
            for name, values in SWEEP.items():
                for v in values:
                    cfg = dataclasses.replace(base, **{name: v})
                    r = score(run, gt, cfg, args.still_speed, args.window_s)
                    r["changed"] = {name: v}
                    entry["sweep"].append(r)
                    print(
                        f"{log.name} {name}={v}: term {r['termination_error_raw_m']:.3f} m "
                        f"({100 * r['termination_error_per_m']:.2f}%), refs "
                        f"{r['n_reference_points']}, gaps {r['n_gaps']}, single "
                        f"{r['single_anchor_samples']}, P {r['detection_precision']:.3f} "
                        f"R {r['detection_recall_vs_still_and_masked']:.3f}, NEES "
                        f"{r['odometry_nees_median']:.2f}",
                        flush=True,
                    )
        results["logs"][str(log)] = entry
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(results, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
