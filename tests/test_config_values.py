"""Config values a person types wrong fail when the config is read, in one line; a log the
config leaves nothing to map in fails with one line too (no traceback, no output folder)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from cli_run import refused_in_one_line, run_cli

from proprioslam.config import ConfigError, MapConfig, load_config
from proprioslam.pipeline import MapError, run

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "logs" / "demo.mcap"


@pytest.mark.parametrize(
    ("section", "key", "value", "says"),
    [
        ("motion_model", "joint_noise_rad", "x", "a number or null"),
        ("graph", "max_match_span", 2.5, "an integer"),
        ("graph", "cycle_confirmation", 1, "true or false"),
        ("match", "restarts", [[0.1, 0.0]], "a list of lists"),
        ("match", "nm_initial_step", 0.05, "a list of numbers"),
        ("contour", "apex", 3, "a string"),
        ("stable_pose", "window", True, "an integer"),
        ("contact", "apex_only", "yes", "true or false"),
    ],
)
def test_a_value_of_the_wrong_type_is_refused_when_read(
    tmp_path: Path, section: str, key: str, value: object, says: str
) -> None:
    assert key in MapConfig().to_dict()[section]
    path = tmp_path / "c.json"
    path.write_text(json.dumps({section: {key: value}}))
    with pytest.raises(ConfigError, match=f"bad value in \\[{section}\\]: {key} must be {says}"):
        load_config(path)


def test_nan_is_refused_and_inf_and_null_pass_where_they_mean_something() -> None:
    with pytest.raises(ConfigError, match="spacing_m must not be NaN"):
        MapConfig.from_dict({"contour": {"spacing_m": math.nan}})
    cfg = MapConfig.from_dict(
        {
            "motion_model": {"slip_reject_m": math.inf, "joint_noise_rad": None},
            "graph": {"robust": None},
        }
    )
    assert cfg.motion_model.slip_reject_m == math.inf and cfg.graph.robust is None


def test_numbers_become_floats_and_lists_tuples_so_a_written_config_reads_back_equal() -> None:
    cfg = MapConfig.from_dict({"match": {"max_rms_m": 1, "restarts": [[0.1, 0, 0]]}})
    assert isinstance(cfg.match.max_rms_m, float)
    assert cfg.match.restarts == ((0.1, 0.0, 0.0),)
    written = json.loads(json.dumps(MapConfig().to_dict()))  # as config.json holds it
    assert MapConfig.from_dict(written) == MapConfig()


@pytest.mark.parametrize(
    ("section", "values", "says"),
    [
        ("contour", {"spacing_m": 0.0}, "spacing_m must be 0.001-0.5 m"),
        ("contour", {"spacing_m": 1e-12}, "spacing_m must be 0.001-0.5 m"),
        ("contour", {"body_samples_per_segment": 0}, "body_samples_per_segment must be >= 1"),
        ("match", {"k": 0}, "k must be at least 1"),
        ("match", {"k": 10**6}, "k must be at most 1000"),
        ("match", {"lsq_max_nfev": 0}, "lsq_max_nfev must be at least 1"),
        ("match", {"correlation_length_m": 0.0}, "correlation_length_m must be > 0"),
        ("match", {"degenerate_sigma": 0.0}, "degenerate_sigma must be > 0"),
        ("match", {"control_point_bend_rad": 0.0}, "control_point_bend_rad must be > 0"),
        ("grid", {"max_cells": 0}, "max_cells must be >= 1"),
    ],
)
def test_a_value_out_of_range_is_refused_when_read(section: str, values: dict, says: str) -> None:
    with pytest.raises(ConfigError, match=says) as exc:
        MapConfig.from_dict({section: values})
    assert "\n" not in str(exc.value)


needs_demo = pytest.mark.skipif(not DEMO.is_file(), reason="logs/demo.mcap not bundled")


@needs_demo
def test_a_config_that_finds_no_reference_point_is_a_map_error() -> None:
    """A mask threshold no sample reaches leaves no anchor, so no odometry: say so (the pose
    graph used to fail on an edge without uncertainty, as a traceback)."""
    cfg = MapConfig.from_dict({"motion_model": {"mask_threshold": 2.0}})
    with pytest.raises(MapError, match="no reference points in the log"):
        run(DEMO, cfg, evaluate=False)


@needs_demo
def test_a_grid_over_its_cell_limit_is_a_map_error() -> None:
    cfg = MapConfig.from_dict({"grid": {"max_cells": 10}})
    with pytest.raises(MapError, match="occupancy grid of .* exceeds 10 cells"):
        run(DEMO, cfg, evaluate=False)


@needs_demo
def test_map_says_it_in_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[motion_model]\nvariance_threshold = 1e-12\n")
    out = tmp_path / "out"
    result = run_cli(capsys, "map", DEMO, "--out", out, "--config", cfg)
    assert result.exit_code == 1
    assert refused_in_one_line(result, out).startswith("error: no reference points")
