"""Run the `proprioslam` command in-process (`proprioslam.cli.main`) and keep what it printed.

Why: the CLI tests check exit codes and what reached stdout and stderr; this is the one place
that calls `main` and reads pytest's capture. An exception other than SystemExit is not
caught here: it fails the test that caused it, traceback and all.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from proprioslam import cli


@dataclass(frozen=True)
class CliResult:
    exit_code: int
    stdout: str
    stderr: str

    @property
    def output(self) -> str:
        """stdout then stderr: for assertions that do not care which stream a line took."""
        return self.stdout + self.stderr


def run_cli(capsys: pytest.CaptureFixture[str], *args: str | Path) -> CliResult:
    """`proprioslam ARGS...` in this process: its exit code and only its own output."""
    capsys.readouterr()  # drop whatever the test printed before
    code = cli.main([str(a) for a in args])
    captured = capsys.readouterr()
    return CliResult(code, captured.out, captured.err)


def refused_in_one_line(result: CliResult, out: Path) -> str:
    """The one line a refused command printed, after checking that it failed without a
    traceback and left nothing at ``out`` (neither the folder nor a temporary sibling)."""
    assert result.exit_code != 0
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in result.output, lines
    assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))
    return lines[0]
