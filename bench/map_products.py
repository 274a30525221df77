"""Map-product figures (issue 8) for recorded runs: free-space IoU, contacts, coverage.

Usage: .venv/bin/python bench/map_products.py LOG.mcap [LOG.mcap ...] [--json OUT.json]
       [--set section.key=value ...]  (e.g. motion_model.common_slide_sigma_m=0: before session 9)
(latest: bench/results/map_products.json, the three 20 m logs of /work/runs/logs)

Runs the whole reconstruction (``proprioslam.pipeline.run``) on each log and prints raw vs
optimised map figures against the log's ground truth, plus the time of the map stages. The
"true nodes" column re-places the same stored footprints and contacts by the ground-truth
node poses: what the map stage gives when the pose graph is exact (its own error budget).
The "SE(2) fit" column is the optimised map after the rigid fit of ``ate_rmse_se2_*``
(report key ``*_se2_optimised``): the map's shape, forgiving drift since the start. The last
lines count the runs that reach issue 8's goal (IoU >= 0.85 and contact precision >= 0.9),
in the first-pose frame and after the fit.
"""

from __future__ import annotations

import argparse
import sys
import time

CONSISTENCY_KEYS = (
    "final_node_position_sigma_m",
    "final_node_heading_sigma_rad",
    "nees_heading_optimised",
    "nees_position_optimised",
)
KEYS = (
    "free_space_iou",
    "area_outside_tube_m2",
    "contact_precision",
    "contact_recall",
    "coverage",
    "deviation",
)


def true_node_metrics(res) -> dict[str, float]:
    """Map figures with the stored map re-placed by the ground-truth node poses."""
    from proprioslam.contact import place_contacts
    from proprioslam.evaluation.ground_truth import read_ground_truth
    from proprioslam.evaluation.map_metrics import map_metrics, to_frame
    from proprioslam.evaluation.metrics import associate
    from proprioslam.robot import footprint_corners, relative
    from proprioslam.self_occupancy import free_space, place_self_occupancy

    gt = read_ground_truth(res.run.path)
    robot = res.run.robot
    gt_robot = gt.segment_poses[:, robot.middle, :]
    origin = associate(res.run.t[:1], gt.t, gt_robot).gt[0]
    nodes = relative(origin, associate(res.run.t[res.node_samples], gt.t, gt_robot).gt)
    free = to_frame(
        origin,
        free_space(place_self_occupancy(res.self_occupancy, nodes), res.config.self_occupancy),
    )
    contacts = to_frame(origin, points=place_contacts(res.contacts, nodes))
    body = footprint_corners(gt.segment_poses, robot.segment_length, robot.segment_width)
    return map_metrics(free, contacts, gt.walls[0], gt.walls[1], body).to_dict()


def _f(value: float | None) -> str:
    return "       -" if value is None else f"{value:8.4f}"


def goal_met(row: dict, suffix: str) -> bool:
    """Issue 8's goal for one run: free-space IoU >= 0.85 and contact precision >= 0.9."""
    iou, precision = row.get(f"free_space_iou_{suffix}"), row.get(f"contact_precision_{suffix}")
    return iou is not None and precision is not None and iou >= 0.85 and precision >= 0.9


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--json", help="also write the rows here")
    ap.add_argument("--set", action="append", default=[], help="section.key=value override")
    args = ap.parse_args(argv)
    from estimator_quality import apply_overrides

    from proprioslam import pipeline
    from proprioslam.config import MapConfig

    cfg = apply_overrides(MapConfig(), args.set)
    rows = []
    for log in args.logs:
        start = time.perf_counter()
        res = pipeline.run(log, cfg)
        ev = res.report()  # the evaluation's figures and the estimator's own
        row = {"log": log, "wall_s": round(time.perf_counter() - start, 1)}
        row["n_contacts"] = int(len(res.contacts))
        row["duration_s"] = float(res.run.t[-1] - res.run.t[0])
        for k in ("termination_error_raw_m", "termination_error_optimised_m"):
            row[k] = ev.get(k)
        for k in CONSISTENCY_KEYS:  # the graph's own sigmas, and whether they cover its errors
            row[k] = ev.get(k)
        for k in KEYS:
            for est in ("raw", "optimised", "se2_raw", "se2_optimised"):
                row[f"{k}_{est}"] = ev.get(f"{k}_{est}")
        for k, v in true_node_metrics(res).items():
            row[f"{k}_true_nodes"] = v
        for k in ("self_occupancy", "contacts", "occupancy_grid", "evaluation"):
            row[f"timing_{k}_s"] = round(res.timing_s.get(k, float("nan")), 2)
        rows.append(row)
        print(f"{log}: {row['duration_s']:.0f} s, {row['n_contacts']} contacts")
        for k in KEYS:
            raw, opt, true = row[f"{k}_raw"], row[f"{k}_optimised"], row[f"{k}_true_nodes"]
            fit = row[f"{k}_se2_optimised"]
            print(
                f"  {k:22s} raw {_f(raw)}  optimised {_f(opt)}  true nodes {_f(true)}"
                f"  SE(2) fit {_f(fit)}"
            )
        print(
            f"  termination error raw {row['termination_error_raw_m']:.3f} m, "
            f"optimised {row['termination_error_optimised_m']:.3f} m; "
            f"self-occupancy {row['timing_self_occupancy_s']} s, wall {row['wall_s']} s"
        )
        print("  " + ", ".join(f"{k} {_f(row[k])}" for k in CONSISTENCY_KEYS))
        sys.stdout.flush()
    for frame, suffix in (("first-pose frame", "optimised"), ("after SE(2) fit", "se2_optimised")):
        met = sum(goal_met(r, suffix) for r in rows)
        print(f"goal met ({frame}): {met}/{len(rows)}")
    if args.json:
        from results_file import write_rows

        write_rows(args.json, "bench/map_products.py", argv or sys.argv[1:], rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
