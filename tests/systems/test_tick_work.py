"""What the pick-and-place's LfD stages compute on their 30 Hz tick, counted in a whole run.

Each goal change needs one leader adaptation, one set of follower
via-poses (from the new leader plan), one follower adaptation and a follower
command per new leader or follower plan; nothing of it may be made twice or
from a plan the follower never uses.
"""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

import drake_lfd.repair as repair_module
import drake_lfd.systems.clearance as clearance_module
from drake_lfd.systems import lfd
from drake_lfd.systems import pick_and_place as pp
from drake_lfd.systems.simulation import make_simulator, simulate


@pytest.fixture(scope="module")
def counted_run(box_skill):
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True), fit=lambda *_: (box_skill[1], "fit reused"))
    calls = {"follower_via": [], "command": [], "goal": [], "sweep": []}
    goal_calc, sweep = lfd.GoalSchedule._calc, repair_module.sweep

    def counted_goal(self, context, out):
        calls["goal"].append(context.get_time())
        goal_calc(self, context, out)

    def counted_sweep(*args, **kwargs):
        calls["sweep"].append(args[1].size)
        return sweep(*args, **kwargs)

    builder = DiagramBuilder()
    lfd.GoalSchedule._calc = counted_goal  # the output port keeps the method it was declared with
    try:
        carry = pp.add_pick_and_place(builder, task)
    finally:
        lfd.GoalSchedule._calc = goal_calc
    diagram = builder.Build()
    coupling = carry.stages.coupling
    follower_via, command = coupling.follower_via, coupling.command

    def counted_via(leader, goal):
        calls["follower_via"].append((leader.revision, goal.revision))
        return follower_via(leader, goal)

    def counted_command(leader, follower):
        calls["command"].append((leader.revision, follower.revision))
        return command(leader, follower)

    coupling.follower_via, coupling.command = counted_via, counted_command
    simulator = make_simulator(diagram, [carry.initialize(task, diagram)])
    repair_module.sweep = clearance_module.sweep = counted_sweep
    try:
        result = simulate(simulator, task.duration, unfinished=carry.unfinished(task.duration))
    finally:
        repair_module.sweep = clearance_module.sweep = sweep
    coupling.follower_via, coupling.command = follower_via, command
    ctx = result.context
    stages = carry.stages
    leader = stages.leader.get_history(stages.leader.GetMyContextFromRoot(ctx))
    follower = stages.follower.get_history(stages.follower.GetMyContextFromRoot(ctx))
    return task, carry, calls, leader, follower


def test_follower_via_poses_are_made_once_per_leader_plan_from_that_plan(counted_run):
    task, _, calls, leader, follower = counted_run
    revisions = [traj.revision for _, traj in leader]
    assert len(revisions) == len(task.goal_events) == 3
    # Once per leader plan, each from that plan and its own goal (the nominal's, before the first, unused).
    made = [c for c in calls["follower_via"] if c[0] >= 0]
    assert made == [(r, r) for r in revisions]
    assert len(calls["follower_via"]) - len(made) <= 1
    # and every one of them was used: the follower adapted to each, a tick after the leader
    assert [traj.revision for _, traj in follower] == revisions
    for (t_l, _), (t_f, _) in zip(leader[1:], follower[1:]):
        assert round((t_f - t_l) * 30) == 1


def test_the_follower_command_is_made_once_per_new_plan(counted_run):
    _, _, calls, leader, follower = counted_run
    pairs = calls["command"]
    assert len(pairs) == len(set(pairs))  # never twice for the same pair of plans
    # each goal change: the new leader with the old follower plan, then both new
    for (_, lt), (_, ft) in zip(leader[1:], follower[1:]):
        assert (lt.revision, ft.revision - 1) in pairs and (lt.revision, ft.revision) in pairs
    assert len([p for p in pairs if p[0] >= 0 and p[1] >= 0]) == 2 * len(leader) - 1
    assert np.all(np.isfinite(leader[-1][1].poses))


def test_the_leader_adapts_on_each_goals_tick_and_its_scene_check_runs_once(counted_run):
    task, carry, calls, leader, _ = counted_run
    assert [round(c * 30) for c, _ in leader] == [round(t * 30) for t, _ in task.goal_events]
    # one sweep of the scene per adaptation (the repair's; a clear plan is not swept again)
    assert carry.clearance is not None and len(calls["sweep"]) == len(leader)


def test_the_goal_is_not_recomputed_between_its_changes(counted_run):
    task, _, calls, _, _ = counted_run
    ticks = int(task.duration * 30)
    # a goal that depended on time was recomputed on every tick (and everything downstream of it)
    assert len(calls["goal"]) <= 3 * len(task.goal_events) < ticks
