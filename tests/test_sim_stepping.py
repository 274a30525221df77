"""One `stepSimulation` per control tick (Bullet's substeps): what the simulator relies on.

`sim.world` hands Bullet a whole control tick and lets it run the ``steps_per_tick`` physics
steps itself. That is only the same physics as one call per step if Bullet (a) runs exactly
that many substeps of exactly ``dt``, (b) keeps an applied force on for all of them, and
(c) caps a servo's torque at what we ask for (pybullet scales the cap by its time step, which
is now the tick: `servo_force` undoes that). Measured here on one-body systems with known
answers.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest

from sim.world import SimConfig, engine_parameters, import_pybullet, servo_force

_SLIDER = """<?xml version="1.0"?>
<robot name="slider">
  <link name="world"/>
  <link name="carriage"><inertial><mass value="0.001"/>
    <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial></link>
  <link name="box"><inertial><mass value="0.1"/>
    <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial></link>
  <joint name="x" type="prismatic"><parent link="world"/><child link="carriage"/>
    <axis xyz="1 0 0"/><limit lower="-100" upper="100" effort="0" velocity="100"/></joint>
  <joint name="y" type="prismatic"><parent link="carriage"/><child link="box"/>
    <axis xyz="0 1 0"/><limit lower="-100" upper="100" effort="0" velocity="100"/></joint>
</robot>
"""

_ARM = """<?xml version="1.0"?>
<robot name="arm">
  <link name="world"/>
  <link name="arm"><inertial><mass value="0.1"/>
    <inertia ixx="{izz}" ixy="0" ixz="0" iyy="{izz}" iyz="0" izz="{izz}"/></inertial></link>
  <joint name="q" type="revolute"><parent link="world"/><child link="arm"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="100"/></joint>
</robot>
"""


def _client(p, sim: SimConfig, urdf: str):
    client = p.connect(p.DIRECT)
    p.setPhysicsEngineParameter(**engine_parameters(sim), physicsClientId=client)
    p.setGravity(0, 0, 0, physicsClientId=client)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "body.urdf"
        path.write_text(urdf)
        body = p.loadURDF(
            str(path),
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=client,
        )
    n = p.getNumJoints(body, physicsClientId=client)
    p.setJointMotorControlArray(
        body, list(range(n)), p.VELOCITY_CONTROL, forces=[0.0] * n, physicsClientId=client
    )
    for link in range(-1, n):
        p.changeDynamics(body, link, linearDamping=0.0, angularDamping=0.0, physicsClientId=client)
    return client, body


@pytest.mark.parametrize("dt", [1.0 / 480.0, 1.0 / 240.0, 1.0 / 960.0])
def test_each_call_runs_whole_substeps_of_dt(dt: float) -> None:
    """A body coasting at 1 cm/s: every call advances exactly steps_per_tick * dt."""
    p = import_pybullet()
    sim = SimConfig(dt=dt)
    client, body = _client(p, sim, _SLIDER)
    try:
        p.resetJointState(body, 0, 0.0, targetVelocity=0.01, physicsClientId=client)
        x_prev = 0.0
        for _ in range(3000):
            p.stepSimulation(physicsClientId=client)
            x = p.getJointState(body, 0, physicsClientId=client)[0]
            substeps = (x - x_prev) / (0.01 * dt)
            assert substeps == pytest.approx(sim.steps_per_tick, abs=1e-6)
            x_prev = x
    finally:
        p.disconnect(physicsClientId=client)


def test_applied_force_acts_over_every_substep() -> None:
    """Force F on mass m for N ticks: v = F N T / m (it would be 10x less if Bullet cleared the
    force after the first substep), and x follows the substeps' semi-implicit Euler sum."""
    p = import_pybullet()
    sim = SimConfig()
    client, body = _client(p, sim, _SLIDER)
    force, mass, ticks = 0.5, 0.101, 7  # the carriage's 1 g moves with the box
    try:
        for _ in range(ticks):
            com = p.getLinkState(body, 1, physicsClientId=client)[0]
            p.applyExternalForce(body, 1, (force, 0, 0), com, p.WORLD_FRAME, physicsClientId=client)
            p.stepSimulation(physicsClientId=client)
        x, v = p.getJointState(body, 0, physicsClientId=client)[:2]
        steps = ticks * sim.steps_per_tick
        assert v == pytest.approx(force / mass * steps * sim.dt, rel=1e-9)
        assert x == pytest.approx(force / mass * sim.dt**2 * steps * (steps + 1) / 2, rel=1e-9)
    finally:
        p.disconnect(physicsClientId=client)


def test_servo_torque_cap_is_the_requested_torque() -> None:
    """A position servo asked for a far target saturates: the arm's angular acceleration is
    max_torque / I, not steps_per_tick times more (pybullet multiplies ``force`` by its fixed
    time step, which is the tick)."""
    p = import_pybullet()
    sim = SimConfig()
    inertia = 2e-3  # kg m^2 about the joint axis (the centre of mass is on it)
    client, body = _client(p, sim, _ARM.format(izz=inertia))
    torque, ticks = 0.02, 3
    try:
        p.setJointMotorControl2(
            body,
            0,
            p.POSITION_CONTROL,
            targetPosition=2.5,
            targetVelocity=0.0,
            force=servo_force(sim, torque),
            positionGain=sim.servo_gain * sim.dt,
            velocityGain=1.0,
            maxVelocity=100.0,
            physicsClientId=client,
        )
        for _ in range(ticks):
            p.stepSimulation(physicsClientId=client)
        omega = p.getJointState(body, 0, physicsClientId=client)[1]
        assert omega == pytest.approx(
            torque / inertia * ticks * sim.steps_per_tick * sim.dt, rel=1e-6
        )
    finally:
        p.disconnect(physicsClientId=client)
