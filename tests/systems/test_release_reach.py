"""Where the whole demonstrated release is out of an arm's reach, the palms let go opening less.

Seed 0 of ``bench_generalization.py`` had 9 of 200 schedules (``high_back``
or ``high_front`` turned -9 to -12 deg) whose left elbow would have had to
stretch straight to open the palms as demonstrated: the IK stopped at its
margin, 16-54 mm behind, and the phase waited up to 7.5 s for it.
``drake_lfd.systems.release_reach``.
"""

import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems import pick_and_place as pp
from drake_lfd.systems.pick_and_place_summary import exit_status
from drake_lfd.systems.settings import load_control_settings

TURNED_DEEP = "high_back@0,high_back@3.57,high_back+yaw-12.0+dy0.000+dx-0.002@6.33"


def _task(box_skill, **options):
    return pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, **options), fit=lambda *_a: (box_skill[1], "reused"))


def test_a_release_opened_less_moves_only_the_released_via_poses_along_the_demonstrated_opening(box_skill,
                                                                                             goal_factory):
    _, skill = box_skill
    keys = goal_factory("low_back+yaw-10").keyframes
    starts = skill.leader_demo.values[0], skill.follower_demo.values[0]
    full, half = skill.plan(keys, *starts), skill.plan(keys, *starts, release_opening=0.5)
    assert skill.plan(keys, *starts, release_opening=1.0) is full  # the same plan, memoized
    r = list(skill.via_names).index("released")
    others = np.arange(len(skill.via_names)) != r
    for a, b in ((full.leader, half.leader), (full.follower, half.follower)):
        assert np.array_equal(a[others], b[others])
    # Each palm half way from its grasp on the box (the held via-pose at the slot) to the demonstrated release.
    slot = list(skill.via_names).index("slot")
    for a, b in ((full.leader, half.leader), (full.follower, half.follower)):
        np.testing.assert_allclose(b[r, :3], 0.5 * (a[slot, :3] + a[r, :3]), atol=1e-9)
        assert np.linalg.norm(a[r, :3] - a[slot, :3]) > 0.05  # the demonstrated opening is several cm
    for bad in (0.0, -0.2, 1.5, float("nan")):
        with pytest.raises(DrakeLfdError, match="release_opening"):
            skill.plan(keys, *starts, release_opening=bad)


def test_goals_within_reach_keep_the_whole_release_and_a_turned_deep_slot_opens_less(box_skill):
    default = _task(box_skill)
    assert all(g.release_opening == 1.0 for _, g in default.goal_events)
    assert not any("let go opening" in m for m in default.messages)
    deep = _task(box_skill, goal=TURNED_DEEP, box_width=0.192)
    openings = [g.release_opening for _, g in deep.goal_events]
    assert openings[:2] == [1.0, 1.0] and 0.0 < openings[-1] < 1.0
    assert any("let go opening" in m for m in deep.messages)


def test_the_turned_deep_slot_is_released_without_the_ik_stalling_at_its_elbow_margin(run_pick_and_place):
    s = run_pick_and_place(kinematic=True, goal=TURNED_DEEP, box_width=0.192)
    lag_ok = load_control_settings().speed_governor.lag_ok
    # Opening as demonstrated, the left elbow stopped at its margin 32 mm short and the phase waited 3.5 s.
    assert s["ik_lag_max_m"] < lag_ok, s["messages"]
    assert s["time_scaling_extra_s"] < 1.5
    assert s["targets_missed"] == [] and exit_status(s) == 0
    assert s["closed_chain_position_error_max_m"] < 0.001


def test_a_run_of_cycles_releases_each_cycle_s_goal_as_checked_before_the_run(run_pick_and_place):
    # The soak's high_back+yaw-10: opening as demonstrated the IK stopped 19 mm short in every cycle.
    s = run_pick_and_place(kinematic=True, cycles=2, goal="high_back+yaw-10@0")
    assert any("let go opening" in m for m in s["messages"])
    lag_ok = load_control_settings().speed_governor.lag_ok
    assert s["cycles_met_every_target"] == 2
    assert all(c["ik_lag_max_m"] < lag_ok for c in s["cycle_summaries"])
