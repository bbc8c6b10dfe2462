"""The follower command's fast path against the plain arithmetic it replaces, bitwise on random inputs."""

import numpy as np
import pytest

from drake_lfd.coupling import GraspCompose, couple, turn_from_identity
from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import quat_conjugate, quat_multiply, slerp
from drake_lfd.systems.lfd import Se3Coupling
from drake_lfd.trajectory import PoseTrajectory


def _unit_rows(rng, n, off=0.0):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * (1.0 + off * rng.uniform(-1, 1, size=(n, 1)))


def _poses(rng, n, off=0.0):
    return np.hstack([rng.normal(scale=0.5, size=(n, 3)), _unit_rows(rng, n, off)])


def reference_chain_command(skill, leader, follower, T_obj):
    """Se3Coupling.chain_command's poses as written before the fast path (couple and slerp, per call)."""
    T_obj = np.asarray(T_obj, float)
    t_a, t_b = skill.hold_interval
    held = (leader.t >= t_a - 1e-9) & (leader.t <= t_b + 1e-9)
    poses = follower.poses.copy()
    poses[held] = couple(leader.poses[held], T_obj)
    t_r = float(skill.t_released)
    after = (leader.t > t_b + 1e-9) & (leader.t < t_r - 1e-9)
    if after.any() and t_r > t_b:
        at_b = couple(leader.at(t_b)[None, :], T_obj)[0]
        own_b = follower.at(t_b)
        u = (leader.t[after] - t_b) / (t_r - t_b)
        keep = 1.0 - u * u * (3.0 - 2.0 * u)
        poses[after, :3] += keep[:, None] * (at_b[:3] - own_b[:3])
        q_off = quat_multiply(at_b[3:], quat_conjugate(own_b[3:]))
        q_id = np.array([0.0, 0.0, 0.0, 1.0])
        part = slerp(np.broadcast_to(q_id, (keep.size, 4)), np.broadcast_to(q_off, (keep.size, 4)), keep)
        poses[after, 3:] = quat_multiply(part, poses[after, 3:])
    return poses


@pytest.mark.parametrize("n", [1, 2, 3, 5, 8, 9, 17, 183, 400])
def test_grasp_compose_is_couple_bitwise(n):
    rng = np.random.default_rng(n)
    for trial in range(40):
        # quaternions a little off unit too (couple normalizes them silently up to 1e-6)
        off = 0.0 if trial % 2 else 5e-7
        T = _poses(rng, 1, off)[0]
        P = _poses(rng, n, off)
        np.testing.assert_array_equal(GraspCompose(T)(P), couple(P, T))


def test_grasp_compose_refuses_what_couple_refuses_and_names_it():
    rng = np.random.default_rng(1)
    T = _poses(rng, 1)[0]
    P = _poses(rng, 4)
    P[2, 3:] *= 1.5
    with pytest.raises(DrakeLfdError, match="pose quaternion"):
        couple(P, T)
    with pytest.raises(DrakeLfdError, match="pose quaternion"):
        GraspCompose(T)(P)
    with pytest.raises(DrakeLfdError, match="T_obj"):
        GraspCompose(np.r_[T[:3], 0.0, 0.0, 0.0, 0.0])
    with pytest.raises(DrakeLfdError, match="T_obj"):
        GraspCompose(T[:6])
    # other shapes go to couple itself
    np.testing.assert_array_equal(GraspCompose(T)(P[0]), couple(P[0], T))


def test_turn_from_identity_is_slerp_from_the_identity():
    rng = np.random.default_rng(2)
    q_id = np.array([0.0, 0.0, 0.0, 1.0])
    for n in (1, 3, 17, 40):
        for _ in range(50):
            q = _unit_rows(rng, 1)[0]
            f = rng.uniform(size=n)
            f[0] = 0.0
            want = slerp(np.broadcast_to(q_id, (n, 4)), np.broadcast_to(q, (n, 4)), f)
            np.testing.assert_array_equal(turn_from_identity(q, f), want)
    # a small turn (the series branch of the exp map) and none at all
    for q in (np.array([1e-9, -2e-9, 0.5e-9, 1.0]), q_id):
        q = q / np.linalg.norm(q)
        f = np.linspace(0.0, 1.0, 7)
        want = slerp(np.broadcast_to(q_id, (7, 4)), np.broadcast_to(q, (7, 4)), f)
        np.testing.assert_array_equal(turn_from_identity(q, f), want)


def _trajectory(rng, t, revision):
    # a random walk of poses on the grid: consecutive quaternions close, as an adapter's are
    steps = rng.normal(scale=0.02, size=(t.size, 7))
    p = np.cumsum(steps, axis=0) + _poses(rng, 1)[0]
    p[:, 3:] /= np.linalg.norm(p[:, 3:], axis=1, keepdims=True)
    return PoseTrajectory(t, p, revision)


def test_chain_command_is_the_plain_arithmetic(box_skill):
    """The command against couple and slerp per call: the held rows bitwise (GraspCompose), the release's spread
    turn to rounding (its few-call form, :func:`~drake_lfd.systems.lfd._turn_rows`)."""
    _, skill = box_skill
    t = np.unique(np.r_[np.arange(0, skill.t_end, 1 / 30), skill.via_times])
    rng = np.random.default_rng(3)
    L0, F0 = skill.leader_demo.values[0], skill.follower_demo.values[0]
    coupling = Se3Coupling(skill, L0, F0)
    for trial in range(30):
        T = _poses(rng, 1)[0] if trial % 3 else coupling.T_obj
        leader = _trajectory(rng, t, trial)
        # Two followers on one leader: the second reuses the leader's part (as the follower's re-adaptation
        # does a tick after the leader's), which must not leak one follower's numbers into the other's.
        for _ in range(2):
            follower = _trajectory(rng, t, trial)
            got = coupling.chain_command(leader, follower, T)
            want = reference_chain_command(skill, leader, follower, T)
            np.testing.assert_allclose(got.poses, want, rtol=0.0, atol=1e-14)
            held = (t >= skill.hold_interval[0] - 1e-9) & (t <= skill.hold_interval[1] + 1e-9)
            np.testing.assert_array_equal(got.poses[held], want[held])
            assert got.leader is leader and np.array_equal(got.T_obj, T)
        # a new leader object with the same revision is a new leader (the memo keys on the object)
        other = PoseTrajectory(t, _trajectory(rng, t, trial).poses, trial)
        got = coupling.chain_command(other, follower, T)
        np.testing.assert_allclose(got.poses, reference_chain_command(skill, other, follower, T), rtol=0.0, atol=1e-14)
    # a grid that ends inside the hold has no release to spread, and a second grid is its own
    short = t[t < skill.hold_interval[1] - 0.5]
    leader, follower = _trajectory(rng, short, 0), _trajectory(rng, short, 0)
    np.testing.assert_allclose(coupling.chain_command(leader, follower, coupling.T_obj).poses,
                               reference_chain_command(skill, leader, follower, coupling.T_obj), rtol=0.0, atol=1e-14)


def test_spread_turn_is_slerp_from_the_identity_times_the_rows():
    """_turn_rows against slerp(identity, q, f) * rows on random turns (the short way too, no turn, a half turn)."""
    from drake_lfd.systems.lfd import _turn_rows

    rng = np.random.default_rng(7)
    q_id = np.array([0.0, 0.0, 0.0, 1.0])
    turns = list(_unit_rows(rng, 40)) + [q_id, -q_id, np.array([0.0, 0.0, 1.0, 0.0]),
                                          np.array([1e-9, 0.0, 0.0, 1.0]) / np.hypot(1e-9, 1.0)]
    for q in turns:
        f = np.sort(rng.uniform(0.0, 1.0, 23))[::-1]
        rows = _unit_rows(rng, f.size)
        want = quat_multiply(slerp(np.broadcast_to(q_id, (f.size, 4)), np.broadcast_to(q, (f.size, 4)), f), rows)
        poses = np.zeros((f.size + 4, 7))
        _turn_rows(q, f, rows, poses, slice(2, 2 + f.size))
        got = poses[2:2 + f.size, 3:]
        # the same rotation (a quaternion's sign is its own)
        np.testing.assert_allclose(got * np.sign(np.sum(got * want, axis=1))[:, None], want, rtol=0.0, atol=2e-15)
        assert not poses[:2].any() and not poses[2 + f.size:].any()
