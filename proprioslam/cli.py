"""The `proprioslam` command: a thin layer over library functions (the composition root).

Only this module may import `sim`, and only lazily inside `record` and `sweep`, so that
`proprioslam map` runs where pybullet is absent.
"""

from __future__ import annotations

import json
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
    from rich.console import Console

    from proprioslam.config import ConfigError, load_config
    from proprioslam.pipeline import run, write_outputs
    from proprioslam.runlog import LogError

    if out.exists() and not force:
        fail(f"output folder exists: {out} (use --force to replace it)")
    console = Console(stderr=True)
    try:
        cfg = load_config(config)
        with console.status("reading log") as status:
            result = run(
                log,
                cfg,
                allow_truncated=allow_truncated,
                evaluate=evaluate,
                progress=lambda stage: status.update(stage.replace("_", " ")),
            )
            status.update("writing outputs")
            write_outputs(result, out, force=force)
    except (LogError, ConfigError, FileExistsError) as exc:
        fail(str(exc))
    report = json.loads((out / "report.json").read_text())
    typer.echo(summary_line(report))
    typer.echo(f"wrote {out}/")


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
) -> None:
    """Run the paper's Fig. 10 experiment: record and map every (value, tube), resumably."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
    from rich.table import Table

    from proprioslam.sweep import SweepError, make_grid, parse_values, run_sweep, summarise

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

        rows = run_sweep(specs, out, jobs=jobs, progress=advance)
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
