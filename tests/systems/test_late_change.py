"""A late change of board: the leader's plan joins the demonstration's slide-in by the next keyframe.

The generalization batch (seed 0) found two physical runs that slipped: a change
up a board 0.44 s before the box was due in front of the rack passed that
keyframe still rising at 0.5 m/s, overshot the slide-in by 12 cm and set the box
down 9 mm below the slot (13 mm of slip); a change down a board 0.8 s early
passed it sinking, and the next re-adaptation carried the box 2 cm below the
slide-in into the board's edge (a safe stop).  ``drake_lfd.systems.late_change``.
"""

import numpy as np
import pytest

from drake_lfd.systems.late_change import LateChangeBlend
from drake_lfd.systems.lfd import TICK_HZ, PathwiseAdapter, ViaPoses
from drake_lfd.systems.pick_and_place_summary import exit_status


def _grid(skill):
    tg = np.unique(np.r_[np.arange(0.0, skill.t_end + 1e-9, 1.0 / TICK_HZ), skill.via_times])
    return tg[tg <= skill.t_end + 1e-9]


def _changed(skill, goal_factory, first, then, at, blend, since=None):
    """The leader's plan for ``first`` from the start, then anchored at skill time ``at`` for ``then``
    (``since``: the clock time of the change, default ``at``)."""
    tg = _grid(skill)
    late = LateChangeBlend(skill.leader, skill.via_times, skill.via_names, tg) if blend else None
    ad = PathwiseAdapter(skill.leader, skill.via_times, tg, "leader", prior="frames", late_change=late)
    starts = skill.leader_demo.values[0], skill.follower_demo.values[0]
    plans = [skill.plan(goal_factory(spec, i).keyframes, *starts) for i, spec in enumerate((first, then))]
    current = ad.adapt(ViaPoses(0, plans[0].times, plans[0].leader), 0.0, None)
    return ad.adapt(ViaPoses(1, plans[1].times, plans[1].leader), at, current, since), current, plans[1]


def _speeds(traj, t0, t1):
    """The plan's speed (m/s) between grid samples in [t0, t1]."""
    sel = (traj.t >= t0) & (traj.t <= t1)
    return np.linalg.norm(np.diff(traj.poses[sel, :3], axis=0) / np.diff(traj.t[sel])[:, None], axis=1)


def _t(skill, name):
    return float(skill.via_times[list(skill.via_names).index(name)])


def test_a_late_change_up_a_board_slides_in_level_instead_of_overshooting(box_skill, goal_factory):
    _, skill = box_skill
    t_front, t_above, t_slot = _t(skill, "in_front"), _t(skill, "above_slot"), _t(skill, "slot")
    at = t_front - 0.47  # the batch's run #24: low_back -> high_front at 6.49 s
    alone, current, plan = _changed(skill, goal_factory, "low_back", "high_front", at, blend=False)
    joined, _, _ = _changed(skill, goal_factory, "low_back", "high_front", at, blend=True)
    z_front = plan.leader[list(plan.names).index("in_front"), 2]
    z_slot = plan.leader[list(plan.names).index("slot"), 2]
    slide = (joined.t >= t_front) & (joined.t <= t_above)
    place = (joined.t >= t_above) & (joined.t <= t_slot)
    # Adapted alone, the plan swings 10+ cm above the slide-in and below the slot as it sets the box down.
    assert np.abs(alone.poses[slide, 2] - z_front).max() > 0.05
    assert alone.poses[place, 2].min() < z_slot - 0.005
    # Joined to the demonstration's path: level along the slide-in, never below the slot.
    assert np.abs(joined.poses[slide, 2] - z_front).max() < 0.002
    assert joined.poses[place, 2].min() > z_slot - 0.001
    # Every via-pose ahead is met, and the plan leaves the anchor with the command's pose and rate.
    for tv, pv in zip(plan.times, plan.leader):
        if tv > at:
            np.testing.assert_allclose(joined.at(tv)[:3], pv[:3], atol=1e-9)
    near = (joined.t > at) & (joined.t < at + 1.0 / TICK_HZ)
    assert near.any() and np.abs(joined.poses[near] - alone.poses[near]).max() < 1e-3
    assert "late_change_blend_until" in joined.meta and joined.meta["late_change_blend_until"] == "in_front"


def test_an_early_change_is_the_anchored_adaptation_bitwise(box_skill, goal_factory):
    _, skill = box_skill
    # The default schedule's change of board at 4.5 s passes every keyframe within 0.01 m/s of the demonstration.
    alone, _, _ = _changed(skill, goal_factory, "high_front", "low_back", 4.5, blend=False)
    joined, _, _ = _changed(skill, goal_factory, "high_front", "low_back", 4.5, blend=True)
    assert np.array_equal(alone.poses, joined.poses)
    assert "late_change_blend_until" not in joined.meta


def test_the_blend_is_on_in_the_pick_and_place_by_default():
    import inspect

    from drake_lfd.systems.wiring import add_lfd_stages

    assert inspect.signature(add_lfd_stages).parameters["late_change"].default is True


def test_the_late_change_down_a_board_that_stopped_safely_is_carried_into_the_slot(run_pick_and_place):
    # The batch's run #196, to skill time 8.4 s (the box slid in and set down; it had stopped at 7.9 s).
    s = run_pick_and_place(goal="high_front@0,low_front@6.12,low_front+yaw-10.5+dy0.016+dx-0.008@7.37",
                           box_width=0.232, duration=8.4)
    assert not s["stopped"], s["messages"]
    assert s["late_change_blends"] >= 1
    assert s["box_slip_max_m"] < 0.010 and s["box_tilt_max_rad"] < np.radians(3.0)
    assert s["closed_chain_position_error_max_m"] < 0.005 and s["joint_limit_violations"] == 0
    assert s["box_touched_while_held"] == []
    assert exit_status(s) != 4


def test_a_change_of_board_too_late_for_the_join_is_morphed_from_the_plan_in_effect(box_skill, goal_factory):
    # The batch's seed-0 #187: low_front -> high_front 0.27 s before the box is due in front (the pre-run
    # check of before refused it).  The join of a residual leaves the anchor at 1.2 m/s, which the governor
    # cannot brake for (the run stopped with a joint at 1.1 of its limit).
    from drake_lfd.systems.settings import load_control_settings

    _, skill = box_skill
    t_front = _t(skill, "in_front")
    s = load_control_settings().late_change
    at, since = t_front - 0.29, t_front - 0.26
    morph, current, plan = _changed(skill, goal_factory, "low_front", "high_front", at, True, since)
    joined, _, _ = _changed(skill, goal_factory, "low_front", "high_front", at, True, t_front - s.board_window - 0.01)
    assert morph.meta["late_change_board_rise_m"] == pytest.approx(0.22, abs=1e-6)
    assert "late_change_board_rise_m" not in joined.meta  # earlier on the clock: the join, as before
    # The plan in effect goes on, bitwise, for the morph's delay; then it changes board in front of the rack.
    early = morph.t <= at + s.board_delay
    assert np.array_equal(morph.poses[early], current.poses[early])
    assert _speeds(morph, at, at + 0.1).max() < 0.2 < 0.5 < _speeds(joined, at, at + 0.1).max()
    before = (morph.t >= at) & (morph.t <= t_front)
    x_front = plan.leader[list(plan.names).index("in_front"), 0]
    assert morph.poses[before, 0].max() < x_front + 0.002
    # Every via-pose ahead is met.
    for tv, pv in zip(plan.times, plan.leader):
        if tv > at:
            np.testing.assert_allclose(morph.at(tv)[:3], pv[:3], atol=1e-9)


@pytest.mark.parametrize("goal, width", [
    ("low_front@0,high_front@6.66,high_front+yaw-11.1+dy0.019+dx-0.005@7.36", 0.220),  # seed 0 #187, refused before
    ("low_front@0,high_front@6.54,high_front+yaw-4.7+dy0.004+dx-0.005@7.21", 0.217),   # seed 17 #69, a safe stop
])
def test_late_changes_of_board_refused_or_stopped_before_are_placed_within_every_target(run_pick_and_place,
                                                                                         goal, width):
    s = run_pick_and_place(goal=goal, box_width=width)
    assert s["targets_missed"] == [], s["messages"]
    assert not s["stopped"] and exit_status(s) == 0 and s["late_change_blends"] == 2
    assert s["joint_limit_violations"] == 0 and s["box_touched_while_held"] == []
