"""How much the walls can tell the pose graph: touched wall spots and the graph at the truth.

Usage: .venv/bin/python bench/wall_information.py LOG.mcap [LOG.mcap ...] [--json OUT.json]

Why: on 20 m runs the optimised heading still drifts ~1.3 mrad per graph edge, and the
question is whether a better estimator could do better with the same measurements or whether
the measurements themselves carry no more. Two figures per run (ground truth read here, by
the bench, never by the estimator):

* **Touched wall spots.** The contours are splines through the apexes of each stable pose's
  sinusoid (about four per wall). The apexes are placed in the world with the *true* node
  poses and merged into distinct spots (apexes of one wall closer than ``--spot-radius``):
  their distance to the true wall, the share of a stable pose's apexes that lie on a spot the
  previous stable pose already touched (an anchor that stayed put), and the gap between
  neighbouring distinct spots along each wall. A wall bump shorter than about twice that gap
  cannot be seen by any estimator that uses the contours.
* **The graph at the truth.** Every factor's chi2 (``PoseGraph.residuals``) at the optimised
  poses and at the true node poses, by factor tag, with its number of factors. For honest,
  independent measurements the truth's chi2 is ~3 per factor and the optimum is better by
  about 3 per free pose; a much larger gap means the measurements agree with each other on
  something the truth does not have (a shared error), which no re-weighting can remove.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def _wall_arclength(wall: np.ndarray, step: float = 0.005):
    """Points every ``step`` along a wall polyline and their arc length (for nearest look-ups)."""
    from scipy.spatial import cKDTree

    pts, s = [], []
    total = 0.0
    for a, b in zip(wall[:-1], wall[1:], strict=True):
        seg = float(np.hypot(*(b - a)))
        n = max(2, int(seg / step) + 1)
        f = np.linspace(0.0, 1.0, n)[:-1]
        pts.append(a + (b - a) * f[:, None])
        s.append(total + seg * f)
        total += seg
    pts, s = np.vstack(pts), np.concatenate(s)
    return cKDTree(pts), s


def _spots(along: np.ndarray, radius: float) -> np.ndarray:
    """Distinct positions along one wall: sorted arc lengths merged when closer than radius."""
    if along.size == 0:
        return along
    a = np.sort(along)
    starts = np.concatenate([[True], np.diff(a) > radius])
    groups = np.cumsum(starts) - 1
    return np.array([a[groups == g].mean() for g in range(groups[-1] + 1)])


def analyse(log: str, spot_radius: float) -> dict:
    from proprioslam import pipeline
    from proprioslam.evaluation.ground_truth import read_ground_truth
    from proprioslam.evaluation.map_metrics import to_frame
    from proprioslam.evaluation.metrics import associate
    from proprioslam.evaluation.report import true_robot_poses
    from proprioslam.robot import relative, transform_points

    res = pipeline.run(log, evaluate=False)
    gt = read_ground_truth(log)
    if gt is None or len(gt.walls) < 2:
        raise SystemExit(f"error: {log} has no ground-truth walls")
    t = res.run.t
    robot_gt = true_robot_poses(gt, res.run.robot.middle)
    origin = associate(t[:1], gt.t, robot_gt).gt[0]
    true_nodes = relative(origin, associate(t[res.node_samples], gt.t, robot_gt).gt)
    node_of = {int(s): k for k, s in enumerate(res.node_samples)}

    # apexes of every stable pose, in the truth's world, with the true node poses; each
    # belongs to the nearer wall
    walls = [_wall_arclength(np.asarray(w, dtype=float)) for w in gt.walls[:2]]
    dist, along, side, pose = [], [], [], []
    for i, sp in enumerate(res.stable_poses):
        k = node_of[int(sp.index)]
        body = np.vstack([sp.contours.peak_points, sp.contours.trough_points])
        if body.size == 0:
            continue
        world = to_frame(origin, points=transform_points(true_nodes[k], body))
        (d0, j0), (d1, j1) = (tree.query(world) for tree, _ in walls)
        nearer = (d1 < d0).astype(int)
        dist.append(np.where(nearer == 1, d1, d0))
        along.append(np.where(nearer == 1, walls[1][1][j1], walls[0][1][j0]))
        side.append(nearer)
        pose.append(np.full(nearer.size, i))
    dist, along = np.concatenate(dist), np.concatenate(along)
    side, pose = np.concatenate(side), np.concatenate(pose)
    n_apex = dist.size

    gaps, revisit, n_spots = [], [], 0
    for w in (0, 1):
        on = side == w
        spots = _spots(along[on], spot_radius)
        n_spots += spots.size
        gaps.extend(np.diff(spots).tolist())
        for i in range(1, len(res.stable_poses)):
            now, before = along[on & (pose == i)], along[on & (pose == i - 1)]
            if now.size and before.size:
                near = np.min(np.abs(now[:, None] - before[None, :]), axis=1) < spot_radius
                revisit.extend(near.tolist())
    gaps = np.asarray(gaps)

    # the graph's factors at the optimum and at the truth
    at_opt = res.graph.residuals()
    at_true = res.graph.residuals(poses={k: true_nodes[k] for k in range(len(true_nodes))})
    chi2: dict[str, dict] = {}
    for r_opt, r_true in zip(at_opt, at_true, strict=True):
        c = chi2.setdefault(r_opt.tag, {"n": 0, "at_optimum": 0.0, "at_truth": 0.0})
        c["n"] += 1
        c["at_optimum"] += r_opt.chi2
        c["at_truth"] += r_true.chi2
    n_between = sum(c["n"] for tag, c in chi2.items() if tag != "prior")
    between_opt = sum(c["at_optimum"] for tag, c in chi2.items() if tag != "prior")
    between_true = sum(c["at_truth"] for tag, c in chi2.items() if tag != "prior")
    return {
        "log": log,
        "n_stable_poses": len(res.stable_poses),
        "n_apexes": int(n_apex),
        "apex_wall_distance_median_mm": float(np.median(dist) * 1e3),
        "apex_wall_distance_p95_mm": float(np.percentile(dist, 95) * 1e3),
        "n_distinct_spots": int(n_spots),
        "spot_gap_median_m": float(np.median(gaps)) if gaps.size else None,
        "spot_gap_p90_m": float(np.percentile(gaps, 90)) if gaps.size else None,
        "apexes_on_previous_spot": float(np.mean(revisit)) if revisit else None,
        "chi2": chi2,
        "chi2_between_at_truth": between_true,
        "chi2_between_at_optimum": between_opt,
        "chi2_expected_at_truth": 3 * n_between,
        "chi2_expected_gap": 3 * (len(true_nodes) - 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--spot-radius", type=float, default=0.03, help="m; apexes closer merge")
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args(argv)
    rows = []
    for log in args.logs:
        r = analyse(log, args.spot_radius)
        rows.append(r)
        tags = ", ".join(
            f"{tag} {c['at_truth']:.0f} vs {c['at_optimum']:.0f} (n {c['n']})"
            for tag, c in r["chi2"].items()
            if tag != "prior"
        )
        print(
            f"{log}: {r['n_apexes']} apexes on {r['n_distinct_spots']} spots, gap median "
            f"{r['spot_gap_median_m']:.2f} m (p90 {r['spot_gap_p90_m']:.2f}), "
            f"{100 * r['apexes_on_previous_spot']:.0f} % on the previous pose's spots, "
            f"{r['apex_wall_distance_median_mm']:.1f} mm from the wall; chi2 truth vs optimum: "
            f"{tags}; gap {r['chi2_between_at_truth'] - r['chi2_between_at_optimum']:.0f} "
            f"(honest: ~{r['chi2_expected_gap']})"
        )
        sys.stdout.flush()
    if args.json:
        from results_file import write_rows

        write_rows(args.json, "bench/wall_information.py", argv or sys.argv[1:], rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
