"""Stride matching (sim.stride_matching): the apex offset, the controller law, the gait switch.

Known answers: apexes shifted by a known distance along straight and curved walls; the
controller's measurement on a kinematic concertina against the offset its true poses give;
the sigma2 step for a given offset. The slow test runs the controller in the simulator.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from synthetic_concertina import make_concertina

from proprioslam.robot import RobotModel
from sim.gait import GAITS, GaitConfig, commanded_angles, gait_config
from sim.stride_matching import (
    StrideMatcher,
    StrideMatchingConfig,
    apex_offset,
    apexes_world,
    true_apex_offsets,
)

ROBOT = RobotModel()


def _straight_walls(shift: float, spacing: float = 0.8, heading: float = 0.0):
    """Peaks at x = 0, 0.8, ... on y = +0.2 and troughs half a spacing later on y = -0.2,
    shifted by ``shift`` along the walls, in a frame turned by ``heading``."""
    peaks = np.stack([np.arange(4) * spacing + shift, np.full(4, 0.2)], axis=1)
    troughs = np.stack([np.arange(4) * spacing + 0.5 * spacing + shift, np.full(4, -0.2)], axis=1)
    c, s = math.cos(heading), math.sin(heading)
    rot = np.array([[c, -s], [s, c]])
    return peaks @ rot.T, troughs @ rot.T


@pytest.mark.parametrize("heading", [0.0, 1.1, -2.5])
@pytest.mark.parametrize(
    ("shift", "expected"), [(0.0, 0.0), (0.05, 0.05), (-0.12, -0.12), (0.7, -0.1), (0.83, 0.03)]
)
def test_apex_offset_is_the_shift_to_the_nearest_old_apex(
    shift: float, expected: float, heading: float
) -> None:
    old = _straight_walls(0.0, heading=heading)
    new = _straight_walls(shift, heading=heading)
    assert apex_offset(old, new) == pytest.approx(expected, abs=1e-12)


def test_apex_offset_follows_a_bend() -> None:
    """Apexes on two concentric circles (a bend of radius 2 m), moved 6 cm along the arc."""
    radius, half_width, spacing = 2.0, 0.2, 0.8

    def walls(arc_shift: float):
        s_left = np.arange(4) * spacing + arc_shift
        s_right = s_left + 0.5 * spacing
        left = (radius - half_width) * np.stack(
            [np.sin(s_left / radius), 1 - np.cos(s_left / radius)], axis=1
        )
        right = (radius + half_width) * np.stack(
            [np.sin(s_right / radius), 1 - np.cos(s_right / radius)], axis=1
        )
        return left, right

    got = apex_offset(walls(0.0), walls(0.06))
    # along the chord of the two neighbours: the arc shift to within its sagitta's share
    assert got == pytest.approx(0.06, abs=0.002)
    assert apex_offset(walls(0.0), walls(-0.06)) == pytest.approx(-0.06, abs=0.002)


def test_apex_offset_skips_apexes_without_a_partner() -> None:
    old = _straight_walls(0.0)
    new = tuple(np.vstack([w, w[-1] + [2.0, 0.0]]) for w in _straight_walls(0.02))
    assert apex_offset(old, new) == pytest.approx(0.02)  # the new end apexes have no partner
    assert apex_offset((old[0][:1], old[1][:1]), new) is None  # one old apex: no wall direction


def test_matcher_measures_what_the_true_poses_give_on_a_kinematic_concertina() -> None:
    """The controller's own measurement (motion model + sinusoid features) against the offset
    the exactly known poses give, at every cycle end of a noise-free synthetic concertina."""
    hold_s, move_s = 1.0, 2.0
    syn = make_concertina(cycles=3, hold_s=hold_s, move_s=move_s, amplitude_rad=math.radians(50))
    run = syn.run
    n_hold = int(round(hold_s * 50.0))
    n_cycle = 2 * n_hold + 2 * int(round(move_s * 50.0))
    ends = [c * n_cycle + n_hold - 1 for c in range(1, 4)]  # inside each next cycle's first hold
    matcher = StrideMatcher(ROBOT, sigma2=9.0, cfg=StrideMatchingConfig(rest_average_s=0.3))
    true_prev = apexes_world(run.measured[n_hold - 1], syn.true_poses[n_hold - 1], ROBOT)
    expected = []
    for k in range(run.t.size):
        matcher.add(run.t[k], run.measured[k], run.mask[k])
        if k in ends:
            matcher.cycle_done()
            true_new = apexes_world(run.measured[k], syn.true_poses[k], ROBOT)
            expected.append(apex_offset(true_prev, true_new))
            true_prev = true_new
    got = matcher.offset_history
    assert len(got) == 3 and all(g is not None for g in got)
    assert all(abs(e) > 0.01 for e in expected)  # a real offset, not a trivial zero
    np.testing.assert_allclose(got, expected, atol=1e-3)


def _matcher_returning(offsets: list[float | None], **cfg: float) -> StrideMatcher:
    m = StrideMatcher(ROBOT, sigma2=9.0, cfg=StrideMatchingConfig(**cfg))
    queue = list(offsets)
    m._measure = lambda a, b: queue.pop(0)  # type: ignore[method-assign]
    return m


def _feed_cycle(m: StrideMatcher, t0: float) -> None:
    for k in range(30):
        m.add(t0 + k / 48.0, np.zeros(ROBOT.n_joints), np.ones(ROBOT.n_joints))


def test_controller_steps_sigma2_by_gain_times_offset_over_the_sensitivity() -> None:
    m = _matcher_returning([-0.12, 0.035, None, 0.5, -0.5], gain=0.5, max_step=1.5)
    sigma = []
    for c in range(5):
        _feed_cycle(m, 10.0 * c)
        sigma.append(m.cycle_done())
    # -0.12 m (the step falls short): a narrower band, 0.5 * 0.12 / 0.07 = 0.857 lower
    assert sigma[0] == pytest.approx(9.0 - 0.5 * 0.12 / 0.07)
    assert sigma[1] == pytest.approx(sigma[0] + 0.5 * 0.035 / 0.07)
    assert sigma[2] == sigma[1]  # not measured: unchanged
    assert sigma[3] == pytest.approx(sigma[2] + 1.5)  # clipped to max_step
    assert sigma[4] == pytest.approx(sigma[3] - 1.5)
    assert m.sigma2_history == [9.0, *sigma[:4]]  # the value each cycle ran with
    assert m.offset_history == [-0.12, 0.035, None, 0.5, -0.5]


def test_controller_holds_the_target_offset() -> None:
    m = _matcher_returning([-0.06, -0.10], gain=0.5, target_offset_m=-0.06)
    _feed_cycle(m, 0.0)
    assert m.cycle_done() == 9.0  # at the target: unchanged
    _feed_cycle(m, 10.0)
    assert m.cycle_done() == pytest.approx(9.0 - 0.5 * 0.04 / 0.07)


def test_controller_keeps_sigma2_within_bounds() -> None:
    m = _matcher_returning([-0.4] * 6, gain=1.0, max_step=3.0, sigma2_min=6.0)
    for c in range(6):
        _feed_cycle(m, 10.0 * c)
        m.cycle_done()
    assert m.sigma2 == 6.0


@pytest.mark.parametrize(
    "bad",
    [
        {"gain": 0.0},
        {"gain": 1.5},
        {"gain": math.nan},
        {"stride_per_sigma2_m": 0.07},
        {"sigma2_min": 9.0, "sigma2_max": 8.0},
        {"max_step": 0.0},
        {"target_offset_m": 0.5},
    ],
)
def test_bad_controller_settings_are_errors(bad: dict) -> None:
    with pytest.raises(ValueError):
        StrideMatchingConfig(**bad)


def test_gait_names() -> None:
    assert gait_config() == GaitConfig()
    assert gait_config("stride-matched").stride_matching == StrideMatchingConfig()
    paper = gait_config("paper", sigma2=9.0)
    assert paper.stride_matching is None and paper.sigma1 == 5.0 and paper.sigma2 == 9.0
    assert GAITS == ("stride-matched", "paper")
    with pytest.raises(ValueError, match="unknown gait 'fast'"):
        gait_config("fast")
    with pytest.raises(ValueError, match="stride_matching"):
        GaitConfig(stride_matching={"gain": 0.5})  # type: ignore[arg-type]


def test_a_new_sigma2_at_the_reset_changes_no_command() -> None:
    """The band is empty at the reset: the last tick of a cycle under one sigma2 and the first
    ticks of the next under another command exactly the same angles (a seamless switch)."""
    n = ROBOT.n_segments
    a, b = GaitConfig(sigma2=9.0), GaitConfig(sigma2=6.5)
    period = a.cycle_time(n)
    for t in (period - 1e-6, period - 0.3, period + 1e-6, period + 0.2):
        np.testing.assert_array_equal(commanded_angles(a, n, t)[0], commanded_angles(b, n, t)[0])
    # ... while mid-cycle the two differ (sigma2 does shape the band)
    mid = 0.5 * period
    assert not np.allclose(commanded_angles(a, n, mid)[0], commanded_angles(b, n, mid)[0])


# ------------------------------------------------------------------------------- slow tests
@pytest.mark.slow
def test_stride_matching_closes_the_offset_in_a_straight_tube_at_friction_0_9() -> None:
    """Straight W 0.42 m tube, friction 0.9: the paper's mask steps 0.64 m against a ~0.79 m
    wavelength; the controller narrows the band until each stable pose's apexes land on the
    previous one's. Checked against the apexes placed with the TRUE middle-segment poses."""
    from sim.tube import TubeConfig, arc_tube
    from sim.world import SimConfig, simulate_tube

    gait = GaitConfig()
    cycles = 5
    tube = arc_tube(14.0, math.inf, 0.42, TubeConfig(wall_friction=0.9))
    samples: list = []
    result = simulate_tube(
        tube,
        ROBOT,
        gait,
        SimConfig(max_time=cycles * gait.cycle_time(ROBOT.n_segments)),
        samples.append,
        tail_s=1.0,
    )
    assert result.cycles == cycles
    assert result.cycle_sigma2[0] == 9.0 and result.cycle_sigma2[-1] < 8.0
    measured = result.cycle_apex_offset_m
    assert measured[0] < -0.1  # the paper's mask: 12-15 cm short
    assert abs(measured[-1]) < 0.02
    # the truth: apexes of the rest postures at the cycle ends, placed by the true poses
    true = true_apex_offsets(samples, ROBOT, gait.cycle_time(ROBOT.n_segments), cycles)
    assert len(true) == cycles and true[0] < -0.1  # the paper's mask, for real
    true_last = true[-1]
    assert abs(true_last) < 0.02
    assert abs(measured[-1] - true_last) < 0.005
    assert result.cycle_progress_m[-1] > result.cycle_progress_m[0] + 0.08  # a longer step
