"""The SE(3) coupling (eq. 9) and T_obj."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.coupling import (
    RoleChain,
    closed_chain_error,
    couple,
    grasp_transform_from_demo,
    grasp_transform_from_size,
    palm_grasp_in_object,
)
from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import compose_pose7, relative_pose7


def _random_poses(n, seed):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.normal(size=(n, 3)), Rotation.random(n, random_state=seed).as_quat()], axis=1)


def test_coupling_keeps_the_chain_closed_exactly():
    leader = _random_poses(50, 0)
    T = _random_poses(1, 1)[0]
    follower = couple(leader, T)
    pos, rot = closed_chain_error(leader, follower, T)
    assert pos.max() < 1e-12 and rot.max() < 1e-7
    # Moving the object moves both hands together: relative pose unchanged.
    np.testing.assert_allclose(relative_pose7(leader, follower)[:, :3], np.tile(T[:3], (50, 1)), atol=1e-12)


def test_T_obj_from_demo_recovers_a_rigid_grasp_and_its_spread():
    leader = _random_poses(40, 2)
    T = _random_poses(1, 3)[0]
    follower = couple(leader, T)
    follower[:, :3] += np.random.default_rng(4).normal(scale=1e-4, size=(40, 3))
    est, pos_spread, rot_spread = grasp_transform_from_demo(leader, follower)
    assert np.linalg.norm(est[:3] - T[:3]) < 1e-3
    assert 1e-5 < pos_spread < 1e-3


def test_T_obj_from_size_puts_the_palms_across_the_width_facing_each_other():
    T = grasp_transform_from_size(0.3, leader="left", press_depth=0.004)
    # From the left palm the right palm is width - 2*press away along the left palm's normal (z).
    np.testing.assert_allclose(T[:3], [0, 0, 0.3 - 0.008], atol=1e-12)
    # Palm normals are opposite: the follower's z is the leader's -z.
    Rz = Rotation.from_quat(T[3:]).apply([0, 0, 1])
    np.testing.assert_allclose(Rz, [0, 0, -1], atol=1e-12)
    left = palm_grasp_in_object("left", 0.3)
    right = palm_grasp_in_object("right", 0.3)
    np.testing.assert_allclose(compose_pose7(left, T)[:3], right[:3], atol=1e-12)


@pytest.mark.parametrize("first", ["left", "right"])
def test_role_chain_closes_the_chain_from_either_leader(first):
    """Either arm leading, the follower lands on the same chain: the other arm's poses are recovered."""
    T = _random_poses(1, 3)[0]
    chain = RoleChain(T, first)
    a = _random_poses(40, 4)  # the first arm's palm
    b = chain.follower_poses(a, first)
    np.testing.assert_allclose(b, couple(a, T), atol=0)  # the first arm leading is eq. 9 itself
    other = chain.other(first)
    back = chain.follower_poses(b, other)  # the other arm leading: X_W1 = X_W2 * T_obj^-1
    np.testing.assert_allclose(back[:, :3], a[:, :3], atol=1e-12)
    # the same rotation (q and -q are one)
    dots = np.abs(np.sum(back[:, 3:] * a[:, 3:], axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    pos, rot = closed_chain_error(back, b, T)
    assert pos.max() < 1e-12 and rot.max() < 1e-7
    np.testing.assert_allclose(chain.follower_poses(a[0], first, validate=False), b[0], atol=0)


def test_role_chain_bad_input_names_the_argument():
    T = _random_poses(1, 3)[0]
    with pytest.raises(DrakeLfdError, match="first"):
        RoleChain(T, "middle")
    with pytest.raises(DrakeLfdError, match="T_obj"):
        RoleChain(T[:6])
    with pytest.raises(DrakeLfdError, match="leader"):
        RoleChain(T).follower_poses(T, "up")
