"""One run of a sweep: simulate a spec into a log, then map it (the real `run_one`).

It lives in `sim` because it runs physics; `proprioslam.sweep` only schedules runs and never
imports `sim` (DESIGN.md layering). It is a module-level function so worker processes can
pickle it.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from proprioslam.config import MapConfig
from proprioslam.pipeline import run as map_run
from proprioslam.pipeline import write_outputs
from proprioslam.robot import RobotModel
from proprioslam.sweep import LOG_FILE, PARAMETERS, RunSpec, write_json
from sim.gait import gait_config
from sim.recorder import record
from sim.tube import TubeConfig
from sim.world import SimConfig


def record_and_map(
    spec: RunSpec, run_dir: Path, config: MapConfig | None = None, gait: str | None = None
) -> dict[str, Any]:
    """The real run: simulate the spec into `run.mcap` (`LOG_FILE`), then map it into `map/`.

    ``gait``: a name of `sim.gait.GAITS` (None: the default gait).

    A complete `run.mcap` (the recorder renames it into place on close) is reused, so a sweep
    interrupted while mapping does not simulate again, and `sweep --remap` maps recorded runs
    with another estimator config without simulating.
    """
    section, field_name = PARAMETERS[spec.parameter]
    tube_kw: dict[str, Any] = {"seed": spec.seed, "length": spec.length}
    robot_kw: dict[str, Any] = {}
    (tube_kw if section == "tube" else robot_kw)[field_name] = spec.value
    log = run_dir / LOG_FILE
    sim_info: dict[str, Any] = {}
    if not log.is_file():
        gait_cfg = gait_config(gait)
        _, result = record(
            log,
            TubeConfig(**tube_kw),
            RobotModel(**robot_kw),
            gait_cfg,
            SimConfig(seed=spec.seed),
            force=True,  # a leftover NAME.partial from an interrupted sweep is replaced
            command_line=["proprioslam", "sweep", f"({spec.name})"],
        )
        sim_info = {
            k if k.startswith("sim_") else f"sim_{k}": v
            for k, v in result.to_dict().items()
            if not isinstance(v, list)
        }
        sim_info["sim_gait"] = "paper" if gait_cfg.stride_matching is None else "stride-matched"
        if result.cycle_sigma2:  # what the stride-matching controller settled on
            sim_info["sim_sigma2_median"] = float(np.median(result.cycle_sigma2))
        write_json(run_dir / "sim.json", sim_info)
    elif (run_dir / "sim.json").is_file():
        sim_info = json.loads((run_dir / "sim.json").read_text())
    result = map_run(log, config)
    write_outputs(result, run_dir / "map", force=True)
    report = json.loads((run_dir / "map" / "report.json").read_text())
    return {**report, **sim_info}
