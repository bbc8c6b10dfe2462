"""A late change of board: the leader's plan joins the demonstration's slide-in by the next keyframe.

The generalization batch (seed 0) found two physical runs that slipped: a change
up a board 0.44 s before the box was due in front of the rack passed that
keyframe still rising at 0.5 m/s, overshot the slide-in by 12 cm and set the box
down 9 mm below the slot (13 mm of slip); a change down a board 0.8 s early
passed it sinking, and the next re-adaptation carried the box 2 cm below the
slide-in into the board's edge (a safe stop).  ``drake_lfd.systems.late_change``.
"""

import numpy as np

from drake_lfd.systems.late_change import LateChangeBlend
from drake_lfd.systems.lfd import TICK_HZ, PathwiseAdapter, ViaPoses
from drake_lfd.systems.pick_and_place_summary import exit_status


def _grid(skill):
    tg = np.unique(np.r_[np.arange(0.0, skill.t_end + 1e-9, 1.0 / TICK_HZ), skill.via_times])
    return tg[tg <= skill.t_end + 1e-9]


def _changed(skill, goal_factory, first, then, at, blend):
    """The leader's plan for ``first`` from the start, then anchored at skill time ``at`` for ``then``."""
    tg = _grid(skill)
    late = LateChangeBlend(skill.leader, skill.via_times, skill.via_names, tg) if blend else None
    ad = PathwiseAdapter(skill.leader, skill.via_times, tg, "leader", prior="frames", late_change=late)
    starts = skill.leader_demo.values[0], skill.follower_demo.values[0]
    plans = [skill.plan(goal_factory(spec, i).keyframes, *starts) for i, spec in enumerate((first, then))]
    current = ad.adapt(ViaPoses(0, plans[0].times, plans[0].leader), 0.0, None)
    return ad.adapt(ViaPoses(1, plans[1].times, plans[1].leader), at, current), current, plans[1]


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
