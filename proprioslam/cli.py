"""The `proprioslam` command: a thin layer over library functions (the composition root).

Only this module may import `sim`, and only lazily inside `record` and `sweep`, so that
`proprioslam map` runs where pybullet is absent.
"""

from __future__ import annotations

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
