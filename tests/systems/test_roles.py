"""Either arm leads, and the roles swap while the box is held: the commanded chain exact across the swap tick,
no command step above the ticks around it, the new leader's palm constraint met, bad swaps refused."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_lfd.coupling import closed_chain_error
from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems import pick_and_place as pp
from drake_lfd.systems.pick_and_place_summary import summarize
from drake_lfd.systems.roles import LedGoal, parse_swaps
from drake_lfd.systems.simulation import make_simulator, simulate


def _run(box_skill, **options):
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, **options),
                           fit=lambda *_a: (box_skill[1], "fit reused"))
    builder = DiagramBuilder()
    carry = pp.add_pick_and_place(builder, task)
    diagram = builder.Build()
    result = simulate(make_simulator(diagram, [carry.initialize(task, diagram)]), task.duration,
                      unfinished=carry.unfinished(task.duration))
    summary, _ = summarize(task, carry, result)
    return task, summary, carry, result


def test_a_right_led_skill_plans_the_left_led_plan_with_the_roles_swapped(box_skill, goal_factory):
    _, skill = box_skill
    right = skill.with_leader("right")
    assert right.leader_side == "right" and right.follower is skill.leader and right.leader is skill.follower
    ls, fs = np.array([0.3, 0.2, 1.0, 0, 0, 0, 1.0]), np.array([0.3, -0.2, 1.0, 0, 0, 0, 1.0])
    keys = goal_factory("low_back+yaw-10").keyframes
    a, b = skill.plan(keys, ls, fs), right.plan(keys, fs, ls)
    np.testing.assert_allclose(b.leader, a.follower, atol=1e-12)
    np.testing.assert_allclose(b.follower, a.leader, atol=1e-12)
    assert skill.with_leader("left") is skill
    with pytest.raises(DrakeLfdError, match="side: expected 'left' or 'right'"):
        skill.with_leader("middle")


@pytest.mark.parametrize("leader, swap", [("left", "right@5.5"), ("right", "left@6.2")])
def test_a_swap_keeps_the_commanded_chain_exact_and_smooth_across_the_swap_tick(box_skill, leader, swap):
    task, s, carry, result = _run(box_skill, leader=leader, swap=swap)
    t_swap, new = parse_swaps(swap)[0][:2]
    events = task.goal_events
    i_swap = [te for te, _ in events].index(t_swap)  # the swap is a goal event of its own
    assert [g.leader for _, g in events] == [leader] * i_swap + [new] * (len(events) - i_swap)
    rows = carry.telemetry.rows(result.context)
    t = np.array([r["t"] for r in rows])
    lc = np.array([r["leader_cmd"] for r in rows])
    fc = np.array([r["follower_cmd"] for r in rows])
    ph = np.array([r["phase"] for r in rows])
    t_a, t_b = task.skill.hold_interval
    held = (ph >= t_a) & (ph <= t_b)
    cp, cr = closed_chain_error(lc[held], fc[held], carry.stages.coupling.T_obj)
    assert cp.max() < 1e-9 and cr.max() < 1e-9
    assert s["closed_chain_command_error_max_m"] < 1e-9
    # The new leader's adapter took over at the swap tick, anchored on what its arm executed: from then
    # on the arm that now leads executes its own adapter's trajectory.
    k = int(np.flatnonzero(t >= t_swap - 1e-9)[0])
    new_hist = carry.telemetry.history(result.context, "follower")
    took_over = [ta for ta, tr in new_hist if tr.revision == events[i_swap][1].revision]
    assert took_over and abs(took_over[0] - t[k]) < 1e-9
    traj = [tr for ta, tr in new_hist if ta <= t[k + 5] + 1e-9][-1]
    np.testing.assert_allclose(fc[k + 5], traj.at(ph[k + 5]), atol=1e-12)
    # No step at the hand-over: each palm's command moves across the swap tick no more than over the
    # ticks around it (the speed governor's limit), and the joints stay within their limits.
    for cmd in (lc, fc):
        step = np.linalg.norm(np.diff(cmd[:, :3], axis=0), axis=1)
        around = np.r_[step[k - 6:k - 1], step[k + 1:k + 6]]
        assert step[k - 1:k + 1].max() <= 1.05 * around.max() + 1e-6
    assert s["joint_limit_violations"] == 0
    assert s["via_point_error_max_m"] < 1e-9
    assert s["box_final_position_error_m"] < 0.02


def test_a_swap_with_a_palm_offset_moves_the_rest_of_the_carry_with_the_new_leader(box_skill):
    task, s, carry, result = _run(box_skill, goal="low_back@0", swap="right+dy0.02@5.5")
    last = task.goal_events[-1][1]
    assert isinstance(last, LedGoal) and last.leader == "right"
    first = task.goal_events[0][1]
    np.testing.assert_allclose(last.goal_pose[:3] - first.goal_pose[:3], [0, 0.02, 0], atol=1e-12)
    box_end = carry.telemetry.box_poses(result.context)[1][-1]
    assert s["box_final_position_error_m"] < 0.005  # against the shifted goal
    assert abs(box_end[1] - first.goal_pose[1] - 0.02) < 0.005  # the box went where the right palm was pushed
    assert s["closed_chain_command_error_max_m"] < 1e-9


@pytest.mark.parametrize("swap, reason", [
    ("right@2.0", r"the box is not held then \(it is held from 3.07 to 9.00 s"),
    ("right@9.5", r"the box is not held then"),
    ("left@5.0", r"the left arm already leads then"),
    ("middle@5.0", r"expected SIDE\[\+dxM\]\[\+dyM\]\[\+dzM\]@TIME"),
    ("right+yaw3@5.0", r"modifier 'yaw3' is not one of"),
    ("right@soon", r"TIME 'soon' is not a number"),
])
def test_bad_swaps_are_refused_with_the_reason(box_skill, swap, reason):
    with pytest.raises(DrakeLfdError, match=reason):
        _run(box_skill, swap=swap)


def test_a_bad_leader_is_refused_naming_the_flag(box_skill):
    with pytest.raises(DrakeLfdError, match=r"--leader: expected 'left' or 'right', got 'both'"):
        _run(box_skill, leader="both")


def test_a_late_change_led_by_the_arm_that_took_the_lead_joins_that_arm_s_demonstration(run_pick_and_place):
    # The generalization batch's seed-0 run #24 (a change up a board 0.44 s before the box is due in front
    # of the rack), with the right arm leading from 5 s: the change is the right arm's to lead.  Without a
    # late-change join on the role adapters the box slid 11.9 mm in the palms (over the 10 mm target); with
    # the join but the additive prior the role adapters had, the executed chain opened to 3.7 mm (1.8 now).
    s = run_pick_and_place(goal="low_back@0,high_front@6.49,high_front+yaw-6.1+dy-0.022+dx0.005@6.94",
                           box_width=0.223, swap="right@5.0")
    assert s["late_change_blends"] >= 1, s["messages"]
    assert not s["stopped"] and s["targets_missed"] == [], s["messages"]
    assert s["box_slip_max_m"] < 0.010 and s["box_final_position_error_m"] < 0.010
    assert s["commanded_joint_limit_violations"] == 0
    assert s["closed_chain_position_error_max_m"] < 0.0025
