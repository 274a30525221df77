"""Benchmark of the contour match: the paper's Nelder-Mead vs the least-squares fit, side by side.

Each case is a pair of stable poses one gait step apart in a curved synthetic tube (postures
built geometrically, tests/synthetic_postures.py), matched from an odometry guess that is off
by up to 0.3 m and 15 degrees (seeded). Three optimisers run on the same cases:

* ``paper``: Nelder-Mead on f_cost evaluated with the literal Algorithm 2 (Python loops);
* ``nelder-mead``: the same Nelder-Mead on the vectorised f_cost;
* ``lsq``: Levenberg-Marquardt on the 6k signed distances with the analytic Jacobian (ours).

Usage: .venv/bin/python bench/match.py [--cases 12] [--seed 0] [--out bench/results/match.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from synthetic_postures import s_bend, snake_in_tube  # noqa: E402

from proprioslam.atomic import atomic_write_text  # noqa: E402
from proprioslam.contour import Contours, extract_contours  # noqa: E402
from proprioslam.match import MatchConfig, match_contours  # noqa: E402
from proprioslam.robot import RobotModel, invert, relative, transform_points  # noqa: E402

OPTIMISERS = {
    "paper": MatchConfig(optimiser="nelder-mead", paper_cost=True),
    "nelder-mead": MatchConfig(optimiser="nelder-mead"),
    "lsq": MatchConfig(),
}


def make_cases(n: int, seed: int) -> list[dict]:
    """Pairs of stable poses in two curved tubes, plus a contour moved by a known pose."""
    robot = RobotModel()
    tubes = [("s_bend", s_bend()), ("tight_s_bend", s_bend(kappa=0.5, period=7.0))]
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n):
        name, tube = tubes[i % len(tubes)]
        u = rng.uniform(6.5, 12.0)
        pa = snake_in_tube(tube, robot, u)
        a = extract_contours(pa.q, robot)
        if i % 3 == 2:  # the same walls moved by a known pose (exact answer exists)
            kind = "moved_contour"
            truth = np.r_[rng.uniform(0.2, 0.6), rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2)]
            b = Contours(*(transform_points(invert(truth), _crop(c, 0.3)) for c in a.curves()))
        else:
            kind = "two_poses"
            pb = snake_in_tube(tube, robot, u + rng.uniform(0.3, 0.7))
            b = extract_contours(pb.q, robot)
            truth = relative(pa.pose, pb.pose)
        offset = np.r_[rng.uniform(-0.3, 0.3, 2), math.radians(rng.uniform(-15.0, 15.0))]
        cases.append(
            {"tube": name, "kind": kind, "a": a, "b": b, "truth": truth, "guess": truth + offset}
        )
    return cases


def _crop(curve: np.ndarray, fraction: float) -> np.ndarray:
    arc = np.r_[0.0, np.cumsum(np.hypot(*np.diff(curve, axis=0).T))]
    return curve[arc >= fraction * arc[-1]]


def run_case(case: dict, cfg: MatchConfig) -> dict:
    start = time.perf_counter()
    rel, cov, cost, accepted, reason, info = match_contours(
        case["a"], case["b"], case["guess"], cfg
    )
    seconds = time.perf_counter() - start
    d = relative(case["truth"], rel)
    return {
        "seconds": seconds,
        "error_m": float(math.hypot(d[0], d[1])),
        "error_deg": abs(math.degrees(float(d[2]))),
        "accepted": bool(accepted),
        "reason": reason,
        "cost": cost,
        "rms_m": info["rms_m"],
        "n_evals": info["n_evals"],
        "sd_max_m": float(np.sqrt(np.linalg.eigvalsh(cov[:2, :2])).max()),
    }


def summarise(rows: list[dict]) -> dict:
    def stat(key: str) -> dict:
        v = np.array([r[key] for r in rows])
        return {"median": float(np.median(v)), "mean": float(v.mean()), "max": float(v.max())}

    return {
        "n": len(rows),
        "accepted": int(sum(r["accepted"] for r in rows)),
        "seconds_per_match": stat("seconds"),
        "error_m": stat("error_m"),
        "error_deg": stat("error_deg"),
        "n_evals": stat("n_evals"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "match.json")
    args = parser.parse_args()

    cases = make_cases(args.cases, args.seed)
    results: dict[str, list[dict]] = {name: [] for name in OPTIMISERS}
    for i, case in enumerate(cases):
        line = [f"case {i:2d} {case['tube']:13s} {case['kind']:13s}"]
        for name, cfg in OPTIMISERS.items():  # side by side on the same case
            r = run_case(case, cfg)
            r.update(case=i, tube=case["tube"], kind=case["kind"])
            results[name].append(r)
            line.append(f"{name} {r['seconds'] * 1e3:8.1f} ms {r['error_m'] * 1e3:6.1f} mm")
        print(" | ".join(line), flush=True)

    summary = {}
    for name, rows in results.items():
        summary[name] = {"all": summarise(rows)}
        for kind in ("two_poses", "moved_contour"):
            sub = [r for r in rows if r["kind"] == kind]
            if sub:
                summary[name][kind] = summarise(sub)
    paper_t = summary["paper"]["all"]["seconds_per_match"]["median"]
    ours_t = summary["lsq"]["all"]["seconds_per_match"]["median"]
    nm_t = summary["nelder-mead"]["all"]["seconds_per_match"]["median"]
    out = {
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
        },
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cases": args.cases,
        "seed": args.seed,
        "speedup_median_lsq_vs_paper": paper_t / ours_t,
        "speedup_median_lsq_vs_nelder_mead_fast_cost": nm_t / ours_t,
        "summary": summary,
        "per_case": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(out, indent=1))
    for name in OPTIMISERS:
        s = summary[name]["all"]
        print(
            f"{name:12s} median {s['seconds_per_match']['median'] * 1e3:8.1f} ms/match, "
            f"error median {s['error_m']['median'] * 1e3:5.1f} mm max "
            f"{s['error_m']['max'] * 1e3:5.1f} mm, max {s['error_deg']['max']:.2f} deg, "
            f"accepted {s['accepted']}/{s['n']}"
        )
    print(f"speed-up lsq vs paper: {paper_t / ours_t:.0f}x  -> {args.out}")


if __name__ == "__main__":
    main()
