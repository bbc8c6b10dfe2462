"""drake_lfd.se3: the one quaternion / SE(3) implementation, checked against scipy and known rotations."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import (
    as_unit_quaternions,
    compose_pose7,
    exp_map,
    hemisphere_continuous,
    invert,
    log_map,
    matrix_to_pose7,
    mean_rotation,
    pose7_to_matrix,
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    relative_pose7,
    rotation_angle_between,
    slerp,
    world_rotation_vector,
)


def _quats(rng, n):
    return Rotation.random(n, random_state=rng).as_quat()


def _poses(rng, n):
    return np.concatenate([rng.normal(size=(n, 3)), _quats(rng, n)], axis=1)


def test_product_is_composition_of_rotations():
    rng = np.random.default_rng(0)
    a, b = _quats(rng, 30), _quats(rng, 30)
    want = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_matrix()
    assert np.abs(Rotation.from_quat(quat_multiply(a, b)).as_matrix() - want).max() < 1e-12
    # Known: a quarter turn about z after a quarter turn about x sends y to x... and broadcasting one by many.
    qz = Rotation.from_euler("z", 90, degrees=True).as_quat()
    qx = Rotation.from_euler("x", 90, degrees=True).as_quat()
    assert np.allclose(quat_rotate(quat_multiply(qz, qx), [0.0, 1.0, 0.0]), [-0.0, 0.0, 1.0], atol=1e-12)
    assert np.allclose(quat_rotate(qz, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-15)
    assert quat_multiply(qz, a).shape == (30, 4)
    # q q* = identity.
    assert np.allclose(quat_multiply(a, quat_conjugate(a)), [0, 0, 0, 1], atol=1e-15)


def test_rotate_matches_scipy():
    rng = np.random.default_rng(1)
    q, v = _quats(rng, 40), rng.normal(size=(40, 3))
    assert np.abs(quat_rotate(q, v) - Rotation.from_quat(q).apply(v)).max() < 1e-12


def test_log_and_exp_are_inverse_and_match_known_rotations():
    rng = np.random.default_rng(2)
    q_ref = _quats(rng, 1)[0]
    q = _quats(rng, 50)
    v = log_map(q, q_ref)
    assert v.shape == (50, 3) and np.linalg.norm(v, axis=1).max() <= np.pi + 1e-12
    back = exp_map(v, q_ref)
    # The same rotation (q and -q are one rotation).
    assert np.abs(np.abs(np.sum(back * q, axis=1)) - 1.0).max() < 1e-12
    v2 = rng.uniform(-1, 1, size=(50, 3))
    v2 *= (np.pi - 1e-3) * rng.uniform(0, 1, size=(50, 1)) / np.linalg.norm(v2, axis=1, keepdims=True)
    assert np.abs(log_map(exp_map(v2, q_ref), q_ref) - v2).max() < 1e-12
    # Known: a turn of theta about z relative to the identity is (0, 0, theta); about the reference's own axes.
    for theta in (0.0, 1e-9, 0.3, 3.0):
        q_z = Rotation.from_euler("z", theta).as_quat()
        assert np.allclose(log_map(q_z, [0, 0, 0, 1.0]), [0, 0, theta], atol=1e-15)
    assert np.abs(log_map(q, q_ref) - (Rotation.from_quat(q_ref).inv() * Rotation.from_quat(q)).as_rotvec()).max() < 1e-9
    # One quaternion in, one vector out; exp of zero is the reference itself.
    assert log_map(q[0], q_ref).shape == (3,)
    assert np.allclose(exp_map(np.zeros(3), q_ref), q_ref, atol=1e-15)


def test_world_rotation_vector_is_the_spatial_turn():
    rng = np.random.default_rng(3)
    a, b = _quats(rng, 20), _quats(rng, 20)
    want = (Rotation.from_quat(b) * Rotation.from_quat(a).inv()).as_rotvec()
    assert np.abs(world_rotation_vector(a, b) - want).max() < 1e-9
    # The same turn in a's body frame, rotated into the world.
    assert np.abs(quat_rotate(a, log_map(b, a)) - world_rotation_vector(a, b)).max() < 1e-12


def test_slerp_ends_middle_and_a_known_half_turn():
    rng = np.random.default_rng(4)
    qa, qb = _quats(rng, 6), _quats(rng, 6)
    sign = np.sign(np.sum(qa * qb, axis=1, keepdims=True))
    assert np.abs(slerp(qa, qb, np.zeros(6)) - qa).max() < 1e-12
    assert np.abs(slerp(qa, qb, np.ones(6)) - sign * qb).max() < 1e-12
    mid = slerp(qa, qb, np.full(6, 0.5))
    assert np.allclose(rotation_angle_between(mid, qa), rotation_angle_between(mid, qb), atol=1e-12)
    q0, q60 = np.array([0, 0, 0, 1.0]), Rotation.from_euler("z", 60, degrees=True).as_quat()
    assert np.allclose(slerp(q0, q60, 0.5), Rotation.from_euler("z", 30, degrees=True).as_quat(), atol=1e-15)


def test_compose_relative_and_matrices_round_trip():
    rng = np.random.default_rng(5)
    a, b = _poses(rng, 25), _poses(rng, 25)
    ab = compose_pose7(a, b)
    assert np.abs(pose7_to_matrix(ab) - pose7_to_matrix(a) @ pose7_to_matrix(b)).max() < 1e-12
    rel = relative_pose7(a, ab)
    assert np.abs(rel[:, :3] - b[:, :3]).max() < 1e-12 and rotation_angle_between(rel[:, 3:], b[:, 3:]).max() < 1e-7
    assert np.abs(compose_pose7(a, b, validate=False) - ab).max() < 1e-14
    X = pose7_to_matrix(a)
    assert np.abs(invert(X) @ X - np.eye(4)).max() < 1e-12
    back = matrix_to_pose7(X)
    assert np.abs(back[:, :3] - a[:, :3]).max() < 1e-15 and rotation_angle_between(back[:, 3:], a[:, 3:]).max() < 1e-7
    with pytest.raises(DrakeLfdError, match="pose"):
        compose_pose7(a[:, :6], b)


def test_unit_quaternion_validation():
    with pytest.raises(DrakeLfdError, match="zero quaternion"):
        as_unit_quaternions(np.zeros((2, 4)))
    with pytest.raises(DrakeLfdError, match="far from 1"):
        as_unit_quaternions([0, 0, 0, 2.0])
    with pytest.raises(DrakeLfdError, match="NaN"):
        as_unit_quaternions([0, 0, np.nan, 1.0])
    with pytest.raises(DrakeLfdError, match=r"\(\.\.\., 4\)"):
        as_unit_quaternions([0, 0, 1.0])
    with pytest.warns(UserWarning, match="normalized"):
        q = as_unit_quaternions([0, 0, 0, 1.01])
    assert np.allclose(q, [0, 0, 0, 1.0], atol=1e-15)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        as_unit_quaternions([0, 0, 0, 1.0 + 1e-9])  # rounding is normalized silently


def test_hemisphere_continuity_and_mean():
    q = Rotation.from_euler("z", np.linspace(0, 2.5, 30)[:, None]).as_quat()
    flipped = q * np.where(np.arange(30) % 3 == 0, -1.0, 1.0)[:, None]
    c = hemisphere_continuous(flipped)
    assert np.all(np.sum(c[1:] * c[:-1], axis=1) >= 0)
    assert rotation_angle_between(c, q).max() < 1e-7          # the same rotations
    pair = Rotation.from_euler("z", [[-0.4], [0.4]]).as_quat()
    assert rotation_angle_between(mean_rotation(pair), [0, 0, 0, 1.0]) < 1e-12


def test_rotation_angle_between_known():
    qa = np.array([0, 0, 0, 1.0])
    for deg in (0.0, 1e-6, 45.0, 179.0):
        qb = Rotation.from_euler("y", deg, degrees=True).as_quat()
        assert rotation_angle_between(qa, qb) == pytest.approx(np.deg2rad(deg), abs=1e-12)
    assert rotation_angle_between(qa, -qa) == pytest.approx(0.0, abs=1e-15)
