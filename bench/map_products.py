"""Map-product figures (issue 8) for recorded runs: free-space IoU, contacts, coverage.

Usage: .venv/bin/python bench/map_products.py LOG.mcap [LOG.mcap ...] [--json OUT.json]

Runs the whole reconstruction (``proprioslam.pipeline.run``) on each log and prints raw vs
optimised map figures against the log's ground truth, plus the time of the map stages.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

KEYS = (
    "free_space_iou",
    "area_outside_tube_m2",
    "contact_precision",
    "contact_recall",
    "coverage",
    "deviation",
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args(argv)
    from proprioslam import pipeline

    rows = []
    for log in args.logs:
        start = time.perf_counter()
        res = pipeline.run(log)
        ev = res.evaluation
        row = {"log": log, "wall_s": round(time.perf_counter() - start, 1)}
        row["n_contacts"] = int(len(res.contacts))
        row["duration_s"] = float(res.run.t[-1] - res.run.t[0])
        for k in ("termination_error_raw_m", "termination_error_optimised_m"):
            row[k] = ev.get(k)
        for k in KEYS:
            for est in ("raw", "optimised"):
                row[f"{k}_{est}"] = ev.get(f"{k}_{est}")
        for k in ("self_occupancy", "contacts", "occupancy_grid", "evaluation"):
            row[f"timing_{k}_s"] = round(res.timing_s.get(k, float("nan")), 2)
        rows.append(row)
        print(f"{log}: {row['duration_s']:.0f} s, {row['n_contacts']} contacts")
        for k in KEYS:
            raw, opt = row[f"{k}_raw"], row[f"{k}_optimised"]
            print(f"  {k:22s} raw {raw:8.4f}  optimised {opt:8.4f}")
        print(
            f"  termination error raw {row['termination_error_raw_m']:.3f} m, "
            f"optimised {row['termination_error_optimised_m']:.3f} m; "
            f"self-occupancy {row['timing_self_occupancy_s']} s, wall {row['wall_s']} s"
        )
        sys.stdout.flush()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
