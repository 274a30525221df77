"""Forked workers (`proprioslam.parallel`): values, errors, dead workers, the serial fallback,
and a map that is the same with one process or two."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
import shapely

from proprioslam import parallel
from proprioslam.parallel import Background, WorkerError
from proprioslam.runlog import LogError

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")


@pytest.fixture(params=["1", "2"], ids=["in-process", "worker"])
def workers(request, monkeypatch):
    monkeypatch.setenv("PROPRIOSLAM_WORKERS", request.param)
    return int(request.param)


def _pid_and(value):
    return os.getpid(), value


def test_value_comes_back_from_a_worker_process(workers):
    job = Background(_pid_and, {"a": [1, 2, 3]})
    pid, value = job.result()
    assert value == {"a": [1, 2, 3]}
    assert (pid != os.getpid()) == (workers == 2)
    assert job.result() == (pid, value)  # a second call returns the same, without a worker


def test_big_arrays_and_geometries_round_trip_bit_for_bit(workers):
    rng = np.random.default_rng(3)
    arr = rng.normal(size=(2_000_000, 3))  # 48 MB: many times a pipe's buffer
    poly = shapely.Polygon(rng.normal(size=(50, 2))).buffer(0.1)

    def make():
        return arr * 1.0, poly

    got, got_poly = Background(make).result()
    assert got.tobytes() == arr.tobytes()
    assert shapely.to_wkb(got_poly) == shapely.to_wkb(poly)


def _fail(message):
    raise LogError(message)


def test_the_functions_exception_is_raised_by_result(workers):
    job = Background(_fail, "run.mcap: truncated file")
    with pytest.raises(LogError, match="truncated file"):
        job.result()


def _die(how):
    if how == "exit":
        os._exit(3)
    os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.parametrize("how, words", [("exit", "exit code 3"), ("kill", "signal 9")])
def test_a_worker_that_dies_gives_a_worker_error(monkeypatch, how, words):
    monkeypatch.setenv("PROPRIOSLAM_WORKERS", "2")
    job = Background(_die, how)
    with pytest.raises(WorkerError, match=words):
        job.result()


def test_cancel_stops_a_long_job_at_once(monkeypatch):
    monkeypatch.setenv("PROPRIOSLAM_WORKERS", "2")
    job = Background(time.sleep, 30)
    start = time.perf_counter()
    job.cancel()
    assert time.perf_counter() - start < 5
    with pytest.raises(WorkerError, match="cancelled"):
        job.result()


def test_an_interrupt_during_the_fork_is_raised_after_it(monkeypatch):
    """Ctrl-C while os.fork runs its Python at-fork handlers (logging takes its lock there):
    the fork completes, then the caller gets the KeyboardInterrupt (a swallowed interrupt in
    a handler had left logging's lock taken, and a later map thread waited forever)."""
    monkeypatch.setenv("PROPRIOSLAM_WORKERS", "2")
    real_fork = os.fork
    steps: list = []

    def fork_interrupted():
        signal.raise_signal(signal.SIGINT)  # arrives while the fork's own Python code runs
        for i in range(10_000):  # that code: an interrupt is raised in it unless held
            steps.append(i)
        pid = real_fork()
        if pid:
            steps.append(("forked", pid))
        return pid

    monkeypatch.setattr(parallel.os, "fork", fork_interrupted)
    with pytest.raises(KeyboardInterrupt):
        Background(_pid_and, 1)
    monkeypatch.undo()
    assert len(steps) == 10_001 and steps[-1][0] == "forked"  # the fork was not cut short
    os.waitpid(steps[-1][1], 0)  # the orphaned job's worker ends on its own
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_elapsed_is_the_work_time(workers):
    job = Background(time.sleep, 0.2)
    job.result()
    assert 0.19 <= job.elapsed_s < 10.0  # the work's time, not 0 (loose: a busy machine)


def _add_what_is_sent(base, inbox):
    first = inbox.get()
    second = inbox.get()
    return base + first + second, os.getpid()


def test_inputs_sent_after_the_start_reach_the_job(workers):
    job = Background(_add_what_is_sent, np.arange(3.0), inbox=True)
    job.send(np.ones(3))
    job.send(np.full(3, 10.0))
    value, pid = job.result()
    assert value.tolist() == [11.0, 12.0, 13.0]
    assert (pid != os.getpid()) == (workers == 2)


def test_a_job_waiting_for_input_that_never_comes_fails_cleanly(workers):
    job = Background(_add_what_is_sent, 1.0, inbox=True)
    job.send(2.0)
    with pytest.raises(EOFError):
        job.result()


def _ignore_inbox(inbox):
    return np.zeros(1_000_000)  # a result bigger than a pipe's buffer


def test_sending_to_a_job_that_stopped_listening_does_not_hang(workers):
    job = Background(_ignore_inbox, inbox=True)
    time.sleep(0.2)
    job.send(np.ones(2_000_000))  # 16 MB nobody reads
    assert job.result().shape == (1_000_000,)


def test_send_needs_an_inbox():
    with pytest.raises(ValueError, match="inbox"):
        Background(int, 3).send(1)


@pytest.mark.parametrize("value, expected", [("1", 1), ("4", 4), ("0", 1), (" 2 ", 2)])
def test_workers_reads_the_environment(monkeypatch, value, expected):
    monkeypatch.setenv("PROPRIOSLAM_WORKERS", value)
    assert parallel.workers() == expected


def test_workers_refuses_a_word(monkeypatch):
    monkeypatch.setenv("PROPRIOSLAM_WORKERS", "two")
    with pytest.raises(ValueError, match="PROPRIOSLAM_WORKERS"):
        parallel.workers()


DEMO = os.path.join(os.path.dirname(__file__), "..", "logs", "demo.mcap")


@pytest.mark.skipif(not os.path.isfile(DEMO), reason="logs/demo.mcap not bundled")
def test_a_map_is_the_same_with_one_process_or_two(tmp_path, monkeypatch):
    """Every output file byte for byte, and every report figure but the timings."""
    import json

    from proprioslam.pipeline import run, write_outputs

    outs = {}
    for n in ("1", "2"):
        monkeypatch.setenv("PROPRIOSLAM_WORKERS", n)
        result = run(DEMO, background_evaluation=True)
        if n == "2":
            assert result.pending_evaluation is not None  # still running in a worker
        outs[n] = write_outputs(result, tmp_path / f"w{n}")
    files = sorted(p.name for p in outs["1"].iterdir())
    assert files == sorted(p.name for p in outs["2"].iterdir())
    assert "trajectory_ground_truth.tum" in files
    for name in files:
        b = (outs["2"] / name).read_bytes()
        if name == "report.json":
            ra, rb = json.loads(outs["1"].joinpath(name).read_text()), json.loads(b)
            assert set(ra) == set(rb)
            assert ra["timing_s"].keys() == rb["timing_s"].keys()
            for key in set(ra) - {"timing_s"}:
                assert ra[key] == rb[key], key
            assert "free_space_iou_optimised" in ra
        else:
            assert (outs["1"] / name).read_bytes() == b, name


def test_a_bad_workers_setting_is_one_line_from_the_cli(monkeypatch, capsys, tmp_path):
    from cli_run import run_cli

    monkeypatch.setenv("PROPRIOSLAM_WORKERS", "two")
    res = run_cli(capsys, "map", DEMO, "--out", str(tmp_path / "m"))
    assert res.exit_code == 1
    assert res.stderr.strip().splitlines() == [
        "error: PROPRIOSLAM_WORKERS must be a whole number, got 'two'"
    ]
    assert not (tmp_path / "m").exists()


@pytest.mark.slow
@pytest.mark.skipif(not os.path.isfile(DEMO), reason="logs/demo.mcap not bundled")
@pytest.mark.parametrize("delay_s", [0.15, 0.3, 0.45, 0.6, 0.75, 0.9])
def test_ctrl_c_during_map_leaves_no_worker_no_output_and_no_traceback(tmp_path, delay_s):
    """SIGINT to the whole process group (a terminal's Ctrl-C) at some point of the map: exit
    130, nothing on stderr (not even from an import or a finaliser it stopped), every worker
    gone, no output folder (not even a temporary one)."""
    import subprocess
    import sys

    out = tmp_path / "m"
    code = (
        "import sys; from proprioslam.cli import console_main; "
        f"sys.argv = ['proprioslam', 'map', {DEMO!r}, '--out', {str(out)!r}]; console_main()"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    time.sleep(delay_s)
    try:
        os.killpg(proc.pid, signal.SIGINT)
    except ProcessLookupError:  # already done: a fast machine
        pass
    try:
        _, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:  # hung: end it, and say so
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"map did not end within 120 s of a Ctrl-C at {delay_s} s")
    if proc.returncode == 0:  # it finished before the signal: nothing to check
        pytest.skip("the map finished before the interrupt")
    assert proc.returncode == 130
    assert err.strip() == ""
    time.sleep(0.5)
    states = subprocess.run(
        ["ps", "-o", "stat=", "-g", str(proc.pid)], capture_output=True, text=True
    ).stdout.split()
    # no process of the group is left running (an ended one may wait for init to reap it)
    assert [s for s in states if not s.startswith("Z")] == []
    assert list(tmp_path.iterdir()) == []
