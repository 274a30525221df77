"""Completion of full tubes: for recorded runs (logs), did the snake reach the end, and if it
stalled, where and in how sharp a bend.

    .venv/bin/python bench/sim_completion.py /work/runs/complete/seed*.mcap \\
        /work/runs/friction20/runs/*f0.9*/run.mcap   # (sweep runs: wall friction 0.9)

Per log: the outcome record (reason, distance, sim time, wall time), the real-time factor
(sim time / wall time of the recording, on whatever load the machine had), the head's final
arc length and the smallest centreline radius within 1 m of it (the tube regenerated from the
`tube` record's config and seed, checked against its stored walls). Results go to
bench/results/sim_completion.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from proprioslam.atomic import atomic_write_text  # noqa: E402
from proprioslam.evaluation.ground_truth import read_ground_truth  # noqa: E402
from proprioslam.runlog import run_info  # noqa: E402
from sim.tube import TubeConfig, generate_tube  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "sim_completion.json"


def summarise(log: Path) -> dict:
    """One run's completion figures (see the module docstring)."""
    info = run_info(log)
    outcome = info.outcome or {}
    gt = read_ground_truth(log)
    cfg = TubeConfig(**gt.tube["config"])
    tube = generate_tube(cfg)
    stored = np.array(gt.tube["walls"]["left"])
    assert np.abs(stored - tube.left).max() < 1e-5, "tube does not regenerate from its record"
    head_s = float(tube.progress(gt.segment_poses[-1, :1, :2])[0])
    near = np.abs(tube.s - head_s) < 1.0
    kappa = np.abs(np.gradient(tube.heading, tube.s))
    k_near = float(kappa[near].max()) if near.any() else 0.0
    sim_time = float(outcome.get("sim_time_s", np.nan))
    wall = float(outcome.get("wall_time_s", np.nan))
    return {
        "log": str(log),
        "seed": cfg.seed,
        "wall_friction": cfg.wall_friction,
        "reason": outcome.get("reason"),
        "progress_m": outcome.get("progress_m"),
        "head_final_s_m": head_s,
        "tube_arc_length_m": tube.arc_length,
        "min_radius_within_1m_m": (1.0 / k_near) if k_near > 0 else None,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "real_time_factor_wall": sim_time / wall if wall > 0 else None,
        "cycles": outcome.get("cycles"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", type=Path, nargs="+")
    args = ap.parse_args()
    rows = []
    for log in args.logs:
        row = summarise(log)
        rows.append(row)
        r = row["min_radius_within_1m_m"]
        print(
            f"seed {row['seed']} mu {row['wall_friction']}: {row['reason']} "
            f"head at {row['head_final_s_m']:.2f}/{row['tube_arc_length_m']:.2f} m "
            f"(R_min near {r if r is None else round(r, 2)} m), {row['progress_m']:.2f} m in "
            f"{row['sim_time_s']:.0f} s sim, {row['wall_time_s']:.0f} s wall, "
            f"RTF {row['real_time_factor_wall']:.2f}",
            flush=True,
        )
    done = [r["reason"] == "reached_end" for r in rows]
    doc = {
        "runs": rows,
        "n_runs": len(rows),
        "fraction_completed": float(np.mean(done)) if done else None,
        "command": " ".join(["python", *sys.argv]),
        "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT, json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
