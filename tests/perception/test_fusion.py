"""One box pose from both tracked hands: exact fusion, the gate, prediction through gaps, keypoint orientation."""

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.demos import load_demo
from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception.fusion import (
    BOTH,
    DISAGREE,
    LEFT,
    LOST,
    PREDICTED,
    WAITING,
    BoxPoseFusion,
    FusionSettings,
    box_rotation_from_wrists,
    load_fusion_settings,
    velocity_at,
    weighted_mean_pose7,
)
from drake_lfd.perception.observation import HandObservation
from drake_lfd.perception.synth import SynthConfig, hand_grasps
from drake_lfd.se3 import compose_pose7, rotation_angle_between

X_B_HANDS = np.array(hand_grasps(SynthConfig()))
DT = 1.0 / 30.0


def _box(rng, yaw=None, roll=None, pitch=None):
    e = rng.uniform(-0.4, 0.4, 3) if yaw is None else np.array([yaw, pitch or 0.0, roll or 0.0])
    return np.r_[rng.uniform([0.4, -0.1, 0.6], [0.6, 0.1, 0.9]), Rotation.from_euler("ZYX", e).as_quat()]


def _aruco_obs(t, box, valid=(True, True), reproj=(0.2, 0.2), offset=None):
    hands = compose_pose7(np.broadcast_to(box, (2, 7)), X_B_HANDS)
    if offset is not None:
        hands = hands.copy()
        hands[1, :3] += offset
    return HandObservation(t, hands, np.array(valid), True, reprojection_px=np.array(reproj, float))


def _kp_obs(t, box, valid=(True, True), conf=(0.9, 0.9), depth=(1.0, 1.0)):
    hands = compose_pose7(np.broadcast_to(box, (2, 7)), X_B_HANDS)
    hands[:, 3:] = [0.0, 0.0, 0.0, 1.0]  # a keypoint source's orientation is not a measurement
    return HandObservation(t, hands, np.array(valid), False, keypoint_confidence=np.array(conf, float),
                           depth_m=np.array(depth, float))


def _err(pose, truth):
    return float(np.linalg.norm(pose[:3] - truth[:3])), float(rotation_angle_between(pose[3:], truth[3:]))


def test_two_exact_hands_give_the_true_box_pose():
    rng = np.random.default_rng(0)
    for _ in range(20):
        box = _box(rng)
        f = BoxPoseFusion(X_B_HANDS)
        # Different confidences: the weights differ, the measurements agree, the mean is the truth.
        out = f.step(_aruco_obs(0.0, box, reproj=(0.1, 1.7)))
        assert out.mode == BOTH and out.valid and out.used.all() and out.reason == ""
        ep, ea = _err(out.pose, box)
        assert ep < 1e-9 and ea < 1e-9
        # Later exact ticks of a still box leave it there.
        for k in range(1, 5):
            out = f.step(_aruco_obs(k * DT, box))
        ep, ea = _err(out.pose, box)
        assert ep < 1e-9 and ea < 1e-9 and np.abs(out.twist).max() < 1e-9


def test_two_exact_wrists_give_the_true_box_pose_when_it_has_no_turn_about_their_axis():
    # The hands are on the box's sides (its y axis): any rotation about an axis perpendicular to y (yaw, roll
    # and their mixtures, no twist about y) is seen from the wrists alone.
    rng = np.random.default_rng(1)
    for _ in range(20):
        axis = np.r_[rng.normal(), 0.0, rng.normal()]
        box = np.r_[0.5, 0.0, 0.8, Rotation.from_rotvec(axis / np.linalg.norm(axis) * rng.uniform(0, 0.6)).as_quat()]
        out = BoxPoseFusion(X_B_HANDS).step(_kp_obs(0.0, box))
        ep, ea = _err(out.pose, box)
        assert out.mode == BOTH and ep < 1e-9 and ea < 1e-9


def test_wrist_orientation_cannot_see_a_turn_about_the_wrists_axis():
    # Pitch about the box's y axis (the hands are on its sides) moves neither wrist: it stays the nominal's,
    # while the wrists' direction is met exactly.
    box = np.r_[0.5, 0.0, 0.8, Rotation.from_euler("ZY", [0.3, 0.1]).as_quat()]
    hands = compose_pose7(np.broadcast_to(box, (2, 7)), X_B_HANDS)
    q = box_rotation_from_wrists(hands[0, :3], hands[1, :3], X_B_HANDS, [0, 0, 0, 1.0])
    d_B = X_B_HANDS[1, :3] - X_B_HANDS[0, :3]
    d_W = hands[1, :3] - hands[0, :3]
    np.testing.assert_allclose(Rotation.from_quat(q).apply(d_B / np.linalg.norm(d_B)), d_W / np.linalg.norm(d_W),
                               atol=1e-12)
    assert rotation_angle_between(q, box[3:]) == pytest.approx(0.1, abs=0.01)
    assert rotation_angle_between(q, Rotation.from_euler("Z", 0.3).as_quat()) < 1e-9


def test_keypoint_confidence_and_depth_set_the_weights():
    f = BoxPoseFusion(X_B_HANDS)
    box = np.r_[0.5, 0.0, 0.8, 0, 0, 0, 1.0]
    sp, sr = f.hand_sigmas(_kp_obs(0.0, box, conf=(0.9, 0.45), depth=(1.0, 1.0)))
    assert sp[1] == pytest.approx(2 * sp[0]) and np.all(np.isinf(sr))
    sp2, _ = f.hand_sigmas(_kp_obs(0.0, box, conf=(0.9, 0.9), depth=(1.0, 2.0)))
    assert sp2[1] > 2.5 * sp2[0]  # the depth noise grows with depth squared
    sp3, _ = f.hand_sigmas(_kp_obs(0.0, box, depth=(1.0, np.nan)))
    assert np.isinf(sp3[1])  # no depth: no measurement


def test_a_worse_reprojection_weighs_less():
    box = np.r_[0.5, 0.0, 0.8, 0, 0, 0, 1.0]
    f = BoxPoseFusion(X_B_HANDS)
    obs = _aruco_obs(0.0, box, reproj=(0.0, 1.5), offset=[0.0, 0.0, 0.01])  # the right hand 1 cm high
    m = f.implied(obs)
    w = 1.0 / m.sigma_position ** 2
    out = f.step(obs)
    assert out.mode == BOTH
    assert out.pose[2] - box[2] == pytest.approx(0.01 * w[1] / w.sum(), abs=1e-12)
    assert out.pose[2] - box[2] < 0.0025  # nearer the better hand than the middle


def test_one_hand_beyond_the_gate_gives_the_other_hands_estimate_and_says_so():
    rng = np.random.default_rng(2)
    box = _box(rng)
    f = BoxPoseFusion(X_B_HANDS)
    for k in range(10):
        f.step(_aruco_obs(k * DT, box))
    out = f.step(_aruco_obs(10 * DT, box, offset=[0.0, 0.08, 0.0]))  # the right hand 8 cm off
    assert out.mode == LEFT and out.valid and list(out.used) == [True, False]
    assert "right hand's box is" in out.reason and "from the prediction" in out.reason
    assert out.disagreement[0] > f.settings.gate_distance
    ep, ea = _err(out.pose, box)
    assert ep < 1e-9 and ea < 1e-9


def test_hands_disagreeing_longer_than_the_gate_allows_stop():
    box = np.r_[0.5, 0.0, 0.8, 0, 0, 0, 1.0]
    f = BoxPoseFusion(X_B_HANDS)
    f.step(_aruco_obs(0.0, box))
    k, out = 1, None
    while k * DT <= 1.0:
        out = f.step(_aruco_obs(k * DT, box, offset=[0.0, 0.08, 0.0]))
        if out.mode == DISAGREE:
            break
        k += 1
    assert out.mode == DISAGREE and not out.valid and "stop" in out.reason
    assert k * DT == pytest.approx(f.settings.disagreement_timeout + DT, abs=DT + 1e-9)
    # Agreeing again: measured again.
    assert f.step(_aruco_obs((k + 1) * DT, box)).mode == BOTH


def test_one_hand_never_seen_never_starts_the_estimate():
    box = np.r_[0.5, 0.0, 0.8, 0, 0, 0, 1.0]
    f = BoxPoseFusion(X_B_HANDS)
    for k in range(30):
        out = f.step(_aruco_obs(k * DT, box, valid=(True, False)))
        assert out.mode == WAITING and not out.valid
    assert "needs both hands" in out.reason


def _moving(t, v=(0.2, -0.1, 0.05), w=(0.0, 0.0, 0.4)):
    q = Rotation.from_rotvec(np.asarray(w) * t) * Rotation.from_euler("Z", 0.1)
    return np.r_[np.array([0.5, 0.0, 0.8]) + np.asarray(v) * t, q.as_quat()]


def test_constant_velocity_prediction_through_a_short_gap_then_held():
    f = BoxPoseFusion(X_B_HANDS)
    n = 45
    for k in range(n):
        f.step(_aruco_obs(k * DT, _moving(k * DT)))
    np.testing.assert_allclose(f.twist, [0.2, -0.1, 0.05, 0.0, 0.0, 0.4], atol=0.02)
    k = n
    while (k - n + 1) * DT <= f.settings.prediction_horizon + 1e-9:
        out = f.step(_aruco_obs(k * DT, _moving(k * DT), valid=(False, False)))
        assert out.mode == PREDICTED and out.valid
        k += 1
    ep, ea = _err(out.pose, _moving((k - 1) * DT))
    assert ep < 0.003 and ea < np.deg2rad(0.5)
    held = f.step(_aruco_obs(k * DT, _moving(k * DT), valid=(False, False)))
    assert held.mode == LOST and not held.valid and np.all(held.twist == 0)
    np.testing.assert_array_equal(held.pose, f.step(_aruco_obs((k + 1) * DT, box := _moving(0), (False, False))).pose)
    # After the horizon one hand does not restart it; both agreeing do, with the velocity reset, converging
    # on them at the capped gain (no jump).
    assert f.step(_aruco_obs((k + 2) * DT, box, valid=(True, False))).mode == LOST
    gap = _err(held.pose, box)[0]
    out = f.step(_aruco_obs((k + 3) * DT, box))
    assert out.mode == BOTH and np.all(out.twist[:3] == 0)
    assert _err(out.pose, box)[0] == pytest.approx((1 - f.settings.max_gain) * gap, rel=1e-6)
    for j in range(k + 4, k + 40):
        out = f.step(_aruco_obs(j * DT, box))
    assert _err(out.pose, box)[0] < 0.002


def test_one_wrist_updates_the_position_with_the_predicted_orientation():
    box = np.r_[0.5, 0.0, 0.8, Rotation.from_euler("Z", 0.2).as_quat()]
    f = BoxPoseFusion(X_B_HANDS)
    for k in range(5):
        f.step(_kp_obs(k * DT, box))
    moved = box.copy()
    moved[:3] += [0.01, 0.0, 0.0]
    out = f.step(_kp_obs(5 * DT, moved, valid=(False, True)))
    assert out.mode == "right only" and np.isinf(f.implied(_kp_obs(0, moved, (False, True))).sigma_rotation[1])
    assert 0.0 < out.pose[0] - box[0] <= 0.01
    assert rotation_angle_between(out.pose[3:], box[3:]) < 1e-9


def test_weighted_mean_pose7_of_two_rotations_is_the_geodesic_point():
    qa, qb = Rotation.from_euler("Z", 0.0), Rotation.from_euler("Z", 0.9)
    P = np.array([np.r_[0, 0, 0, qa.as_quat()], np.r_[1, 0, 0, qb.as_quat()]])
    m = weighted_mean_pose7(P, [1.0, 3.0], [1.0, 2.0])
    assert m[0] == pytest.approx(0.75)
    assert rotation_angle_between(m[3:], Rotation.from_euler("Z", 0.6).as_quat()) < 1e-12


def test_velocity_at_a_point_of_a_turning_body():
    v = velocity_at(np.r_[0, 0, 0, 0, 0, 0, 1.0], [0.1, 0, 0, 0, 0, 2.0], np.r_[0, 0.5, 0, 0, 0, 0, 1.0])
    np.testing.assert_allclose(v, [0.1 - 1.0, 0, 0, 0, 0, 2.0])


def test_settings_file_and_bad_settings():
    s = load_fusion_settings()
    assert s.gate_angle == pytest.approx(np.deg2rad(15.0)) and s.prediction_horizon > 0
    with pytest.raises(DrakeLfdError, match="unknown setting 'gate'"):
        FusionSettings.from_dict({"gate": 1.0})
    with pytest.raises(DrakeLfdError, match="gate_distance"):
        FusionSettings.from_dict({"gate_distance": -1.0})
    with pytest.raises(DrakeLfdError, match="must be a number"):
        FusionSettings.from_dict({"gate_distance": "far"})
    with pytest.raises(DrakeLfdError, match="does not exist"):
        load_fusion_settings("no/such/file.yaml")


def test_bad_input():
    with pytest.raises(DrakeLfdError, match="X_B_hands"):
        BoxPoseFusion(np.zeros((3, 7)))
    with pytest.raises(DrakeLfdError, match="settings"):
        BoxPoseFusion(X_B_HANDS, settings={"gate_distance": 0.1})
    f = BoxPoseFusion(X_B_HANDS)
    with pytest.raises(DrakeLfdError, match="obs"):
        f.step_at(0.0, np.zeros((2, 7)))
    f.step(_aruco_obs(1.0, np.r_[0.5, 0, 0.8, 0, 0, 0, 1.0]))
    with pytest.raises(DrakeLfdError, match="backwards"):
        f.step(_aruco_obs(0.5, np.r_[0.5, 0, 0.8, 0, 0, 0, 1.0]))


@pytest.mark.parametrize("which", ["video", "keypoints"])
def test_fused_box_on_a_synthetic_sequence(which, seq20, tracked20, camera):
    from drake_lfd.perception.keypoints import KeypointHandSource

    obs = tracked20[0] if which == "video" else KeypointHandSource(seq20.out.keypoints, camera).read_all()
    truth = load_demo(seq20.out.truth_box).values
    X_B = np.array(hand_grasps(seq20.config))
    f = BoxPoseFusion(X_B, dataclasses.replace(load_fusion_settings()), focal_px=camera.fx)
    out = [f.step(o) for o in obs]
    valid = np.array([o.valid for o in out])
    P = np.array([o.pose for o in out])
    e = np.linalg.norm(P[:, :3] - truth[:, :3], axis=1)[valid]
    a = rotation_angle_between(P[:, 3:], truth[:, 3:])[valid]
    assert valid.mean() > 0.9
    # Mean box error within the per-hand tracking error (2.4 mm ArUco, 4.9 mm keypoints), its orientation
    # within a few degrees (keypoints: the box's pitch about the wrists' axis is not observable).
    assert e.mean() < (0.004 if which == "video" else 0.007)
    assert np.rad2deg(a.mean()) < (1.0 if which == "video" else 2.5)
    assert not any(o.mode == DISAGREE for o in out)


def test_the_trackers_report_what_the_fusion_weighs(seq20, tracked20, camera):
    from drake_lfd.perception.keypoints import KeypointHandSource

    obs = tracked20[0]
    valid = np.array([o.valid for o in obs])
    reproj = np.array([o.reprojection_px for o in obs])
    assert np.all(np.isfinite(reproj[valid])) and np.all(reproj[valid] >= 0)
    assert np.all(reproj[valid] <= 2.0)  # the tracker's max_reprojection_px
    kp = KeypointHandSource(seq20.out.keypoints, camera).read_all()
    conf = np.array([o.keypoint_confidence for o in kp])
    depth = np.array([o.depth_m for o in kp])
    kv = np.array([o.valid for o in kp])
    assert np.all(conf[kv] >= 0.5) and np.all(np.isfinite(depth[kv]))


def test_a_correction_after_a_gap_is_spread_over_ticks():
    box = np.r_[0.5, 0.0, 0.8, 0, 0, 0, 1.0]
    f = BoxPoseFusion(X_B_HANDS)
    for k in range(10):
        f.step(_aruco_obs(k * DT, box))
    for k in range(10, 14):  # a gap: the prediction's variance grows
        f.step(_aruco_obs(k * DT, box, valid=(False, False)))
    moved = box + [0.01, 0, 0, 0, 0, 0, 0]
    out = f.step(_aruco_obs(14 * DT, moved))
    assert out.mode == BOTH
    assert 0.0 < out.pose[0] - box[0] <= f.settings.max_gain * 0.01 + 1e-12
    # ... and the rest over the next ticks.
    for k in range(15, 45):
        out = f.step(_aruco_obs(k * DT, moved))
    assert abs(out.pose[0] - moved[0]) < 0.002


def test_the_ticks_float_paths_are_the_array_expressions_bitwise():
    """The fusion's per-tick arithmetic on floats (the markers' implied boxes and their deviations, the two-hand
    mean, the filter's gain) gives the array expressions' results to the bit, on random inputs."""
    from drake_lfd.perception import fusion as fu
    from drake_lfd.perception import scalar_se3 as ss

    rng = np.random.default_rng(5)
    f = BoxPoseFusion(X_B_HANDS)
    for _ in range(2000):
        box = _box(rng)
        valid = rng.random(2) < 0.8
        reproj = rng.choice([0.0, 0.3, 1.7, np.nan, -0.1], 2)
        obs = _aruco_obs(0.0, box, tuple(valid), tuple(reproj), offset=rng.normal(0, 0.01, 3))
        # implied() on markers, as the array expressions wrote it
        sp, sr = f.hand_sigmas(obs)
        v = np.isfinite(sp)
        poses = np.tile(np.r_[0.0, 0, 0, 0, 0, 0, 1], (2, 1))
        for k in np.flatnonzero(v):
            poses[k] = ss.compose_pose7(obs.poses[k].tolist(), f._X_hands_B_t[k])
        sp_box = np.sqrt(sp ** 2 + (f.lever * sr) ** 2)
        m = f.implied(obs)
        assert np.array_equal(m.poses, poses) and np.array_equal(m.valid, v) and np.array_equal(m.rotation_measured, v)
        assert np.array_equal(m.sigma_position, np.where(v, sp_box, np.inf))
        assert np.array_equal(m.sigma_rotation, np.where(v, sr, np.inf))
        # the two-hand mean
        P = np.stack([_box(rng), _box(rng)])
        wp, wr = rng.uniform(0, 1e5, 2), rng.uniform(0, 1e4, 2) * (rng.random(2) < 0.8)
        wp[rng.random(2) < 0.2] = 0.0
        if not wp.sum() > 0:
            wp[0] = 1.0
        got = fu._weighted_mean_pose7_2(P.tolist(), wp.tolist(), wr.tolist(), wp[0] + wp[1], wr[0] + wr[1])
        assert np.array_equal(np.array(got), fu._weighted_mean_pose7(P, wp, wr))
        # the filter's gain, against its array expressions
        cv = fu._CV(0.2)
        cv.P = np.array([[rng.uniform(1e-6, 1e-2), rng.uniform(-1e-3, 1e-3)], [0.0, rng.uniform(1e-4, 1.0)]])
        cv.P[0, 1] = cv.P[1, 0] = rng.uniform(-1e-4, 1e-4)
        P0, r_var, k_max = cv.P.copy(), rng.uniform(1e-7, 1e-2), rng.choice([0.3, 1.0])
        k = P0[:, 0] / (P0[0, 0] + r_var)
        if k[0] > k_max:
            k = k * (k_max / k[0])
        A = np.eye(2) - np.outer(k, [1.0, 0.0])
        assert cv.gain(r_var, k_max) == tuple(k.tolist())
        assert np.array_equal(cv.P, A @ P0 @ A.T + r_var * np.outer(k, k))
