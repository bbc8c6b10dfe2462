"""What changes at the tick lives in the Context: a reset or a cloned context replays a run exactly,
and a test can set a system's state directly."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, LogVectorOutput

from drake_lfd.coupling import couple
from drake_lfd.se3 import relative_pose7
from drake_lfd.systems.adam import load_adam_plant
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIKIntegrators
from drake_lfd.systems.governor import SpeedGovernor
from drake_lfd.systems.lfd import PathwiseAdapter, PoseSampler, ViaPoses, rigid_transform_to_pose7
from drake_lfd.systems.physical_station import GraspFeedforward
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.systems.wiring import add_station
from drake_lfd.trajectory import CoupledPoseTrajectory, PoseTrajectory

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def governed():
    """Samplers -> C++ IK -> governor on a fast lift (the governor slows it): the diagram and its systems."""
    q0 = load_scenario().initial_arm_q.q()
    control, _ = load_adam_plant()
    builder = DiagramBuilder()
    ik = builder.AddSystem(DualArmDiffIKIntegrators(q0, plant=control))
    X = ik.tcp_poses(q0)
    pl, pr = rigid_transform_to_pose7(X["left"]), rigid_transform_to_pose7(X["right"])
    t = np.arange(0.0, 3.0 + 1e-9, DT)
    s = np.clip((t - 1.0) / 0.2, 0, 1)
    leader = np.tile(pl, (t.size, 1))
    leader[:, 2] += 0.25 * s * s * (3 - 2 * s)
    T_obj = relative_pose7(pl, pr)
    lead = PoseTrajectory(t, leader, 0)
    foll = CoupledPoseTrajectory(t, couple(leader, T_obj), 0, leader=lead, T_obj=T_obj, hold=(0.0, 3.0))
    gov = builder.AddSystem(SpeedGovernor(ik.joint_velocity_limits, "left", 0.85, plant=control))
    for role, side, tr in (("leader", "left", lead), ("follower", "right", foll)):
        src = builder.AddSystem(ConstantValueSource(AbstractValue.Make(tr)))
        sampler = builder.AddSystem(PoseSampler(phase_input=True))
        builder.Connect(src.get_output_port(), sampler.GetInputPort("trajectory"))
        builder.Connect(src.get_output_port(), gov.GetInputPort(f"{role}_trajectory"))
        builder.Connect(gov.GetOutputPort("phase_ahead"), sampler.GetInputPort("phase"))
        builder.Connect(sampler.GetOutputPort("pose"), ik.GetInputPort(f"{side}_pose_desired"))
    builder.Connect(ik.GetOutputPort("arm_positions"), gov.GetInputPort("arm_positions"))
    q_log = LogVectorOutput(ik.GetOutputPort("arm_positions"), builder, DT)
    scale_log = LogVectorOutput(gov.GetOutputPort("speed_scale"), builder, DT)
    return builder.Build(), ik, gov, q_log, scale_log, q0


def _run(diagram, ik, context, until, logs):
    ik.initialize(context)
    sim = Simulator(diagram, context)
    sim.Initialize()
    sim.AdvanceTo(until)
    return [log.FindLog(sim.get_context()).data().copy() for log in logs], sim


def test_governed_ik_replays_exactly_after_a_reset(governed):
    diagram, ik, gov, q_log, scale_log, q0 = governed
    (q1, s1), sim = _run(diagram, ik, diagram.CreateDefaultContext(), 2.0, (q_log, scale_log))
    assert s1.min() < 0.9  # the governor did slow the lift: its state changed on the way
    # Reset: the default state again (the governor at phase 0, full speed), the IK put back at q0.
    ctx = sim.get_mutable_context()
    ctx.SetTimeStateAndParametersFrom(diagram.CreateDefaultContext())
    for log in (q_log, scale_log):
        log.FindMutableLog(ctx).Clear()
    assert gov.GetOutputPort("phase").Eval(gov.GetMyContextFromRoot(ctx))[0] == 0.0
    ik.initialize(ctx)
    np.testing.assert_array_equal(ik.GetOutputPort("arm_positions").Eval(ik.GetMyContextFromRoot(ctx)), q0)
    (q2, s2), _ = _run(diagram, ik, ctx, 2.0, (q_log, scale_log))
    np.testing.assert_array_equal(q1, q2)
    np.testing.assert_array_equal(s1, s2)


def test_a_cloned_context_continues_like_the_original(governed):
    diagram, ik, gov, q_log, scale_log, _ = governed
    _, sim = _run(diagram, ik, diagram.CreateDefaultContext(), 1.1, ())
    clone = sim.get_context().Clone()
    sim.AdvanceTo(1.6)
    sim2 = Simulator(diagram, clone)
    sim2.AdvanceTo(1.6)
    for a, b in ((sim.get_context(), sim2.get_context()),):
        for port in (gov.GetOutputPort("phase"), gov.GetOutputPort("speed_scale")):
            np.testing.assert_array_equal(port.Eval(gov.GetMyContextFromRoot(a)), port.Eval(gov.GetMyContextFromRoot(b)))
        np.testing.assert_array_equal(ik.GetOutputPort("arm_positions").Eval(ik.GetMyContextFromRoot(a)),
                                      ik.GetOutputPort("arm_positions").Eval(ik.GetMyContextFromRoot(b)))
    assert gov.cheap_ticks(gov.GetMyContextFromRoot(sim.get_context())) == gov.cheap_ticks(
        gov.GetMyContextFromRoot(sim2.get_context()))


def test_the_governor_phase_can_be_set_in_the_context():
    gov = SpeedGovernor(np.full(12, 3.0))
    ctx = gov.CreateDefaultContext()
    gov.set_phase(ctx, 1.5, 0.5)
    assert gov.GetOutputPort("phase").Eval(ctx)[0] == 1.5
    assert gov.GetOutputPort("speed_scale").Eval(ctx)[0] == 0.5
    assert gov.GetOutputPort("phase_ahead").Eval(ctx)[0] == pytest.approx(1.5 + 0.5 * DT, abs=1e-15)


def _grid(skill):
    return np.unique(np.r_[np.arange(0, skill.t_end, DT), skill.via_times])


def test_adapter_history_and_trajectory_are_state(box_skill, goal_factory):
    _, skill = box_skill
    ad = PathwiseAdapter(skill.leader, skill.via_times, _grid(skill), "leader")
    L0, F0 = skill.leader_demo.values[0], skill.follower_demo.values[0]

    def via(name, revision):
        plan = skill.plan(goal_factory(name).keyframes, L0, F0)
        return ViaPoses(revision, plan.times, plan.leader)

    ctx = ad.CreateDefaultContext()
    ad.GetInputPort("via_poses").FixValue(ctx, via("high_front", 0))
    ad.CalcForcedUnrestrictedUpdate(ctx, ctx.get_mutable_state())
    clone = ctx.Clone()
    # A new goal in the original only: the clone keeps its own trajectory and history.
    ctx.SetTime(4.0)
    ad.GetInputPort("via_poses").FixValue(ctx, via("low_back", 1))
    ad.CalcForcedUnrestrictedUpdate(ctx, ctx.get_mutable_state())
    assert [tr.revision for _, tr in ad.get_history(ctx)] == [0, 1]
    assert [tr.revision for _, tr in ad.get_history(clone)] == [0]
    assert ad.GetOutputPort("trajectory").Eval(clone).revision == 0
    # The same step on the clone gives the same trajectory.
    clone.SetTime(4.0)
    ad.GetInputPort("via_poses").FixValue(clone, via("low_back", 1))
    ad.CalcForcedUnrestrictedUpdate(clone, clone.get_mutable_state())
    np.testing.assert_array_equal(ad.GetOutputPort("trajectory").Eval(clone).poses,
                                  ad.GetOutputPort("trajectory").Eval(ctx).poses)
    # Set directly: the trajectory in effect is what the output gives, and its revision stops re-adaptation.
    mine = PoseTrajectory(ad.t_grid, np.tile(L0, (ad.t_grid.size, 1)), 1)
    ad.set_trajectory(ctx, mine)
    assert ad.GetOutputPort("trajectory").Eval(ctx) is mine
    ad.CalcForcedUnrestrictedUpdate(ctx, ctx.get_mutable_state())
    assert len(ad.get_history(ctx)) == 2


@pytest.mark.parametrize("mode", ["kinematic", "physical"])
def test_station_replays_exactly_after_a_reset(mode):
    """The kinematic box (held flag and grasp pose) and the grasp's feed-forward are discrete state."""
    from drake_lfd.systems.physical_station import initialize_physical_station, load_simulation_spec

    scenario = load_scenario()
    scenario.simulation = load_simulation_spec()
    q0 = scenario.initial_arm_q.q()
    builder = DiagramBuilder()
    station = add_station(builder, scenario, mode, (0.1, 0.2, 0.3))
    src = builder.AddSystem(ConstantVectorSource(q0))
    builder.Connect(src.get_output_port(), station.GetInputPort("adam_position_command"))
    log = LogVectorOutput(station.GetOutputPort("box_pose"), builder, DT)
    diagram = builder.Build()
    runs = []
    sim = Simulator(diagram)
    for _ in range(2):
        ctx = sim.get_mutable_context()
        ctx.SetTimeStateAndParametersFrom(diagram.CreateDefaultContext())
        log.FindMutableLog(ctx).Clear()
        if mode == "physical":
            initialize_physical_station(station, ctx, diagram, q0)
        sim.Initialize()
        sim.AdvanceTo(0.4)
        runs.append(log.FindLog(ctx).data().copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    if mode == "kinematic":
        box = station.systems["box"]
        # The box was held from 0.1 to 0.3 s and let go: the held flag is down again in the state.
        assert box.GetMyContextFromRoot(sim.get_context()).get_discrete_state(0).get_value()[0] == 0.0


def test_feedforward_torque_is_state_set_at_the_tick():
    plant, adam = load_adam_plant()
    ff = GraspFeedforward(plant, adam, 12.0, 1.0, 1.0, 2.0, 3.0)
    ctx = ff.CreateDefaultContext()
    q = load_scenario().initial_arm_q.q()
    ff.GetInputPort("arm_positions").FixValue(ctx, q)
    ff.GetInputPort("phase").FixValue(ctx, [1.5])
    assert np.all(ff.GetOutputPort("generalized_force").Eval(ctx) == 0.0)  # nothing until the tick
    ff.CalcForcedDiscreteVariableUpdate(ctx, ctx.get_mutable_discrete_state())
    tau = ff.GetOutputPort("generalized_force").Eval(ctx)
    np.testing.assert_allclose(tau, ff.torques(q, 1.5), atol=1e-12)
    assert np.abs(tau).max() > 0.1
    ctx.get_mutable_discrete_state(0).set_value(np.zeros(plant.num_velocities()))  # set directly
    assert np.all(ff.GetOutputPort("generalized_force").Eval(ctx) == 0.0)
