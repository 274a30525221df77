"""The reconstruction pipeline and `proprioslam map`, end to end on the bundled log."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_run import refused_in_one_line, run_cli

from proprioslam.config import ConfigError, MapConfig, load_config
from proprioslam.pipeline import choose_nodes, replace_trajectory, run, write_outputs
from proprioslam.robot import compose, relative
from proprioslam.runlog import strip_ground_truth

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "logs" / "demo.mcap"
FIXED_OUTPUTS = {
    "trajectory_raw.tum",
    "trajectory_optimised.tum",
    "pose_graph.g2o",
    "map.geojson",
    "occupancy.png",
    "occupancy.npz",
    "report.json",
    "config.json",
    "map.mcap",
}
ALWAYS_KEYS = {
    "n_samples",
    "duration_s",
    "n_reference_points",
    "n_stable_poses",
    "n_matches",
    "n_matches_rejected",
    "path_length_raw_m",
    "timing_s",
}
GT_KEYS = {
    "termination_error_raw_m",
    "termination_error_optimised_m",
    "ate_rmse_raw_m",
    "ate_rmse_optimised_m",
    "free_space_iou_raw",
    "free_space_iou_optimised",
}

needs_demo = pytest.mark.skipif(not DEMO.is_file(), reason="logs/demo.mcap not bundled")


# ------------------------------------------------------------------ pieces, synthetic
def test_nodes_are_first_sample_stable_poses_and_last_sample() -> None:
    class P:
        def __init__(self, index: int) -> None:
            self.index = index

    nodes = choose_nodes(100, [P(10), P(40), P(99)])
    assert nodes.tolist() == [0, 10, 40, 99]


def test_replaced_trajectory_passes_through_optimised_nodes() -> None:
    rng = np.random.default_rng(1)
    steps = np.c_[np.full(200, 0.01), rng.normal(0, 0.002, 200), rng.normal(0, 0.01, 200)]
    raw = np.zeros((201, 3))
    for i, s in enumerate(steps):
        raw[i + 1] = compose(raw[i], s)
    nodes = np.array([0, 50, 120, 200])
    opt_nodes = raw[nodes] + np.array(
        [[0, 0, 0], [0.02, -0.01, 0.01], [0.05, 0.0, -0.02], [0.1, 0.03, 0.0]]
    )
    out = replace_trajectory(raw, nodes, opt_nodes)
    np.testing.assert_allclose(out[nodes], opt_nodes, atol=1e-12)
    # continuous: no step much larger than the raw steps
    assert np.max(np.linalg.norm(np.diff(out[:, :2], axis=0), axis=1)) < 0.02
    # unchanged odometry when every node is shifted by the same rigid motion
    shift = np.array([0.3, -0.2, 0.1])
    moved = replace_trajectory(raw, nodes, compose(shift, raw[nodes]))
    np.testing.assert_allclose(
        relative(moved[:-1], moved[1:]), relative(raw[:-1], raw[1:]), atol=1e-9
    )


def test_config_rejects_unknown_keys(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"graph": {"max_match_spam": 3}}))
    with pytest.raises(ConfigError, match="max_match_spam"):
        load_config(bad)
    good = tmp_path / "good.toml"
    good.write_text("[graph]\nmax_match_span = 3\n")
    assert load_config(good).graph.max_match_span == 3
    assert MapConfig.from_dict(MapConfig().to_dict()) == MapConfig()


@pytest.mark.parametrize(
    ("section", "key"),
    [
        ("contour", "walls"),
        ("contour", "centre"),
        ("contour", "apex"),
        ("match", "optimiser"),
        ("graph", "method"),
        ("graph", "robust"),
    ],
)
def test_config_refuses_an_unknown_choice_when_read(tmp_path: Path, section: str, key: str) -> None:
    """A typo in a choice fails at load time with one line, not in the middle of a run."""
    bad = tmp_path / "bad.toml"
    bad.write_text(f'[{section}]\n{key} = "bogus"\n')
    with pytest.raises(ConfigError, match=f"bad value in \\[{section}\\].*bogus") as exc:
        load_config(bad)
    assert "\n" not in str(exc.value)


# ------------------------------------------------------------------ the bundled log
@pytest.fixture(scope="module")
def demo_outputs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Map the bundled log, and the same log stripped of ground truth."""
    if not DEMO.is_file():
        pytest.skip("logs/demo.mcap not bundled")
    base = tmp_path_factory.mktemp("demo")
    with_gt = write_outputs(run(DEMO), base / "with_gt")
    stripped = strip_ground_truth(DEMO, base / "no_gt.mcap")
    without_gt = write_outputs(run(stripped), base / "without_gt")
    return with_gt, without_gt


@needs_demo
def test_map_writes_every_fixed_output(demo_outputs: tuple[Path, Path]) -> None:
    with_gt, without_gt = demo_outputs
    assert {p.name for p in without_gt.iterdir()} == FIXED_OUTPUTS
    # with ground truth in the log, evaluation adds the true trajectory (for evo and friends)
    assert {p.name for p in with_gt.iterdir()} == FIXED_OUTPUTS | {"trajectory_ground_truth.tum"}
    report = json.loads((with_gt / "report.json").read_text())
    assert ALWAYS_KEYS | GT_KEYS <= set(report)
    bare = json.loads((without_gt / "report.json").read_text())
    assert ALWAYS_KEYS <= set(bare) and not (GT_KEYS & set(bare))
    assert report["n_stable_poses"] >= 3 and report["n_matches"] >= 2
    assert 0 <= report["n_matches_cycle_confirmed"] <= report["n_matches"]
    assert 0 <= report["n_odometry_slipped"] <= report["n_matches_cycle_confirmed"]
    # the bundled log's sensors are exact: the noise estimate is near its floor, far below
    # the 1.5 mrad the window variance used to report
    assert 1e-4 <= report["joint_noise_rad"] < 5e-4
    assert report["slip_sigma_m"] >= 0.0013
    tum = np.loadtxt(with_gt / "trajectory_optimised.tum")
    assert tum.shape == (report["n_samples"], 8)
    np.testing.assert_allclose(tum[:, 3], 0.0)  # planar: z = 0
    np.testing.assert_allclose(np.linalg.norm(tum[:, 4:], axis=1), 1.0, atol=1e-9)


@needs_demo
def test_ground_truth_tum_is_the_first_pose_frame_of_the_ate(
    demo_outputs: tuple[Path, Path],
) -> None:
    """trajectory_ground_truth.tum is in the estimator's frame, so a TUM tool comparing it with
    the estimate unaligned gets report.json's first-pose-aligned ATE; no file without GT."""
    from proprioslam.evaluation.metrics import evaluate_trajectory

    with_gt, without_gt = demo_outputs
    assert not (without_gt / "trajectory_ground_truth.tum").exists()

    def load(path: Path) -> tuple[np.ndarray, np.ndarray]:
        a = np.loadtxt(path)
        return a[:, 0], np.column_stack([a[:, 1], a[:, 2], 2 * np.arctan2(a[:, 6], a[:, 7])])

    t_gt, gt = load(with_gt / "trajectory_ground_truth.tum")
    t_est, est = load(with_gt / "trajectory_optimised.tum")
    assert t_gt[0] == t_est[0]
    np.testing.assert_allclose(gt[0], [0.0, 0.0, 0.0], atol=1e-8)
    report = json.loads((with_gt / "report.json").read_text())
    errors = evaluate_trajectory(t_est, est, t_gt, gt)
    assert errors.ate_rmse_m == pytest.approx(report["ate_rmse_optimised_m"], abs=1e-7)
    # unaligned: the same number, since both start at the origin of one frame
    diff = est[np.isin(t_est, t_gt), :2] - gt[np.isin(t_gt, t_est), :2]
    unaligned = float(np.sqrt(np.mean(np.sum(diff**2, axis=1))))
    assert unaligned == pytest.approx(errors.ate_rmse_m, rel=0.05)


@needs_demo
def test_report_gives_the_graphs_chi2_by_factor_and_its_dof() -> None:
    result = run(DEMO, evaluate=False)
    report = result.report()
    residuals = result.graph.residuals()
    by_tag: dict[str, float] = {}
    for r in residuals:
        by_tag[r.tag] = by_tag.get(r.tag, 0.0) + r.chi2
    assert report["graph_chi2_by_factor"] == pytest.approx(by_tag)
    assert set(by_tag) == {"prior", "odometry", "match"}
    n_factors = 1 + (report["n_nodes"] - 1) + report["n_matches"]
    assert len(residuals) == n_factors
    assert report["graph_dof"] == 3 * n_factors - 3 * report["n_nodes"]
    last = result.node_covariances[-1]
    assert report["final_node_heading_sigma_rad"] == pytest.approx(math.sqrt(last[2, 2]))
    sigma_xy = math.sqrt(last[0, 0] + last[1, 1])
    assert report["final_node_position_sigma_m"] == pytest.approx(sigma_xy)
    assert "nees_heading_optimised" not in report  # needs ground truth


@needs_demo
def test_node_nees_uses_the_graphs_marginals() -> None:
    """Wiring: the report's NEES are the marginals' (four times the covariance: a quarter)."""
    from proprioslam.evaluation.report import evaluate_result

    result = run(DEMO, evaluate=False)
    result.free_space_optimised = result.free_space_raw  # the map figures are not under test
    base = evaluate_result(result)
    assert base["nees_heading_optimised"] > 0 and base["nees_position_optimised"] > 0
    result.node_covariances = 4.0 * result.node_covariances
    wider = evaluate_result(result)
    for key in ("nees_heading_optimised", "nees_position_optimised"):
        assert wider[key] == pytest.approx(base[key] / 4.0, rel=1e-9), key


@needs_demo
def test_estimate_is_identical_without_ground_truth(demo_outputs: tuple[Path, Path]) -> None:
    """Layering rule 2: the estimator never looks at ground truth."""
    with_gt, without_gt = demo_outputs
    for name in ("trajectory_raw.tum", "trajectory_optimised.tum", "pose_graph.g2o", "map.geojson"):
        assert (with_gt / name).read_bytes() == (without_gt / name).read_bytes(), name
    np.testing.assert_array_equal(
        np.load(with_gt / "occupancy.npz")["grid"], np.load(without_gt / "occupancy.npz")["grid"]
    )
    a = json.loads((with_gt / "report.json").read_text())
    b = json.loads((without_gt / "report.json").read_text())
    for key in set(b) - {"timing_s", "log_path"}:
        assert a[key] == b[key], key


@needs_demo
def test_optimisation_improves_on_the_raw_estimate(demo_outputs: tuple[Path, Path]) -> None:
    report = json.loads((demo_outputs[0] / "report.json").read_text())
    assert report["termination_error_optimised_m"] <= report["termination_error_raw_m"]
    assert report["ate_rmse_optimised_m"] <= report["ate_rmse_raw_m"]
    assert report["free_space_iou_optimised"] >= 0.8


@needs_demo
def test_pose_graph_reloads_in_gtsam(demo_outputs: tuple[Path, Path]) -> None:
    import gtsam

    graph, values = gtsam.readG2o(str(demo_outputs[0] / "pose_graph.g2o"), False)
    report = json.loads((demo_outputs[0] / "report.json").read_text())
    assert values.size() == report["n_nodes"]
    assert graph.size() >= report["n_nodes"] - 1 + report["n_matches"]


# ------------------------------------------------------------------ the CLI's errors
def test_map_refuses_missing_log_without_a_traceback(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    result = run_cli(capsys, "map", tmp_path / "nope.mcap", "--out", out)
    refused_in_one_line(result, out)


def test_map_refuses_a_file_that_is_not_mcap(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_text("this is not a log\n")
    out = tmp_path / "out"
    result = run_cli(capsys, "map", junk, "--out", out)
    assert "error:" in refused_in_one_line(result, out)


def test_map_refuses_an_existing_folder_and_bad_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    result = run_cli(capsys, "map", DEMO, "--out", out)
    assert result.exit_code != 0 and "--force" in result.output
    cfg = tmp_path / "c.json"
    cfg.write_text("{not json")
    result = run_cli(capsys, "map", DEMO, "--out", tmp_path / "o2", "--config", cfg)
    assert result.exit_code != 0 and "cannot parse config" in result.output
    assert not (tmp_path / "o2").exists()


@needs_demo
def test_map_command_in_a_real_process(tmp_path: Path) -> None:
    """The console entry point end to end: one summary line, the folder, exit 0."""
    out = tmp_path / "demo"
    exe = shutil.which("proprioslam", path=str(Path(sys.executable).parent))
    assert exe is not None
    cfg = tmp_path / "c.toml"
    cfg.write_text("[graph]\nmax_match_span = 1\n")
    proc = subprocess.run(
        [exe, "map", str(DEMO), "--out", str(out), "--config", str(cfg)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    assert "stable poses" in proc.stdout and "termination error" in proc.stdout
    assert json.loads((out / "config.json").read_text())["graph"]["max_match_span"] == 1


def test_composed_odometry_covariance_matches_monte_carlo() -> None:
    """Body-frame errors of a ⊕ b, independent a and b: the adjoint formula, checked by sampling."""
    from proprioslam.pipeline import compose_with_covariance

    rng = np.random.default_rng(7)
    a, b = np.array([0.4, -0.1, 0.3]), np.array([0.7, 0.2, -0.5])
    cov_a = np.diag([2e-6, 1e-6, 4e-6])
    cov_b = np.array([[1e-6, 2e-7, 0.0], [2e-7, 3e-6, 1e-7], [0.0, 1e-7, 2e-6]])
    c, cov_c = compose_with_covariance(a, cov_a, b, cov_b)
    np.testing.assert_allclose(c, compose(a, b))
    n = 200_000
    da = rng.multivariate_normal(np.zeros(3), cov_a, n)
    db = rng.multivariate_normal(np.zeros(3), cov_b, n)
    noisy = compose(compose(a, da), compose(b, db))
    err = relative(np.broadcast_to(c, noisy.shape), noisy)
    np.testing.assert_allclose(np.cov(err.T), cov_c, rtol=0.03, atol=2e-8)
