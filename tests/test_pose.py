"""The 6-D pose primitive: exact via-poses in position and orientation, unit quaternions."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from drake_lfd.se3 import (
    compose_pose7,
    hemisphere_continuous,
    invert,
    matrix_to_pose7,
    pose7_to_matrix,
    relative_pose7,
    rotation_angle_between,
)


def test_pose_primitive_reproduces_the_demo(pose_primitive):
    t, p, pp = pose_primitive
    mean, var = pp.predict(t)
    assert mean.shape == (t.size, 7) and var.shape == (t.size, 6)
    assert np.max(np.abs(mean[:, :3] - p[:, :3])) < 1e-3
    assert np.max(rotation_angle_between(mean[:, 3:], p[:, 3:])) < 1e-3
    np.testing.assert_allclose(np.linalg.norm(mean[:, 3:], axis=1), 1.0, atol=1e-12)


@st.composite
def via_poses(draw):
    n = draw(st.integers(1, 4))
    times = sorted(draw(st.lists(st.floats(0.0, 3.0), min_size=n, max_size=n, unique=True)))
    times[0] = draw(st.sampled_from([times[0], 0.0]))
    pos = draw(st.lists(st.tuples(*[st.floats(-1, 1)] * 3), min_size=n, max_size=n))
    rotvec = draw(st.lists(st.tuples(*[st.floats(-2.5, 2.5)] * 3), min_size=n, max_size=n))
    return np.array(times), np.array(pos), np.array(rotvec)


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(via_poses())
def test_via_poses_are_met_exactly(pose_primitive, case):
    t, p, pp = pose_primitive
    times, pos, rotvec = case
    if times.size > 1 and np.diff(times).min() < 0.05 * pp.gmp.hyperparameters.length_scale.min():
        return
    quats = (Rotation.from_quat(p[0, 3:]) * Rotation.from_rotvec(rotvec)).as_quat()
    target = np.concatenate([pos, quats], axis=1)
    tq = np.concatenate([np.linspace(0, 3, 40), times])
    out = pp.adapter(tq, times).condition(target)
    assert np.max(np.abs(out[40:, :3] - pos)) <= 1e-9
    assert np.max(rotation_angle_between(out[40:, 3:], quats)) <= 1e-7
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:], axis=1), 1.0, atol=1e-12)


def test_position_only_via_pose_leaves_orientation_to_the_primitive(pose_primitive):
    t, p, pp = pose_primitive
    ad = pp.adapter(np.array([1.5]), [1.5], via_mask=np.array([[True, False]]))
    target = np.array([[0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0]])
    out = ad.condition(target)
    np.testing.assert_allclose(out[0, :3], target[0, :3], atol=1e-9)
    assert rotation_angle_between(out[0, 3:], ad.prior[0, 3:]) < 1e-9


def test_se3_helpers_round_trip_and_compose():
    rng = np.random.default_rng(0)
    p = np.concatenate([rng.normal(size=(20, 3)), Rotation.random(20, random_state=1).as_quat()], axis=1)
    X = pose7_to_matrix(p)
    back = matrix_to_pose7(X)
    np.testing.assert_allclose(back[:, :3], p[:, :3], atol=1e-12)
    assert np.max(rotation_angle_between(back[:, 3:], p[:, 3:])) < 1e-12
    np.testing.assert_allclose(invert(X) @ X, np.broadcast_to(np.eye(4), X.shape), atol=1e-12)
    rel = relative_pose7(p[:10], p[10:])
    again = compose_pose7(p[:10], rel)
    np.testing.assert_allclose(again[:, :3], p[10:, :3], atol=1e-12)
    assert np.max(rotation_angle_between(again[:, 3:], p[10:, 3:])) < 1e-12


def test_hemisphere_continuity_removes_sign_flips():
    q = Rotation.from_rotvec(np.outer(np.linspace(0, 3, 50), [0, 0, 1])).as_quat()
    flipped = q * np.where(np.arange(50) % 3 == 0, -1, 1)[:, None]
    fixed = hemisphere_continuous(flipped)
    assert np.all(np.einsum("ij,ij->i", fixed[1:], fixed[:-1]) > 0)
    assert np.max(rotation_angle_between(fixed, q)) < 1e-12
