"""Contours of stable poses against the true walls: offset and turning error (issue 8).

Why: on gentle bends the contour matches carry a heading bias of one sign (the fitted turn
between stable poses 1-3 % too large, bench/results/estimator_quality*.json). A match aligns
two contours, so if the contours bend more (or less) than the walls they stand for, every match
in a bend turns too much (too little). This measures that directly: each stable pose's peak
(left wall) and trough (right wall) contours are placed in the world with the TRUE robot pose
and compared with the true walls:

* offset: distance of contour points to their wall (median, and the signed mean: + = inside
  the tube), in mm;
* turning ratio: the contour's heading change from end to end over the true wall's heading
  change between the points closest to the contour's ends (only where the wall turns by more
  than ``--min-turn`` rad, else the ratio is noise).

Ground truth is read here (bench code), never by the estimator.

    .venv/bin/python bench/contour_accuracy.py LOG.mcap [LOG.mcap ...] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import shapely

from proprioslam.atomic import atomic_write_text
from proprioslam.config import MapConfig
from proprioslam.evaluation.ground_truth import read_ground_truth
from proprioslam.evaluation.metrics import associate
from proprioslam.evaluation.report import true_robot_poses
from proprioslam.motion_model import estimate_motion
from proprioslam.robot import transform_points
from proprioslam.runlog import read_run
from proprioslam.stable_pose import detect_stable_poses


def _heading_change(curve: np.ndarray) -> float:
    """Turn from the first to the last tangent of a polyline, unwrapped along it (rad)."""
    d = np.diff(curve, axis=0)
    th = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    k = max(1, len(th) // 10)  # tangents averaged over the first / last tenth
    return float(np.mean(th[-k:]) - np.mean(th[:k]))


def _heading_error(curve: np.ndarray, wall: np.ndarray) -> tuple[float, float]:
    """Contour tangent minus wall tangent at the nearest wall point, over the middle 60 % of
    the contour (spline ends are unreliable): median (rad), and its slope along the contour
    (rad/m: the contour's curvature error; + = bends more to the left than the wall)."""
    d = np.diff(curve, axis=0)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])
    mid = (s > 0.2 * s[-1]) & (s < 0.8 * s[-1])
    mid[-1] = False
    idx = np.flatnonzero(mid)
    th_c = np.arctan2(d[idx, 1], d[idx, 0])
    line = shapely.LineString(wall)
    u = line.project(shapely.points(curve[idx]))
    a = shapely.line_interpolate_point(line, u)
    b = shapely.line_interpolate_point(line, u + 0.01)
    pa, pb = shapely.get_coordinates(a), shapely.get_coordinates(b)
    th_w = np.arctan2(pb[:, 1] - pa[:, 1], pb[:, 0] - pa[:, 0])
    err = (th_c - th_w + np.pi) % (2 * np.pi) - np.pi
    slope = float(np.polyfit(s[idx], err, 1)[0]) if idx.size > 3 else float("nan")
    return float(np.median(err)), slope


def _wall_piece(wall: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The part of a wall polyline between the points closest to ``a`` and ``b``."""
    line = shapely.LineString(wall)
    sa, sb = sorted((line.project(shapely.Point(a)), line.project(shapely.Point(b))))
    s = np.linspace(sa, sb, 200)
    return np.array([[p.x, p.y] for p in (line.interpolate(v) for v in s)])


def contour_errors(log: Path, min_turn: float) -> dict:
    run = read_run(log)
    gt = read_ground_truth(log)
    if gt is None:
        raise SystemExit(f"error: {log} has no ground truth")
    cfg = MapConfig()
    motion = estimate_motion(run, cfg.motion_model)
    poses = detect_stable_poses(run, motion, cfg.stable_pose, cfg.contour)
    gt_robot = true_robot_poses(gt, run.robot.middle)
    tube = shapely.Polygon(np.vstack([gt.walls[0], gt.walls[1][::-1]]))
    walls = {"peaks": gt.walls[0], "troughs": gt.walls[1]}  # left, right
    rows = []
    for sp in poses:
        true_pose = associate(np.array([sp.t]), gt.t, gt_robot).gt[0]
        for name, wall in walls.items():
            curve = getattr(sp.contours, name)
            if len(curve) < 5:
                continue
            world = transform_points(true_pose, curve)
            pts = shapely.points(world)
            dist = shapely.distance(pts, shapely.LineString(wall))
            inside = shapely.contains(tube, pts)
            signed = np.where(inside, dist, -dist)
            head_err, kappa_err = _heading_error(world, wall)
            piece = _wall_piece(wall, world[0], world[-1])
            wall_turn = _heading_change(piece)
            contour_turn = _heading_change(world)
            rows.append(
                {
                    "t": sp.t,
                    "curve": name,
                    "offset_median_mm": 1e3 * float(np.median(dist)),
                    "offset_signed_mean_mm": 1e3 * float(np.mean(signed)),
                    "wall_turn_rad": wall_turn,
                    "contour_turn_rad": contour_turn,
                    "turn_ratio": contour_turn / wall_turn if abs(wall_turn) > min_turn else None,
                    "heading_offset_mrad": 1e3 * head_err,
                    "curvature_error_per_m": kappa_err,
                }
            )
    ratios = np.array([r["turn_ratio"] for r in rows if r["turn_ratio"] is not None])
    summary = {
        "log": str(log),
        "n_stable_poses": len(poses),
        "n_curves": len(rows),
        "offset_median_mm": float(np.median([r["offset_median_mm"] for r in rows])),
        "offset_signed_mean_mm": float(np.mean([r["offset_signed_mean_mm"] for r in rows])),
        "n_turning": int(ratios.size),
        "turn_ratio_median": float(np.median(ratios)) if ratios.size else None,
        "turn_ratio_iqr": (
            [float(np.percentile(ratios, 25)), float(np.percentile(ratios, 75))]
            if ratios.size
            else None
        ),
    }
    offsets = np.array([r["heading_offset_mrad"] for r in rows])
    summary["heading_offset_mrad_median"] = float(np.median(offsets))
    summary["heading_offset_mrad_iqr"] = [float(np.percentile(offsets, q)) for q in (25, 75)]
    kap = np.array([r["curvature_error_per_m"] for r in rows])
    summary["curvature_error_per_m_median"] = float(np.nanmedian(kap))
    # consecutive stable poses: how much the contour-vs-wall heading changes between them
    # (what a match between them would get wrong in heading, if the walls were matched exactly)
    by_t: dict[float, list[float]] = {}
    for r in rows:
        by_t.setdefault(r["t"], []).append(r["heading_offset_mrad"])
    per_pose = [float(np.mean(v)) for _, v in sorted(by_t.items())]
    steps = np.diff(per_pose)
    summary["pose_heading_offset_step_mrad_mean"] = float(np.mean(steps)) if steps.size else None
    summary["pose_heading_offset_step_mrad_rms"] = (
        float(np.sqrt(np.mean(steps**2))) if steps.size else None
    )
    for side in walls:
        r = np.array([x["turn_ratio"] for x in rows if x["curve"] == side and x["turn_ratio"]])
        summary[f"turn_ratio_median_{side}"] = float(np.median(r)) if r.size else None
    return {"summary": summary, "curves": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+", type=Path)
    ap.add_argument("--min-turn", type=float, default=0.1, help="rad; smaller turns: no ratio")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    out = {
        "bench": "contour_accuracy",
        "command": "python " + " ".join(sys.argv),
        "date_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "runs": [],
    }
    for log in args.logs:
        res = contour_errors(log, args.min_turn)
        out["runs"].append(res)
        s = res["summary"]
        print(
            f"{log.name}: {s['n_stable_poses']} stable poses, offset median "
            f"{s['offset_median_mm']:.1f} mm (signed mean {s['offset_signed_mean_mm']:+.1f}, "
            f"+ = inside), turn ratio median {s['turn_ratio_median']} over {s['n_turning']} "
            f"turning curves (peaks {s['turn_ratio_median_peaks']}, troughs "
            f"{s['turn_ratio_median_troughs']}); heading offset median "
            f"{s['heading_offset_mrad_median']:+.1f} mrad, IQR {s['heading_offset_mrad_iqr']}, "
            f"curvature error {s['curvature_error_per_m_median']:+.4f} /m; pose-to-pose step "
            f"mean {s['pose_heading_offset_step_mrad_mean']:+.2f} rms "
            f"{s['pose_heading_offset_step_mrad_rms']:.2f} mrad",
            flush=True,
        )
    if args.json:
        atomic_write_text(args.json, json.dumps(out, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
