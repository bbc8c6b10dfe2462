"""The speed governor (time scaling of the closed-chain motion), the coupled
follower command between grid points, and the grasp's feed-forward torques.

The governor's diagram here is the pick-and-place's lower half on its own:
two constant trajectories (a leader lifted 25 cm in a fifth of a second and a
follower on leader * T_obj), samplers, Drake's C++ differential IK, and the
governor between them -- the same wiring as ``add_speed_governor``.
"""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, LogVectorOutput
from scipy.spatial.transform import Rotation

from drake_lfd.coupling import closed_chain_error, couple
from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import relative_pose7
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators
from drake_lfd.systems.governor import SpeedGovernor, twists
from drake_lfd.systems.lfd import PoseSampler, rigid_transform_to_pose7
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.trajectory import CoupledPoseTrajectory, PoseTrajectory

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def start():
    q0 = load_scenario().initial_arm_q.q()
    X = DualArmDiffIK(q0).tcp_poses(q0)
    return q0, rigid_transform_to_pose7(X["left"]), rigid_transform_to_pose7(X["right"])


def fast_lift(start, rise=0.15, t_move=(1.0, 1.25), t_end=3.0):
    """Leader lifted by ``rise`` m within ``t_move`` (smoothstep), follower on leader * T_obj."""
    _, pl, pr = start
    t = np.arange(0.0, t_end + 1e-9, DT)
    s = np.clip((t - t_move[0]) / (t_move[1] - t_move[0]), 0, 1)
    s = s * s * (3 - 2 * s)
    leader = np.tile(pl, (t.size, 1))
    leader[:, 2] += rise * s
    T_obj = relative_pose7(pl, pr)
    lead = PoseTrajectory(t, leader, 0, label="leader")
    foll = CoupledPoseTrajectory(t, couple(leader, T_obj), 0, label="follower", leader=lead, T_obj=T_obj,
                                 hold=(0.0, t_end))
    return lead, foll, T_obj


def run_lower_half(start, lead, foll, governed, duration=4.0, speed_fraction=0.85):
    q0 = start[0]
    builder = DiagramBuilder()
    src = {r: builder.AddSystem(ConstantValueSource(AbstractValue.Make(tr))) for r, tr in
           (("leader", lead), ("follower", foll))}
    samplers = {r: builder.AddSystem(PoseSampler(phase_input=governed)) for r in src}
    ik = builder.AddSystem(DualArmDiffIKIntegrators(q0))
    for r, side in (("leader", "left"), ("follower", "right")):
        builder.Connect(src[r].get_output_port(), samplers[r].GetInputPort("trajectory"))
        builder.Connect(samplers[r].GetOutputPort("pose"), ik.GetInputPort(f"{side}_pose_desired"))
    gov = None
    if governed:
        gov = builder.AddSystem(SpeedGovernor(ik.joint_velocity_limits, "left", speed_fraction))
        builder.Connect(src["leader"].get_output_port(), gov.GetInputPort("leader_trajectory"))
        builder.Connect(src["follower"].get_output_port(), gov.GetInputPort("follower_trajectory"))
        builder.Connect(ik.GetOutputPort("arm_positions"), gov.GetInputPort("arm_positions"))
        for s in samplers.values():
            builder.Connect(gov.GetOutputPort("phase_ahead"), s.GetInputPort("phase"))
    log = LogVectorOutput(ik.GetOutputPort("arm_positions"), builder, DT)
    diagram = builder.Build()
    sim = Simulator(diagram)
    ik.initialize(sim.get_mutable_context(), diagram)
    sim.AdvanceTo(duration)
    data = log.FindLog(sim.get_context())
    q = data.data().T
    speed = np.abs(np.diff(q, axis=0)) / DT / ik.joint_velocity_limits
    poses = [ik.tcp_poses(qi) for qi in q]
    el = np.array([rigid_transform_to_pose7(p["left"]) for p in poses])
    er = np.array([rigid_transform_to_pose7(p["right"]) for p in poses])
    return gov, speed.max(axis=1), el, er


def test_twists_are_the_world_frame_rates_between_poses():
    rng = np.random.default_rng(3)
    R0 = Rotation.random(5, random_state=4)
    w = rng.normal(size=(5, 3))
    v = rng.normal(size=(5, 3))
    R1 = Rotation.from_rotvec(w * DT) * R0
    for k in range(5):
        P = np.array([np.r_[np.zeros(3), R0[k].as_quat()], np.r_[v[k] * DT, R1[k].as_quat()]])
        np.testing.assert_allclose(twists(P, DT)[0], np.r_[w[k], v[k]], atol=1e-9)


def test_demand_is_the_joint_speed_the_ik_needs(start):
    """One tick of a tool twist: the governor's demand equals the IK's own joint step, as a fraction of the limits."""
    q0, pl, pr = start
    ik = DualArmDiffIK(q0, iterations=1)
    gov = SpeedGovernor(ik.joint_velocity_limits)
    from drake_lfd.systems.lfd import pose7_to_rigid_transform

    twist = np.array([0.3, -0.2, 0.4, 0.05, 0.03, -0.06])  # w (rad/s), v (m/s)
    R1 = Rotation.from_rotvec(twist[:3] * DT) * Rotation.from_quat(pl[3:])
    moved = np.r_[pl[:3] + twist[3:] * DT, R1.as_quat()]
    q1, _ = ik.step(q0, {"left": pose7_to_rigid_transform(moved), "right": pose7_to_rigid_transform(pr)})
    from_ik = np.max(np.abs(q1 - q0) / DT / ik.joint_velocity_limits)
    t = np.array([0.0, DT, 2 * DT])
    trajs = {"left": PoseTrajectory(t, np.array([pl, moved, moved]), 0),
             "right": PoseTrajectory(t, np.array([pr, pr, pr]), 0)}
    assert gov.demand(q0, trajs, 0.0, 1)[0] == pytest.approx(from_ik, rel=0.02)
    assert from_ik > 0.05  # the check has something to compare


def test_governed_lift_keeps_the_joints_under_the_fraction_and_the_chain_closed(start):
    lead, foll, T_obj = fast_lift(start, rise=0.25, t_move=(1.0, 1.2))  # measured: 8.0 mm open vs 0.5 mm
    free_gov, free_speed, fl, fr = run_lower_half(start, lead, foll, governed=False)
    gov, speed, el, er = run_lower_half(start, lead, foll, governed=True)
    # At the clock's pace the lift asks for more than the joints have: the IK saturates...
    assert free_speed.max() >= 0.999
    free_cc, _ = closed_chain_error(fl, fr, T_obj)
    # ...each arm on its own, so the chain through the object opens.
    assert free_cc.max() > 5e-3
    # Governed: within the fraction (plus the IK's linearization), and the chain stays closed.
    assert speed.max() <= 0.85 * 1.05
    cc, _ = closed_chain_error(el, er, T_obj)
    assert cc.max() < 0.2 * free_cc.max() and cc.max() < 1e-3
    log = np.array(gov.log)
    assert log[:, 2].min() < 0.8  # it did slow down ...
    assert log[-1, 1] >= lead.t[-1] - 1e-6  # ... and finished the motion
    np.testing.assert_allclose(el[-1, :3], lead.poses[-1, :3], atol=2e-3)  # the path's end was reached


def test_phase_waits_while_the_ik_lags_behind_an_unreachable_target(start):
    lead, foll, _ = fast_lift(start, rise=0.9, t_move=(0.5, 2.5), t_end=6.0)  # 0.9 m up: out of reach
    gov, speed, el, _ = run_lower_half(start, lead, foll, governed=True, duration=5.0)
    log = np.array(gov.log)
    assert log[:, 2].min() <= gov.min_scale + 1e-9
    assert speed.max() <= 1.0 + 1e-9


def test_governor_refuses_bad_settings():
    vmax = np.full(12, 3.0)
    with pytest.raises(DrakeLfdError, match="velocity_limits"):
        SpeedGovernor(np.full(11, 3.0))
    with pytest.raises(DrakeLfdError, match="speed_fraction"):
        SpeedGovernor(vmax, speed_fraction=1.5)
    with pytest.raises(DrakeLfdError, match="leader_side"):
        SpeedGovernor(vmax, leader_side="middle")
    with pytest.raises(DrakeLfdError, match="held_speed_limit"):
        SpeedGovernor(vmax, held_speed_limit=0.2)  # no held interval


def test_scale_target_brakes_ahead_of_a_demand_peak():
    gov = SpeedGovernor(np.full(12, 3.0), speed_fraction=0.8, max_scale_step=0.2)
    demand = np.r_[np.full(6, 0.4), np.full(9, 1.6)]  # the peak needs 0.5, six ticks ahead
    # From 1.0 it can fall 0.2 a tick: it need not start yet, but may not exceed 0.5 + 0.2 * (k - 1).
    assert gov.scale_target(demand) == pytest.approx(1.0)
    demand = np.r_[np.full(2, 0.4), np.full(13, 1.6)]
    assert gov.scale_target(demand) == pytest.approx(0.5 + 0.2 * 1)
    assert gov.scale_target(np.full(15, 1.6)) == pytest.approx(0.5)


def test_coupled_command_closes_the_chain_between_grid_points(start):
    lead, foll, T_obj = fast_lift(start)
    # A rotating leader too, so interpolating the two arms separately would bend the chain.
    rot = Rotation.from_rotvec(np.outer(np.linspace(0, 1.2, lead.t.size), [0, 0, 1])) * Rotation.from_quat(
        lead.poses[0, 3:])
    poses = lead.poses.copy()
    poses[:, 3:] = rot.as_quat()
    lead = PoseTrajectory(lead.t, poses, 0)
    foll = CoupledPoseTrajectory(lead.t, couple(poses, T_obj), 0, leader=lead, T_obj=T_obj, hold=(0.5, 2.5))
    off_grid = np.linspace(0.6, 2.4, 37) + 0.3 * DT
    coupled = np.array([foll.at(t) for t in off_grid])
    err, _ = closed_chain_error(lead.sample(off_grid), coupled, T_obj)
    assert err.max() < 1e-12
    np.testing.assert_allclose(foll.sample(off_grid), coupled, atol=1e-12)
    # Interpolating the follower's own grid poses is what would have bent the chain.
    plain = PoseTrajectory(lead.t, foll.poses, 0)
    err_plain, _ = closed_chain_error(lead.sample(off_grid), plain.sample(off_grid), T_obj)
    assert err_plain.max() > 1e-7
    # Outside the hold the command is the follower's own trajectory.
    assert np.allclose(foll.at(0.2), plain.at(0.2))


def test_pose_trajectory_sample_equals_at():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 2, 31)
    P = np.hstack([rng.normal(size=(31, 3)), Rotation.random(31, random_state=1).as_quat()])
    tr = PoseTrajectory(t, P, 0)
    ts = rng.uniform(-0.5, 2.5, 200)
    np.testing.assert_allclose(tr.sample(ts), np.array([tr.at(x) for x in ts]), atol=1e-12)
