"""PoseTrajectory / CoupledPoseTrajectory: interpolation on the grid, between it, and the closed chain."""

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import compose_pose7, rotation_angle_between
from drake_lfd.trajectory import CoupledPoseTrajectory, PoseTrajectory, _compose_one


def _traj(n=11, flip_every=0):
    t = np.linspace(0.0, 2.0, n)
    q = Rotation.from_euler("z", np.linspace(0, 1.0, n)[:, None]).as_quat()
    if flip_every:
        q[::flip_every] *= -1  # the same rotations, the other sign
    pos = np.stack([t, t**2, np.sin(t)], axis=1)
    return PoseTrajectory(t, np.concatenate([pos, q], axis=1), revision=3, label="test")


def test_at_meets_the_grid_and_clamps():
    tr = _traj()
    for k in (0, 4, 10):
        assert np.abs(tr.at(tr.t[k]) - tr.poses[k]).max() < 1e-15
    assert np.array_equal(tr.at(-5.0), tr.at(0.0)) and np.array_equal(tr.at(9.0), tr.at(2.0))


def test_between_grid_points_position_is_linear_and_rotation_halfway():
    tr = _traj()
    mid = 0.5 * (tr.t[2] + tr.t[3])
    p = tr.at(mid)
    assert np.abs(p[:3] - 0.5 * (tr.poses[2, :3] + tr.poses[3, :3])).max() < 1e-15
    assert np.linalg.norm(p[3:]) == pytest.approx(1.0, abs=1e-15)
    # nlerp at the midpoint is exactly halfway (by symmetry).
    assert rotation_angle_between(p[3:], tr.poses[2, 3:]) == pytest.approx(
        rotation_angle_between(p[3:], tr.poses[3, 3:]), abs=1e-12)


def test_sample_equals_at_and_takes_the_short_way_round():
    tr, flipped = _traj(), _traj(flip_every=2)
    times = np.linspace(-0.3, 2.3, 57)
    s = tr.sample(times)
    assert np.abs(s - np.stack([tr.at(x) for x in times])).max() < 1e-12
    # Flipped signs are the same rotations: the interpolated rotations must not change.
    assert rotation_angle_between(flipped.sample(times)[:, 3:], s[:, 3:]).max() < 1e-7
    assert np.abs(flipped.sample(times)[:, :3] - s[:, :3]).max() < 1e-15


def test_bad_poses_are_refused_and_copies_are_the_same_value():
    t = np.linspace(0, 1, 4)
    with pytest.raises(DrakeLfdError, match=r"\(4, 7\)"):
        PoseTrajectory(t, np.zeros((4, 6)))
    bad = np.tile([0, 0, 0, 0, 0, 0, 1.0], (4, 1))
    bad[2, 0] = np.nan
    with pytest.raises(DrakeLfdError, match="NaN"):
        PoseTrajectory(t, bad)
    tr = _traj()
    assert copy.deepcopy(tr) is tr


def test_coupled_trajectory_is_leader_times_T_obj_inside_the_hold_at_every_time():
    leader = _traj(n=21)
    T_obj = np.r_[0.0, -0.25, 0.0, Rotation.from_euler("x", 180, degrees=True).as_quat()]
    own = _traj(n=21)
    poses = own.poses.copy()
    hold = (0.5, 1.5)
    held = (own.t >= hold[0]) & (own.t <= hold[1])
    poses[held] = compose_pose7(leader.poses[held], T_obj)
    cmd = CoupledPoseTrajectory(own.t, poses, 1, leader=leader, T_obj=T_obj, hold=hold)
    times = np.linspace(0.0, 2.0, 101)
    inside = (times >= hold[0]) & (times <= hold[1])
    want = compose_pose7(leader.sample(times[inside]), T_obj)
    got = cmd.sample(times)
    assert np.abs(got[inside] - want).max() < 1e-12
    assert np.abs(np.stack([cmd.at(x) for x in times[inside]]) - want).max() < 1e-12
    # Away from the hold (both grid neighbours outside it) it is the follower's own trajectory.
    away = (times < hold[0] - 0.1) | (times > hold[1] + 0.1)
    assert np.abs(got[away] - own.sample(times[away])).max() < 1e-15


def test_scalar_compose_matches_se3():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = np.r_[rng.normal(size=3), Rotation.random(random_state=rng).as_quat()]
        b = np.r_[rng.normal(size=3), Rotation.random(random_state=rng).as_quat()]
        assert np.abs(_compose_one(a, b) - compose_pose7(a, b)).max() < 1e-12


def test_coupled_trajectory_given_the_leaders_samples_is_the_same_to_the_bit():
    """A caller that has ``leader.at`` / ``leader.sample`` already (the speed governor) gets the same numbers."""
    rng = np.random.default_rng(5)
    for trial in range(20):
        n = int(rng.integers(3, 60))
        t = np.sort(rng.uniform(0.0, 4.0, n))
        t[0] = 0.0
        lead = PoseTrajectory(t, np.hstack([rng.normal(size=(n, 3)), Rotation.random(n, random_state=trial).as_quat()]))
        T_obj = np.r_[rng.normal(size=3) * 0.2, Rotation.random(random_state=100 + trial).as_quat()]
        follow = CoupledPoseTrajectory(t, compose_pose7(lead.poses, np.tile(T_obj, (n, 1))), leader=lead, T_obj=T_obj,
                                       hold=(rng.uniform(0.5, 1.5), rng.uniform(2.5, 3.5)))
        times = rng.uniform(-0.5, 4.5, 40)
        held = (times >= follow.hold[0]) & (times <= follow.hold[1])
        assert held.any() and not held.all()  # both branches compared
        assert np.array_equal(follow.sample(times, leader_poses=lead.sample(times)), follow.sample(times))
        for time in times[:10]:
            assert np.array_equal(follow.at(time, leader_pose=lead.at(time)), follow.at(time))
