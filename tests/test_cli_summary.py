"""The one-line summary `proprioslam map` prints: the figures a researcher looks at first."""

from __future__ import annotations

from proprioslam.cli import summary_line

BASE = {
    "n_samples": 100,
    "duration_s": 12.0,
    "n_stable_poses": 3,
    "n_matches": 2,
    "n_matches_rejected": 1,
    "path_length_raw_m": 1.5,
}


def test_without_ground_truth_only_the_estimators_counts():
    line = summary_line(BASE)
    assert line == (
        "100 samples over 12.0 s; 3 stable poses; 2 matches accepted, 1 rejected; path 1.50 m"
    )


def test_with_ground_truth_errors_and_both_free_space_figures():
    report = {
        **BASE,
        "termination_error_raw_m": 0.4,
        "termination_error_optimised_m": 0.1,
        "ate_rmse_raw_m": 0.2,
        "ate_rmse_optimised_m": 0.05,
        "free_space_iou_raw": 0.5,
        "free_space_iou_optimised": 0.8,
        "free_space_iou_se2_optimised": 0.93,
    }
    line = summary_line(report)
    assert "termination error raw 0.400 m -> optimised 0.100 m" in line
    assert line.endswith(
        "ATE 0.200 -> 0.050 m; free-space IoU 0.500 -> 0.800 (after SE(2) fit 0.930)"
    )


def test_an_undefined_free_space_figure_is_left_out():
    report = {**BASE, "free_space_iou_raw": None, "free_space_iou_optimised": 0.8}
    assert "IoU" not in summary_line(report)


def test_the_graphs_own_uncertainty_of_the_far_end_is_said_without_ground_truth():
    report = {
        **BASE,
        "final_node_position_sigma_m": 0.0634,
        "final_node_heading_sigma_rad": 0.00651,
    }
    assert summary_line(report) == (
        "100 samples over 12.0 s; 3 stable poses; 2 matches accepted, 1 rejected; path 1.50 m; "
        "last node 1-sigma 0.063 m, 6.5 mrad"
    )


def test_an_unusable_sigma_leaves_the_uncertainty_out():
    report = {**BASE, "final_node_position_sigma_m": 0.06, "final_node_heading_sigma_rad": None}
    assert "1-sigma" not in summary_line(report)
