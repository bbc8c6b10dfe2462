"""The governor's lazy demand profile decides exactly as the whole one.

A renewed profile gets its twists at once and its Jacobian blocks only as
far as the ticks ahead read them.  Run closed loop (samplers -> C++ IK ->
governor, the pick-and-place's lower half) on fast lifts that the governor
must slow, with the trajectories re-adapted mid-run (the leader a tick before
the follower, as the coupling does), the lazy and the whole profile give the
same phase, scale, demand and lag at every tick, to the bit, and so the same
joint angles.
"""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput
from scipy.spatial.transform import Rotation

from drake_lfd.coupling import couple
from drake_lfd.se3 import relative_pose7
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators
from drake_lfd.systems.governor import SpeedGovernor
from drake_lfd.systems.lfd import PoseSampler, rigid_transform_to_pose7
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.trajectory import CoupledPoseTrajectory, PoseTrajectory

DT = 1.0 / 30.0


class Switching(LeafSystem):
    """A trajectory source that switches from ``first`` to ``second`` at ``t_switch`` (a re-adaptation)."""

    def __init__(self, first, second, t_switch):
        super().__init__()
        self.DeclareAbstractOutputPort(
            "trajectory", lambda: AbstractValue.Make(first),
            lambda c, o: o.set_value(first if c.get_time() < t_switch - 1e-9 else second),
            prerequisites_of_calc={self.time_ticket()})


@pytest.fixture(scope="module")
def start():
    q0 = load_scenario().initial_arm_q.q()
    X = DualArmDiffIK(q0).tcp_poses(q0)
    return q0, rigid_transform_to_pose7(X["left"]), rigid_transform_to_pose7(X["right"])


def lift(start, rng, revision, t_end=4.0):
    """A leader lifted fast (and turned) at a random time, the follower on leader * T_obj in a hold."""
    _, pl, pr = start
    t = np.arange(0.0, t_end + 1e-9, DT)
    t0 = rng.uniform(0.5, 2.5)
    s = np.clip((t - t0) / rng.uniform(0.15, 0.5), 0, 1)
    s = s * s * (3 - 2 * s)
    leader = np.tile(pl, (t.size, 1))
    leader[:, :3] += np.outer(s, rng.uniform([-0.08, -0.08, 0.1], [0.08, 0.08, 0.28]))
    turn = Rotation.from_rotvec(np.outer(s, rng.uniform(-0.4, 0.4, 3)))
    leader[:, 3:] = (turn * Rotation.from_quat(pl[3:])).as_quat()
    T_obj = relative_pose7(pl, pr)
    lead = PoseTrajectory(t, leader, revision)
    hold = (0.0, t_end) if rng.random() < 0.7 else (t0 - 0.3, t_end - 1.0)
    follow = CoupledPoseTrajectory(t, couple(leader, T_obj), revision, leader=lead, T_obj=T_obj, hold=hold,
                                   meta={"leader_revision": revision})
    return lead, follow


def run(start, pairs, t_switch, lazy, duration=4.0, **kw):
    q0 = start[0]
    builder = DiagramBuilder()
    ik = builder.AddSystem(DualArmDiffIKIntegrators(q0))
    gov = builder.AddSystem(SpeedGovernor(ik.joint_velocity_limits, "left", 0.85, lazy_profile=lazy, **kw))
    # The follower's re-adaptation reaches the governor a tick after the leader's, as in the pipeline.
    for k, (role, side) in enumerate((("leader", "left"), ("follower", "right"))):
        src = builder.AddSystem(Switching(pairs[0][k], pairs[1][k], t_switch + k * DT))
        sampler = builder.AddSystem(PoseSampler(phase_input=True))
        builder.Connect(src.get_output_port(), sampler.GetInputPort("trajectory"))
        builder.Connect(src.get_output_port(), gov.GetInputPort(f"{role}_trajectory"))
        builder.Connect(gov.GetOutputPort("phase_ahead"), sampler.GetInputPort("phase"))
        builder.Connect(sampler.GetOutputPort("pose"), ik.GetInputPort(f"{side}_pose_desired"))
    builder.Connect(ik.GetOutputPort("arm_positions"), gov.GetInputPort("arm_positions"))
    q_log = LogVectorOutput(ik.GetOutputPort("arm_positions"), builder, DT)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ik.initialize(sim.get_mutable_context(), diagram)
    sim.AdvanceTo(duration)
    ctx = gov.GetMyContextFromRoot(sim.get_context())
    return np.array(gov.log, float), q_log.FindLog(sim.get_context()).data(), gov.cheap_ticks(ctx)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_lazy_profile_decides_as_the_whole_one(start, seed):
    rng = np.random.default_rng(seed)
    pairs = (lift(start, rng, 0), lift(start, rng, 1))
    t_switch = rng.uniform(0.8, 2.0)
    kw = {"held_interval": (0.5, 3.0), "held_speed_limit": 0.6} if seed % 2 else {}
    log_lazy, q_lazy, cheap_lazy = run(start, pairs, t_switch, lazy=True, **kw)
    log_whole, q_whole, cheap_whole = run(start, pairs, t_switch, lazy=False, **kw)
    np.testing.assert_array_equal(log_lazy, log_whole)  # NaN (a cheap tick's demand) equals NaN here
    np.testing.assert_array_equal(q_lazy, q_whole)
    assert cheap_lazy == cheap_whole
    # Something to compare: the governor slowed down, and took the cheap path elsewhere.
    assert log_lazy[:, 2].min() < 0.9 and cheap_lazy > 10
