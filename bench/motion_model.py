"""Time of the self-posture motion model per 1000 samples, stage by stage.

Usage: .venv/bin/python bench/motion_model.py [LOG ...] [--cycles N] [--repeat R]
       [--out bench/results/motion_model.json]

Without a log it times the synthetic kinematic concertina of the tests (1 deg joint noise);
with logs it times them too. Stages: reference-point detection (vectorised), the sequential
pose trace, and the covariance replay giving odometry between consecutive 10 s nodes (what the
pipeline asks for, in time order: one pass over the log).
Reports the best of ``--repeat`` runs (the machine is shared).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from synthetic_concertina import make_concertina  # noqa: E402

from proprioslam.anchors import detect_reference_points  # noqa: E402
from proprioslam.atomic import atomic_write_text
from proprioslam.motion_model import (  # noqa: E402
    MotionModelConfig,
    _Propagator,
    _trace,
    estimate_joint_noise,
)


def time_run(run, cfg: MotionModelConfig, repeat: int) -> dict:
    best: dict[str, float] = {}
    n = len(run.t)
    for _ in range(repeat):
        times = {}
        t0 = time.perf_counter()
        active = detect_reference_points(run.measured, run.mask, cfg)
        times["detect"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        body = run.robot.joint_positions(run.measured)
        tr = _trace(np.asarray(run.t), body, active, cfg.max_average)
        times["trace"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        sigma = estimate_joint_noise(run.measured, active, cfg)
        prop = _Propagator(np.asarray(run.t), tr, body, sigma, cfg)
        prop.forward()
        step = max(int(round(10.0 / np.median(np.diff(run.t)))), 1)
        nodes = list(range(0, n, step)) + [n - 1]
        for a, b in zip(nodes[:-1], nodes[1:], strict=True):
            if b > a:
                prop.joint_pose_covariance(a, b)
        times["covariance_odometry_10s_nodes"] = time.perf_counter() - t0
        times["total"] = sum(times.values())
        for k, v in times.items():
            best[k] = min(best.get(k, math.inf), v)
    return {
        "n_samples": n,
        "seconds": best,
        "seconds_per_1000_samples": {k: 1000.0 * v / n for k, v in best.items()},
        "established_anchors_mean": float(np.mean(tr.n_anchors)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--cycles", type=int, default=6)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("bench/results/motion_model.json"))
    args = ap.parse_args(argv)
    cfg = MotionModelConfig()
    results = {"config": cfg.to_dict(), "cpu_count": os.cpu_count(), "load": os.getloadavg()}
    s = make_concertina(cycles=args.cycles, curvature=0.5, noise_rad=math.radians(1.0), seed=0)
    results["synthetic"] = time_run(s.run, cfg, args.repeat)
    print("synthetic", json.dumps(results["synthetic"]["seconds_per_1000_samples"]))
    if args.logs:
        from proprioslam.runlog import read_run

        for log in args.logs:
            results[str(log)] = time_run(read_run(log), cfg, args.repeat)
            print(log, json.dumps(results[str(log)]["seconds_per_1000_samples"]))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(results, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
