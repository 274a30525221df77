"""`proprioslam compare` on small map output folders written here (known answers)."""

from __future__ import annotations

import json
import math
import sys
import types
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from cli_run import refused_in_one_line, run_cli
from shapely.geometry import Polygon

from proprioslam import compare
from proprioslam.compare import CompareError
from proprioslam.export import MapLayers, write_geojson, write_tum
from proprioslam.robot import compose

FULL_REPORT = {
    "n_samples": 100,
    "duration_s": 9.9,
    "n_reference_points": 12,
    "n_stable_poses": 4,
    "n_matches": 3,
    "n_matches_rejected": 1,
    "path_length_raw_m": 2.0,
    "timing_s": {"motion_model": 0.25, "pose_graph": 0.5},
    "termination_error_raw_m": 0.4567,
    "termination_error_optimised_m": 0.0516,
    "ate_rmse_raw_m": 0.2,
    "ate_rmse_optimised_m": 0.05,
    "free_space_iou_raw": 0.6,
    "free_space_iou_optimised": 0.8,
}


def square(x0: float, x1: float, y0: float = -0.2, y1: float = 0.2) -> Polygon:
    return Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)])


def make_folder(root: Path, name: str, report: dict, *, drift: float = 0.1) -> Path:
    """A map output folder written with the real writers: a straight 2 m run, raw drifting."""
    d = root / name
    d.mkdir(parents=True)
    t = np.linspace(0.0, 9.9, 100)
    x = np.linspace(0.0, 2.0, 100)
    opt = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    raw = np.column_stack([x, drift * x, np.full_like(x, math.atan(drift))])
    write_tum(d / "trajectory_raw.tum", t, raw)
    write_tum(d / "trajectory_optimised.tum", t, opt)
    layers = [
        MapLayers("raw", free_space=square(0, 2, 0.0, 0.4), trajectory=raw),
        MapLayers(
            "optimised",
            free_space=square(0, 2),
            contacts=np.array([[1.0, 0.2], [1.5, -0.2]]),
            trajectory=opt,
            contours={"peaks": [np.array([[0.0, 0.2], [2.0, 0.2]])]},
        ),
    ]
    write_geojson(d / "map.geojson", layers)
    (d / "report.json").write_text(json.dumps(report))
    return d


def test_read_tum_recovers_planar_heading(tmp_path: Path) -> None:
    t = np.array([0.0, 0.1, 0.2])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 2.5], [3.0, 4.0, -3.0]])
    write_tum(tmp_path / "a.tum", t, poses)
    t2, p2 = compare.read_tum(tmp_path / "a.tum")
    np.testing.assert_allclose(t2, t)
    np.testing.assert_allclose(p2, poses, atol=1e-9)


@pytest.mark.parametrize(
    "text, message",
    [("0 1 2 3\n", "expected 8 columns"), ("0 1 2 0 0 0 x 1\n", "not a number"), ("", "empty")],
)
def test_read_tum_rejects_bad_files(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "bad.tum").write_text(text)
    with pytest.raises(CompareError, match=message):
        compare.read_tum(tmp_path / "bad.tum")


def test_map_layers_are_told_apart_by_estimate(tmp_path: Path) -> None:
    d = make_folder(tmp_path, "a", FULL_REPORT)
    features = compare.read_map(d / "map.geojson")
    raw, opt = features.free_space["raw"], features.free_space["optimised"]
    assert raw.area == pytest.approx(0.8)
    assert opt.area == pytest.approx(0.8)
    assert raw.bounds == pytest.approx((0.0, 0.0, 2.0, 0.4))
    assert opt.bounds == pytest.approx((0.0, -0.2, 2.0, 0.2))
    np.testing.assert_allclose(features.contacts["optimised"], [[1.0, 0.2], [1.5, -0.2]])
    assert "raw" not in features.contacts


def test_load_run_reads_everything(tmp_path: Path) -> None:
    run = compare.load_run(make_folder(tmp_path, "a", FULL_REPORT, drift=0.1))
    assert run.trajectory_raw.shape == (100, 3)
    assert run.trajectory_raw[-1, 1] == pytest.approx(0.2)
    assert run.trajectory_optimised[-1, 1] == pytest.approx(0.0)
    assert run.ground_truth is None and run.notes == []


@pytest.mark.parametrize("what", ["missing", "file", "no_report", "bad_json", "list_json"])
def test_bad_folders_are_one_line_errors(tmp_path: Path, what: str) -> None:
    target = tmp_path / "x"
    if what == "file":
        target.write_text("hello")
    elif what != "missing":
        target.mkdir()
        if what == "bad_json":
            (target / "report.json").write_text("{not json")
        elif what == "list_json":
            (target / "report.json").write_text("[1, 2]")
    with pytest.raises(CompareError) as info:
        compare.load_run(target)
    assert "\n" not in str(info.value)


def test_table_puts_runs_side_by_side_and_marks_missing_figures(tmp_path: Path) -> None:
    no_gt = {k: v for k, v in FULL_REPORT.items() if "termination" not in k and "ate" not in k}
    no_gt = {k: v for k, v in no_gt.items() if "iou" not in k}
    no_gt["n_contacts"] = 7  # a figure only this run has
    runs = compare.load_runs(
        [make_folder(tmp_path, "gt", FULL_REPORT), make_folder(tmp_path, "nogt", no_gt)]
    )
    keys, rows = compare.comparison_rows(runs)
    cells = dict(zip(keys, rows, strict=True))
    # The fixed figures lead, in DESIGN.md order, then stage timings after their total.
    assert keys[:2] == ["termination_error_raw_m", "termination_error_optimised_m"]
    assert cells["termination_error_raw_m"] == ["0.4567", "-"]
    assert cells["n_contacts"] == ["-", "7"]
    assert cells["n_matches"] == ["3", "3"]
    assert cells["timing_s"] == ["0.75", "0.75"]
    assert keys.index("timing_s.pose_graph") == keys.index("timing_s") + 2


def test_duplicate_folder_names_get_distinct_columns(tmp_path: Path) -> None:
    a = make_folder(tmp_path / "seed0", "map", FULL_REPORT)
    b = make_folder(tmp_path / "seed1", "map", FULL_REPORT)
    names = [r.name for r in compare.load_runs([a, b])]
    assert names == ["seed0/map", "seed1/map"]


def test_plot_writes_png_atomically(tmp_path: Path) -> None:
    runs = compare.load_runs([make_folder(tmp_path, "a", FULL_REPORT)])
    out = tmp_path / "plots" / "cmp.png"
    compare.plot_comparison(runs, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 10_000
    assert [p.name for p in out.parent.iterdir()] == ["cmp.png"]


@dataclass
class FakeGroundTruth:
    t: np.ndarray
    segment_poses: np.ndarray
    walls: list
    tube: dict


def test_ground_truth_is_aligned_on_the_first_pose(tmp_path: Path) -> None:
    """World poses = a rigid offset of the optimised trajectory: alignment must undo it."""
    d = make_folder(tmp_path, "a", {**FULL_REPORT, "log_path": str(tmp_path / "run.mcap")})
    (tmp_path / "run.mcap").write_bytes(b"fake")
    t, est = compare.read_tum(d / "trajectory_optimised.tum")
    offset = np.array([5.0, -3.0, 1.2])
    world_mid = compose(offset, est)
    segs = np.repeat(world_mid[:, None, :], 5, axis=1)  # n = 5, middle = 2
    segs[:, 0, :2] += 10.0  # other segments must not be used
    wall = compose(offset, np.array([[0.0, 0.21, 0.0], [2.0, 0.21, 0.0]]))[:, :2]
    run = compare.load_run(d, ground_truth_reader=lambda p: FakeGroundTruth(t, segs, [wall], {}))
    assert run.ground_truth is not None
    np.testing.assert_allclose(run.ground_truth.poses, est, atol=1e-9)
    np.testing.assert_allclose(run.ground_truth.walls[0], [[0.0, 0.21], [2.0, 0.21]], atol=1e-9)
    compare.plot_comparison([run], tmp_path / "gt.png")
    assert (tmp_path / "gt.png").stat().st_size > 10_000


def test_missing_log_is_a_note_not_an_error(tmp_path: Path) -> None:
    d = make_folder(tmp_path, "a", {**FULL_REPORT, "log_path": "/nonexistent/run.mcap"})
    run = compare.load_run(d, ground_truth_reader=lambda p: pytest.fail("must not be called"))
    assert run.ground_truth is None
    assert run.notes == ["log not found: /nonexistent/run.mcap"]


def test_cli_compare_prints_table_and_writes_png(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = make_folder(tmp_path, "run_a", FULL_REPORT)
    b = make_folder(tmp_path, "run_b", {**FULL_REPORT, "termination_error_raw_m": 1.25})
    out = tmp_path / "cmp.png"
    res = run_cli(capsys, "compare", a, b, "--out", out)
    assert res.exit_code == 0, res.output
    assert "termination_error_raw_m" in res.output
    assert "1.25" in res.output and "0.4567" in res.output
    assert out.is_file()


def test_cli_compare_bad_folder_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = make_folder(tmp_path, "run_a", FULL_REPORT)
    res = run_cli(capsys, "compare", a, tmp_path / "nope")
    assert res.exit_code != 0
    assert res.output.strip().splitlines() == [f"error: not a folder: {tmp_path / 'nope'}"]
    assert "Traceback" not in res.output


def test_cli_compare_unwritable_figure_is_one_line_and_no_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = make_folder(tmp_path, "run_a", FULL_REPORT)
    out = tmp_path / "run_a" / "report.json" / "cmp.png"  # under a file
    res = run_cli(capsys, "compare", a, "--out", out)
    line = refused_in_one_line(res, out)
    assert line == f"error: cannot write {out}: {out.parent} is a file, not a folder"
    out = tmp_path / "run_a"  # a folder where the figure goes
    res = run_cli(capsys, "compare", a, "--out", out)
    assert res.exit_code == 1
    assert res.output.strip().splitlines() == [f"error: cannot write {out}: Is a directory"]
    assert not list(tmp_path.glob(".run_a*"))


def test_cli_compare_draws_ground_truth_through_the_evaluation_reader(
    tmp_path: Path, monkeypatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The CLI wires the evaluation package's reader in; here a stand-in module counts calls."""
    log = tmp_path / "run.mcap"
    log.write_bytes(b"fake")
    d = make_folder(tmp_path, "a", {**FULL_REPORT, "log_path": str(log)})
    t, est = compare.read_tum(d / "trajectory_optimised.tum")
    calls = []

    def reader(path: Path) -> FakeGroundTruth:
        calls.append(Path(path))
        return FakeGroundTruth(t, np.repeat(est[:, None, :], 3, axis=1), [], {})

    fake = types.ModuleType("proprioslam.evaluation.ground_truth")
    fake.read_ground_truth = reader
    monkeypatch.setitem(sys.modules, "proprioslam.evaluation.ground_truth", fake)
    res = run_cli(capsys, "compare", d, "--out", tmp_path / "c.png")
    assert res.exit_code == 0, res.output
    assert calls == [log]
    res = run_cli(capsys, "compare", d, "--no-ground-truth", "--out", tmp_path / "c.png")
    assert res.exit_code == 0 and calls == [log]


def test_free_space_holes_stay_open_in_the_drawing() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ring = Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], holes=[[(1, 1), (1, 3), (3, 3), (3, 1)]])
    fig, ax = plt.subplots()
    assert compare.draw_polygons(ax, ring, color="b")
    ax.set_xlim(-1, 5)
    ax.set_ylim(-1, 5)
    fig.canvas.draw()
    pixels = np.asarray(fig.canvas.buffer_rgba())

    def colour_at(x: float, y: float) -> np.ndarray:
        px, py = ax.transData.transform((x, y))
        return pixels[pixels.shape[0] - int(py), int(px), :3]

    assert colour_at(0.5, 0.5).tolist() == [0, 0, 255]  # the ring is filled
    assert colour_at(2.0, 2.0).tolist() == [255, 255, 255]  # the hole is not
    assert not compare.draw_polygons(ax, None) and not compare.draw_polygons(ax, Polygon())
    plt.close(fig)
