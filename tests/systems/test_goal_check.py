"""Goals whose carry would bring the box into an arm: found before the run, and no longer planned that way.

A slot turned and shifted towards the left arm used to be carried in front
of the rack already turned and shifted, and there the box's corner swings
into the left upper arm (the issue's thrown box).  Carried in front of the
named slot and turned while sliding in, the same goal is clear.
"""

import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.dual_arm_ik import DualArmIK
from drake_lfd.systems.goal_check import carry_clearance
from drake_lfd.systems.lfd import rigid_transform_to_pose7
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.systems.wiring import goal_keyframes, slot_keyframes, slot_pose

TURNED_LEFT = "low_back+yaw12+dy0.03"


@pytest.fixture(scope="module")
def wide_ik():
    scenario = load_scenario()
    scenario.box.size[1] = 0.22
    return DualArmIK(scenario)


def test_slot_keyframes_turn_and_shift_only_while_sliding_in(wide_ik):
    sc = wide_ik.scenario
    keys = slot_keyframes(sc, "low_back+yaw10+dy0.02+dx-0.01")
    named, goal = slot_pose(sc, "low_back"), slot_pose(sc, "low_back+yaw10+dy0.02+dx-0.01")
    g7, n7 = rigid_transform_to_pose7(goal), rigid_transform_to_pose7(named)
    np.testing.assert_allclose(keys[-1], g7, atol=1e-12)                   # the goal itself
    np.testing.assert_allclose(keys[3][3:], g7[3:], atol=1e-12)            # turned above the slot
    np.testing.assert_allclose(keys[3][:2], g7[:2], atol=1e-12)
    np.testing.assert_allclose(keys[2][3:], n7[3:], atol=1e-12)            # in front: the named slot's
    assert keys[2][1] == pytest.approx(n7[1]) and keys[2][0] == pytest.approx(sc.transport.carry_x)
    # An unmodified slot: the same keyframes as before.
    np.testing.assert_array_equal(slot_keyframes(sc, "high_front"), goal_keyframes(sc, slot_pose(sc, "high_front")))


def test_a_carry_that_brings_the_box_into_the_left_arm_is_found(wide_ik):
    q0 = wide_ik.scenario.initial_arm_q.q()
    turned_in_front = goal_keyframes(wide_ik.scenario, slot_pose(wide_ik.scenario, TURNED_LEFT))
    res = carry_clearance(wide_ik, turned_in_front, q0)
    assert not res.ok
    assert "in front of the rack" in res.where
    hit = {name.split("::")[-1] for pair in res.collisions for name in pair[:2]}
    assert "box_collision" in hit and any(name.startswith("left_") for name in hit)
    assert any(d < 0 for *_, d in res.collisions)  # penetrating, not just inside the margin
    assert "left_upper_arm_link" in res.describe()


def test_the_same_goal_carried_in_front_of_its_named_slot_is_clear(wide_ik):
    q0 = wide_ik.scenario.initial_arm_q.q()
    res = carry_clearance(wide_ik, slot_keyframes(wide_ik.scenario, TURNED_LEFT), q0)
    assert res.ok, res.describe()
    # A smaller margin for the check only: the solver's own is restored.
    margin = wide_ik.margin
    assert carry_clearance(wide_ik, slot_keyframes(wide_ik.scenario, TURNED_LEFT), q0, margin=0.003).ok
    assert wide_ik.margin == margin
    # It ends holding the box at the goal: both palms on their grasp poses there.
    end = wide_ik.solve_box(slot_pose(wide_ik.scenario, TURNED_LEFT), q_seed=res.q)
    assert end.success and np.max(np.abs(end.q - res.q)) < 1e-3


def test_bad_keyframes_are_refused(wide_ik):
    with pytest.raises(DrakeLfdError, match="keyframes"):
        carry_clearance(wide_ik, np.zeros((5, 6)))
    with pytest.raises(DrakeLfdError, match="samples_per_leg"):
        carry_clearance(wide_ik, slot_keyframes(wide_ik.scenario, "low_back"), samples_per_leg=0)


def test_scene_collisions_between_keyframes_can_be_deferred_to_the_repair_but_not_at_keyframes(tmp_path):
    """A beam across the straight carry from `lifted` to `in_front`: refused unless deferred; at a keyframe, always."""
    from drake_lfd.systems.adam import models_dir

    text = (models_dir() / "scenarios" / "box_shelf_beam_obstacle.yaml").read_text()
    weld = "X_PC: {translation: [0.37, 0.13, 1.10], rotation: !Rpy {deg: [0, 0, 90]}}"
    assert weld in text
    mid = tmp_path / "beam_mid_obstacle.yaml"
    mid.write_text(text.replace(weld, "X_PC: {translation: [0.285, 0.0, 1.05]}"))
    sc = load_scenario(mid)
    ik = DualArmIK(sc)
    keys = slot_keyframes(sc, "high_front")
    refused = carry_clearance(ik, keys)
    assert not refused.ok and any("beam" in a or "beam" in b for a, b, _ in refused.collisions)
    assert carry_clearance(ik, keys, defer=("beam",)).ok
    # The beam through the `lifted` keyframe's box: no repair can move a via-point, deferred or not.
    at_key = tmp_path / "beam_key_obstacle.yaml"
    at_key.write_text(text.replace(weld, "X_PC: {translation: [0.29, -0.13, 0.81]}"))
    ik_key = DualArmIK(load_scenario(at_key))
    blocked = carry_clearance(ik_key, slot_keyframes(ik_key.scenario, "high_front"), defer=("beam",))
    assert not blocked.ok
