"""The installed command's fast exit: same exit codes and messages, complete outputs."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

DEMO = Path(__file__).resolve().parents[1] / "logs" / "demo.mcap"


def _console(*args: str) -> subprocess.CompletedProcess:
    code = (
        "import sys; from proprioslam.cli import console_main; "
        f"sys.argv = ['proprioslam', *{list(args)!r}]; console_main()"
    )
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_version_is_printed_and_exits_zero() -> None:
    proc = _console("--version")
    assert proc.returncode == 0
    assert proc.stdout.startswith("proprioslam ")


def test_a_user_mistake_is_one_line_and_exit_one(tmp_path: Path) -> None:
    out = tmp_path / "map"
    proc = _console("map", str(tmp_path / "missing.mcap"), "--out", str(out))
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert not out.exists()


def test_an_unknown_option_keeps_click_usage_exit_code(tmp_path: Path) -> None:
    proc = _console("map", "--no-such-option")
    assert proc.returncode == 2


def test_map_outputs_are_complete_after_the_fast_exit(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    proc = _console("map", str(DEMO), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert f"wrote {out}" in proc.stdout  # the summary reached stdout before the exit
    report = json.loads((out / "report.json").read_text())
    assert report["n_nodes"] > 0
    for name in ("map.geojson", "map.mcap", "occupancy.png", "occupancy.npz", "pose_graph.g2o"):
        assert (out / name).stat().st_size > 0, name
