"""The odometry consistency gate on contour matches (chi-square on the innovation)."""

from __future__ import annotations

import numpy as np

from proprioslam.match import Match, MatchConfig, contour_bend, gate_against_odometry


def _match(rel, guess, sigma_xy=0.01, sigma_th=0.005, accepted=True, reason="ok") -> Match:
    cov = np.diag([sigma_xy**2, sigma_xy**2, sigma_th**2])
    return Match(
        i=0,
        j=1,
        rel=np.asarray(rel, float),
        cov=cov,
        cost=0.0,
        accepted=accepted,
        reason=reason,
        guess=np.asarray(guess, float),
    )


def test_consistent_match_passes_with_its_chi2():
    guess = np.array([1.0, 0.2, 0.1])
    m = _match(guess + [0.01, 0.0, 0.0], guess)
    odo = np.diag([0.01**2, 0.01**2, 0.005**2])
    gate_against_odometry(m, odo, MatchConfig())
    assert m.accepted and m.reason == "ok"
    # 1 cm along a direction with 1 cm + 1 cm variance: chi2 = 0.01^2 / 2e-4 = 0.5
    assert abs(m.innovation_chi2 - 0.5) < 1e-3


def test_match_sliding_along_a_bend_is_rejected():
    # 10 cm along x with 3 cm rotation-coupled error, covariances of a few millimetres
    guess = np.array([0.9, 0.0, 0.0])
    m = _match([1.0, 0.0, 0.03], guess)
    gate_against_odometry(m, np.diag([0.005**2, 0.005**2, 0.003**2]), MatchConfig())
    assert not m.accepted
    assert m.reason.startswith("odometry disagrees")
    assert m.innovation_chi2 > MatchConfig().max_innovation_chi2


def test_threshold_is_the_config_value_and_rejections_keep_their_reason():
    guess = np.zeros(3)
    odo = np.diag([0.01**2, 0.01**2, 0.01**2])
    m = _match([0.04, 0.0, 0.0], guess)  # chi2 = 0.0016 / 2e-4 = 8
    gate_against_odometry(m, odo, MatchConfig(max_innovation_chi2=7.0))
    assert not m.accepted
    m = _match([0.04, 0.0, 0.0], guess)
    gate_against_odometry(m, odo, MatchConfig(max_innovation_chi2=9.0))
    assert m.accepted
    m = _match([0.5, 0.0, 0.0], guess, accepted=False, reason="residual rms 0.05 m > 0.03 m")
    gate_against_odometry(m, odo, MatchConfig())
    assert m.reason.startswith("residual rms") and m.innovation_chi2 > 1000


def test_contours_spanning_a_bend_are_not_used():
    guess = np.zeros(3)
    odo = np.diag([0.01**2, 0.01**2, 0.01**2])
    m = _match([0.001, 0.0, 0.0], guess)
    gate_against_odometry(m, odo, MatchConfig(max_bend_rad=0.2), bend_rad=0.5)
    assert not m.accepted and m.reason.startswith("contours bend 0.50")
    m = _match([0.001, 0.0, 0.0], guess)
    gate_against_odometry(m, odo, MatchConfig(max_bend_rad=0.2), bend_rad=0.1)
    assert m.accepted


def test_contour_bend_of_an_arc_is_its_turning_angle():
    th = np.linspace(0.0, 0.7, 50)
    arc = np.c_[3.0 * np.sin(th), 3.0 * (1.0 - np.cos(th))]
    # segment headings run from th[0] + dth/2 to th[-1] - dth/2
    assert abs(contour_bend(arc) - 0.7 * 48 / 49) < 1e-9
    assert contour_bend(np.c_[np.linspace(0, 2, 20), np.zeros(20)]) < 1e-12
