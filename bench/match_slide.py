"""Where a match's heading error comes from in a bend: the slide along the arc (issue 8).

Usage: .venv/bin/python bench/match_slide.py LOG.mcap [LOG.mcap ...] [--json OUT.json]

Why: on friction-0.9 runs the optimised heading drifts most through long bends, where the
consecutive-pose matches turn too far, several in a row. Along an arc a slide of ``e_s`` (m)
comes with a turn of about ``kappa * e_s`` (curvature times slide), and the contours fix that
direction worst. For every accepted match between consecutive stable poses this bench
compares the fit with the truth (ground truth read here, never by the estimator):

* ``e_s``: the translation error along the true chord (+ = the fit went too far), and
  ``e_theta``; their correlation with ``kappa * e_s`` in bends (``|kappa| > 0.05 /m``) and the
  heading rms left once the slide's share is fitted out;
* the same match again with each contour point of the two walls projected onto the true wall
  (the centreline kept), so that what the matcher does with exact walls is separated from
  what the wall model (apexes every 0.7-1.2 m, offset from the centreline) gives it;
* with the true centreline (midway between the true walls beside each centreline point)
  in place of the one through the inflections, the walls rebuilt from it through the
  model's own apexes (`offset_contour`): what a better centreline would be worth;
* and with the paper's centreline, through the raw inflections (``bend_offset_gain = 0``),
  which lie inside the centreline in a bend (see `contour.bend_corrected_inflections`).
"""

from __future__ import annotations

import sys
from types import SimpleNamespace

import numpy as np

BEND_KAPPA = 0.05  # 1/m: a chord that turns more than this per metre is "in a bend"


def _projector(walls: list[np.ndarray]):
    """Points of a curve (world frame) moved onto the true wall nearest to the curve."""
    from shapely import LineString, line_interpolate_point, line_locate_point, points

    lines = [LineString(w) for w in walls]

    def onto(line, pts) -> np.ndarray:
        return np.array(
            [[p.x, p.y] for p in line_interpolate_point(line, line_locate_point(line, pts))]
        )

    def project(world: np.ndarray) -> np.ndarray:
        pts = points(world)
        return onto(min(lines, key=lambda line: float(np.mean(line.distance(pts[::10])))), pts)

    def centre(world: np.ndarray) -> np.ndarray:
        pts = points(world)
        return 0.5 * (onto(lines[0], pts) + onto(lines[1], pts))

    return project, centre


def analyse(log: str) -> list[dict]:
    """One row per pair of consecutive stable poses: each variant's slide, heading error and
    whether the match was accepted, and the true chord's curvature."""
    from dataclasses import replace

    from proprioslam.config import MapConfig
    from proprioslam.contour import ContourError, Contours, extract_contours, offset_contour
    from proprioslam.evaluation.ground_truth import read_ground_truth
    from proprioslam.evaluation.metrics import associate
    from proprioslam.match import match_stable_poses
    from proprioslam.motion_model import estimate_motion
    from proprioslam.robot import invert, relative, transform_points
    from proprioslam.runlog import read_run
    from proprioslam.stable_pose import detect_stable_poses

    cfg = MapConfig()
    run = read_run(log)
    gt = read_ground_truth(log)
    if gt is None:
        raise SystemExit(f"error: {log} has no ground truth")
    motion = estimate_motion(run, cfg.motion_model)
    stable = detect_stable_poses(run, motion, cfg.stable_pose, cfg.contour)
    true = associate(run.t, gt.t, gt.segment_poses[:, run.robot.middle, :]).gt
    project, centre_of = _projector(gt.walls)

    def true_walls(sp) -> Contours:
        pose = true[sp.index]
        c = sp.contours
        walls = [
            transform_points(invert(pose), project(transform_points(pose, w)))
            for w in (c.peaks, c.troughs)
        ]
        return Contours(walls[0], walls[1], c.centre)

    def true_centre(sp) -> Contours | None:
        pose = true[sp.index]
        c = sp.contours
        centre = transform_points(invert(pose), centre_of(transform_points(pose, c.centre)))
        try:
            walls = [
                offset_contour(centre, p, cfg.contour.spacing_m)
                for p in (c.peak_points, c.trough_points)
            ]
        except ContourError:
            return None
        return Contours(walls[0], walls[1], centre)

    paper_centre = replace(cfg.contour, bend_offset_gain=0.0)
    variants = [
        {
            "model": sp.contours,
            "true_walls": true_walls(sp),
            "true_centre": true_centre(sp),
            "raw_inflections": extract_contours(sp.q, run.robot, paper_centre),
        }
        for sp in stable
    ]  # each stable pose's contours once: it is b of one pair and a of the next
    rows = []
    for k, (a, b) in enumerate(zip(stable[:-1], stable[1:], strict=True)):
        truth = relative(true[a.index], true[b.index])
        chord = float(np.hypot(truth[0], truth[1]))
        guess = relative(motion.poses[a.index], motion.poses[b.index])
        row = {"i": int(a.index), "j": int(b.index), "kappa_per_m": float(truth[2] / chord)}
        for name in variants[k]:
            ca, cb = variants[k][name], variants[k + 1][name]
            if ca is None or cb is None:
                row[f"{name}_accepted"] = False
                row[f"{name}_e_s_m"] = row[f"{name}_e_theta_rad"] = float("nan")
                continue
            m = match_stable_poses(
                SimpleNamespace(index=a.index, contours=ca),
                SimpleNamespace(index=b.index, contours=cb),
                guess,
                cfg.match,
            )
            e = relative(truth, m.rel)
            row[f"{name}_accepted"] = bool(m.accepted)
            row[f"{name}_e_s_m"] = float((e[0] * truth[0] + e[1] * truth[1]) / chord)
            row[f"{name}_e_theta_rad"] = float(e[2])
        rows.append(row)
    return rows


def summary(rows: list[dict], name: str) -> dict:
    """Bend figures of one contour variant (``model``, ``raw_inflections``, ...)."""
    k = np.array([r["kappa_per_m"] for r in rows])
    es = np.array([r[f"{name}_e_s_m"] for r in rows])
    et = np.array([r[f"{name}_e_theta_rad"] for r in rows])
    ok = np.array([r[f"{name}_accepted"] for r in rows]) & (np.abs(et) < 0.05)
    bend = ok & (np.abs(k) > BEND_KAPPA)
    if bend.sum() < 3:
        return {"n_bend": int(bend.sum())}
    slide = k[bend] * es[bend]
    gain = float(np.dot(slide, et[bend]) / np.dot(slide, slide))
    return {
        "n_bend": int(bend.sum()),
        "e_s_median_mm": float(np.median(es[bend]) * 1e3),
        "e_theta_signed_median_mrad": float(np.median(et[bend] * np.sign(k[bend])) * 1e3),
        "e_theta_rms_mrad": float(np.sqrt(np.mean(et[bend] ** 2)) * 1e3),
        "corr_e_theta_kappa_e_s": float(np.corrcoef(et[bend], slide)[0, 1]),
        "e_theta_per_kappa_e_s": gain,
        "e_theta_rms_without_slide_mrad": float(
            np.sqrt(np.mean((et[bend] - gain * slide) ** 2)) * 1e3
        ),
    }


def main(argv: list[str] | None = None) -> int:
    from results_file import logs_parser

    ap = logs_parser(__doc__, "also write the rows and the pooled summary here")
    args = ap.parse_args(argv)
    rows = []
    for log in args.logs:
        these = analyse(log)
        rows.extend(these)
        print(f"{log}: {len(these)} consecutive-pose matches", flush=True)
    names = ("model", "raw_inflections", "true_walls", "true_centre")
    pooled = {name: summary(rows, name) for name in names}
    for name, s in pooled.items():
        print(f"{name:15s} " + ", ".join(f"{k} {v:.3g}" for k, v in s.items()))
    if args.json:
        from results_file import write_rows

        write_rows(
            args.json, "bench/match_slide.py", sys.argv[1:], [{"pooled": pooled, "matches": rows}]
        )
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
