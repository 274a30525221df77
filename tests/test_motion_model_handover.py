"""The optional pose-continuous hand-over of the motion model's trace
(`MotionModelConfig.continuous_handover`): when reference points leave the pose fit, the pose
does not jump although the remaining ones disagree with the leaving ones."""

from __future__ import annotations

import dataclasses

import numpy as np

from proprioslam.config import MapConfig
from proprioslam.motion_model import MotionModelConfig, _trace

N, NJ, LEAVE = 120, 6, 80


def _still_body_with_creep(creep_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Six anchored joints of a robot that never moves; joint 2 creeps ``creep_m`` along x over
    samples 40-49 (relative to the others, as anchors do) and leaves the fit at sample 80."""
    rng = np.random.default_rng(5)
    base = rng.uniform(-0.4, 0.4, size=(NJ, 2))
    body = np.repeat(base[None], N, axis=0)
    body[:, 2, 0] += creep_m * np.clip((np.arange(N) - 40) / 10.0, 0.0, 1.0)
    active = np.ones((N, NJ), dtype=bool)
    active[LEAVE:, 2] = False
    return body, active


def _jump(poses: np.ndarray) -> float:
    d = poses[LEAVE] - poses[LEAVE - 1]
    return float(np.hypot(d[0], d[1]) + abs(d[2]))


def test_without_it_the_pose_jumps_when_a_disagreeing_reference_point_leaves():
    body, active = _still_body_with_creep(0.02)
    tr = _trace(np.arange(N) / 48.0, body, active, max_average=24)
    assert _jump(tr.poses) > 0.002  # the fit snaps from six points to the five that agree


def test_with_it_the_pose_is_continuous_at_the_hand_over():
    body, active = _still_body_with_creep(0.02)
    tr = _trace(np.arange(N) / 48.0, body, active, max_average=24, continuous_handover=True)
    assert _jump(tr.poses) < 1e-12
    assert np.abs(tr.poses[LEAVE:] - tr.poses[LEAVE]).max() < 1e-12  # and stays put
    assert tr.fit_set[LEAVE:, 2].sum() == 0 and tr.fit_set[LEAVE:].sum(axis=1).min() == 5
    # before the hand-over nothing differs
    off = _trace(np.arange(N) / 48.0, body, active, max_average=24)
    assert np.array_equal(tr.poses[:LEAVE], off.poses[:LEAVE])
    # the sample is marked, for the covariance replay; without the option nothing is
    assert np.flatnonzero(tr.handed_over).tolist() == [LEAVE]
    assert not off.handed_over.any()


def test_agreeing_reference_points_leave_without_any_change():
    body, active = _still_body_with_creep(0.0)
    on = _trace(np.arange(N) / 48.0, body, active, max_average=24, continuous_handover=True)
    off = _trace(np.arange(N) / 48.0, body, active, max_average=24)
    assert np.abs(on.poses - off.poses).max() < 1e-12


def test_it_is_on_by_default_and_a_config_setting():
    assert MotionModelConfig().continuous_handover is True
    cfg = MapConfig()
    cfg.motion_model = dataclasses.replace(cfg.motion_model, continuous_handover=False)
    back = MapConfig.from_dict(cfg.to_dict())
    assert back.motion_model.continuous_handover is False
