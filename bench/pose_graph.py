"""Time the pose graph: LM and iSAM2 on Pose2 chains with a second factor per node.

The graph has the shape the pipeline builds: a prior on node 0, odometry i -> i+1 and a
more accurate "match" i -> i+2 per node, initial guesses from the noisy odometry. Each case
(noise profile x size) is timed ``--repeats`` times on seeds seed, seed + 1, ... and the
median time reported (build, LM, marginals, iSAM2 fed the whole graph and iterated to
convergence), with iterations, convergence and the LM / iSAM2 disagreement as checks.

    .venv/bin/python bench/pose_graph.py            # writes bench/results/pose_graph.json
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from proprioslam.atomic import atomic_write_text
from proprioslam.pose_graph import PoseGraph  # noqa: E402
from proprioslam.robot import compose, relative  # noqa: E402

# Per-node noise (x m, y m, theta rad). "typical": what a stable-pose step of the snake's
# self-posture odometry might carry; "hard": five times the heading noise, so that over 5000
# nodes the raw heading random-walks by ~0.7 rad and the problem turns strongly nonlinear.
NOISE = {
    "typical": (np.array([0.02, 0.01, 0.002]), np.array([0.004, 0.004, 0.001])),
    "hard": (np.array([0.02, 0.01, 0.01]), np.array([0.004, 0.004, 0.002])),
}


def build(n: int, seed: int, noise: str = "hard") -> tuple[PoseGraph, np.ndarray]:
    """A seeded chain of n nodes 0.3 m apart on a winding path; returns graph and truth."""
    odo_sigma, match_sigma = NOISE[noise]
    rng = np.random.default_rng(seed)
    s = np.arange(n) * 0.3
    theta = 0.4 * np.sin(s / 2.0)
    truth = np.stack(
        [
            np.concatenate([[0.0], np.cumsum(0.3 * np.cos(theta[:-1]))]),
            np.concatenate([[0.0], np.cumsum(0.3 * np.sin(theta[:-1]))]),
            theta,
        ],
        axis=1,
    )
    odo = compose(relative(truth[:-1], truth[1:]), rng.normal(0, odo_sigma, (n - 1, 3)))
    match = compose(relative(truth[:-2], truth[2:]), rng.normal(0, match_sigma, (n - 2, 3)))
    raw = [truth[0]]
    for m in odo:
        raw.append(compose(raw[-1], m))
    graph = PoseGraph()
    for k, p in enumerate(raw):
        graph.add_pose(k, p)
    graph.add_prior(0, truth[0], np.diag([1e-8, 1e-8, 1e-10]))
    odo_cov, match_cov = np.diag(odo_sigma**2), np.diag(match_sigma**2)
    for i, m in enumerate(odo):
        graph.add_between(i, i + 1, m, odo_cov, tag="odometry")
    for i, m in enumerate(match):
        graph.add_between(i, i + 2, m, match_cov, tag="match")
    return graph, truth


def time_one(n: int, seed: int, noise: str) -> dict:
    t0 = time.perf_counter()
    graph, truth = build(n, seed, noise)
    t1 = time.perf_counter()
    lm = graph.optimise("lm")
    t2 = time.perf_counter()
    lm_iterations, lm_converged, lm_error = graph.iterations, graph.converged, graph.error()
    graph.marginals()
    t3 = time.perf_counter()
    isam = graph.optimise("isam2")
    t4 = time.perf_counter()
    isam_error = graph.error()
    lm_arr = np.array([lm[k] for k in range(n)])
    isam_arr = np.array([isam[k] for k in range(n)])
    err = np.sqrt(np.mean(np.sum((lm_arr[:, :2] - truth[:, :2]) ** 2, axis=1)))
    return {
        "build_s": t1 - t0,
        "lm_s": t2 - t1,
        "lm_iterations": lm_iterations,
        "lm_converged": lm_converged,
        "lm_graph_error": lm_error,
        "marginals_s": t3 - t2,
        "isam2_s": t4 - t3,
        "isam2_iterations": graph.iterations,
        "isam2_converged": graph.converged,
        "isam2_graph_error": isam_error,
        "isam2_factorization": graph._isam_factorization,
        "lm_vs_isam2_max_abs": float(np.max(np.abs(lm_arr - isam_arr))),
        "position_rmse_m": float(err),
        "n_factors": graph.n_factors,
    }


def machine() -> dict:
    model = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model or platform.processor(),
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "gtsam": importlib.metadata.version("gtsam"),
        "numpy": np.__version__,
        # the machine is shared: the 1/5/15-minute load says how busy it was during the run
        "load_average": [round(v, 2) for v in os.getloadavg()],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="1000,5000", help="comma-separated node counts")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--noise", default="typical,hard", help="comma-separated noise profiles")
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "results" / "pose_graph.json"
    )
    args = parser.parse_args()
    results = []
    cases = [(nz, int(n)) for nz in args.noise.split(",") for n in args.sizes.split(",")]
    for noise, n in cases:
        runs = [time_one(n, args.seed + r, noise) for r in range(args.repeats)]
        summary = {"noise": noise, "n_nodes": n, "repeats": args.repeats}
        for key in runs[0]:
            vals = [r[key] for r in runs]
            summary[key] = float(np.median(vals)) if key.endswith("_s") else vals
        results.append(summary)
        ms = {k: summary[k] * 1e3 for k in ("build_s", "lm_s", "isam2_s", "marginals_s")}
        print(
            f"{noise:8s} n={n:5d}  build {ms['build_s']:7.1f} ms  LM {ms['lm_s']:7.1f} ms"
            f"  iSAM2 {ms['isam2_s']:7.1f} ms  marginals {ms['marginals_s']:7.1f} ms"
            f"  |LM-iSAM2| {max(summary['lm_vs_isam2_max_abs']):.1e}"
        )
    doc = {
        "benchmark": "pose_graph",
        "date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": machine(),  # load_average sampled at the end of the run
        "notes": "times are medians over repeats (seconds), other fields list every repeat; "
        "iSAM2 is fed the whole graph once and iterated with full relinearisation until the "
        "error settles (relative 1e-10); noise profiles: see NOISE in bench/pose_graph.py",
        "noise": {
            k: {"odometry_sigma": o.tolist(), "match_sigma": m.tolist()}
            for k, (o, m) in NOISE.items()
        },
        "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
