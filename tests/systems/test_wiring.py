"""Goal specifications and box keyframes (wiring), and the goal schedule's parsing (pick_and_place)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.lfd import rigid_transform_to_pose7
from drake_lfd.systems.pick_and_place import goal_events_from_text, parse_goals
from drake_lfd.systems.scenario import carry_waypoints, load_scenario
from drake_lfd.systems.wiring import goal_keyframes, slot_pose


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


def test_slot_pose_modifiers_turn_about_the_vertical_and_shift(scenario):
    X = scenario.slot("low_back").X_WO.to_rigid_transform()
    np.testing.assert_allclose(slot_pose(scenario, "low_back").GetAsMatrix4(), X.GetAsMatrix4(), atol=1e-15)
    turned = slot_pose(scenario, "low_back+yaw12")
    R_rel = turned.rotation() @ X.rotation().inverse()
    np.testing.assert_allclose(RollPitchYaw(R_rel).vector(), [0.0, 0.0, np.deg2rad(12)], atol=1e-12)
    np.testing.assert_allclose(turned.translation(), X.translation(), atol=1e-15)
    moved = slot_pose(scenario, "low_back+dx0.05+dz-0.01+yaw-3")
    np.testing.assert_allclose(moved.translation() - X.translation(), [0.05, 0.0, -0.01], atol=1e-12)


@pytest.mark.parametrize("spec, match", [("low_back+tilt3", "modifier"), ("low_back+yaw", "modifier"),
                                         ("no_such_slot", "no_such_slot")])
def test_bad_slot_specs_are_clear_errors(scenario, spec, match):
    with pytest.raises(DrakeLfdError, match=match):
        slot_pose(scenario, spec)


def test_goal_keyframes_follow_the_scenario_carry_path(scenario):
    keys = goal_keyframes(scenario, slot_pose(scenario, "high_front"))
    ref = np.array([rigid_transform_to_pose7(X) for X in carry_waypoints(scenario, "high_front")])
    assert keys.shape == (5, 7)
    np.testing.assert_allclose(keys, ref, atol=1e-15)
    # For a turned slot: the same positions, the slot's orientation from in_front on.
    X = slot_pose(scenario, "high_front+yaw10")
    turned = goal_keyframes(scenario, X)
    np.testing.assert_allclose(turned[:, :3], keys[:, :3], atol=1e-15)
    np.testing.assert_allclose(turned[:2, 3:], keys[:2, 3:], atol=1e-15)
    q_slot = rigid_transform_to_pose7(RigidTransform(X.rotation(), X.translation()))[3:]
    for k in (2, 3, 4):
        assert abs(abs(np.dot(turned[k, 3:], q_slot)) - 1.0) < 1e-12


def test_goal_schedules_parse_times_and_default_to_zero(scenario):
    assert parse_goals("high_front, low_back@4.5 ,low_back+yaw12@6") == [
        ("high_front", 0.0), ("low_back", 4.5), ("low_back+yaw12", 6.0)]
    events = goal_events_from_text(scenario, "high_front@0,low_back@4.5")
    assert [(t, g.revision, g.name) for t, g in events] == [(0.0, 0, "high_front"), (4.5, 1, "low_back")]
    np.testing.assert_allclose(events[1][1].goal_pose, rigid_transform_to_pose7(slot_pose(scenario, "low_back")))
