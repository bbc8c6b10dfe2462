"""The two schedules the generalization report found missing targets, run physically: now within every target.

``low_back+yaw10.8+dy0.026`` was carried in front of the rack already turned
and shifted; its corner went into the left upper arm, the box was thrown and
the run still exited 0.  ``low_front+yaw6.9`` slipped 17 mm and opened the
chain 7.7 mm.  Carried in front of the named slot and turned while sliding
in, both are placed within every target (``drake_lfd.targets``), and their
exit status says so.
"""

import pytest

from drake_lfd.systems.pick_and_place import late_change_report
from drake_lfd.systems.settings import load_control_settings

LEVEL_CHANGE_LEAD_S = load_control_settings().pre_run.level_change_lead
from drake_lfd.systems.pick_and_place_summary import exit_status

REPORTED = (
    "low_back@0,low_back@5.55,low_back+yaw10.8+dy0.026+dx-0.012@6.86",
    "low_back@0,low_front@4.92,low_front+yaw6.9+dy-0.008+dx-0.001@6.67",
)


@pytest.mark.parametrize("goal", REPORTED)
def test_reported_schedules_are_placed_within_every_target(run_pick_and_place, goal):
    s = run_pick_and_place(goal=goal)
    assert s["targets_missed"] == [], s["messages"]
    assert not s["stopped"] and exit_status(s) == 0
    assert s["box_touched_while_held"] == [] and s["joint_limit_violations"] == 0
    assert s["box_final_position_error_m"] < 0.02 and s["box_slip_max_m"] < 0.010


def test_a_change_of_board_just_before_the_box_is_in_front_is_refused_as_too_late(box_skill, goal_factory):
    _, skill = box_skill
    names, times = skill.via_names, skill.via_times
    t_front = float(times[list(names).index("in_front")])

    def report(*events):
        return late_change_report([(t, goal_factory(spec, i)) for i, (spec, t) in enumerate(events)], names, times)

    late = t_front - 0.5 * LEVEL_CHANGE_LEAD_S
    (msg,) = report(("low_back", 0.0), ("high_front", late))
    assert "too late" in msg and "'low_back' to 'high_front'" in msg and "+22 cm" in msg
    # Down a board too, from an upper board that has been the goal only briefly (its carry not yet slowed)...
    carry = load_control_settings().pre_run.down_board_carry
    assert report(("low_back", 0.0), ("high_back", late - 0.5 * carry), ("low_front", late)) != []
    # ... but from a longer carry to it as late as the box is due in front, not after.
    assert report(("high_back", 0.0), ("low_front", t_front - 0.01)) == []
    assert report(("low_back", 0.0), ("high_back", late - carry), ("low_front", late)) == []
    assert report(("high_back", 0.0), ("low_front", t_front + 0.05)) != []
    assert report(("low_back", 0.0), ("high_front", t_front - 2 * LEVEL_CHANGE_LEAD_S)) == []
    # On the same board, or the same slot turned and shifted, any time: the box slides to it.
    assert report(("low_back", 0.0), ("low_front", t_front + 0.4), ("low_front+yaw-9+dy0.02", t_front + 0.5)) == []
