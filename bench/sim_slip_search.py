"""Search for simulated runs with slip where the contour matches improve the termination error.

    .venv/bin/python bench/sim_slip_search.py --friction 0.3 --seeds 0 1 2 3 4 --length 4

Records short curved tubes (sim.recorder) and maps them (proprioslam.pipeline.run); prints and
saves, per seed, termination_error_raw_m and termination_error_optimised_m with the match
counts. The test tests/test_pipeline_slip.py uses one configuration found here.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from proprioslam.atomic import atomic_write_text  # noqa: E402
from proprioslam.pipeline import run as map_run  # noqa: E402
from proprioslam.robot import RobotModel  # noqa: E402
from sim.gait import GaitConfig  # noqa: E402
from sim.recorder import record  # noqa: E402
from sim.tube import TubeConfig  # noqa: E402
from sim.world import SimConfig  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "sim_slip_search.json"


def slip_tube(seed: int, friction: float, length: float, turn_max_deg: float) -> TubeConfig:
    """A short curved tube: the snake starts in a 6.5 m canal, then ``length`` m of bends."""
    return TubeConfig(
        seed=seed,
        length=length,
        entrance_canal_length=6.5,
        turn_max_deg=turn_max_deg,
        bend_length=2.0,
        straight_max=0.5,
        wall_friction=friction,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--friction", type=float, default=0.3)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--length", type=float, default=4.0)
    ap.add_argument("--turn-max-deg", type=float, default=90.0)
    ap.add_argument("--max-time", type=float, default=150.0)
    args = ap.parse_args()
    doc = json.loads(OUT.read_text()) if OUT.exists() else {}
    for seed in args.seeds:
        cfg = slip_tube(seed, args.friction, args.length, args.turn_max_deg)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.process_time()
            _, sim = record(
                Path(tmp) / "run.mcap",
                cfg,
                RobotModel(),
                GaitConfig(),
                SimConfig(max_time=args.max_time),
            )
            t1 = time.process_time()
            rep = map_run(Path(tmp) / "run.mcap").report()
            t2 = time.process_time()
        key = f"f{args.friction}_L{args.length}_turn{args.turn_max_deg}_seed{seed}"
        doc[key] = {
            "tube": cfg.to_dict(),
            "sim_reason": sim.reason,
            "sim_time_s": sim.sim_time_s,
            "progress_m": sim.progress_m,
            "termination_error_raw_m": rep.get("termination_error_raw_m"),
            "termination_error_optimised_m": rep.get("termination_error_optimised_m"),
            "ate_rmse_raw_m": rep.get("ate_rmse_raw_m"),
            "ate_rmse_optimised_m": rep.get("ate_rmse_optimised_m"),
            "n_stable_poses": rep.get("n_stable_poses"),
            "n_matches": rep.get("n_matches"),
            "n_matches_rejected": rep.get("n_matches_rejected"),
            "cpu_record_s": t1 - t0,
            "cpu_map_s": t2 - t1,
        }
        r = doc[key]
        print(
            key,
            r["sim_reason"],
            f"raw {r['termination_error_raw_m']:.4f} opt {r['termination_error_optimised_m']:.4f}",
            f"matches {r['n_matches']} rejected {r['n_matches_rejected']}",
            f"cpu {r['cpu_record_s']:.0f}+{r['cpu_map_s']:.0f} s",
            flush=True,
        )
        OUT.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(OUT, json.dumps(doc, indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
