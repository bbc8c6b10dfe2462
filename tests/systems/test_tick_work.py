"""What the pick-and-place's LfD stages compute on their 30 Hz tick, counted in a whole run.

Each goal change needs one leader adaptation, one set of follower
via-poses (from the new leader plan), one follower adaptation and a follower
command per new leader or follower plan; nothing of it may be made twice or
from a plan the follower never uses.
"""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_lfd.systems import pick_and_place as pp
from drake_lfd.systems.simulation import make_simulator, simulate


@pytest.fixture(scope="module")
def counted_run(box_skill):
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True), fit=lambda *_: (box_skill[1], "fit reused"))
    builder = DiagramBuilder()
    carry = pp.add_pick_and_place(builder, task)
    diagram = builder.Build()
    coupling = carry.stages.coupling
    calls = {"follower_via": [], "command": []}
    follower_via, command = coupling.follower_via, coupling.command

    def counted_via(leader, goal):
        calls["follower_via"].append((leader.revision, goal.revision))
        return follower_via(leader, goal)

    def counted_command(leader, follower):
        calls["command"].append((leader.revision, follower.revision))
        return command(leader, follower)

    coupling.follower_via, coupling.command = counted_via, counted_command
    simulator = make_simulator(diagram, [carry.initialize(task, diagram)])
    result = simulate(simulator, task.duration, unfinished=carry.unfinished(task.duration))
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
