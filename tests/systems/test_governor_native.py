"""The compiled governor tick decides as the Python one, and its arm kinematics are Drake's.

The tick runs in numba (``drake_lfd/systems/governor_kernels.py``): the
profile's renewal, its Jacobian blocks, the cheap tick, the horizon's target,
the lag check and the scale's update.  The arms' Jacobians and tool-centre
points come from their chains of six revolute joints instead of pydrake, so
the joint rates differ from pydrake's in the last bits (and a damped solve
near a straight elbow amplifies that), not in what is decided: the same
closed-loop runs as ``test_governor_lazy.py`` (fast lifts the governor must
slow, a re-adaptation mid-run, with and without the held-speed limit) give the
same phase, scale, demand and lag at every tick to 1e-9, the same cheap ticks,
and the same joint angles to 1e-9 rad.
"""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from test_governor_lazy import lift, run, start  # noqa: F401  (start: the fixture)

from drake_lfd.systems.adam import ARM_SIDES, arm_joint_names, control_plant_instance, tcp_frame_name
from drake_lfd.systems.governor_kernels import ArmChains, chain_jacobians, chain_positions


def test_arm_chains_are_drakes_kinematics():
    plant, adam = control_plant_instance(None)
    chains = ArmChains(plant, adam)
    ctx = plant.CreateDefaultContext()
    world = plant.world_frame()
    J, P = np.empty((2, 6, 6)), np.empty((2, 3))
    rng = np.random.default_rng(0)
    for _ in range(100):
        q = rng.uniform(-np.pi, np.pi, plant.num_positions())
        plant.SetPositions(ctx, q)
        chain_jacobians(chains.R0, chains.p0, chains.axes, chains.Rc, chains.pc, q, chains.q_cols, J)
        chain_positions(chains.R0, chains.p0, chains.axes, chains.Rc, chains.pc, q, chains.q_cols, P)
        for a, side in enumerate(ARM_SIDES):
            frame = plant.GetFrameByName(tcp_frame_name(side), adam)
            cols = [plant.GetJointByName(n, adam).velocity_start() for n in arm_joint_names(side)]
            J_drake = plant.CalcJacobianSpatialVelocity(ctx, JacobianWrtVariable.kV, frame, np.zeros(3), world,
                                                        world)[:, cols]
            np.testing.assert_allclose(J[a], J_drake, rtol=0, atol=1e-12)
            np.testing.assert_allclose(P[a], frame.CalcPoseInWorld(ctx).translation(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_native_tick_decides_as_the_python_one(start, seed):  # noqa: F811
    rng = np.random.default_rng(100 + seed)
    pairs = (lift(start, rng, 0), lift(start, rng, 1))
    t_switch = rng.uniform(0.8, 2.0)
    kw = {"held_interval": (0.5, 3.0), "held_speed_limit": 0.6} if seed % 2 else {}
    log_native, q_native, cheap_native = run(start, pairs, t_switch, lazy=True, native=True, **kw)
    log_python, q_python, cheap_python = run(start, pairs, t_switch, lazy=True, native=False, **kw)
    assert log_native.shape == log_python.shape
    np.testing.assert_allclose(log_native, log_python, rtol=1e-9, atol=1e-12)  # NaN (a cheap tick) equals NaN
    np.testing.assert_allclose(q_native, q_python, rtol=0, atol=1e-9)
    assert cheap_native == cheap_python
    # Something to compare: the governor slowed down, and took the cheap path elsewhere.
    assert log_native[:, 2].min() < 0.9 and cheap_native > 10


def test_the_compiled_tick_is_the_default_and_can_be_switched_off(start):  # noqa: F811
    from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK
    from drake_lfd.systems.governor import SpeedGovernor

    ik = DualArmDiffIK(start[0])
    assert SpeedGovernor(ik.joint_velocity_limits, "left", 0.85, plant=ik.plant).native
    assert not SpeedGovernor(ik.joint_velocity_limits, "left", 0.85, plant=ik.plant, native=False).native
