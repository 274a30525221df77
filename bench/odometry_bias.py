"""Is the odometry's heading bias the anchors' real turn? (issue 8; ground truth read here)

Usage: .venv/bin/python bench/odometry_bias.py LOG.mcap [LOG.mcap ...] [--json OUT.json]

Why: at wall friction 0.9 the raw odometry's heading error summed over a run is negative on
37 of 40 runs (-0.5 mrad per graph edge), a bias the matches only partly take out. The
self-posture motion model holds its reference points still in the world; if they really turn,
the odometry misses exactly that turn. For every edge between consecutive graph nodes this
bench compares the odometry's heading error with the true rotation of the reference points the
pose fit used (`MotionEstimate.established`, a 2-D Kabsch fit of their true positions between
consecutive ground-truth samples, summed over the edge). ``unexplained`` is the odometry's
error plus that turn: what the estimator itself adds (handovers, joins, the fit).
"""

from __future__ import annotations

import sys

import numpy as np


def analyse(log: str) -> dict:
    """Per-edge odometry heading error, the reference points' true turn, and their means."""
    from proprioslam.config import MapConfig
    from proprioslam.evaluation.ground_truth import read_ground_truth
    from proprioslam.evaluation.metrics import umeyama_se2
    from proprioslam.motion_model import estimate_motion
    from proprioslam.pipeline import choose_nodes
    from proprioslam.robot import relative, wrap_angle
    from proprioslam.runlog import read_run
    from proprioslam.stable_pose import detect_stable_poses

    cfg = MapConfig()
    run = read_run(log)
    gt = read_ground_truth(log)
    if gt is None:
        raise SystemExit(f"error: {log} has no ground truth")
    robot = run.robot
    motion = estimate_motion(run, cfg.motion_model)
    nodes = choose_nodes(run.t.size, detect_stable_poses(run, motion, cfg.stable_pose, cfg.contour))
    seg = gt.segment_poses  # (M, n, 3); a joint is the back edge of segment j
    half = 0.5 * robot.segment_length
    joints = np.stack(
        (
            seg[:, :-1, 0] - half * np.cos(seg[:, :-1, 2]),
            seg[:, :-1, 1] - half * np.sin(seg[:, :-1, 2]),
        ),
        axis=-1,
    )
    at = np.clip(np.searchsorted(gt.t, run.t), 0, gt.t.size - 1)
    samples = np.flatnonzero(np.abs(gt.t[at] - run.t) < 1e-6)  # run samples with ground truth
    used = np.asarray(motion.established, dtype=bool)
    turn = np.zeros(samples.size)
    for q in range(1, samples.size):
        a, b = samples[q - 1], samples[q]
        both = used[a] & used[b]
        if both.sum() >= 2:
            turn[q] = umeyama_se2(joints[at[a], both], joints[at[b], both])[2]
    true_robot = seg[at, robot.middle, :]
    edges = []
    for k in range(1, nodes.size - 2):  # the first and last edges are partial cycles
        s0, s1 = int(nodes[k]), int(nodes[k + 1])
        truth = relative(true_robot[s0], true_robot[s1])
        odo = relative(motion.poses[s0], motion.poses[s1])
        err = float(wrap_angle(odo[2] - truth[2]))
        anchors = float(turn[(samples > s0) & (samples <= s1)].sum())
        edges.append(
            {
                "k": k,
                "length_m": float(np.hypot(truth[0], truth[1])),
                "odometry_heading_error_rad": err,
                "reference_points_turn_rad": anchors,
                "unexplained_rad": err + anchors,
            }
        )
    e = np.array([x["odometry_heading_error_rad"] for x in edges])
    r = np.array([x["reference_points_turn_rad"] for x in edges])
    metres = sum(x["length_m"] for x in edges)
    return {
        "log": log,
        "n_edges": len(edges),
        "odometry_heading_error_mean_mrad": float(e.mean() * 1e3),
        "odometry_heading_error_mrad_per_m": float(e.sum() / metres * 1e3),
        "reference_points_turn_mean_mrad": float(r.mean() * 1e3),
        "correlation": float(np.corrcoef(e, r)[0, 1]) if len(e) > 2 else float("nan"),
        "unexplained_mean_mrad": float((e + r).mean() * 1e3),
        "unexplained_rms_mrad": float(np.sqrt(np.mean((e + r) ** 2)) * 1e3),
        "edges": edges,
    }


def main(argv: list[str] | None = None) -> int:
    from results_file import logs_parser

    ap = logs_parser(__doc__)
    args = ap.parse_args(argv)
    rows = []
    for log in args.logs:
        row = analyse(log)
        rows.append(row)
        print(
            f"{log}: {row['n_edges']} edges; odometry heading error "
            f"{row['odometry_heading_error_mean_mrad']:+.2f} mrad/edge "
            f"({row['odometry_heading_error_mrad_per_m']:+.2f} mrad/m); reference points' true "
            f"turn {row['reference_points_turn_mean_mrad']:+.2f} mrad/edge, correlation "
            f"{row['correlation']:+.2f}; unexplained {row['unexplained_mean_mrad']:+.2f} "
            f"(rms {row['unexplained_rms_mrad']:.2f}) mrad/edge",
            flush=True,
        )
    if args.json:
        from results_file import write_rows

        write_rows(args.json, "bench/odometry_bias.py", argv or sys.argv[1:], rows)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
