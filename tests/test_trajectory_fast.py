"""PoseTrajectory's lookups against the plain numpy arithmetic they replace, bitwise on random inputs."""

import numpy as np
import pytest

from drake_lfd.trajectory import PoseTrajectory


def reference_at(traj, time):
    """PoseTrajectory.at as written before the scalar lerp."""
    k, s = traj._bracket(time)
    a, b = traj.poses[k], traj.poses[k + 1]
    out = (1.0 - s) * a + s * b
    if a[3:] @ b[3:] < 0:
        out[3:] = (1.0 - s) * a[3:] - s * b[3:]
    out[3:] /= np.sqrt(out[3:] @ out[3:])
    return out


def reference_sample(traj, times):
    """PoseTrajectory.sample as written before (np.clip, masked assignments)."""
    times = np.clip(np.asarray(times, float), traj.t[0], traj.t[-1])
    k = np.clip(np.searchsorted(traj.t, times, side="right") - 1, 0, traj.t.size - 2)
    s = np.clip((times - traj.t[k]) / (traj.t[k + 1] - traj.t[k]), 0.0, 1.0)[:, None]
    a, b = traj.poses[k], traj.poses[k + 1]
    out = (1.0 - s) * a + s * b
    flip = np.einsum("ij,ij->i", a[:, 3:], b[:, 3:]) < 0
    out[flip, 3:] = (1.0 - s[flip]) * a[flip, 3:] - s[flip] * b[flip, 3:]
    out[:, 3:] /= np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
    return out


def _random_trajectory(rng, smooth: bool):
    t = np.unique(rng.uniform(0.0, 10.0, rng.integers(2, 60)))
    if t.size < 2:
        t = np.array([0.0, 1.0])
    p = np.empty((t.size, 7))
    p[:, :3] = rng.normal(size=(t.size, 3))
    # smooth: neighbours close (an adapter's); not: any quaternions, so about half the segments flip
    q = np.cumsum(rng.normal(scale=0.05, size=(t.size, 4)), axis=0) + [0, 0, 0, 1] if smooth else \
        rng.normal(size=(t.size, 4))
    p[:, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)
    return PoseTrajectory(t, p)


@pytest.mark.parametrize("smooth", [True, False])
def test_at_and_sample_are_the_plain_arithmetic_bitwise(smooth):
    rng = np.random.default_rng(7 + smooth)
    for _ in range(150):
        traj = _random_trajectory(rng, smooth)
        # inside, outside (clamped) and on the grid itself
        times = np.r_[rng.uniform(traj.t[0] - 1.0, traj.t[-1] + 1.0, 12), traj.t[rng.integers(traj.t.size, size=3)]]
        for x in times:
            np.testing.assert_array_equal(traj.at(x), reference_at(traj, x))
        for m in (1, 4, times.size):
            np.testing.assert_array_equal(traj.sample(times[:m]), reference_sample(traj, times[:m]))


def test_the_short_way_round_is_kept_per_trajectory_not_per_meta_dict():
    # a meta dict handed on to a trajectory with other poses must not carry the first one's flips
    rng = np.random.default_rng(3)
    a = _random_trajectory(rng, False)
    flipped = a.poses.copy()
    flipped[1::2, 3:] *= -1.0  # every other quaternion negated: each segment's short way the other way round
    b = PoseTrajectory(a.t, flipped, meta=a.meta)
    for x in np.linspace(a.t[0], a.t[-1], 40):
        np.testing.assert_array_equal(a.at(x), reference_at(a, x))
        np.testing.assert_array_equal(b.at(x), reference_at(b, x))
