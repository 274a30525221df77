"""Two `map_products.py --json` results on the same logs, compared run by run (issue 8).

Usage: .venv/bin/python bench/map_products_paired.py BEFORE.json AFTER.json [--keys K ...]
       [--per-run] [--by-run-name]

Why: one estimator change moves each run's drift its own way (a 20 m run's heading error is a
random walk over ~35 graph edges), so a mean over a few runs says little; what tells a change
from noise is how many runs it made better and worse on the same logs, and by how much.
For each figure: runs better / worse (errors: lower is better), the median and mean change,
and the means before and after; then issue 8's goal count (IoU >= 0.85 and precision >= 0.9)
in the first-pose frame and after the SE(2) fit. Only logs in both files are compared.
``--by-run-name`` pairs runs by their sweep folder's name (``wall-friction_0.9_L20_seed3``)
instead of the log path: the same tubes recorded twice, e.g. with two gaits.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from map_products import goal_met

DEFAULT_KEYS = (
    "termination_error_optimised_m",
    "free_space_iou_optimised",
    "contact_precision_optimised",
    "contact_recall_optimised",
    "free_space_iou_se2_optimised",
)
LOWER_IS_BETTER = ("termination_error", "area_outside", "deviation", "ate_")


def load_runs(path: str, by_run_name: bool = False) -> dict[str, dict]:
    """The rows of a results file, by log path (or by the log's folder name)."""
    try:
        with open(path) as f:
            data = json.load(f)
        if by_run_name:
            return {Path(row["log"]).parent.name: row for row in data["runs"]}
        return {row["log"]: row for row in data["runs"]}
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise SystemExit(f"error: {path}: not a map_products results file ({exc})") from None


def paired(before: dict[str, dict], after: dict[str, dict], key: str) -> dict | None:
    """Run-by-run change of one figure over the logs both files hold with a value."""
    logs = [k for k in before if k in after and before[k].get(key) is not None]
    logs = [k for k in logs if after[k].get(key) is not None]
    if not logs:
        return None
    a = np.array([before[k][key] for k in logs], dtype=float)
    b = np.array([after[k][key] for k in logs], dtype=float)
    d = b - a
    sign = -1.0 if any(key.startswith(p) for p in LOWER_IS_BETTER) else 1.0
    return {
        "n": len(logs),
        "better": int(np.sum(sign * d > 1e-12)),
        "worse": int(np.sum(sign * d < -1e-12)),
        "median_change": float(np.median(d)),
        "mean_change": float(np.mean(d)),
        "mean_before": float(np.mean(a)),
        "mean_after": float(np.mean(b)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("before")
    ap.add_argument("after")
    ap.add_argument("--keys", nargs="+", default=list(DEFAULT_KEYS), help="figures to compare")
    ap.add_argument("--per-run", action="store_true", help="also print every log's figures")
    ap.add_argument(
        "--by-run-name", action="store_true", help="pair by the log's folder name, not its path"
    )
    args = ap.parse_args(argv)
    before = load_runs(args.before, args.by_run_name)
    after = load_runs(args.after, args.by_run_name)
    common = [k for k in before if k in after]
    if not common:
        raise SystemExit("error: the two results files share no log")
    print(f"{len(common)} logs in both ({len(before)} before, {len(after)} after)")
    for key in args.keys:
        s = paired(before, after, key)
        if s is None:
            print(f"  {key}: no values")
            continue
        print(
            f"  {key:32s} better {s['better']:3d}  worse {s['worse']:3d}  of {s['n']}; change "
            f"median {s['median_change']:+.4f} mean {s['mean_change']:+.4f}; "
            f"mean {s['mean_before']:.4f} -> {s['mean_after']:.4f}"
        )
    for frame, suffix in (("first-pose frame", "optimised"), ("after SE(2) fit", "se2_optimised")):
        met_b = sum(goal_met(before[k], suffix) for k in common)
        met_a = sum(goal_met(after[k], suffix) for k in common)
        print(f"goal met ({frame}): {met_b} -> {met_a} of {len(common)}")
    if args.per_run:
        for k in common:
            cells = "  ".join(
                f"{key.split('_optimised')[0]} {before[k].get(key)} -> {after[k].get(key)}"
                for key in args.keys[:3]
            )
            print(f"{k}: {cells}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
