"""The `proprioslam` command: a thin layer over library functions (the composition root).

Only this module may import `sim`, and only lazily inside `record` and `sweep`, so that
`proprioslam map` runs where pybullet is absent.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import NoReturn

import typer

from proprioslam import __version__

app = typer.Typer(
    name="proprioslam",
    help="Proprioceptive mapping of confined tubes from a snake robot's joint angles.",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"proprioslam {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Show the version and exit."
    ),
) -> None:
    """Record snake runs in simulation, reconstruct maps offline, compare estimators."""


def console_main() -> NoReturn:
    """The installed `proprioslam` command: the app, then an exit without interpreter teardown.

    Every output is complete when a command returns (written to a temporary name, then
    renamed), but a finished `map` still holds numba's and LLVM's state and the run's arrays,
    and freeing them object by object cost 0.27-0.32 s of every map (bench/map_teardown.py,
    outputs identical). So after flushing the streams and logging the process ends at once,
    with the command's exit code. In-process callers (tests, notebooks) use `app` itself.
    """
    try:
        app()
        code = 0
    except SystemExit as exc:
        code = exc.code
        if code is None:
            code = 0
        elif not isinstance(code, int):
            print(code, file=sys.stderr)
            code = 1
    logging = sys.modules.get("logging")
    if logging is not None:
        logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def fail(message: str, code: int = 1) -> NoReturn:
    """Report a user mistake as one line on stderr and exit non-zero (no traceback)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


@app.command("map")
def map_command(
    log: Path = typer.Argument(..., help="Run log (.mcap) to reconstruct."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (must not exist)."),
    config: Path | None = typer.Option(None, "--config", "-c", help="JSON or TOML config."),
    force: bool = typer.Option(False, "--force", help="Replace an existing output folder."),
    allow_truncated: bool = typer.Option(
        False, "--allow-truncated", help="Map what a truncated log holds instead of refusing."
    ),
    evaluate: bool = typer.Option(
        True, "--evaluate/--no-evaluate", help="Score against ground truth when the log has it."
    ),
) -> None:
    """Reconstruct the map of one run: motion model, contour matches, pose graph, map."""
    if out.exists() and not force:
        fail(f"output folder exists: {out} (use --force to replace it)")
    from proprioslam.parallel import Background

    # The log (and its ground truth) is read by a worker process while this one imports the
    # estimator (numba, GTSAM, shapely: most of a second); the reading needs none of it.
    reader = Background(read_inputs, log, allow_truncated, evaluate)
    from rich.console import Console

    from proprioslam.config import ConfigError, load_config
    from proprioslam.pipeline import run, write_outputs
    from proprioslam.runlog import LogError

    console = Console(stderr=True)
    try:
        try:
            cfg = load_config(config)
        except BaseException:
            reader.cancel()
            raise
        with console.status("reading log") as status:
            run_, ground_truth, read_s = reader.result()
            result = run(
                run_,
                cfg,
                allow_truncated=allow_truncated,
                evaluate=evaluate,
                progress=lambda stage: status.update(stage.replace("_", " ")),
                ground_truth=ground_truth,
                background_evaluation=True,
            )
            result.timing_s["read_log"] = read_s
            status.update("writing outputs")
            write_outputs(result, out, force=force)
    except (LogError, ConfigError, FileExistsError) as exc:
        fail(str(exc))
    report = json.loads((out / "report.json").read_text())
    typer.echo(summary_line(report))
    typer.echo(f"wrote {out}/")


def read_inputs(log: Path, allow_truncated: bool, evaluate: bool) -> tuple:
    """The run log as the estimator sees it, its ground truth (None when it has none or the
    map is not evaluated) and the seconds the run's part took: `map`'s reading, done in a
    worker process."""
    import time

    from proprioslam.runlog import read_run

    start = time.perf_counter()
    run_ = read_run(log, allow_truncated=allow_truncated)
    read_s = time.perf_counter() - start
    ground_truth = None
    if evaluate:
        from proprioslam.evaluation.ground_truth import read_ground_truth

        ground_truth = read_ground_truth(log)
    return run_, ground_truth, read_s


def summary_line(report: dict) -> str:
    """One line of the figures a researcher looks at first."""
    parts = [
        f"{report['n_samples']} samples over {report['duration_s']:.1f} s",
        f"{report['n_stable_poses']} stable poses",
        f"{report['n_matches']} matches ({report['n_matches_rejected']} rejected)",
        f"path {report['path_length_raw_m']:.2f} m",
    ]
    if "termination_error_raw_m" in report:
        parts.append(
            "termination error raw {:.3f} m -> optimised {:.3f} m".format(
                report["termination_error_raw_m"], report["termination_error_optimised_m"]
            )
        )
    if "ate_rmse_raw_m" in report:
        parts.append(
            f"ATE {report['ate_rmse_raw_m']:.3f} -> {report['ate_rmse_optimised_m']:.3f} m"
        )
    return "; ".join(parts)


@app.command("compare")
def compare_command(
    dirs: list[Path] = typer.Argument(..., help="Map output folders (from `proprioslam map`)."),
    out: Path = typer.Option(
        Path("compare.png"), "--out", "-o", help="PNG of trajectories and maps, one column a run."
    ),
    ground_truth: bool = typer.Option(
        True, "--ground-truth/--no-ground-truth", help="Draw ground truth when the log has it."
    ),
) -> None:
    """Compare runs: report figures side by side, trajectories and free-space maps in a PNG."""
    from rich.console import Console

    from proprioslam.compare import CompareError, comparison_table, load_runs, plot_comparison

    def read_ground_truth(log: Path) -> object:
        from proprioslam.evaluation.ground_truth import read_ground_truth

        return read_ground_truth(log)

    try:
        runs = load_runs(dirs, ground_truth_reader=read_ground_truth if ground_truth else None)
        Console().print(comparison_table(runs))
        plot_comparison(runs, out)
    except CompareError as exc:
        fail(str(exc))
    for run in runs:
        for note in run.notes:
            typer.echo(f"note: {run.name}: {note}", err=True)
    typer.echo(f"wrote {out}")


@app.command("sweep")
def sweep_command(
    param: str = typer.Option(
        ..., "--param", help="Swept parameter: wall-friction, segment-length or segment-width."
    ),
    values: str = typer.Option(..., "--values", help="Comma-separated values, e.g. 0.1,0.3,0.6."),
    tubes: int = typer.Option(10, "--tubes", help="Random tubes (seeds first-seed, +1, ...)."),
    first_seed: int = typer.Option(0, "--first-seed", help="Seed of the first tube."),
    length: float = typer.Option(20.0, "--length", help="Tube length after the canal (m)."),
    jobs: int = typer.Option(1, "--jobs", "-j", help="Worker processes (one run each)."),
    out: Path = typer.Option(..., "--out", "-o", help="Sweep folder; an existing one resumes."),
    config: Path | None = typer.Option(
        None, "--config", "-c", help="JSON or TOML estimator config for the mapping."
    ),
    remap: bool = typer.Option(
        False, "--remap", help="Map finished runs again from their logs (no new simulation)."
    ),
) -> None:
    """Run the paper's Fig. 10 experiment: record and map every (value, tube), resumably."""
    from functools import partial

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
    from rich.table import Table

    from proprioslam.config import ConfigError, load_config
    from proprioslam.sweep import SweepError, make_grid, parse_values, run_sweep, summarise
    from sim.experiment import record_and_map  # lazily: only `record` and `sweep` run physics

    try:
        cfg = load_config(config)
    except ConfigError as exc:
        fail(str(exc))
    try:
        if jobs < 1:
            raise SweepError(f"--jobs must be at least 1, got {jobs}")
        if tubes < 1:
            raise SweepError(f"--tubes must be at least 1, got {tubes}")
        seeds = range(first_seed, first_seed + tubes)
        specs = make_grid(param, parse_values(values), seeds, length)
    except SweepError as exc:
        fail(str(exc))
    console = Console(stderr=True)
    columns = ("{task.description}", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task(f"sweep {param}", total=len(specs))

        def advance(done: int, total: int, row: dict, skipped: bool) -> None:
            bar.update(task, completed=done)
            if row.get("status") != "ok":
                bar.console.print(f"run {row['value']:g} seed {row['seed']}: {row['status']}")

        run_one = partial(record_and_map, config=cfg)
        rows = run_sweep(specs, out, jobs=jobs, run_one=run_one, progress=advance, remap=remap)
    table = Table(title=f"termination error (m) by {param}")
    for col in ("value", "runs", "failed", "raw median [q1, q3]", "optimised median [q1, q3]"):
        table.add_column(col, justify="right")
    for s in summarise(rows):
        cells = []
        for which in ("raw", "optimised"):
            if f"median_{which}_m" in s:
                cells.append(
                    f"{s[f'median_{which}_m']:.3f} [{s[f'q1_{which}_m']:.3f}, "
                    f"{s[f'q3_{which}_m']:.3f}]"
                )
            else:
                cells.append("-")
        table.add_row(f"{s['value']:g}", str(s["n_runs"]), str(s["n_failed"]), *cells)
    Console().print(table)
    typer.echo(f"wrote {out}/results.csv")


@app.command("record")
def record_command(
    out: Path = typer.Option(..., "--out", "-o", help="Run log to write (.mcap)."),
    seed: int | None = typer.Option(None, "--seed", help="Tube seed (the random tube generator)."),
    length: float | None = typer.Option(
        None, "--length", help="Random tube length after the canal (m)."
    ),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing log."),
    canal_length: float | None = typer.Option(None, "--canal-length", help="Entrance canal (m)."),
    turn_max_deg: float | None = typer.Option(
        None, "--turn-max-deg", help="Largest turn of one bend."
    ),
    bend_length: float | None = typer.Option(None, "--bend-length", help="Length of a bend (m)."),
    min_radius: float | None = typer.Option(
        None, "--min-radius", help="Smallest centreline radius (m)."
    ),
    straight_max: float | None = typer.Option(None, "--straight-max", help="Longest straight (m)."),
    width_min: float | None = typer.Option(None, "--width-min", help="Tube width lower bound (m)."),
    width_max: float | None = typer.Option(None, "--width-max", help="Tube width upper bound (m)."),
    roughness: float | None = typer.Option(None, "--roughness", help="Wall bump amplitude (m)."),
    roughness_wavelength: float | None = typer.Option(
        None, "--roughness-wavelength", help="Wall bump wavelength (m)."
    ),
    wall_style: str | None = typer.Option(
        None, "--wall-style", help="Walls: smooth (bumps) or blocky (straight pieces, corners)."
    ),
    block_length: float | None = typer.Option(
        None, "--block-length", help="Blocky walls: length of a straight piece (m)."
    ),
    wall_friction: float | None = typer.Option(
        None, "--wall-friction", help="Wall friction coefficient."
    ),
    floor_friction: float | None = typer.Option(None, "--floor-friction", help="Floor friction."),
    segments: int | None = typer.Option(None, "--segments", help="Number of snake segments n."),
    segment_length: float | None = typer.Option(
        None, "--segment-length", help="Segment length L (m)."
    ),
    segment_width: float | None = typer.Option(
        None, "--segment-width", help="Segment width W (m)."
    ),
    segment_height: float | None = typer.Option(
        None, "--segment-height", help="Segment height H (m)."
    ),
    max_torque: float | None = typer.Option(None, "--max-torque", help="Servo torque limit (N m)."),
    joint_amp_deg: float | None = typer.Option(
        None, "--joint-amp-deg", help="Gait jointAmp (deg)."
    ),
    mask_speed: float | None = typer.Option(None, "--mask-speed", help="Mask speed (joints/s)."),
    dt: float | None = typer.Option(None, "--dt", help="Physics time step (s)."),
    solver_iterations: int | None = typer.Option(
        None, "--solver-iterations", help="Bullet solver."
    ),
    control_rate: float | None = typer.Option(None, "--control-rate", help="Sample rate (Hz)."),
    max_time: float | None = typer.Option(None, "--max-time", help="Gait time limit (s)."),
    joint_noise_deg: float | None = typer.Option(
        None, "--joint-noise-deg", help="Sensor model: Gaussian noise on measured angles (deg)."
    ),
    joint_bias_deg: float | None = typer.Option(
        None, "--joint-bias-deg", help="Sensor bias (deg)."
    ),
    joint_bias_std_deg: float | None = typer.Option(
        None, "--joint-bias-std-deg", help="Sensor: per-joint random bias, std (deg)."
    ),
    joint_quantisation_deg: float | None = typer.Option(
        None, "--joint-quantisation-deg", help="Encoder step (deg); 0 = exact."
    ),
    noise_seed: int | None = typer.Option(None, "--noise-seed", help="Seed of the sensor noise."),
    ground_truth_rate: float | None = typer.Option(
        None, "--ground-truth-rate", help="Ground-truth segment poses per second."
    ),
) -> None:
    """Simulate one run in a random tube and write its log (MCAP, opens in Foxglove)."""
    import math
    import sys

    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from proprioslam.robot import RobotModel

    if out.exists() and not force:
        fail(f"{out} exists (use --force to overwrite it)")
    if not out.parent.is_dir():
        fail(f"output folder {out.parent} does not exist")
    try:
        from sim.gait import GaitConfig
        from sim.recorder import record
        from sim.tube import TubeConfig
        from sim.world import SimConfig, import_pybullet

        import_pybullet()  # its build banner must not reach our stdout

        def given(**kw: object) -> dict:
            """Only the options the user set: every default lives in its config dataclass."""
            return {k: v for k, v in kw.items() if v is not None}

        tube_cfg = TubeConfig(
            **given(
                seed=seed,
                length=length,
                entrance_canal_length=canal_length,
                turn_max_deg=turn_max_deg,
                bend_length=bend_length,
                min_radius=min_radius,
                straight_max=straight_max,
                width_min=width_min,
                width_max=width_max,
                roughness_amplitude=roughness,
                roughness_wavelength=roughness_wavelength,
                wall_style=wall_style,
                block_length=block_length,
                wall_friction=wall_friction,
                floor_friction=floor_friction,
            )
        )
        robot = RobotModel(
            **given(
                n_segments=segments,
                segment_length=segment_length,
                segment_width=segment_width,
                segment_height=segment_height,
                max_torque=max_torque,
            )
        )
        gait_cfg = GaitConfig(**given(joint_amp_deg=joint_amp_deg, mask_speed=mask_speed))
        sim_cfg = SimConfig(
            **given(
                dt=dt,
                solver_iterations=solver_iterations,
                control_rate_hz=control_rate,
                max_time=max_time,
                joint_noise_std_deg=joint_noise_deg,
                joint_bias_deg=joint_bias_deg,
                joint_bias_std_deg=joint_bias_std_deg,
                joint_quantisation_deg=joint_quantisation_deg,
                seed=noise_seed,
            )
        )
    except ImportError as exc:
        fail(f"the simulator needs pybullet ({exc})")
    except ValueError as exc:
        fail(str(exc))
    console = Console(stderr=True)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:.1f}/{task.total:.1f} m"),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task("building world", total=1.0, status="")

        def show(p) -> None:
            rtf = p.real_time_factor
            bar.update(
                task,
                description="recording",
                completed=min(max(p.progress_m, 0.0), p.total_m),
                total=p.total_m,
                status=f"t={p.sim_time_s:.0f} s  {rtf:.1f}x real time"
                if math.isfinite(rtf)
                else "",
            )

        try:
            path, result = record(
                out,
                tube_cfg,
                robot,
                gait_cfg,
                sim_cfg,
                progress=show,
                force=force,
                command_line=["proprioslam", *sys.argv[1:]],
                **given(ground_truth_rate_hz=ground_truth_rate),
            )
        except (FileExistsError, FileNotFoundError, ValueError) as exc:
            fail(str(exc))
        except KeyboardInterrupt:
            fail(f"interrupted; the log was closed: {out}", code=130)
    size = path.stat().st_size / 1e6
    typer.echo(
        f"{path}: {result.reason}, {result.progress_m:.2f} m along the tube in "
        f"{result.sim_time_s:.1f} s sim time ({result.n_samples} samples, {result.cycles} cycles), "
        f"{result.wall_time_s:.0f} s wall clock, {size:.1f} MB"
    )


@app.command("info")
def info_command(
    log: Path = typer.Argument(..., help="Run log (.mcap) to describe."),
    allow_truncated: bool = typer.Option(
        False, "--allow-truncated", help="Describe what a truncated log holds instead of failing."
    ),
) -> None:
    """Describe a run log: duration, samples, rates, robot/gait/prior, ground truth, problems."""
    import math

    from proprioslam.runlog import LogError, run_info

    try:
        info = run_info(log, allow_truncated=allow_truncated)
    except LogError as exc:
        fail(str(exc))
    run = info.run
    r = run.robot
    state = "truncated" if run.truncated else "complete"
    lines = [
        f"{log}: {info.size_bytes / 1e6:.2f} MB, {state}",
        f"duration {run.duration_s:.2f} s, {run.n_samples} joint-state samples at "
        f"{info.rate_hz:.1f} Hz",
        f"robot: {r.n_segments} segments of {r.segment_length:g} x {r.segment_width:g} x "
        f"{r.segment_height:g} m, joint limit {math.degrees(r.joint_limit_rad):.0f} deg, "
        f"max torque {r.max_torque:g} N m",
        "gait: "
        + ", ".join(
            f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in run.gait.items()
        ),
        f"prior: tube width {run.prior['width_min']:g} to {run.prior['width_max']:g} m",
    ]
    for topic, (schema, count, rate) in info.topics.items():
        rate_text = f" at {rate:.1f} Hz" if math.isfinite(rate) else ""
        lines.append(f"topic {topic}: {schema}, {count} messages{rate_text}")
    lines.append(f"ground truth: {'present' if info.has_ground_truth else 'none'}")
    if info.outcome:
        o = info.outcome
        lines.append(
            f"outcome: {o.get('reason', '?')}, {o.get('progress_m', math.nan):.2f} m along the "
            f"tube, {o.get('cycles', '?')} cycles"
        )
    lines.append("problems: " + ("; ".join(run.warnings) if run.warnings else "none"))
    typer.echo("\n".join(lines))
    for warning in run.warnings:
        typer.echo(f"warning: {warning}", err=True)
