"""Estimator quality on recorded runs: every pose-graph edge against the ground truth.

Usage: .venv/bin/python bench/estimator_quality.py LOG.mcap [LOG.mcap ...]
       [--full] [--json OUT.json] [--set section.key=value ...]

For each graph edge (odometry between consecutive nodes, and every contour match, accepted or
not) the true relative pose between its two nodes (ground-truth middle-segment pose at those
samples) is compared with the edge's measurement: the SE(2) error ``e = relative(true, est)``
and its NEES ``e^T C^-1 e`` under the edge's own covariance (~chi-square, 3 dof, mean 3, for
an honest covariance). Accepted matches far outside their covariance are listed with what
they look like (span i->i+1 or i+2, overlap, residual rms, degenerate directions, the bend of
the contours) and what the optimiser did with them (chi2 and robust weight at the solution,
``PoseGraph.residuals()``).

The estimator stages are run as ``pipeline.run`` runs them, without the maps; ``--full`` runs
the whole ``pipeline.run`` instead and adds the map figures (IoU, contact precision, ATE).
``--set`` overrides a config value (e.g. ``--set match.max_rms_m=0.02``) to test a change.
Ground truth is read here, by the bench, never by the estimator.

The error budget (printed last, ``budget`` in the JSON) pools the runs: for the odometry
edges, the accepted matches of span 1 and 2, and the optimised graph's edges between
consecutive nodes, by how much bend the contours span, the signed error components in the
first node's frame (mean, sd), the claimed sigma, and the mean normalised squared error of
each component (``e_c^2 / C_cc``: 1 for an honest marginal). Why: a first-pose map is only as
good as the heading the chain of edges accumulates, and the budget says which edges bring the
bias and which the noise (e.g. odometry heading biased but precise, matches unbiased).

The slip audit (``slipped_steps`` in the JSON, the last line printed) lists the odometry steps
the pipeline marks as slips (`pipeline.slipped_steps`: a match cycle disagreed with them) with
the odometry's true error there. A step off by less than 3 mm and 2.5 mrad was marked wrongly:
it then loses to matches that slid (session 13: 6 of 19 on 40 friction-0.9 logs when the match
covariance went to the gate in the wrong frame, 3 of 16 after).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from proprioslam.atomic import atomic_write_text

CHI2_3_99 = 11.345  # chi-square, 3 dof, 99%: beyond this a match is "wrong"
# an odometry step marked as a slip but off by less than both of these was right (slip audit)
SLIP_OK_XY_M, SLIP_OK_THETA_RAD = 0.003, 0.0025
# contour bend bins of the budget (rad of total turning over the two stable poses' centrelines)
BEND_BINS = ((0.0, 0.1, "straight"), (0.1, 0.3, "gentle"), (0.3, 0.6, "bend"), (0.6, 99.0, "sharp"))


def _nees(e: np.ndarray, cov: np.ndarray) -> float:
    return float(e @ np.linalg.solve(cov, e))


def apply_overrides(cfg, sets: list[str]):
    """``section.key=value`` overrides on a MapConfig (values parsed as Python literals)."""
    for item in sets:
        key, _, value = item.partition("=")
        section, _, field = key.partition(".")
        try:
            val = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            try:
                val = float(value)  # "inf", "nan"
            except ValueError:
                val = value
        sec = getattr(cfg, section)
        if dataclasses.is_dataclass(sec) and type(sec).__dataclass_params__.frozen:
            setattr(cfg, section, dataclasses.replace(sec, **{field: val}))
        else:
            setattr(sec, field, val)
    return cfg


def run_estimator(log: str, cfg, full: bool):
    """The estimator stages of ``pipeline.run`` (or the whole run with ``full``)."""
    from proprioslam import pipeline
    from proprioslam.motion_model import estimate_motion
    from proprioslam.runlog import read_run
    from proprioslam.stable_pose import detect_stable_poses

    if full:
        res = pipeline.run(log, cfg)
        return (
            res.run,
            res.motion,
            res.stable_poses,
            res.matches,
            res.node_samples,
            res.graph,
            res.node_poses_optimised,
            res.evaluation,
        )
    run_ = read_run(log)
    motion = estimate_motion(run_, cfg.motion_model)
    stable = detect_stable_poses(run_, motion, cfg.stable_pose, cfg.contour)
    nodes = pipeline.choose_nodes(run_.t.size, stable)
    odometry = pipeline.NodeOdometry(motion, nodes)
    matches = pipeline.match_candidates(stable, motion, odometry, cfg)
    graph = pipeline.build_graph(motion, odometry, stable, matches, cfg)
    opt = graph.optimise(method=cfg.graph.method)
    node_opt = np.array([opt[k] for k in range(nodes.size)])
    return run_, motion, stable, matches, nodes, graph, node_opt, {}


def analyse(log: str, cfg, full: bool) -> dict:
    """Edge errors and NEES of one run; the figures of one table."""
    from proprioslam.evaluation.ground_truth import read_ground_truth
    from proprioslam.evaluation.metrics import associate
    from proprioslam.match import contour_bend
    from proprioslam.pipeline import slipped_steps as pipeline_slipped_steps
    from proprioslam.robot import relative

    start = time.perf_counter()
    run_, motion, stable, matches, nodes, graph, node_opt, ev = run_estimator(log, cfg, full)
    gt = read_ground_truth(log)
    if gt is None:
        raise SystemExit(f"error: {log} has no ground truth")
    gt_mid = gt.segment_poses[:, run_.robot.middle, :]
    asc = associate(run_.t, gt.t, gt_mid)
    if asc.index.size != run_.t.size:
        raise SystemExit(f"error: {log}: ground truth does not cover every sample")
    true = asc.gt  # (N, 3) true middle-segment pose at every sample
    origin = true[0]
    true_nodes = relative(origin, true[nodes])

    # Odometry edges, and the optimised graph's edges between the same nodes.
    stable_at = {int(sp.index): sp for sp in stable}

    def node_bend(s0: int, s1: int) -> float:
        # nodes that are not stable poses (first and last sample) have no contours
        if s0 not in stable_at or s1 not in stable_at:
            return float("nan")
        a, b = stable_at[s0].contours.centre, stable_at[s1].contours.centre
        return max(contour_bend(a), contour_bend(b))

    odo, opt_edges = [], []
    for k in range(nodes.size - 1):
        s0, s1 = int(nodes[k]), int(nodes[k + 1])
        rel, cov = motion.odometry(s0, s1)
        t_rel = relative(true[s0], true[s1])
        e = relative(t_rel, rel)
        bend = node_bend(s0, s1)
        odo.append(
            {
                "k": k,
                "dist_m": float(np.hypot(*t_rel[:2])),
                "err_xy_m": float(np.hypot(*e[:2])),
                "err_theta_rad": float(e[2]),
                "sigma_xy_m": float(np.sqrt(cov[0, 0] + cov[1, 1])),
                "sigma_theta_rad": float(np.sqrt(cov[2, 2])),
                "nees": _nees(e, cov),
                "err": e.tolist(),
                "sigma": np.sqrt(np.diag(cov)).tolist(),
                "bend_rad": bend,
            }
        )
        e_opt = relative(t_rel, relative(node_opt[k], node_opt[k + 1]))
        opt_edges.append({"k": k, "err": e_opt.tolist(), "bend_rad": bend})

    # Match edges, with what the optimiser did with the accepted ones.
    res_by_keys: dict[tuple[int, int], object] = {}
    for r in graph.residuals():
        if r.kind == "between" and r.keys[1] - r.keys[0] >= 1:
            res_by_keys.setdefault(r.keys, r)  # odometry first; matches below override
    match_res = [r for r in graph.residuals() if r.kind == "between"][nodes.size - 1 :]
    node_of_sample = {int(s): k for k, s in enumerate(nodes)}
    rows = []
    acc_iter = iter(match_res)
    for m in matches:
        pa, pb = stable[m.i], stable[m.j]
        t_rel = relative(true[pa.index], true[pb.index])
        e = relative(t_rel, m.rel)
        g = relative(t_rel, m.guess)
        _, odo_cov = motion.odometry(pa.index, pb.index)
        row = {
            "i": m.i,
            "j": m.j,
            "span": m.j - m.i,
            "accepted": bool(m.accepted),
            "reason": m.reason,
            "err_xy_m": float(np.hypot(*e[:2])),
            "err_theta_rad": float(e[2]),
            "guess_err_xy_m": float(np.hypot(*g[:2])),
            "guess_err_theta_rad": float(g[2]),
            "sigma_xy_m": float(np.sqrt(m.cov[0, 0] + m.cov[1, 1])),
            "sigma_theta_rad": float(np.sqrt(m.cov[2, 2])),
            "nees": _nees(e, m.cov) if np.all(np.isfinite(e)) else float("nan"),
            "err": e.tolist(),
            "sigma": np.sqrt(np.diag(m.cov)).tolist(),
            "guess_nees_odometry": _nees(g, odo_cov),
            "rms_m": float(m.rms_m),
            "overlap_m": float(m.overlap_m),
            "degenerate": int(m.degenerate),
            "innovation_chi2": float(m.innovation_chi2),
            "bend_rad": max(contour_bend(pa.contours.centre), contour_bend(pb.contours.centre)),
        }
        if m.accepted:
            r = next(acc_iter)
            ka, kb = node_of_sample[pa.index], node_of_sample[pb.index]
            assert r.keys == (ka, kb)
            row["opt_chi2"] = float(r.chi2)
            row["opt_weight"] = float(r.weight)
        rows.append(row)

    # Slip audit: the odometry steps a match cycle marked as slips, and their true error.
    slips = []
    for k in sorted(pipeline_slipped_steps(matches, stable, nodes, cfg)):
        o = odo[k]
        slips.append(
            {
                "k": k,
                "odometry_err_xy_m": o["err_xy_m"],
                "odometry_err_theta_rad": o["err_theta_rad"],
                "turn_rad": float(relative(true[nodes[k]], true[nodes[k + 1]])[2]),
                "correct": bool(
                    o["err_xy_m"] < SLIP_OK_XY_M and abs(o["err_theta_rad"]) < SLIP_OK_THETA_RAD
                ),
            }
        )

    # Trajectory figures from the nodes (the last node is the last sample).
    raw_nodes = relative(motion.poses[nodes[0]], motion.poses[nodes])
    opt_nodes = relative(node_opt[0], node_opt)

    def node_err(p: np.ndarray) -> np.ndarray:
        return np.hypot(*(p[:, :2] - true_nodes[:, :2]).T)

    acc = [r for r in rows if r["accepted"]]
    wrong = [r for r in acc if r["nees"] > CHI2_3_99]
    odo_nees = np.array([o["nees"] for o in odo])
    out = {
        "log": log,
        "wall_s": round(time.perf_counter() - start, 1),
        "n_nodes": int(nodes.size),
        "n_matches_accepted": len(acc),
        "n_matches_rejected": len(rows) - len(acc),
        "n_accepted_wrong": len(wrong),
        "match_nees_median": float(np.median([r["nees"] for r in acc])) if acc else None,
        "match_nees_mean": float(np.mean([r["nees"] for r in acc])) if acc else None,
        "match_nees_median_span1": _median([r["nees"] for r in acc if r["span"] == 1]),
        "match_nees_median_span2": _median([r["nees"] for r in acc if r["span"] == 2]),
        "match_err_xy_median_m": _median([r["err_xy_m"] for r in acc]),
        "match_guess_err_xy_median_m": _median([r["guess_err_xy_m"] for r in acc]),
        "match_better_than_guess": int(sum(r["err_xy_m"] < r["guess_err_xy_m"] for r in acc)),
        "odometry_nees_median": float(np.median(odo_nees)),
        "odometry_nees_mean": float(np.mean(odo_nees)),
        "node_err_raw_rmse_m": float(np.sqrt(np.mean(node_err(raw_nodes) ** 2))),
        "node_err_opt_rmse_m": float(np.sqrt(np.mean(node_err(opt_nodes) ** 2))),
        "termination_error_raw_m": float(node_err(raw_nodes)[-1]),
        "termination_error_optimised_m": float(node_err(opt_nodes)[-1]),
        "odometry": odo,
        "matches": rows,
        "optimised_edges": opt_edges,
        "slipped_steps": slips,
    }
    for k in (
        "termination_error_raw_m",
        "termination_error_optimised_m",
        "ate_rmse_raw_m",
        "ate_rmse_optimised_m",
        "free_space_iou_raw",
        "free_space_iou_optimised",
        "contact_precision_raw",
        "contact_precision_optimised",
    ):
        if k in ev:
            out[f"pipeline_{k}"] = float(ev[k])
    return out


def _edge_stats(edges: list[dict]) -> dict:
    """Mean, sd and claimed sigma of the signed error components, and e_c^2/C_cc means."""
    e = np.array([r["err"] for r in edges], dtype=float).reshape(-1, 3)
    out = {
        "n": len(edges),
        "mean": e.mean(axis=0).tolist(),
        "sd": e.std(axis=0, ddof=1).tolist() if len(edges) > 1 else [float("nan")] * 3,
    }
    if edges and "sigma" in edges[0]:
        sig = np.array([r["sigma"] for r in edges], dtype=float)
        out["sigma_rms"] = np.sqrt(np.mean(sig**2, axis=0)).tolist()
        out["normalised_sq_err"] = np.mean((e / sig) ** 2, axis=0).tolist()
    return out


def budget(results: list[dict]) -> dict:
    """The runs' edges pooled by kind and contour bend (`_edge_stats` of each group)."""
    kinds = {
        "odometry": [o for r in results for o in r["odometry"]],
        "match_span1": [
            m for r in results for m in r["matches"] if m["accepted"] and m["span"] == 1
        ],
        "match_span2": [
            m for r in results for m in r["matches"] if m["accepted"] and m["span"] == 2
        ],
        "optimised": [o for r in results for o in r["optimised_edges"]],
    }
    out: dict = {}
    for kind, edges in kinds.items():
        out[kind] = {"all": _edge_stats(edges)}
        for lo, hi, name in BEND_BINS:
            sel = [r for r in edges if lo <= r["bend_rad"] < hi]  # nan bends fall in none
            if sel:
                out[kind][name] = _edge_stats(sel)
    return out


def print_budget(b: dict) -> None:
    print("error budget, pooled (x, y in mm; theta in mrad; first node's frame):")
    print(
        "  kind         bend      n |  mean x    y     th |  sd x    y     th "
        "| sigma x   y     th | e^2/C x    y    th"
    )
    for kind, groups in b.items():
        for name, g in groups.items():
            m = np.array(g["mean"]) * 1e3
            sd = np.array(g["sd"]) * 1e3
            line = (
                f"  {kind:12s} {name:8s} {g['n']:4d} | {m[0]:6.2f} {m[1]:5.2f} {m[2]:6.2f} "
                f"| {sd[0]:5.1f} {sd[1]:5.1f} {sd[2]:5.2f}"
            )
            if "sigma_rms" in g:
                sig = np.array(g["sigma_rms"]) * 1e3
                z = g["normalised_sq_err"]
                line += (
                    f" | {sig[0]:6.1f} {sig[1]:5.1f} {sig[2]:5.2f} "
                    f"| {z[0]:6.2f} {z[1]:5.2f} {z[2]:5.2f}"
                )
            print(line)
    sys.stdout.flush()


def _median(v: list[float]) -> float | None:
    return float(np.median(v)) if v else None


def print_table(r: dict, verbose: bool) -> None:
    print(f"{r['log']}  ({r['n_nodes']} nodes, {r['wall_s']} s)")
    print(
        f"  odometry edges: NEES median {r['odometry_nees_median']:.2f} "
        f"mean {r['odometry_nees_mean']:.2f} (3 = honest)"
    )
    print(
        f"  matches accepted {r['n_matches_accepted']} rejected {r['n_matches_rejected']}; "
        f"NEES median {r['match_nees_median']:.2f} (span 1: {r['match_nees_median_span1']}, "
        f"span 2: {r['match_nees_median_span2']}); wrong (NEES > {CHI2_3_99}) "
        f"{r['n_accepted_wrong']}"
    )
    print(
        f"  match xy error median {r['match_err_xy_median_m']:.4f} m vs its odometry guess "
        f"{r['match_guess_err_xy_median_m']:.4f} m; better than guess "
        f"{r['match_better_than_guess']}/{r['n_matches_accepted']}"
    )
    print(
        f"  node rmse raw {r['node_err_raw_rmse_m']:.3f} opt {r['node_err_opt_rmse_m']:.3f} m; "
        f"termination raw {r['termination_error_raw_m']:.3f} "
        f"opt {r['termination_error_optimised_m']:.3f} m"
    )
    n_ok = sum(x["correct"] for x in r["slipped_steps"])
    print(f"  odometry steps marked as slips {len(r['slipped_steps'])}, of them correct {n_ok}")
    for k, v in r.items():
        if k.startswith("pipeline_"):
            print(f"  {k[9:]:32s} {v:.3f}")
    if verbose:
        hdr = "    i  j acc  err_mm  dth_mrad sig_mm sth_mrad   NEES  gErr_mm rms_mm ovl_m deg bend"
        print(hdr + "  chi2_opt  w   innov")
        for m in r["matches"]:
            if not (m["accepted"] or m["reason"].startswith("odometry")):
                continue
            print(
                f"  {m['i']:3d}{m['j']:3d}  {'y' if m['accepted'] else 'n'} "
                f"{1e3 * m['err_xy_m']:7.1f} {1e3 * m['err_theta_rad']:8.1f} "
                f"{1e3 * m['sigma_xy_m']:6.1f} {1e3 * m['sigma_theta_rad']:8.1f} "
                f"{m['nees']:7.1f} {1e3 * m['guess_err_xy_m']:8.1f} {1e3 * m['rms_m']:6.1f} "
                f"{m['overlap_m']:5.2f} {m['degenerate']:3d} {m['bend_rad']:4.2f}"
                f"  {m.get('opt_chi2', float('nan')):8.1f} {m.get('opt_weight', float('nan')):.2f}"
                f" {m['innovation_chi2']:7.1f}"
            )
    sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--full", action="store_true", help="whole pipeline.run, with map figures")
    ap.add_argument("--set", action="append", default=[], help="section.key=value override")
    ap.add_argument("--verbose", "-v", action="store_true", help="one line per accepted match")
    ap.add_argument("--json", default="bench/results/estimator_quality.json")
    args = ap.parse_args(argv)
    from proprioslam.config import MapConfig

    cfg = apply_overrides(MapConfig(), args.set)
    results = []
    for log in args.logs:
        if not Path(log).is_file():
            print(f"error: log not found: {log}", file=sys.stderr)
            return 2
        r = analyse(log, cfg, args.full)
        print_table(r, args.verbose)
        results.append(r)
    pooled = budget(results)
    print_budget(pooled)
    slips = [x for r in results for x in r["slipped_steps"]]
    n_ok = sum(x["correct"] for x in slips)
    print(
        f"slip audit: {len(slips)} odometry steps marked as slips, {n_ok} of them off by less "
        f"than {SLIP_OK_XY_M * 1e3:.0f} mm and {SLIP_OK_THETA_RAD * 1e3:.1f} mrad (wrongly marked)"
    )
    doc = {
        "machine": f"{platform.node()} {platform.machine()} {os.cpu_count()} cpus (shared)",
        "command": " ".join(["bench/estimator_quality.py"] + (argv or sys.argv[1:])),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "overrides": args.set,
        "budget": pooled,
        "runs": results,
    }
    out = Path(args.json)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
