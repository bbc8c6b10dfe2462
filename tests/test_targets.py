"""The pick-and-place targets: a summary within every bound passes, each miss is named with its excess and time."""

import math

import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.targets import TARGETS, missed_targets

GOOD_PHYSICAL = {"mode": "physical", "box_final_position_error_m": 0.0097, "box_slip_max_m": 0.006,
                 "box_slip_max_at_s": 6.1, "box_tilt_max_rad": math.radians(0.5),
                 "closed_chain_position_error_max_m": 0.003, "closed_chain_rotation_error_max_rad": math.radians(0.85),
                 "closed_chain_error_max_at_s": 7.0, "joint_limit_violations": 0, "box_dropped": False,
                 "box_touched_while_held": []}


def test_a_summary_within_every_target_misses_none():
    assert missed_targets(GOOD_PHYSICAL) == []


@pytest.mark.parametrize("target", TARGETS["physical"], ids=lambda t: t.key)
def test_each_bound_is_inclusive_and_a_miss_says_by_how_much_and_when(target):
    at = dict(GOOD_PHYSICAL, **{target.key: target.bound})
    assert missed_targets(at) == []
    over = dict(GOOD_PHYSICAL, **{target.key: target.bound * 1.5})
    (line,) = missed_targets(over)
    assert line.startswith(target.label)
    assert f"({target.bound * 0.5 * target.scale:.1f} {target.unit} over)" in line
    if target.when:
        assert f"at {GOOD_PHYSICAL[target.when]:.2f} s" in line


def test_kinematic_chain_bounds_are_tighter_than_physical():
    s = dict(GOOD_PHYSICAL, mode="kinematic", closed_chain_position_error_max_m=0.003,
             closed_chain_rotation_error_max_rad=math.radians(0.3))
    (line,) = missed_targets(s)
    assert "executed closed chain 3.00 mm > 1 mm" in line
    assert missed_targets(s, "physical") == []


def test_violations_drops_touches_and_non_finite_values_are_misses():
    s = dict(GOOD_PHYSICAL, joint_limit_violations=14, joint_velocity_max_fraction_of_limit=1.25,
             joint_velocity_max_at_s=12.2, box_dropped=True, box_touched_while_held=["left_upper_arm_link"],
             box_slip_max_m=float("nan"))
    lines = missed_targets(s)
    assert any(line.startswith("slip while held") and "not finite" in line for line in lines)
    assert "14 joint-limit violations, fastest joint 1.25 of its limit at 12.20 s" in lines
    assert "box dropped" in lines and "box touched left_upper_arm_link while held" in lines


def test_unknown_mode_is_refused():
    with pytest.raises(DrakeLfdError, match="mode"):
        missed_targets({"mode": "dreaming"})
