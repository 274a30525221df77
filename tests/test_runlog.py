"""Run logs: round trip, what the plain `mcap` reader sees, ground truth, validation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from runlog_synth import GOOD, bad_inputs, raw_log, synthetic_samples, synthetic_walls

from proprioslam import runlog
from proprioslam.evaluation.ground_truth import read_ground_truth
from proprioslam.robot import RobotModel
from proprioslam.runlog import LogError, RunWriter, read_run

ROBOT = RobotModel()
PRIOR = {"width_min": 0.40, "width_max": 0.45}
GAIT = {"jointAmp": 70.0, "interval": math.pi / 4, "T": 36.0, "sigma1": 5.0, "sigma2": 9.0}


def write_log(path: Path, duration: float = 3.0, rate: float = 48.0, seed: int = 0, **kw) -> list:
    """A synthetic run log; returns the samples written (values pre-rounded to 1e-6)."""
    samples = list(synthetic_samples(ROBOT, duration, rate, seed))
    for s in samples:
        s.measured = np.round(s.measured, 6)
        s.commanded = np.round(s.commanded, 6)
        s.mask = np.round(s.mask, 6)
    tube = {"seed": seed, "walls": {"left": synthetic_walls()[0], "right": synthetic_walls()[1]}}
    with RunWriter(
        path, robot=ROBOT, gait=GAIT, prior=PRIOR, tube=tube, sim={"dt": 1 / 480}, **kw
    ) as w:
        w.write_walls(synthetic_walls())
        for s in samples:
            w.write_sample(s.t, s.measured, s.commanded, s.mask, s.segment_poses)
    return samples


@pytest.fixture(scope="module")
def log(tmp_path_factory) -> tuple[Path, list]:
    path = tmp_path_factory.mktemp("logs") / "run.mcap"
    return path, write_log(path, duration=6.0)


# ---------------------------------------------------------------- round trip
def test_round_trip_arrays_equal(log) -> None:
    path, samples = log
    run = read_run(path)
    assert run.n_samples == len(samples)
    np.testing.assert_allclose(run.t, [s.t for s in samples], rtol=0, atol=1e-9)
    assert np.array_equal(run.measured, np.array([s.measured for s in samples]))
    assert np.array_equal(run.commanded, np.array([s.commanded for s in samples]))
    assert np.array_equal(run.mask, np.array([s.mask for s in samples]))
    assert run.robot == ROBOT and run.gait == GAIT and run.prior == PRIOR
    assert not run.truncated and run.warnings == []
    assert not hasattr(run, "segment_poses") and not hasattr(run, "tube")


def test_unrounded_values_are_stored_to_a_micro_radian(tmp_path: Path) -> None:
    q = np.random.default_rng(3).uniform(-1.7, 1.7, (5, ROBOT.n_joints))
    with RunWriter(tmp_path / "r.mcap", robot=ROBOT, gait={}, prior=PRIOR, tube={}, sim={}) as w:
        for k in range(5):
            w.write_sample(k * 0.02, q[k], -q[k], np.full(ROBOT.n_joints, 0.5))
    run = read_run(tmp_path / "r.mcap")
    assert np.abs(run.measured - q).max() <= 5e-7 + 1e-12
    assert np.abs(run.commanded + q).max() <= 5e-7 + 1e-12


def test_fast_parser_agrees_with_json(log) -> None:
    """The chunk-at-once parser returns exactly what json.loads gives for every message."""
    path, _ = log
    contents = runlog.read_mcap(path, keep=[runlog.TOPIC_JOINT_STATES])
    datas = contents.topics[runlog.TOPIC_JOINT_STATES].data
    run = read_run(path)
    for i in range(0, len(datas), 7):
        msg = json.loads(datas[i])
        assert msg["measured"] == run.measured[i].tolist()
        assert msg["commanded"] == run.commanded[i].tolist()
        assert msg["mask"] == run.mask[i].tolist()
        assert msg["timestamp"]["sec"] * 10**9 + msg["timestamp"]["nsec"] == round(run.t[i] * 1e9)


def test_fixed_layout_rejects_what_json_rejects() -> None:
    layout = runlog._FixedLayout(["[", (9, 6), ",", (6, 0), "]"])
    good = [b"[-1.250000,    42]", b"[ 0.000001,     0]", b"[ 9.999999,-99999]"]
    bad = [
        b"[-1.25000x,    42]",  # not a digit
        b"[-1.250000,   042]",  # leading zero
        b"[-1.250000,  4 42]",  # space inside a number
        b"[-1.250000,  --42]",  # two signs
        b"[-1.250000,  42- ]",  # sign after digits
        b"[11.250000,    42]",  # strict numbers have one integer digit
        b"[-1.250000;    42]",  # literal
    ]
    rows = np.frombuffer(b"".join(good + bad), dtype=np.uint8).reshape(-1, layout.length)
    ok, values = layout.parse(rows)
    assert ok.tolist() == [True] * len(good) + [False] * len(bad)
    for row, text in zip(values[: len(good)], good, strict=True):
        assert row.tolist() == json.loads(text)
    out = layout.format_many(np.array([[-1.25, 42], [12.5, 1], [0.1, 10**7]]))
    assert out[0] == good[0] and out[1] is None and out[2] is None


def test_fixed_layout_is_exact_against_json() -> None:
    """Every parsed value equals float() of its text (the decimal the writer printed)."""
    layout = runlog._joint_state_layout(39)
    rng = np.random.default_rng(11)
    values = rng.uniform(-9.9999994, 9.9999994, (400, 117))
    values[0, :6] = [0.0, -0.0, 9.999999, -9.999999, 4e-7, -4e-7]
    values[1] = np.round(rng.uniform(-1, 1, 117), 3)  # short decimals, trailing zeros
    table = np.column_stack([np.arange(400), rng.integers(0, 10**9, 400), values])
    msgs = layout.format_many(table)
    assert all(m is not None for m in msgs)
    rows = np.frombuffer(b"".join(msgs), dtype=np.uint8).reshape(400, layout.length)
    ok, parsed = layout.parse(rows)
    assert ok.all()
    expected = np.array(
        [
            [d["timestamp"]["sec"], d["timestamp"]["nsec"], *d["measured"], *d["commanded"]]
            + d["mask"]
            for d in map(json.loads, msgs)
        ]
    )
    assert np.array_equal(parsed, expected)
    assert np.abs(parsed[:, 2:] - values).max() <= 5e-7 + 1e-12


def test_values_too_wide_for_the_fixed_layout_fall_back_to_plain_json(tmp_path: Path) -> None:
    q = np.full(ROBOT.n_joints, 0.5)
    q[3] = 12.345678  # |q| >= 10 does not fit "%9.6f": written as plain JSON
    with RunWriter(tmp_path / "w.mcap", robot=ROBOT, gait={}, prior=PRIOR, tube={}, sim={}) as w:
        w.write_sample(0.0, q, q, np.ones(ROBOT.n_joints))
        w.write_sample(0.1, q * 0.1, q * 0.1, np.ones(ROBOT.n_joints))
    run = read_run(tmp_path / "w.mcap")
    assert run.measured[0, 3] == 12.345678 and run.measured[1, 3] == pytest.approx(1.2345678)


def test_writer_refuses_bad_samples(tmp_path: Path) -> None:
    nj = ROBOT.n_joints
    with RunWriter(tmp_path / "x.mcap", robot=ROBOT, gait={}, prior=PRIOR, tube={}, sim={}) as w:
        w.write_sample(1.0, np.zeros(nj), np.zeros(nj), np.ones(nj))
        for args in [
            (1.0, np.zeros(nj), np.zeros(nj), np.ones(nj)),  # repeated time
            (2.0, np.zeros(nj - 1), np.zeros(nj), np.ones(nj)),  # wrong length
            (2.0, np.full(nj, np.nan), np.zeros(nj), np.ones(nj)),  # non-finite
            (2.0, np.zeros(nj), np.zeros(nj), np.full(nj, 1.5)),  # mask > 1
        ]:
            with pytest.raises(ValueError):
                w.write_sample(*args)
    with pytest.raises(FileExistsError):
        RunWriter(tmp_path / "x.mcap", robot=ROBOT, gait={}, prior=PRIOR, tube={}, sim={})


def test_partial_name_until_closed(tmp_path: Path) -> None:
    path = tmp_path / "p.mcap"
    w = RunWriter(path, robot=ROBOT, gait={}, prior=PRIOR, tube={}, sim={})
    w.write_sample(0.0, np.zeros(38 + 1), np.zeros(39), np.ones(39))
    assert not path.exists() and (tmp_path / "p.mcap.partial").exists()
    w.close()
    assert path.exists() and not (tmp_path / "p.mcap.partial").exists()


# ---------------------------------------------------------------- what other tools see
def test_plain_mcap_reader_sees_the_promised_names(log) -> None:
    path, samples = log
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        assert {t: s.name for t, s in schemas.items()} == {
            "/joint_states": "proprioslam.JointState",
            "/ground_truth/segments": "foxglove.PosesInFrame",
            "/ground_truth/walls": "foxglove.SceneUpdate",
        }
        assert set(encodings.values()) == {"json"}
        assert {s.encoding for s in schemas.values()} == {"jsonschema"}
        for s in schemas.values():
            assert json.loads(s.data)["title"] == s.name
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        assert all(c.message_index_offsets for c in summary.chunk_indexes)  # full indexes
        names = [m.name for m in reader.iter_metadata()]
        assert names[:5] == ["robot", "gait", "prior", "tube", "sim"]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert RobotModel.from_dict({k: json.loads(v) for k, v in meta["robot"].items()}) == ROBOT
        assert json.loads(meta["prior"]["width_min"]) == 0.40
        by_topic: dict[str, list] = {}
        for _, channel, message in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append(json.loads(message.data))
    js = by_topic["/joint_states"]
    assert len(js) == len(samples)
    assert set(js[0]) == {"timestamp", "measured", "commanded", "mask"}
    assert set(js[0]["timestamp"]) == {"sec", "nsec"} and len(js[0]["measured"]) == 39
    poses = by_topic["/ground_truth/segments"][-1]
    assert poses["frame_id"] == "world" and len(poses["poses"]) == ROBOT.n_segments
    assert set(poses["poses"][0]) == {"position", "orientation"}
    assert set(poses["poses"][0]["orientation"]) == {"x", "y", "z", "w"}
    (walls,) = by_topic["/ground_truth/walls"]
    (entity,) = walls["entities"]
    assert entity["frame_id"] == "world" and len(entity["lines"]) == 2
    line = entity["lines"][0]
    assert line["type"] == 0 and {"x", "y", "z"} == set(line["points"][0])  # LINE_STRIP
    for key in ("pose", "thickness", "scale_invariant", "color", "colors", "indices"):
        assert key in line


def test_chunks_hold_about_one_second(tmp_path: Path) -> None:
    write_log(tmp_path / "c.mcap", duration=5.0, rate=100.0)
    with open(tmp_path / "c.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in chunks]
    assert len(chunks) >= 5 and max(spans) <= 1.0


# ---------------------------------------------------------------- ground truth
def test_ground_truth_rate_and_last_sample(tmp_path: Path) -> None:
    samples = write_log(tmp_path / "g.mcap", duration=3.0, rate=48.0, ground_truth_rate_hz=10.0)
    gt = read_ground_truth(tmp_path / "g.mcap")
    assert gt is not None
    assert gt.t[-1] == pytest.approx(samples[-1].t, abs=1e-9)  # always the last sample
    gaps = np.diff(gt.t)
    assert gaps.max() <= 0.1 + 1e-9  # at least 10 Hz everywhere
    assert gt.t.size <= len(samples) / 3  # but not every 48 Hz sample (12 Hz here)
    t = np.array([s.t for s in samples])
    truth = np.array([s.segment_poses for s in samples])[np.searchsorted(t, gt.t - 1e-9)]
    err = gt.segment_poses - truth
    err[..., 2] = (err[..., 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(err[..., :2]).max() <= 5e-6 + 1e-12 and np.abs(err[..., 2]).max() < 1e-5
    assert len(gt.walls) == 2 and np.allclose(gt.walls[0], synthetic_walls()[0])
    assert gt.tube["seed"] == 0


def test_strip_ground_truth_keeps_what_the_estimator_sees(log, tmp_path: Path) -> None:
    path, _ = log
    stripped = runlog.strip_ground_truth(path, tmp_path / "stripped.mcap")
    a, b = read_run(path), read_run(stripped)
    for name in ("t", "measured", "commanded", "mask"):
        assert np.array_equal(getattr(a, name), getattr(b, name))
    assert (a.robot, a.gait, a.prior) == (b.robot, b.gait, b.prior)
    assert read_ground_truth(stripped) is None
    with open(stripped, "rb") as f:
        reader = make_reader(f)
        topics = {c.topic for c in reader.get_summary().channels.values()}
        names = {m.name for m in reader.iter_metadata()}
    assert topics == {"/joint_states"} and "tube" not in names and "prior" in names


# ---------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "case",
    [
        "not_mcap",
        "empty",
        "truncated",
        "missing_topic",
        "missing_metadata",
        "malformed_metadata",
        "malformed_prior",
        "wrong_schema",
        "missing_field",
        "field_lengths",
        "non_finite",
        "backwards",
        "repeated",
        "no_messages",
        "not_json",
        "corrupt",
    ],
)
def test_each_bad_input_has_its_one_line_message(case: str, tmp_path: Path) -> None:
    path, fragment = bad_inputs(tmp_path)[case]
    with pytest.raises(LogError) as err:
        read_run(path)
    message = str(err.value)
    assert fragment in message and "\n" not in message and str(path) in message


def test_good_raw_log_reads(tmp_path: Path) -> None:
    """The bad-input helper is sound: the same file without the defect reads."""
    run = read_run(raw_log(tmp_path / "ok.mcap", GOOD))
    assert run.n_samples == 5 and np.all(run.measured == 0.1) and run.t.tolist() == [0, 1, 2, 3, 4]


def test_unchunked_log_from_another_writer_reads(tmp_path: Path) -> None:
    run = read_run(raw_log(tmp_path / "flat.mcap", GOOD, chunked=False))
    assert run.n_samples == 5 and np.all(run.commanded == 0.2)
    copy = runlog.strip_ground_truth(tmp_path / "flat.mcap", tmp_path / "copy.mcap")
    assert np.array_equal(read_run(copy).t, run.t)


def test_truncated_file_reads_up_to_its_last_chunk(tmp_path: Path) -> None:
    samples = write_log(tmp_path / "t.mcap", duration=6.0, rate=48.0)
    data = (tmp_path / "t.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError, match="use --allow-truncated"):
        read_run(cut)
    run = read_run(cut, allow_truncated=True)
    assert run.truncated and len(run.warnings) == 1 and "truncated" in run.warnings[0]
    assert 48 <= run.n_samples < len(samples)  # whole chunks of ~1 s
    assert np.array_equal(run.measured, np.array([s.measured for s in samples[: run.n_samples]]))
