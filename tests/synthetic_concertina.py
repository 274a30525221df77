"""A kinematic concertina with no physics, with exactly known anchors (a test helper).

The body is a sinusoid (optionally bent to a constant curvature: a curved tube) split per cycle
into a head block, a middle block and a tail block of joints. One gait cycle:

1. hold: nothing moves; head and tail blocks anchored (mask 1);
2. extend: the tail block is anchored, held exactly fixed in the world; the middle block's
   amplitude shrinks, so the body lengthens and the head block rides forward (mask < 1 there);
3. hold again;
4. contract: the head block is anchored; the middle block's amplitude grows back and the tail
   block is pulled forward.

Block boundaries change from cycle to cycle (seeded), so different joints serve as reference
points. An optional *gap* phase slides the whole body rigidly with every mask below 1 (the
anchors let go): no reference point can be active, the true pose moves by ``gap_slide_m``.

Everything an estimator may see comes out as a ``Run``-like namespace; the truth (robot pose per
sample, which joints are fixed in the world) comes alongside.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from proprioslam.robot import RobotModel, compose, invert, relative

MOVING_MASK = 0.4  # the mask value on joints that are not anchored


@dataclass
class SyntheticConcertina:
    run: SimpleNamespace  # t, measured, commanded, mask, robot, gait, prior (the Run fields)
    true_poses: np.ndarray  # (N, 3) robot pose, world = true robot pose at sample 0
    anchored: np.ndarray  # (N, J) bool: joints held fixed in the world by construction
    still: np.ndarray  # (N, J) bool: joints that did not move in the world since last sample
    true_q: np.ndarray  # (N, J) noise-free joint angles
    gap_samples: np.ndarray  # (N,) bool: samples of the gap phase (body sliding, no anchor)
    distance_m: float  # path length of the true robot pose


def _smoothstep(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def make_concertina(
    *,
    robot: RobotModel | None = None,
    cycles: int = 3,
    curvature: float = 0.0,
    rate_hz: float = 50.0,
    amplitude_rad: float = math.radians(30.0),
    interval: float = 2.0 * math.pi / 8.0,
    low_amplitude: float = 0.3,
    hold_s: float = 1.0,
    move_s: float = 2.0,
    noise_rad: float = 0.0,
    gap_after_cycle: int | None = None,
    gap_slide_m: float = 0.05,
    seed: int = 0,
    noise_seed: int | None = None,
) -> SyntheticConcertina:
    """Build the synthetic run; ``curvature`` (1/m) bends the body into an arc (curved tube).

    ``seed`` draws the block boundaries, ``noise_seed`` (default: ``seed``) the joint noise, so
    one trajectory can be measured under many noise draws.
    """
    robot = robot or RobotModel()
    rng = np.random.default_rng(seed)
    nj = robot.n_joints
    j = np.arange(nj)
    base = amplitude_rad * np.sin(j * interval)
    bend = curvature * robot.segment_length
    amp = np.ones(nj)  # per-joint amplitude factor of the sinusoid
    dt = 1.0 / rate_hz
    n_hold = max(int(round(hold_s * rate_hz)), 1)
    n_move = max(int(round(move_s * rate_hz)), 2)

    qs: list[np.ndarray] = []
    masks: list[np.ndarray] = []
    poses: list[np.ndarray] = []
    anchored: list[np.ndarray] = []
    gaps: list[bool] = []
    pose = np.zeros(3)  # robot pose in the world

    def shape(a: np.ndarray) -> np.ndarray:
        # a straightened stretch spans more of the arc, so it also turns more: the body then
        # progresses along the curve instead of only being bent
        return a * base + bend * (1.0 + 0.5 * (1.0 - a))

    def emit(q: np.ndarray, p: np.ndarray, anc: np.ndarray, is_gap: bool = False) -> None:
        qs.append(q.copy())
        poses.append(p.copy())
        anchored.append(anc.copy())
        masks.append(np.where(anc, 1.0, MOVING_MASK))
        gaps.append(is_gap)

    def move(block: np.ndarray, anchor_block: np.ndarray, target: float) -> None:
        """Change ``block``'s amplitude to ``target`` with ``anchor_block`` fixed in the world."""
        nonlocal pose, amp
        seg = int(np.flatnonzero(anchor_block)[len(np.flatnonzero(anchor_block)) // 2])
        # a segment whose two joints are both anchored stays put; joint seg joins seg, seg + 1
        q0 = shape(amp)
        anchor_world = compose(pose, robot.segment_poses(q0)[seg])
        start = amp.copy()
        for s in _smoothstep(np.arange(1, n_move + 1) / n_move):
            a = start.copy()
            a[block] = start[block] + (target - start[block]) * s
            q = shape(a)
            pose = compose(anchor_world, invert(robot.segment_poses(q)[seg]))
            emit(q, pose, anchor_block)
        amp = a

    def hold(anc: np.ndarray, samples: int) -> None:
        q = shape(amp)
        for _ in range(samples):
            emit(q, pose, anc)

    for c in range(cycles):
        h = int(rng.integers(9, 14))
        m = 16  # two whole wavelengths: the head and tail blocks keep their relative heading
        head = j < h
        tail = j >= h + m
        middle = ~head & ~tail
        hold(head | tail, n_hold)
        move(middle, tail, low_amplitude)
        hold(head | tail, n_hold)
        move(middle, head, 1.0)
        if gap_after_cycle is not None and c == gap_after_cycle:
            q = shape(amp)
            none = np.zeros(nj, dtype=bool)
            hold(none, n_hold)  # the anchors let go
            start = pose.copy()
            for s in _smoothstep(np.arange(1, n_move + 1) / n_move):
                pose = compose(start, np.array([gap_slide_m * s, 0.0, 0.0]))
                emit(q, pose, none, is_gap=True)
            hold(none, n_hold)
    hold((j < 12) | (j >= 27), n_hold)

    true_q = np.array(qs)
    world_poses = np.array(poses)
    true_poses = relative(world_poses[0], world_poses)  # world = robot pose at sample 0
    n = len(true_q)
    t = np.arange(n) * dt
    noise_rng = np.random.default_rng(seed if noise_seed is None else noise_seed)
    measured = true_q + noise_rng.normal(0.0, noise_rad, true_q.shape) if noise_rad > 0 else true_q

    # which joints did not move in the world (ground-truth stillness)
    jw = np.array(
        [
            robot.joint_positions(q)
            @ np.array([[math.cos(p[2]), math.sin(p[2])], [-math.sin(p[2]), math.cos(p[2])]])
            + p[:2]
            for q, p in zip(true_q, true_poses, strict=True)
        ]
    )
    moved = np.zeros((n, nj))
    moved[1:] = np.linalg.norm(np.diff(jw, axis=0), axis=-1)
    still = moved < 1e-12
    distance = float(np.sum(np.linalg.norm(np.diff(true_poses[:, :2], axis=0), axis=1)))
    run = SimpleNamespace(
        path=None,
        t=t,
        measured=measured,
        commanded=true_q.copy(),
        mask=np.array(masks),
        robot=robot,
        gait={"kind": "synthetic-inchworm", "rate_hz": rate_hz},
        prior={"width_min": 0.4, "width_max": 0.45},
        truncated=False,
        warnings=[],
    )
    return SyntheticConcertina(
        run=run,
        true_poses=true_poses,
        anchored=np.array(anchored),
        still=still,
        true_q=true_q,
        gap_samples=np.array(gaps),
        distance_m=distance,
    )
