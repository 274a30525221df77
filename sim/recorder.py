"""`record(...)`: simulate one run into a run log (MCAP), the contract the estimator reads.

The writer is opened once the tube exists (``simulate``'s ``on_start``), so every metadata
record is complete from the first byte: `robot`, `gait`, `prior` (the tube-width bounds the
robot may know, as in the paper), `tube` (generator parameters, seed, exact wall polylines),
`sim` (physics settings, the sensor model and any per-joint biases it drew, package versions,
the command line). Every control-rate sample goes to
`/joint_states`; ground truth at ``ground_truth_rate_hz`` and always the last sample.

Ctrl-C (SIGINT) asks the simulation to stop at the next sample, and the file is finished
normally (complete, renamed, with its `outcome` record saying "interrupted"); a second Ctrl-C
interrupts at once and the file is still closed. A killed process (SIGKILL) leaves
``NAME.partial`` readable up to its last chunk (about one second of data).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from proprioslam.robot import RobotModel
from proprioslam.runlog import RunWriter
from sim.gait import GaitConfig
from sim.tube import Tube, TubeConfig
from sim.world import Sample, SimConfig, SimResult, sim_metadata, simulate

__all__ = ["RecordProgress", "record"]


@dataclass
class RecordProgress:
    """What a progress display needs, reported a few times per simulated second."""

    sim_time_s: float  # gait time so far
    progress_m: float  # head's distance gained along the tube
    total_m: float  # distance from the head's start to the tube end
    wall_time_s: float  # since the first sample (world building excluded)
    n_samples: int

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else math.nan


@contextlib.contextmanager
def _graceful_sigint() -> Iterator[Callable[[], bool]]:
    """First Ctrl-C: ask the run to stop at the next sample. Second: KeyboardInterrupt."""
    flag = {"stop": False}
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return

    def handler(signum, frame):  # noqa: ARG001 - signal handler signature
        if flag["stop"]:
            raise KeyboardInterrupt
        flag["stop"] = True

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: flag["stop"]
    finally:
        signal.signal(signal.SIGINT, previous)


def record(
    out_path: str | os.PathLike,
    tube_cfg: TubeConfig,
    robot: RobotModel,
    gait_cfg: GaitConfig,
    sim_cfg: SimConfig,
    progress: Callable[[RecordProgress], None] | None = None,
    force: bool = False,
    *,
    ground_truth_rate_hz: float = 20.0,
    command_line: list[str] | None = None,
) -> tuple[Path, SimResult]:
    """Simulate one run and write it to ``out_path``; returns the path and the sim's result.

    Refuses to overwrite an existing file unless ``force``. The file appears under its final
    name only when complete (``NAME.partial`` while recording).
    """
    out = Path(out_path)
    if out.exists() and not force:
        raise FileExistsError(f"{out} exists (use --force to overwrite it)")
    if not out.parent.is_dir():
        raise FileNotFoundError(f"output folder {out.parent} does not exist")
    state: dict = {"writer": None, "tube": None, "total": math.nan, "s0": 0.0, "next": 0.0}
    state["wall_first"] = time.perf_counter()
    report_every = 0.5  # s of simulated time between progress reports
    sim_record = {
        **sim_metadata(sim_cfg, robot.n_segments - 1),
        "command_line": list(sys.argv if command_line is None else command_line),
        "ground_truth_rate_hz": ground_truth_rate_hz,
    }
    gait_record = gait_cfg.to_dict(robot.n_segments)

    def on_start(tube: Tube) -> None:
        writer = RunWriter(
            out,
            robot=robot,
            gait=gait_record,
            prior={"width_min": tube_cfg.width_min, "width_max": tube_cfg.width_max},
            tube=tube.to_metadata(),
            sim=sim_record,
            ground_truth_rate_hz=ground_truth_rate_hz,
            overwrite=force,
        )
        writer.write_walls(tube.walls())
        state["writer"], state["tube"] = writer, tube

    def on_sample(sample: Sample) -> None:
        writer: RunWriter = state["writer"]
        writer.write_sample(
            sample.t, sample.measured, sample.commanded, sample.mask, sample.segment_poses
        )
        if progress is not None and sample.t >= state["next"]:
            tube: Tube = state["tube"]
            s_head = float(tube.progress(sample.segment_poses[:1, :2])[0])
            if state["next"] == 0.0:
                state["s0"] = s_head
                state["total"] = tube.arc_length - s_head
                state["wall_first"] = time.perf_counter()
            state["next"] = sample.t + report_every
            progress(
                RecordProgress(
                    sim_time_s=sample.t,
                    progress_m=s_head - state["s0"],
                    total_m=state["total"],
                    wall_time_s=time.perf_counter() - state["wall_first"],
                    n_samples=writer.n_samples,
                )
            )

    with _graceful_sigint() as stop:
        try:
            result = simulate(tube_cfg, robot, gait_cfg, sim_cfg, on_sample, on_start, stop)
        except KeyboardInterrupt:
            if state["writer"] is not None:
                state["writer"].close({"reason": "interrupted"})
            raise
        except BaseException:
            if state["writer"] is not None:
                state["writer"].abandon()  # keep the .partial: readable with allow_truncated
            raise
    writer = state["writer"]
    if writer is None:
        raise RuntimeError("the simulation produced no samples")
    path = writer.close(result.to_dict())
    return path, result
