"""The argparse command line (issue 7): help, version, usage errors and what reaches each
command. Every option name, default and exit code is the one the typer CLI had."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest
from cli_run import run_cli

from proprioslam import __version__, cli

COMMANDS = ("map", "compare", "sweep", "record", "info")


def _subparsers() -> dict:
    parser = cli.build_parser()
    (action,) = [a for a in parser._actions if a.choices and "map" in a.choices]
    return action.choices


def test_no_arguments_prints_the_help_as_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    result = run_cli(capsys)
    assert result.exit_code == 2  # click's no_args_is_help: help on stderr, exit 2
    assert result.stdout == ""
    assert result.stderr.startswith("usage: proprioslam")
    for name in COMMANDS:
        assert f"\n    {name} " in result.stderr, name


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    result = run_cli(capsys, "--version")
    assert result.exit_code == 0
    assert result.stdout == f"proprioslam {__version__}\n" and result.stderr == ""


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["map", "--no-such-option"], "unrecognized arguments: --no-such-option"),
        (["map", "x.mcap", "--out", "o", "--bogus=3"], "unrecognized arguments: --bogus=3"),
        (["--bogus"], "unrecognized arguments: --bogus"),
        (["nosuch"], "invalid choice: 'nosuch'"),
        (["map"], "the following arguments are required: LOG, --out/-o"),
        (["info"], "the following arguments are required: LOG"),
        (["sweep", "--param", "p", "--values", "1", "-o", "s", "--tubes", "ten"], "--tubes"),
        (["record", "-o", "r.mcap", "--segments", "3.5"], "invalid int value: '3.5'"),
        (["record", "-o", "r.mcap", "--dt", "fast"], "invalid float value: 'fast'"),
        (["compare", "a", "--out"], "expected one argument"),
    ],
)
def test_a_usage_error_is_one_line_and_exit_two(
    args: list[str], fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    result = run_cli(capsys, *args)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], result.stderr
    assert "Traceback" not in result.output and result.stdout == ""
    # the command the mistake belongs to is named, and where to read its help
    command = next((a for a in args if a in COMMANDS), None)
    assert ("--help" in lines[0]) and (command is None or f"proprioslam {command}" in lines[0])


def test_map_help_lists_its_options(capsys: pytest.CaptureFixture[str]) -> None:
    result = run_cli(capsys, "map", "--help")
    assert result.exit_code == 0 and result.stderr == ""
    for option in ("--out", "-o", "--config", "-c", "--force", "--allow-truncated"):
        assert option in result.stdout, option
    assert "--evaluate, --no-evaluate" in result.stdout
    assert "Output folder (must not exist)." in result.stdout
    assert result.stdout.startswith("usage: proprioslam map [-h] --out PATH")  # required: no []


def test_help_shows_required_options_as_required(capsys: pytest.CaptureFixture[str]) -> None:
    result = run_cli(capsys, "sweep", "--help")
    assert result.exit_code == 0
    usage = result.stdout.split("\n\n")[0]
    for option in ("--param TEXT", "--values TEXT", "--out PATH"):
        assert option in usage and f"[{option}]" not in usage, usage
    assert "[--tubes INTEGER]" in usage
    text = " ".join(result.stdout.split())  # the help is wrapped to the terminal's width
    assert "Random tubes (seeds first-seed, +1, ...). (default: 10)" in text


@pytest.mark.parametrize("name", COMMANDS)
def test_every_option_reaches_a_parameter_of_its_command(name: str) -> None:
    """The parser's destinations are exactly the command function's parameters."""
    sub = _subparsers()[name]
    dests = {a.dest for a in sub._actions if a.dest not in ("help", "_function", "_parser")}
    function = sub.get_default("_function")
    assert dests == set(inspect.signature(function).parameters)
    assert function is getattr(cli, f"{name}_command")


def _recording(monkeypatch: pytest.MonkeyPatch, name: str) -> dict:
    seen: dict = {}

    def fake(**kwargs: object) -> None:
        """Stand-in command: records what the parser passed."""
        seen.update(kwargs)

    monkeypatch.setattr(cli, f"{name}_command", fake)
    return seen


def test_map_options_and_their_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = _recording(monkeypatch, "map")
    assert cli.main(["map", "run.mcap", "-o", "out"]) == 0
    assert seen == {
        "log": Path("run.mcap"),
        "out": Path("out"),
        "config": None,
        "force": False,
        "allow_truncated": False,
        "evaluate": True,
    }
    args = ["map", "--out=o2", "r.mcap", "-c", "c.toml", "--force", "--allow-truncated"]
    assert cli.main([*args, "--no-evaluate"]) == 0
    assert seen["config"] == Path("c.toml") and seen["out"] == Path("o2")
    assert seen["force"] and seen["allow_truncated"] and seen["evaluate"] is False


def test_compare_sweep_info_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = _recording(monkeypatch, "compare")
    assert cli.main(["compare", "a", "b"]) == 0
    assert seen == {
        "dirs": [Path("a"), Path("b")],
        "out": Path("compare.png"),
        "ground_truth": True,
    }
    assert cli.main(["compare", "a", "--no-ground-truth", "-o", "c.png"]) == 0
    assert seen["ground_truth"] is False and seen["out"] == Path("c.png")
    seen = _recording(monkeypatch, "sweep")
    assert cli.main(["sweep", "--param", "wall-friction", "--values", "0.1", "-o", "s"]) == 0
    assert seen == {
        "param": "wall-friction",
        "values": "0.1",
        "tubes": 10,
        "first_seed": 0,
        "length": 20.0,
        "jobs": 1,
        "out": Path("s"),
        "config": None,
        "remap": False,
        "gait": "stride-matched",
    }
    assert cli.main(["sweep", "--param", "p", "--values", "1", "-o", "s", "-j", "2"]) == 0
    assert seen["jobs"] == 2
    assert cli.main(["sweep", "--param", "p", "--values", "1", "-o", "s", "--gait", "paper"]) == 0
    assert seen["gait"] == "paper"
    assert (
        cli.main(["sweep", "--param", "p", "--values", "1", "-o", "s", "--first-seed", "-3"]) == 0
    )
    assert seen["first_seed"] == -3
    seen = _recording(monkeypatch, "info")
    assert cli.main(["info", "r.mcap", "--allow-truncated"]) == 0
    assert seen == {"log": Path("r.mcap"), "allow_truncated": True}


def test_record_options_are_none_unless_given(monkeypatch: pytest.MonkeyPatch) -> None:
    seen = _recording(monkeypatch, "record")
    args = ["record", "-o", "r.mcap", "--seed", "4", "--wall-style", "blocky"]
    assert cli.main([*args, "--joint-noise-deg", "0.5", "--solver-iterations", "20"]) == 0
    given = {k: v for k, v in seen.items() if v is not None and v is not False}
    assert given == {
        "out": Path("r.mcap"),
        "seed": 4,
        "wall_style": "blocky",
        "joint_noise_deg": 0.5,
        "solver_iterations": 20,
    }
    assert seen["force"] is False and len(seen) == 40


def test_an_interrupt_is_exit_130_without_a_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def interrupted(**kwargs: object) -> None:
        """Stand-in command: the user pressed Ctrl-C."""
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "info_command", interrupted)
    result = run_cli(capsys, "info", "r.mcap")
    assert result.exit_code == 130 and "Traceback" not in result.output


def test_importing_the_cli_imports_no_third_party_module() -> None:
    """Start-up cost: `proprioslam --version` must not pay for typer, rich, numpy & co."""
    code = (
        "import sys, proprioslam.cli; "
        "print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'typer', 'click', 'pydantic', 'rich', 'numpy', 'mcap', 'numba', 'gtsam', 'shapely'}))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
