"""Stable poses and contour matches on a recorded run, checked against its ground truth.

The estimator part (stable poses, matches) uses only what `read_run` gives; the ground truth
is read here, in a bench script, through `proprioslam.evaluation` to score them: for each
consecutive pair of stable poses, the error of the odometry guess and of the contour match
against the true relative pose of the robot frame (middle segment).

Usage: .venv/bin/python bench/stable_poses_log.py logs/demo.mcap [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from proprioslam.atomic import atomic_write_text
from proprioslam.contour import ContourConfig
from proprioslam.evaluation.ground_truth import read_ground_truth
from proprioslam.match import MatchConfig, match_consecutive
from proprioslam.motion_model import estimate_motion
from proprioslam.robot import relative
from proprioslam.runlog import read_run
from proprioslam.stable_pose import StablePoseConfig, detect_rest_states, detect_stable_poses


def _true_pose(gt, t: float, middle: int) -> np.ndarray:
    i = int(np.argmin(np.abs(gt.t - t)))
    return gt.segment_poses[i, middle]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--apex", default=ContourConfig.apex, help="spline | corners")
    parser.add_argument("--centre", default=ContourConfig.centre, help="inflections | midpoints")
    args = parser.parse_args()

    start = time.perf_counter()
    run = read_run(args.log)
    motion = estimate_motion(run)
    rests = detect_rest_states(run, StablePoseConfig())
    contour_cfg = ContourConfig(apex=args.apex, centre=args.centre)
    poses = detect_stable_poses(run, motion, StablePoseConfig(), contour_cfg)
    cycle = float(run.gait.get("cycle_time_s", math.nan))
    cycles = run.duration_s / cycle if math.isfinite(cycle) else math.nan
    t_detect = time.perf_counter() - start
    start = time.perf_counter()
    matches = match_consecutive(poses, motion, MatchConfig())
    t_match = time.perf_counter() - start

    gt = read_ground_truth(args.log)
    rows = []
    for m, a, b in zip(matches, poses[:-1], poses[1:], strict=True):
        row = {
            "t_a": a.t,
            "t_b": b.t,
            "accepted": m.accepted,
            "reason": m.reason,
            "rms_m": m.rms_m,
            "degenerate": m.degenerate,
            "sd_m": np.sqrt(np.diag(m.cov)[:2]).tolist(),
        }
        if gt is not None:
            truth = relative(
                _true_pose(gt, a.t, run.robot.middle), _true_pose(gt, b.t, run.robot.middle)
            )
            for name, est in (("odometry", m.guess), ("match", m.rel)):
                d = relative(truth, est)
                row[f"{name}_error_m"] = float(math.hypot(d[0], d[1]))
                row[f"{name}_error_deg"] = abs(math.degrees(float(d[2])))
        rows.append(row)

    def med(key: str, accepted_only: bool = True) -> float:
        v = [r[key] for r in rows if key in r and (r["accepted"] or not accepted_only)]
        return float(np.median(v)) if v else math.nan

    out = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "log": str(args.log),
        "contour": {"apex": args.apex, "centre": args.centre},
        "duration_s": run.duration_s,
        "gait_cycle_s": cycle,
        "gait_cycles": cycles,
        "n_rest_states": len(rests),
        "rest_durations_s": [r.t_stop - r.t_start for r in rests],
        "n_stable_poses": len(poses),
        "stable_poses_per_cycle": len(poses) / cycles if cycles else math.nan,
        "n_matches": len(matches),
        "n_accepted": int(sum(m.accepted for m in matches)),
        "rejected": [m.reason for m in matches if not m.accepted],
        "seconds_detect": t_detect,
        "seconds_match_total": t_match,
        "median_odometry_error_m": med("odometry_error_m"),
        "median_match_error_m": med("match_error_m"),
        "median_match_error_deg": med("match_error_deg"),
        "matches": rows,
    }
    text = json.dumps(out, indent=1)
    if args.out:
        atomic_write_text(args.out, text)
    summary = {k: v for k, v in out.items() if k not in ("matches", "rest_durations_s")}
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
