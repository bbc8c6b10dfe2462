"""Each LfD LeafSystem on its own, with fixed inputs in a Context."""

import numpy as np
import pytest

from drake_lfd.coupling import closed_chain_error, couple
from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import rotation_angle_between
from drake_lfd.systems.lfd import (
    DemoSource,
    GoalCommand,
    GoalSchedule,
    GpPrimitive,
    PathwiseAdapter,
    PoseSampler,
    Se3Coupling,
    TaskViaPoints,
    ViaPoses,
    make_uncoupled_follower,
)
from drake_lfd.trajectory import PoseTrajectory


def _grid(skill):
    return np.unique(np.r_[np.arange(0, skill.t_end, 1 / 30), skill.via_times])


def test_demo_source_replays_the_recording(box_skill):
    _, skill = box_skill
    src = DemoSource(skill.leader_demo, skill.follower_demo)
    ctx = src.CreateDefaultContext()
    k = 100
    ctx.SetTime(skill.leader_demo.t[k])
    X = src.GetOutputPort("left_pose").Eval(ctx)
    np.testing.assert_allclose(X.translation(), skill.leader_demo.values[k, :3], atol=1e-12)
    demo = src.GetOutputPort("demonstration").Eval(ctx)
    assert set(demo) == {"left", "right"}


def test_gp_primitive_outputs_the_learned_mean_and_variance(box_skill):
    _, skill = box_skill
    tg = _grid(skill)
    sys_ = GpPrimitive(skill, tg)
    ctx = sys_.CreateDefaultContext()
    nom = sys_.GetOutputPort("leader_nominal").Eval(ctx)
    mean, var = skill.leader.predict(tg)
    np.testing.assert_allclose(nom.poses, mean)
    assert nom.variance.shape == (tg.size, 6) and np.all(nom.variance > 0)


def test_goal_schedule_switches_at_the_given_times(goal_factory):
    from pydrake.systems.analysis import Simulator

    g0, g1 = goal_factory("high_front", 0), goal_factory("low_back", 1)
    sched = GoalSchedule([(0.0, g0), (2.0, g1)])
    assert sched.goal_at(1.99).name == "high_front" and sched.goal_at(2.0).name == "low_back"
    ctx = sched.CreateDefaultContext()
    assert sched.GetOutputPort("goal").Eval(ctx).name == "high_front"
    # Stepped tick by tick, the goal a tick's stages read (the state before its updates: a simulator at a tick's
    # time has not yet run that tick's events) is the goal of that tick.
    sim = Simulator(sched)
    sim.Initialize()
    root = sim.get_context()
    seen = []
    for k in range(0, 75):
        if k:
            sim.AdvanceTo(k / 30.0)
        seen.append(sched.GetOutputPort("goal").Eval(root).name)
        assert seen[-1] == sched.goal_at(k / 30.0).name
    assert seen.index("low_back") == 60  # tick 60, at 2.0 s


@pytest.mark.parametrize("times", [(0.0, 1.01, 1.02, 2.5), (0.0, 0.0, 1.0 / 30.0, 0.5 - 1e-12), (0.0, 5.31)])
def test_goal_schedule_gives_each_tick_the_goal_in_effect_then(goal_factory, times):
    # Changes between ticks, two within one tick, at the first tick, a hair before a tick: each tick's stages
    # (reading the state before that tick's updates) see the latest goal whose time has passed, as a goal
    # computed from the clock would give them.
    from pydrake.systems.analysis import Simulator

    specs = ("high_front", "low_back", "high_back", "low_front")
    events = [(t, goal_factory(specs[i % 4], i)) for i, t in enumerate(times)]
    sched = GoalSchedule(events)
    sim = Simulator(sched)
    sim.Initialize()
    for k in range(0, int(times[-1] * 30) + 4):
        if k:  # (a simulator at a tick's time has not yet run that tick's events; the first tick's: not started)
            sim.AdvanceTo(k / 30.0)
        got = sched.GetOutputPort("goal").Eval(sim.get_context())
        want = events[0][1]
        for te, g in events:
            if te <= k / 30.0 + 1e-9:
                want = g
        assert got.revision == want.revision, f"tick {k}"


def test_task_via_points_refuses_nan_and_non_unit_goals(box_skill, goal_factory):
    _, skill = box_skill
    L0, F0 = skill.leader_demo.values[0], skill.follower_demo.values[0]
    task = TaskViaPoints(skill, L0, F0)
    ctx = task.CreateDefaultContext()
    good = goal_factory("low_back")
    task.GetInputPort("goal").FixValue(ctx, good)
    via = task.GetOutputPort("leader_via_poses").Eval(ctx)
    np.testing.assert_allclose(via.poses, skill.plan(good.keyframes, L0, F0).leader)
    bad = good.keyframes.copy()
    bad[-1, 3:] *= 1.2
    task.GetInputPort("goal").FixValue(ctx, GoalCommand(1, "bad", bad))
    with pytest.raises(DrakeLfdError, match="non-unit quaternion"):
        task.GetOutputPort("leader_via_poses").Eval(ctx)
    nan = good.keyframes.copy()
    nan[2, 0] = np.nan
    task.GetInputPort("goal").FixValue(ctx, GoalCommand(2, "nan", nan))
    with pytest.raises(DrakeLfdError, match="NaN"):
        task.GetOutputPort("leader_via_poses").Eval(ctx)


def _via(skill, goal, revision):
    L0, F0 = skill.leader_demo.values[0], skill.follower_demo.values[0]
    plan = skill.plan(goal.keyframes, L0, F0)
    return ViaPoses(revision, plan.times, plan.leader), plan


def test_pathwise_adapter_meets_via_poses_and_stays_continuous_when_they_change(box_skill, goal_factory):
    _, skill = box_skill
    tg = _grid(skill)
    ad = PathwiseAdapter(skill.leader, skill.via_times, tg, "leader")
    ctx = ad.CreateDefaultContext()
    via0, plan0 = _via(skill, goal_factory("high_front"), 0)
    ad.GetInputPort("via_poses").FixValue(ctx, via0)
    state = ctx.get_mutable_state()
    ad.CalcForcedUnrestrictedUpdate(ctx, state)
    traj0 = ad.GetOutputPort("trajectory").Eval(ctx)
    assert traj0.revision == 0
    for tv, pv in zip(plan0.times, plan0.leader):
        np.testing.assert_allclose(traj0.at(tv)[:3], pv[:3], atol=1e-9)
        assert rotation_angle_between(traj0.at(tv)[3:], pv[3:]) < 1e-7
    # A new goal mid-carry: the new trajectory leaves from where the old one is.
    t_change = 5.0
    ctx.SetTime(t_change)
    via1, plan1 = _via(skill, goal_factory("low_back"), 1)
    ad.GetInputPort("via_poses").FixValue(ctx, via1)
    ad.CalcForcedUnrestrictedUpdate(ctx, ctx.get_mutable_state())
    traj1 = ad.GetOutputPort("trajectory").Eval(ctx)
    assert traj1.revision == 1
    np.testing.assert_allclose(traj1.at(t_change)[:3], traj0.at(t_change)[:3], atol=1e-9)
    slot_t = plan1.times[list(plan1.names).index("slot")]
    np.testing.assert_allclose(traj1.at(slot_t)[:3], plan1.leader[list(plan1.names).index("slot"), :3], atol=1e-9)
    # No jump in velocity either: finite differences either side of the change agree.
    h = 1 / 30
    v_old = (traj0.at(t_change) - traj0.at(t_change - h))[:3] / h
    v_new = (traj1.at(t_change + h) - traj1.at(t_change))[:3] / h
    assert np.linalg.norm(v_new - v_old) < 0.02
    # Unchanged via-poses: no new adaptation.
    n = len(ad.get_history(ctx))
    ad.CalcForcedUnrestrictedUpdate(ctx, ctx.get_mutable_state())
    assert len(ad.get_history(ctx)) == n


def test_se3_coupling_keeps_the_follower_on_the_closed_chain(box_skill, goal_factory):
    _, skill = box_skill
    tg = _grid(skill)
    L0, F0 = skill.leader_demo.values[0], skill.follower_demo.values[0]
    goal = goal_factory("low_back")
    lad = PathwiseAdapter(skill.leader, skill.via_times, tg, "leader")
    fad = PathwiseAdapter(skill.follower, skill.via_times, tg, "follower")
    via, _ = _via(skill, goal, 0)
    leader = lad.adapt(via, 0.0, None)
    coupling = Se3Coupling(skill, L0, F0)
    ctx = coupling.CreateDefaultContext()
    coupling.GetInputPort("leader_trajectory").FixValue(ctx, leader)
    coupling.GetInputPort("goal").FixValue(ctx, goal)
    fvia = coupling.GetOutputPort("follower_via_poses").Eval(ctx)
    held = [n in ("grasp", "lifted", "in_front", "above_slot", "slot") for n in skill.via_names]
    want = couple(np.array([leader.at(t) for t in fvia.times[held]]), skill.T_obj)
    np.testing.assert_allclose(fvia.poses[held, :3], want[:, :3], atol=1e-12)
    follower = fad.adapt(fvia, 0.0, None)
    coupling.GetInputPort("follower_trajectory").FixValue(ctx, follower)
    cmd = coupling.GetOutputPort("follower_command").Eval(ctx)
    t_a, t_b = skill.hold_interval
    inside = (tg >= t_a) & (tg <= t_b)
    pos, rot = closed_chain_error(leader.poses[inside], cmd.poses[inside], skill.T_obj)
    assert pos.max() < 1e-12 and rot.max() < 1e-7
    # Outside the hold the follower's own trajectory -- after the release with the step where the chain
    # ends decaying to nothing by its released via-pose (so no jump there either).
    decay = (tg > t_b) & (tg < skill.t_released)
    np.testing.assert_allclose(cmd.poses[~inside & ~decay], follower.poses[~inside & ~decay])
    k_b = int(np.flatnonzero(tg <= t_b + 1e-9)[-1])
    offset = np.linalg.norm(cmd.poses[decay, :3] - follower.poses[decay, :3], axis=1)
    assert np.all(np.diff(offset) <= 1e-12)  # it only decays
    gap_b = np.linalg.norm(follower.poses[k_b, :3] - cmd.poses[k_b, :3])
    assert offset[0] <= gap_b + 1e-12
    step = np.linalg.norm(np.diff(cmd.poses[k_b - 3:k_b + 4, :3], axis=0), axis=1)
    assert step.max() < 0.01
    # At the hold's ends the free follower already meets the coupling: no jump at the switch.
    for tv in (t_a, t_b):
        k = int(np.argmin(np.abs(tg - tv)))
        assert np.linalg.norm(follower.poses[k, :3] - cmd.poses[k, :3]) < 5e-3


def test_pose_sampler_samples_ahead(box_skill):
    t = np.linspace(0, 1, 11)
    poses = np.tile([0, 0, 0, 0, 0, 0, 1.0], (11, 1))
    poses[:, 0] = t
    sampler = PoseSampler(lookahead=0.05)
    ctx = sampler.CreateDefaultContext()
    sampler.GetInputPort("trajectory").FixValue(ctx, PoseTrajectory(t, poses))
    ctx.SetTime(0.3)
    X = sampler.GetOutputPort("pose").Eval(ctx)
    assert X.translation()[0] == pytest.approx(0.35, abs=1e-12)


def test_uncoupled_follower_is_the_coupling_only_when_its_own_goal_is_right(box_skill, goal_factory):
    """Without T_obj on the leader's trajectory the follower's held via-poses come from its own goal:
    with the right goal they are where the coupling puts them (the leader meets its via-poses exactly);
    a goal estimate turned 10 degrees turns the follower's slot pose by as much."""
    _, skill = box_skill
    L0, F0 = skill.leader_demo.values[0], skill.follower_demo.values[0]
    goal = goal_factory("low_back")
    lad = PathwiseAdapter(skill.leader, skill.via_times, _grid(skill), "leader")
    leader = lad.adapt(_via(skill, goal, 0)[0], 0.0, None)
    coupled = Se3Coupling(skill, L0, F0).follower_via(leader, goal)
    held = skill.held_via_mask
    right = make_uncoupled_follower(0.0)(skill, L0, F0).follower_via(leader, goal)
    np.testing.assert_allclose(right.poses[held, :3], coupled.poses[held, :3], atol=1e-9)
    np.testing.assert_array_equal(right.poses[~held], coupled.poses[~held])
    turned = make_uncoupled_follower(10.0)(skill, L0, F0)
    slot = list(skill.via_names).index("slot")
    off = turned.follower_via(leader, goal).poses[slot, 3:]
    assert rotation_angle_between(off, coupled.poses[slot, 3:]) == pytest.approx(np.deg2rad(10.0), abs=1e-9)
    follower = PoseTrajectory(leader.t, leader.poses, 3)
    assert turned.command(leader, follower) is follower
