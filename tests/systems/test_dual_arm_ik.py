"""Palm targets and dual-arm reachability of every place of the scenes."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import ADAM_NOMINAL_Q, ARM_SIDES
from drake_lfd.systems.dual_arm_ik import (
    DualArmIK,
    carry_path_reachability,
    grasp_transform,
    palm_target_poses,
    scenario_reachability,
)

#: Smallest acceptable singular value of an arm's tcp Jacobian at a place.
MIN_SINGULAR_VALUE = 0.05


@pytest.fixture(scope="module", params=["box_shelf", "box_shelf_wide"])
def ik(request):
    return DualArmIK(request.param)


def random_pose(rng):
    return RigidTransform(RollPitchYaw(rng.uniform(-np.pi, np.pi, 3)),
                          rng.uniform(-1.0, 1.0, 3))


def test_palm_targets_face_each_other_across_the_width():
    rng = np.random.default_rng(0)
    for _ in range(20):
        X_WO = random_pose(rng)
        width, press = rng.uniform(0.1, 0.5), 0.004
        targets = palm_target_poses(X_WO, width, press)
        z = {s: targets[s].rotation().matrix()[:, 2] for s in ARM_SIDES}
        y_box = X_WO.rotation().matrix()[:, 1]
        np.testing.assert_allclose(z["left"], -y_box, atol=1e-12)
        np.testing.assert_allclose(z["right"], y_box, atol=1e-12)
        p = {s: targets[s].translation() for s in ARM_SIDES}
        np.testing.assert_allclose(0.5 * (p["left"] + p["right"]),
                                   X_WO.translation(), atol=1e-12)
        # Each tcp lies press_depth inside its face, on the palm normal.
        np.testing.assert_allclose(p["left"] - p["right"],
                                   (width - 2 * press) * y_box, atol=1e-12)
        for side in ARM_SIDES:
            assert np.linalg.det(targets[side].rotation().matrix()) == \
                pytest.approx(1.0)


def test_grasp_transform_couples_the_palms():
    X_LR = grasp_transform(0.2, 0.004)
    np.testing.assert_allclose(X_LR.translation(), [0.0, 0.0, 0.192],
                               atol=1e-12)
    np.testing.assert_allclose(X_LR.rotation().matrix(),
                               np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    rng = np.random.default_rng(1)
    X_WO = random_pose(rng)
    targets = palm_target_poses(X_WO, 0.2, 0.004)
    np.testing.assert_allclose((targets["left"] @ X_LR).GetAsMatrix4(),
                               targets["right"].GetAsMatrix4(), atol=1e-12)


def test_palm_roll_and_clearance():
    X_WO = RigidTransform()
    rolled = palm_target_poses(X_WO, 0.2, 0.0, palm_roll=np.pi / 2)
    np.testing.assert_allclose(rolled["left"].rotation().matrix()[:, 0],
                               [0, 0, 1], atol=1e-12)
    level = palm_target_poses(X_WO, 0.2, 0.0)
    np.testing.assert_allclose(level["right"].rotation().matrix()[:, 0],
                               [1, 0, 0], atol=1e-12)
    apart = palm_target_poses(X_WO, 0.2, 0.004, clearance=0.05)
    assert apart["left"].translation()[1] == pytest.approx(0.1 - 0.004 + 0.05)


def test_palm_targets_reject_bad_sizes():
    with pytest.raises(DrakeLfdError, match="width"):
        palm_target_poses(RigidTransform(), -0.2)
    with pytest.raises(DrakeLfdError, match="press_depth"):
        palm_target_poses(RigidTransform(), 0.2, press_depth=0.1)


def test_every_place_is_reachable_by_both_arms_at_once(ik):
    reports = scenario_reachability(ik=ik)
    assert [r.name for r in reports] == ["pick"] + [
        s.name for s in ik.scenario.slots]
    lower = ik.plant.GetPositionLowerLimits()[:12]
    upper = ik.plant.GetPositionUpperLimits()[:12]
    for report in reports:
        result = report.result
        assert report.reachable, (report.name, result.collisions)
        assert result.collisions == []
        assert result.min_singular_value > MIN_SINGULAR_VALUE, report.name
        assert np.all(result.q >= lower) and np.all(result.q <= upper)
        # The solution really puts the palms on the box faces.
        X_WO = ik.scenario.slot(report.name).X_WO.to_rigid_transform()
        targets = palm_target_poses(X_WO, ik.scenario.box.width,
                                    ik.scenario.grasp.press_depth)
        reached = ik.tcp_poses(result.q)
        for side in ARM_SIDES:
            assert np.linalg.norm(reached[side].translation()
                                  - targets[side].translation()) < 1e-4


@pytest.mark.parametrize("slot", ["low_front", "high_back"])
def test_carry_path_to_slot_is_followed_without_collision(ik, slot):
    ok, smallest, failure = carry_path_reachability(ik, slot, 12)
    assert ok, failure
    assert smallest > MIN_SINGULAR_VALUE


def test_far_box_is_unreachable(ik):
    result = ik.solve_box(RigidTransform([1.2, 0.0, 1.0]))
    assert not result.success
    assert result.position_error > 0.1


def test_collisions_are_detected_and_grasp_contact_is_not(ik):
    far = RigidTransform([3.0, 0.0, 0.5])
    assert ik.collisions(ADAM_NOMINAL_Q, far) == []
    # The box put where the left forearm is at the nominal posture.
    ik.set_arm_q(ADAM_NOMINAL_Q)
    p_elbow = ik.plant.GetFrameByName("left_forearm_link").CalcPoseInWorld(
        ik.plant_context).translation()
    hits = ik.collisions(ADAM_NOMINAL_Q, RigidTransform(p_elbow))
    assert any("box" in a + b for a, b, _ in hits)
    # Palms pressing the box at the pick pose are the grasp, not a collision.
    result = ik.solve_box(ik.scenario.pick.X_WO.to_rigid_transform())
    assert result.success and result.collisions == []


def test_seed_of_wrong_shape_is_rejected(ik):
    with pytest.raises(DrakeLfdError, match="q_seed"):
        ik.solve_box(ik.scenario.pick.X_WO.to_rigid_transform(),
                     q_seed=np.zeros(6))
