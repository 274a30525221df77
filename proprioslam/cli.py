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
