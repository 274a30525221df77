"""An output that cannot be written where it was asked for is one line naming it, exit 1.

Why: a researcher who mistypes `--out` (a path under a file, a folder where a file goes, a
folder they cannot write) must read what is wrong, not a traceback through `tempfile`, and
must not find a half-written output or a temporary sibling afterwards.
"""

from __future__ import annotations

import errno
from pathlib import Path

import pytest
from cli_run import refused_in_one_line, run_cli

from proprioslam.atomic import OutputError, atomic_write, atomic_write_text, make_parent

DEMO = Path(__file__).resolve().parents[1] / "logs" / "demo.mcap"


def a_file(tmp_path: Path) -> Path:
    blocker = tmp_path / "notes.txt"
    blocker.write_text("not a folder\n")
    return blocker


def test_a_parent_that_is_a_file_is_named(tmp_path: Path) -> None:
    blocker = a_file(tmp_path)
    target = blocker / "sub" / "x.json"
    with pytest.raises(OutputError, match=f"cannot write {target}: {blocker} is a file"):
        atomic_write_text(target, "{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    with pytest.raises(OutputError, match="is a file, not a folder"):
        make_parent(target)


def test_a_target_that_is_a_folder_leaves_no_temp_file(tmp_path: Path) -> None:
    target = tmp_path / "figure.png"
    target.mkdir()
    with pytest.raises(OutputError, match=f"cannot write {target}: Is a directory"):
        atomic_write_text(target, "x")
    assert [p.name for p in tmp_path.iterdir()] == ["figure.png"]
    assert not any(target.iterdir())


def test_a_writers_own_error_is_not_turned_into_an_output_error(tmp_path: Path) -> None:
    def write(f: object) -> None:
        raise FileNotFoundError(errno.ENOENT, "an input went missing", "input.csv")

    with pytest.raises(FileNotFoundError) as caught:
        atomic_write(tmp_path / "out.bin", write)
    assert not isinstance(caught.value, OutputError)
    assert list(tmp_path.iterdir()) == []


def test_map_refuses_an_out_under_a_file_before_reading_the_log(tmp_path, capsys) -> None:
    out = a_file(tmp_path) / "map"
    # the log does not even exist: the output is checked first, so this is what is said
    result = run_cli(capsys, "map", tmp_path / "missing.mcap", "--out", out)
    line = refused_in_one_line(result, out)
    assert line == f"error: cannot write {out}: {tmp_path / 'notes.txt'} is a file, not a folder"


@pytest.mark.skipif(not DEMO.is_file(), reason="logs/demo.mcap not bundled")
def test_map_of_the_demo_into_a_folder_without_a_parent_is_one_line(tmp_path, capsys) -> None:
    out = a_file(tmp_path) / "deeper" / "map"
    result = run_cli(capsys, "map", DEMO, "--out", out)
    assert "is a file, not a folder" in refused_in_one_line(result, out)


def test_sweep_refuses_an_out_under_a_file_before_any_run(tmp_path, capsys) -> None:
    out = a_file(tmp_path) / "sweep"
    args = ("--param", "wall-friction", "--values", "0.9", "--tubes", "1", "--length", "1")
    result = run_cli(capsys, "sweep", *args, "--out", out)
    assert "sweep.json: " in refused_in_one_line(result, out)
