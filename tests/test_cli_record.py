"""`proprioslam info` and `proprioslam record`: one-line errors, killed and interrupted runs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_run import run_cli
from runlog_synth import ROBOT, bad_inputs, synthetic_samples

from proprioslam.runlog import LogError, RunWriter, read_run

ROOT = Path(__file__).resolve().parents[1]
EXE = Path(sys.executable).parent / "proprioslam"
PRIOR = {"width_min": 0.40, "width_max": 0.45}


def good_log(path: Path, duration: float = 4.0) -> Path:
    with RunWriter(path, robot=ROBOT, gait={"jointAmp": 70.0}, prior=PRIOR, tube={}, sim={}) as w:
        for s in synthetic_samples(ROBOT, duration, 48.0, 0):
            w.write_sample(s.t, s.measured, s.commanded, s.mask, s.segment_poses)
    return path


def test_info_describes_a_good_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result = run_cli(capsys, "info", str(good_log(tmp_path / "run.mcap")))
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "192 joint-state samples at 48.0 Hz" in out
    assert "robot: 40 segments" in out and "prior: tube width 0.4 to 0.45 m" in out
    assert "ground truth: present" in out and "problems: none" in out


def test_info_every_bad_input_is_one_line_and_non_zero(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cases = bad_inputs(tmp_path)
    assert len(cases) >= 15
    for name, (path, fragment) in cases.items():
        result = run_cli(capsys, "info", str(path))
        assert result.exit_code != 0, name
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (name, result.stderr)
        assert fragment in lines[0], (name, lines[0])
        assert "Traceback" not in result.output


def test_info_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    result = run_cli(capsys, "info", str(tmp_path / "nope.mcap"))
    assert result.exit_code == 1 and "no such file" in result.stderr


def test_info_truncated_needs_the_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    data = good_log(tmp_path / "run.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    refused = run_cli(capsys, "info", str(cut))
    assert refused.exit_code == 1 and "--allow-truncated" in refused.stderr
    allowed = run_cli(capsys, "info", str(cut), "--allow-truncated")
    assert allowed.exit_code == 0
    assert "truncated" in allowed.stdout and allowed.stderr.startswith("warning: truncated")


def test_info_in_a_real_subprocess(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a log")
    proc = subprocess.run([str(EXE), "info", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "not an MCAP file" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_record_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run.mcap"
    out.write_bytes(b"precious")
    result = run_cli(capsys, "record", "--out", str(out), "--length", "2")
    assert result.exit_code == 1 and "exists" in result.stderr and "--force" in result.stderr
    assert out.read_bytes() == b"precious"


def test_record_bad_parameter_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "r.mcap"
    result = run_cli(capsys, "record", "--out", out, "--width-min", "0.5", "--width-max", "0.4")
    assert result.exit_code == 1
    assert result.stderr.count("\n") == 1 and "width_min" in result.stderr
    assert not (tmp_path / "r.mcap").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--gait", "fast"], "error: unknown gait 'fast': choose from stride-matched, paper"),
        (["--wall-style", "nope"], "error: wall_style must be one of"),
    ],
)
def test_record_bad_option_in_a_fresh_process_is_one_line(
    tmp_path: Path, args: list[str], message: str
) -> None:
    """In a new process pybullet is imported only once the options are good, so its build
    banner does not come before the error."""
    out = tmp_path / "r.mcap"
    proc = subprocess.run(
        [str(EXE), "record", "--out", str(out), *args], capture_output=True, text=True
    )
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith(message), proc.stderr
    assert not out.exists() and not (tmp_path / "r.mcap.partial").exists()


# ---------------------------------------------------------------- killed writers
WRITER_CHILD = """
import sys, time
sys.path.insert(0, {tests!r})
from runlog_synth import ROBOT, synthetic_samples
from proprioslam.runlog import RunWriter
w = RunWriter({out!r}, robot=ROBOT, gait={{}}, prior={{"width_min": 0.4, "width_max": 0.45}},
              tube={{}}, sim={{}})
for s in synthetic_samples(ROBOT, 60.0, 48.0, 0):
    w.write_sample(s.t, s.measured, s.commanded, s.mask, s.segment_poses)
    if s.t == 3.5:
        print("ready", flush=True)
        time.sleep(60)
"""


def test_sigkilled_writer_leaves_a_file_info_reads(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run.mcap"
    code = WRITER_CHILD.format(tests=str(ROOT / "tests"), out=str(out))
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    partial = tmp_path / "run.mcap.partial"
    assert partial.exists() and not out.exists()
    with pytest.raises(LogError, match="truncated"):
        read_run(partial)
    run = read_run(partial, allow_truncated=True)
    assert run.truncated and run.n_samples == 3 * 48  # three whole 1 s chunks survive
    expected = np.array([s.measured for s in synthetic_samples(ROBOT, 3.0, 48.0, 0)])
    np.testing.assert_allclose(run.measured, expected, atol=5e-7)
    result = run_cli(capsys, "info", str(partial), "--allow-truncated")
    assert result.exit_code == 0 and "144 joint-state samples" in result.stdout


# ---------------------------------------------------------------- real `proprioslam record`
def _start_record(out: Path) -> subprocess.Popen:
    cmd = [str(EXE), "record", "--seed", "1", "--length", "2", "--max-time", "120"]
    return subprocess.Popen(
        [*cmd, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "COLUMNS": "120"},
    )


def _wait_for_samples(partial: Path, proc: subprocess.Popen, n: int, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        if partial.exists():
            try:
                if read_run(partial, allow_truncated=True).n_samples >= n:
                    return
            except LogError:
                pass  # metadata written, first chunk not yet
        time.sleep(0.5)
    raise AssertionError(f"no {n} samples in {partial} after {timeout} s")


@pytest.mark.slow
def test_record_sigkill_leaves_a_readable_partial_and_ctrl_c_a_complete_log(
    tmp_path: Path,
) -> None:
    killed = tmp_path / "killed.mcap"
    proc = _start_record(killed)
    try:
        _wait_for_samples(Path(f"{killed}.partial"), proc, 96, timeout=240)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.communicate()
    info = subprocess.run(
        [str(EXE), "info", f"{killed}.partial", "--allow-truncated"], capture_output=True, text=True
    )
    assert info.returncode == 0 and "truncated" in info.stdout, info.stderr
    assert "ground truth: present" in info.stdout

    stopped = tmp_path / "stopped.mcap"
    proc = _start_record(stopped)
    try:
        _wait_for_samples(Path(f"{stopped}.partial"), proc, 96, timeout=240)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "interrupted" in out and "Traceback" not in err
    assert "pybullet build time" not in out
    assert stopped.exists() and not Path(f"{stopped}.partial").exists()
    run = read_run(stopped)  # complete: no allow_truncated needed
    assert run.n_samples >= 96 and not run.truncated
    info = subprocess.run([str(EXE), "info", str(stopped)], capture_output=True, text=True)
    assert info.returncode == 0 and "outcome: interrupted" in info.stdout
