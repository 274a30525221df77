"""The `proprioslam` command: a thin layer over library functions (the composition root).

Only this module may import `sim`, and only lazily inside `record` and `sweep`, so that
`proprioslam map` runs where pybullet is absent. The arguments are parsed by argparse (the
standard library): typer built a pydantic adapter for every parameter of every command on each
call, ~0.15 s before a command body ran (issue 7). The module top imports only the standard
library and the version; each command imports what it needs inside its body.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import NoReturn

from proprioslam import __version__

DESCRIPTION = "Proprioceptive mapping of confined tubes from a snake robot's joint angles."
_METAVAR = {Path: "PATH", int: "INTEGER", float: "FLOAT", str: "TEXT"}


class _UsageError(Exception):
    """A command-line mistake, raised instead of printed so that `_parse` can choose which of
    two to report; `main` prints it as one line and returns 2."""

    def __init__(self, parser: argparse.ArgumentParser, message: str) -> None:
        super().__init__(f"{parser.prog}: error: {message} (see '{parser.prog} --help')")


class _Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr and exit 2: a command's full usage
    (`record` has 34 options) would bury the message."""

    def error(self, message: str) -> NoReturn:
        raise _UsageError(self, message)


def _formatter(prog: str) -> argparse.HelpFormatter:
    return argparse.HelpFormatter(prog, max_help_position=34)


def _option(parser: argparse.ArgumentParser, *flags: str, kind: type, **kw: object) -> None:
    """An option taking one value of `kind` (Path, int, float, str), named as click named it."""
    parser.add_argument(*flags, type=kind, metavar=_METAVAR[kind], **kw)


def _command(
    commands: argparse._SubParsersAction, name: str, function: Callable[..., None], **kw: object
) -> argparse.ArgumentParser:
    """A sub-command whose help is the first line of `function`'s docstring."""
    summary = (function.__doc__ or "").strip().splitlines()[0]
    parser = commands.add_parser(
        name, help=summary, description=summary, formatter_class=_formatter, **kw
    )
    parser.set_defaults(_function=function, _parser=parser)
    return parser


def build_parser() -> argparse.ArgumentParser:
    """The whole command line: one parser, a sub-parser per command (map, compare, sweep,
    record, info); each sub-parser's `_function` default is the command to call with the
    parsed options as keyword arguments."""
    parser = _Parser(
        prog="proprioslam", description=DESCRIPTION, formatter_class=_formatter, allow_abbrev=False
    )
    parser.add_argument(
        "--version",
        action="version",
        version=f"proprioslam {__version__}",
        help="Show the version and exit.",
    )
    commands = parser.add_subparsers(title="commands", metavar="COMMAND", required=True)

    p = _command(commands, "map", map_command, allow_abbrev=False)
    p.add_argument("log", type=Path, metavar="LOG", help="Run log (.mcap) to reconstruct.")
    _option(p, "--out", "-o", kind=Path, required=True, help="Output folder (must not exist).")
    _option(p, "--config", "-c", kind=Path, default=None, help="JSON or TOML config.")
    p.add_argument("--force", action="store_true", help="Replace an existing output folder.")
    p.add_argument(
        "--allow-truncated",
        action="store_true",
        help="Map what a truncated log holds instead of refusing.",
    )
    p.add_argument(
        "--evaluate",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="Score against ground truth when the log has it.",
    )

    p = _command(commands, "compare", compare_command, allow_abbrev=False)
    p.add_argument(
        "dirs",
        type=Path,
        nargs="+",
        metavar="DIR",
        help="Map output folders (from `proprioslam map`).",
    )
    _option(
        p,
        "--out",
        "-o",
        kind=Path,
        default=Path("compare.png"),
        help="PNG of trajectories and maps, one column a run. (default: %(default)s)",
    )
    p.add_argument(
        "--ground-truth",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="Draw ground truth when the log has it.",
    )

    p = _command(commands, "sweep", sweep_command, allow_abbrev=False)
    _option(
        p,
        "--param",
        kind=str,
        required=True,
        help="Swept parameter: wall-friction, segment-length or segment-width.",
    )
    _option(
        p, "--values", kind=str, required=True, help="Comma-separated values, e.g. 0.1,0.3,0.6."
    )
    _option(
        p,
        "--tubes",
        kind=int,
        default=10,
        help="Random tubes (seeds first-seed, +1, ...). (default: %(default)s)",
    )
    _option(
        p,
        "--first-seed",
        kind=int,
        default=0,
        help="Seed of the first tube. (default: %(default)s)",
    )
    _option(
        p,
        "--length",
        kind=float,
        default=20.0,
        help="Tube length after the canal (m). (default: %(default)s)",
    )
    _option(
        p,
        "--jobs",
        "-j",
        kind=int,
        default=1,
        help="Worker processes (one run each). (default: %(default)s)",
    )
    _option(
        p, "--out", "-o", kind=Path, required=True, help="Sweep folder; an existing one resumes."
    )
    _option(
        p,
        "--config",
        "-c",
        kind=Path,
        default=None,
        help="JSON or TOML estimator config for the mapping.",
    )
    p.add_argument(
        "--remap",
        action="store_true",
        help="Map finished runs again from their logs (no new simulation).",
    )
    _option(
        p,
        "--gait",
        kind=str,
        default="stride-matched",
        help="stride-matched or paper (the paper's fixed mask). (default: %(default)s)",
    )

    p = _command(
        commands,
        "record",
        record_command,
        allow_abbrev=False,
        usage="%(prog)s --out PATH [options]",
    )
    _option(p, "--out", "-o", kind=Path, required=True, help="Run log to write (.mcap).")
    _option(p, "--seed", kind=int, help="Tube seed (the random tube generator).")
    _option(p, "--length", kind=float, help="Random tube length after the canal (m).")
    p.add_argument("--force", action="store_true", help="Overwrite an existing log.")
    for flag, kind, text in _RECORD_OPTIONS:
        _option(p, flag, kind=kind, help=text)

    p = _command(commands, "info", info_command, allow_abbrev=False)
    p.add_argument("log", type=Path, metavar="LOG", help="Run log (.mcap) to describe.")
    p.add_argument(
        "--allow-truncated",
        action="store_true",
        help="Describe what a truncated log holds instead of failing.",
    )
    return parser


# `record`'s options after --force, in the order of its help; each is None unless given, so
# every default lives in its config dataclass (TubeConfig, RobotModel, GaitConfig, SimConfig).
_RECORD_OPTIONS: tuple[tuple[str, type, str], ...] = (
    ("--canal-length", float, "Entrance canal (m)."),
    ("--turn-max-deg", float, "Largest turn of one bend."),
    ("--bend-length", float, "Length of a bend (m)."),
    ("--min-radius", float, "Smallest centreline radius (m)."),
    ("--straight-max", float, "Longest straight (m)."),
    ("--width-min", float, "Tube width lower bound (m)."),
    ("--width-max", float, "Tube width upper bound (m)."),
    ("--roughness", float, "Wall bump amplitude (m)."),
    ("--roughness-wavelength", float, "Wall bump wavelength (m)."),
    ("--wall-style", str, "Walls: smooth (bumps) or blocky (straight pieces, corners)."),
    ("--block-length", float, "Blocky walls: length of a straight piece (m)."),
    ("--wall-friction", float, "Wall friction coefficient."),
    ("--floor-friction", float, "Floor friction."),
    ("--segments", int, "Number of snake segments n."),
    ("--segment-length", float, "Segment length L (m)."),
    ("--segment-width", float, "Segment width W (m)."),
    ("--segment-height", float, "Segment height H (m)."),
    ("--max-torque", float, "Servo torque limit (N m)."),
    ("--joint-amp-deg", float, "Gait jointAmp (deg)."),
    ("--mask-speed", float, "Mask speed (joints/s)."),
    ("--gait-interval-deg", float, "Gait: sinusoid phase per joint (deg; paper 45 = 8 a wave)."),
    ("--peak-distance", float, "Gait: joints between the mask's Gaussian peaks (T; 0.9 n)."),
    ("--mask-sigma1", float, "Gait: width of the mask's trailing Gaussian (joints; paper 5)."),
    (
        "--mask-sigma2",
        float,
        "Gait: width of the leading Gaussian (joints; paper 9; stride-matched: first cycle's).",
    ),
    (
        "--gait",
        str,
        "stride-matched (default: sigma2 re-tuned every cycle so a step is one wavelength) or "
        "paper (the paper's fixed mask).",
    ),
    (
        "--stride-target-offset",
        float,
        "Stride matching: apex offset to hold (m; 0 re-touches the last spots, < 0 spreads them).",
    ),
    ("--dt", float, "Physics time step (s)."),
    ("--solver-iterations", int, "Bullet solver."),
    ("--control-rate", float, "Sample rate (Hz)."),
    ("--max-time", float, "Gait time limit (s)."),
    ("--joint-noise-deg", float, "Sensor model: Gaussian noise on measured angles (deg)."),
    ("--joint-bias-deg", float, "Sensor bias (deg)."),
    ("--joint-bias-std-deg", float, "Sensor: per-joint random bias, std (deg)."),
    ("--joint-quantisation-deg", float, "Encoder step (deg); 0 = exact."),
    ("--noise-seed", int, "Seed of the sensor noise."),
    ("--ground-truth-rate", float, "Ground-truth segment poses per second."),
)


def main(argv: list[str] | None = None) -> int:
    """Parse `argv` (default: `sys.argv[1:]`), run the command and return its exit code: 0,
    1 for a user mistake (`fail`), 2 for a usage error, 130 when interrupted. In-process
    callers (tests, notebooks) use this; it never exits the interpreter itself."""
    args = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    if not args:  # as click's no_args_is_help: the help, on stderr, as a usage error
        parser.print_help(sys.stderr)
        return 2
    interrupted = _Interrupt()
    try:
        options = vars(_parse(parser, args))
        del options["_parser"]
        _check_environment()
        with interrupted:
            options.pop("_function")(**options)
    except _UsageError as error:
        print(error, file=sys.stderr)
        return 2
    except SystemExit as exc:
        return _exit_code(exc)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `proprioslam info LOG | head`: the reader left, nothing to say
        return 1
    except OSError as error:
        from proprioslam.atomic import OutputError  # lazily: the CLI's start stays light

        if interrupted.seen:
            return 130
        if not isinstance(error, OutputError):
            raise
        print(f"error: {error}", file=sys.stderr)  # any command: an output it cannot write
        return 1
    except Exception:
        if interrupted.seen:  # e.g. an extension's import stopped by Ctrl-C (ImportError)
            return 130
        raise
    return 0


class _Interrupt:
    """While a command runs: remember a Ctrl-C, and keep quiet about clean-up errors after it.

    Why: Ctrl-C raises KeyboardInterrupt wherever the command is, and some places turn it into
    another error (an extension module whose import it stopped raises ImportError) or print
    errors of finalisers it interrupted (llvmlite's). After a Ctrl-C the user asked to stop:
    exit 130 and nothing more. Only in the main thread (signal handlers live there).
    """

    def __init__(self) -> None:
        self.seen = False
        self._old_handler: object = None
        self._old_hook = sys.unraisablehook

    def _handle(self, signum: int, frame: object) -> None:
        self.seen = True
        sys.unraisablehook = lambda unraisable: None
        raise KeyboardInterrupt

    def __enter__(self) -> _Interrupt:
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._old_handler = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        import signal

        if self._old_handler is not None:
            signal.signal(signal.SIGINT, self._old_handler)
        if not self.seen:
            sys.unraisablehook = self._old_hook


def _check_environment() -> None:
    """Settings read from the environment, checked before any work starts (one line)."""
    from proprioslam.parallel import workers

    try:
        workers()
    except ValueError as exc:
        fail(str(exc))


def _parse(parser: argparse.ArgumentParser, args: list[str]) -> argparse.Namespace:
    """`parser.parse_args(args)`, but an unknown option is reported before a missing one (as
    click did): `map --bogus` says `unrecognized arguments: --bogus`, not that LOG is missing.
    Only after a usage error does a second pass, with nothing required, look for unknown
    arguments (help and usage are always formatted with the real requirements)."""
    try:
        return parser.parse_args(args)
    except _UsageError:
        actions = list(parser._actions)
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                actions += [a for sub in action.choices.values() for a in sub._actions]
        required = [a for a in actions if a.required]
        for action in required:
            action.required = False
        try:
            namespace, extra = parser.parse_known_args(args)
        except _UsageError:
            extra = []
        finally:
            for action in required:
                action.required = True
        if not extra:
            raise
    command_parser = getattr(namespace, "_parser", parser)
    raise _UsageError(command_parser, f"unrecognized arguments: {' '.join(extra)}")


def _exit_code(exc: SystemExit) -> int:
    if exc.code is None:
        return 0
    if isinstance(exc.code, int):
        return exc.code
    print(exc.code, file=sys.stderr)
    return 1


def console_main() -> NoReturn:
    """The installed `proprioslam` command: `main`, then an exit without interpreter teardown.

    Every output is complete when a command returns (written to a temporary name, then
    renamed), but a finished `map` still holds the run's arrays and many thousands of objects,
    and freeing them one by one cost 0.27-0.32 s of every map when it used numba
    (bench/map_teardown.py, outputs identical). So after flushing the streams and logging the
    process ends at once, with the command's exit code. In-process callers (tests, notebooks)
    use `main` itself.
    """
    code = main()
    logging = sys.modules.get("logging")
    if logging is not None:
        logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except OSError:  # a closed pipe: what could be written was
            pass
    os._exit(code)


def fail(message: str, code: int = 1) -> NoReturn:
    """Report a user mistake as one line on stderr and exit non-zero (no traceback)."""
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(code)


def map_command(
    log: Path,
    out: Path,
    config: Path | None,
    force: bool,
    allow_truncated: bool,
    evaluate: bool,
) -> None:
    """Reconstruct the map of one run: motion model, contour matches, pose graph, map."""
    if out.exists() and not force:
        fail(f"output folder exists: {out} (use --force to replace it)")
    from functools import partial

    from proprioslam.parallel import Background

    # The log is read by a worker process while this one imports the estimator (numpy,
    # shapely, rich: ~0.4 s); the reading needs none of it. Its ground truth is read by
    # another worker that `run` starts while the estimator's first stages run here: it is
    # needed only once the map is evaluated.
    reader = Background(read_log_timed, log, allow_truncated)
    from rich.console import Console

    from proprioslam.atomic import make_parent
    from proprioslam.config import ConfigError, load_config
    from proprioslam.pipeline import MapError, run, write_outputs
    from proprioslam.pose_graph import PoseGraphError
    from proprioslam.runlog import LogError

    console = Console(stderr=True)
    try:
        try:
            make_parent(out)  # an --out that cannot be written is said before the work, not after
            cfg = load_config(config)
        except BaseException:
            reader.cancel()
            raise
        with console.status("reading log") as status:
            run_, read_s = reader.result()
            result = run(
                run_,
                cfg,
                allow_truncated=allow_truncated,
                evaluate=evaluate,
                progress=lambda stage: status.update(stage.replace("_", " ")),
                ground_truth=partial(read_truth, log),
                background_evaluation=True,
            )
            result.timing_s["read_log"] = read_s
            status.update("writing outputs")
            write_outputs(result, out, force=force)
    except (LogError, ConfigError, FileExistsError, MapError) as exc:
        fail(str(exc))
    except PoseGraphError as exc:  # e.g. a config that leaves an edge without uncertainty
        fail(f"cannot optimise the pose graph: {exc}")
    report = json.loads((out / "report.json").read_text())
    print(summary_line(report))
    print(f"wrote {out}/")


def read_log_timed(log: Path, allow_truncated: bool) -> tuple:
    """The run log as the estimator sees it, and the seconds its reading took (`map`'s
    reading, done in a worker process)."""
    import time

    from proprioslam.runlog import read_run

    start = time.perf_counter()
    run_ = read_run(log, allow_truncated=allow_truncated)
    return run_, time.perf_counter() - start


def read_truth(log: Path) -> object:
    """The log's ground truth, or None when it has none (evaluation code reads it)."""
    from proprioslam.evaluation.ground_truth import read_ground_truth

    return read_ground_truth(log)


def summary_line(report: dict) -> str:
    """One line of the figures a researcher looks at first."""
    parts = [
        f"{report['n_samples']} samples over {report['duration_s']:.1f} s",
        f"{report['n_stable_poses']} stable poses",
        # n_matches counts the accepted ones (the graph's match factors)
        f"{report['n_matches']} matches accepted, {report['n_matches_rejected']} rejected",
        f"path {report['path_length_raw_m']:.2f} m",
    ]
    sigmas = [report.get(f"final_node_{k}") for k in ("position_sigma_m", "heading_sigma_rad")]
    if None not in sigmas:
        # no ground truth needed: how far the map's far end may be off, by the graph's account
        parts.append(f"last node 1-sigma {sigmas[0]:.3f} m, {1e3 * sigmas[1]:.1f} mrad")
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
    iou = [report.get(f"free_space_iou_{k}") for k in ("raw", "optimised", "se2_optimised")]
    if None not in iou:
        parts.append("free-space IoU {:.3f} -> {:.3f} (after SE(2) fit {:.3f})".format(*iou))
    return "; ".join(parts)


def compare_command(dirs: list[Path], out: Path, ground_truth: bool) -> None:
    """Compare runs: report figures side by side, trajectories and free-space maps in a PNG."""
    from rich.console import Console

    from proprioslam.compare import CompareError, comparison_table, load_runs, plot_comparison

    def read_ground_truth(log: Path) -> object:
        from proprioslam.evaluation.ground_truth import read_ground_truth

        return read_ground_truth(log)

    try:
        runs = load_runs(dirs, ground_truth_reader=read_ground_truth if ground_truth else None)
        plot_comparison(runs, out)  # first: a figure that cannot be written prints no table
        Console().print(comparison_table(runs))
    except CompareError as exc:
        fail(str(exc))
    for run in runs:
        for note in run.notes:
            print(f"note: {run.name}: {note}", file=sys.stderr)
    print(f"wrote {out}")


def sweep_command(
    param: str,
    values: str,
    tubes: int,
    first_seed: int,
    length: float,
    jobs: int,
    out: Path,
    config: Path | None,
    remap: bool,
    gait: str,
) -> None:
    """Run the paper's Fig. 10 experiment: record and map every (value, tube), resumably."""
    from functools import partial

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
    from rich.table import Table

    from proprioslam.atomic import make_parent
    from proprioslam.config import ConfigError, load_config
    from proprioslam.sweep import (
        SweepError,
        check_resume,
        make_grid,
        missing_logs,
        parse_values,
        run_sweep,
        summarise,
    )
    from sim.experiment import record_and_map  # lazily: only `record` and `sweep` run physics
    from sim.gait import GAITS

    try:
        cfg = load_config(config)
    except ConfigError as exc:
        fail(str(exc))
    try:
        if gait not in GAITS:
            raise SweepError(f"unknown --gait {gait!r}: choose from {', '.join(GAITS)}")
        if jobs < 1:
            raise SweepError(f"--jobs must be at least 1, got {jobs}")
        if tubes < 1:
            raise SweepError(f"--tubes must be at least 1, got {tubes}")
        seeds = range(first_seed, first_seed + tubes)
        specs = make_grid(param, parse_values(values), seeds, length)
        check_resume(out, {"gait": gait}, remap)
    except SweepError as exc:
        fail(str(exc))
    if remap and (missing := missing_logs(specs, out)):
        fail(
            f"--remap maps recorded runs only: {len(missing)} of {len(specs)} have no log in "
            f"{out / 'runs'} (first: {missing[0].name}); run the sweep without --remap to record"
        )
    make_parent(out / "sweep.json")  # an unwritable --out is said before the progress bar
    console = Console(stderr=True)
    columns = ("{task.description}", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console) as bar:
        task = bar.add_task(f"sweep {param}", total=len(specs))

        def advance(done: int, total: int, row: dict, skipped: bool) -> None:
            bar.update(task, completed=done)
            if row.get("status") != "ok":
                bar.console.print(f"run {row['value']:g} seed {row['seed']}: {row['status']}")

        run_one = partial(record_and_map, config=cfg, gait=gait)
        rows = run_sweep(
            specs,
            out,
            jobs=jobs,
            run_one=run_one,
            progress=advance,
            remap=remap,
            settings={"gait": gait},
        )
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
    print(f"wrote {out}/results.csv")


def record_command(
    out: Path,
    seed: int | None = None,
    length: float | None = None,
    force: bool = False,
    canal_length: float | None = None,
    turn_max_deg: float | None = None,
    bend_length: float | None = None,
    min_radius: float | None = None,
    straight_max: float | None = None,
    width_min: float | None = None,
    width_max: float | None = None,
    roughness: float | None = None,
    roughness_wavelength: float | None = None,
    wall_style: str | None = None,
    block_length: float | None = None,
    wall_friction: float | None = None,
    floor_friction: float | None = None,
    segments: int | None = None,
    segment_length: float | None = None,
    segment_width: float | None = None,
    segment_height: float | None = None,
    max_torque: float | None = None,
    joint_amp_deg: float | None = None,
    mask_speed: float | None = None,
    gait_interval_deg: float | None = None,
    peak_distance: float | None = None,
    mask_sigma1: float | None = None,
    mask_sigma2: float | None = None,
    gait: str | None = None,
    stride_target_offset: float | None = None,
    dt: float | None = None,
    solver_iterations: int | None = None,
    control_rate: float | None = None,
    max_time: float | None = None,
    joint_noise_deg: float | None = None,
    joint_bias_deg: float | None = None,
    joint_bias_std_deg: float | None = None,
    joint_quantisation_deg: float | None = None,
    noise_seed: int | None = None,
    ground_truth_rate: float | None = None,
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
        from sim.gait import gait_config
        from sim.recorder import record
        from sim.tube import TubeConfig
        from sim.world import SimConfig, import_pybullet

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
        interval = None if gait_interval_deg is None else math.radians(gait_interval_deg)
        gait_cfg = gait_config(
            gait,
            **given(
                joint_amp_deg=joint_amp_deg,
                mask_speed=mask_speed,
                interval=interval,
                peak_distance=peak_distance,
                sigma1=mask_sigma1,
                sigma2=mask_sigma2,
            ),
        )
        if stride_target_offset is not None:
            if gait_cfg.stride_matching is None:
                raise ValueError("--stride-target-offset needs the stride-matched gait")
            matching = replace(gait_cfg.stride_matching, target_offset_m=stride_target_offset)
            gait_cfg = replace(gait_cfg, stride_matching=matching)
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
        # after the configs: a bad option is then one line, without pybullet's build banner
        # (which must not reach our stdout either)
        import_pybullet()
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
    print(
        f"{path}: {result.reason}, {result.progress_m:.2f} m along the tube in "
        f"{result.sim_time_s:.1f} s sim time ({result.n_samples} samples, {result.cycles} cycles), "
        f"{result.wall_time_s:.0f} s wall clock, {size:.1f} MB"
    )


def info_command(log: Path, allow_truncated: bool) -> None:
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
        "gait: " + ", ".join(_gait_item(k, v) for k, v in run.gait.items()),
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
        sigma2 = [v for v in o.get("cycle_sigma2") or [] if isinstance(v, int | float)]
        if sigma2:  # the stride-matching controller's record
            offsets = [abs(v) for v in o.get("cycle_apex_offset_m") or [] if v is not None]
            tail = sorted(offsets[len(offsets) // 2 :])  # once it has settled
            settled = (
                f"median |offset| {1e3 * tail[len(tail) // 2]:.0f} mm over the last half of the "
                "cycles"
                if tail
                else "not measured"
            )
            lines.append(
                f"stride matching: sigma2 {sigma2[0]:g} -> {sigma2[-1]:.2f} "
                f"(median {sorted(sigma2)[len(sigma2) // 2]:.2f}); {settled}"
            )
    lines.append("problems: " + ("; ".join(run.warnings) if run.warnings else "none"))
    print("\n".join(lines))
    for warning in run.warnings:
        print(f"warning: {warning}", file=sys.stderr)


def _gait_item(key: str, value: object) -> str:
    """One `key=value` of the gait record; the stride-matching controller as on/off."""
    if key == "stride_matching":
        if not isinstance(value, dict):
            return "stride_matching=off (the paper's fixed mask)"
        return f"stride_matching=on (gain {value.get('gain', '?')})"
    return f"{key}={value:g}" if isinstance(value, float) else f"{key}={value}"


if __name__ == "__main__":  # python -m proprioslam.cli ...
    console_main()
