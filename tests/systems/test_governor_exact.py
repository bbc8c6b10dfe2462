"""The governor's tick arithmetic in plain floats gives the trajectories' and numpy's numbers, to the bit.

The tick reads the trajectories at the phase (the tracking lag) and brakes
from the demand ahead in Python floats instead of numpy calls on a handful of
values.  Each fast path is compared here with what it stands for -- the
trajectory's own ``at`` and ``sample``, ``scale_target``, the lag as a
distance of numpy vectors -- on random trajectories (quaternions that flip
sign between grid points, times off the grid and past its ends, followers held
on the leader, on a leader of their own and not held) and random joint angles.
"""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.coupling import GraspCompose, couple
from drake_lfd.se3 import relative_pose7
from drake_lfd.systems.adam import ARM_SIDES
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK
from drake_lfd.systems.governor import SpeedGovernor, _interp_floats
from drake_lfd.systems.lfd import rigid_transform_to_pose7
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.trajectory import CoupledPoseTrajectory, PoseTrajectory

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def setup():
    q0 = load_scenario().initial_arm_q.q()
    ik = DualArmDiffIK(q0)
    X = ik.tcp_poses(q0)
    gov = SpeedGovernor(ik.joint_velocity_limits, "left", 0.85, plant=ik.plant)
    return gov, q0, {s: rigid_transform_to_pose7(X[s]) for s in ARM_SIDES}


def walk(rng, start, t, revision=1, flip=True):
    """A random pose trajectory from ``start``, its quaternions' signs flipped at random rows."""
    p = start[:3] + np.cumsum(rng.normal(scale=0.01, size=(t.size, 3)), axis=0)
    quats = (Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.04, size=(t.size, 3)), axis=0))
             * Rotation.from_quat(start[3:])).as_quat()
    if flip:
        quats *= rng.choice([-1.0, 1.0], size=(t.size, 1))
    return PoseTrajectory(t, np.hstack([p, quats]), revision)


def pair(rng, poses, hold, own_leader=False):
    """A leader and a follower coupled to it (or to another leader) through T_obj, held in ``hold``."""
    t = np.arange(0.0, rng.uniform(1.0, 4.0), DT)
    lead = walk(rng, poses["left"], t)
    T_obj = relative_pose7(poses["left"], poses["right"])
    on = walk(rng, poses["left"], t) if own_leader else lead
    follow = CoupledPoseTrajectory(t, couple(on.sample(t), T_obj), 1, leader=on, T_obj=T_obj, hold=hold)
    return lead, follow


def reference_lag(gov, q, lead, follow, phase):
    """The lag as the governor first computed it: the trajectories' ``at`` and numpy distances."""
    gov.plant.SetPositions(gov._ctx, q)
    at = {"left": lead.at(phase)}
    at["right"] = (follow.at(phase, leader_pose=at["left"]) if getattr(follow, "leader", None) is lead
                   else follow.at(phase))
    lag = 0.0
    for s in ARM_SIDES:
        d = gov._frames[s].CalcPoseInWorld(gov._ctx).translation() - at[s][:3]
        lag = max(lag, math.sqrt(d @ d))
    return lag


def test_pose_at_is_the_trajectorys_own(setup):
    gov, _, poses = setup
    rng = np.random.default_rng(0)
    for _ in range(40):
        lead, follow = pair(rng, poses, (0.3, 1.5))
        for traj in (lead, follow):
            for phase in np.r_[rng.uniform(-0.5, traj.t[-1] + 0.5, 50), traj.t[:5], traj.t[-1]]:
                expected = traj.at(phase)
                assert np.array_equal(np.array(gov._pose_at(traj, float(phase))), expected)
    # a flip between rows happened (the short way round), else the test would not test it
    q = lead.poses[:, 3:]
    assert np.any(np.einsum("ij,ij->i", q[:-1], q[1:]) < 0)


@pytest.mark.parametrize("case", ["held", "not held", "own leader", "plain follower"])
def test_lag_is_the_distance_to_the_trajectories_at_the_phase(setup, case):
    gov, q0, poses = setup
    rng = np.random.default_rng(["held", "not held", "own leader", "plain follower"].index(case) + 1)
    lags = []
    for _ in range(25):
        hold = (-1.0, 10.0) if case != "not held" else (20.0, 21.0)
        lead, follow = pair(rng, poses, hold, own_leader=case == "own leader")
        if case == "plain follower":
            follow = walk(rng, poses["right"], lead.t)
        q = q0 + rng.normal(scale=0.05, size=12)
        for phase in rng.uniform(-0.2, lead.t[-1] + 0.2, 12):
            got = gov._lag(q, lead, follow, float(phase))
            assert got == reference_lag(gov, q, lead, follow, float(phase))
            assert got == gov.tracking_lag(q, {"left": lead, "right": follow}, float(phase))
            lags.append(got)
    assert min(lags) > 0.0 and np.isfinite(lags).all()


def test_scale_target_in_floats_is_numpys(setup):
    gov = setup[0]
    rng = np.random.default_rng(7)
    for _ in range(2000):
        demand = rng.uniform(0.0, 2.0, gov.horizon) * (rng.random(gov.horizon) < 0.7)
        demand[rng.random(gov.horizon) < 0.1] = 1e-13  # below the floor of the division
        assert gov._scale_target_list(demand.tolist()) == gov.scale_target(demand)


@pytest.mark.parametrize("hold", [(-1.0, 10.0), (0.5, 1.2), (30.0, 31.0)])
def test_follower_samples_are_the_followers_own(setup, hold):
    gov, _, poses = setup
    rng = np.random.default_rng(11)
    for _ in range(20):
        lead, follow = pair(rng, poses, hold)
        times = rng.uniform(-0.2, lead.t[-1]) + DT * np.arange(61)
        leader_poses = lead.sample(times)
        expected = follow.sample(times, leader_poses=leader_poses)
        assert np.array_equal(gov._follower_samples(follow, times, leader_poses), expected)
        # with the tick's GraspCompose of T_obj (what the governor passes), the same rows to the bit
        got = gov._follower_samples(follow, times, leader_poses, GraspCompose(follow.T_obj))
        assert np.array_equal(got, expected)


def profile_case(gov, rng):
    """A random demand profile (phases on the governor's grid from a random start, ties and zeros in it)
    and phases to read it at: on its grid points, between them, before its start and past its end."""
    n = int(rng.integers(1, gov._n_profile + 1))
    p0 = rng.uniform(0.0, 12.0)
    profile = rng.uniform(0.0, 1.5, n) * (rng.random(n) < 0.8)
    tie = np.flatnonzero(rng.random(n - 1) < 0.2)
    profile[tie + 1] = profile[tie]  # flat stretches (numpy's retry and its equal-ends case)
    phases = p0 + gov._profile_offsets[:n]
    xs = np.r_[phases[rng.integers(n, size=3)], rng.uniform(p0 - 0.1, p0 + (n + 2) * gov.period, 6),
               phases[-1], p0 - 1e-12]
    return phases, profile, xs


def test_interp_in_floats_is_numpys(setup):
    gov = setup[0]
    rng = np.random.default_rng(5)
    for _ in range(3000):
        phases, profile, xs = profile_case(gov, rng)
        xp, fp = phases.tolist(), profile.tolist()
        for x in xs.tolist():
            assert _interp_floats(x, xp, fp) == float(np.interp(x, phases, profile, right=0.0))
    assert math.isnan(_interp_floats(float("nan"), [0.0, 1.0], [1.0, 2.0]))


def test_horizon_target_in_floats_is_numpys(setup):
    """The busy tick's one pass over the horizon: numpy's interpolation of the profile, then scale_target."""
    gov = setup[0]
    rng = np.random.default_rng(6)
    for _ in range(3000):
        phases, profile, xs = profile_case(gov, rng)
        profile = profile * rng.choice([0.5, 1.0, 3.0])  # demands past the fraction too (a brake)
        for phase in xs.tolist():
            demand = np.interp(phase + gov._ahead, phases, profile, right=0.0)
            expected = (float(demand[0]), gov.scale_target(demand))
            assert gov._horizon_target(phase, phases.tolist(), profile.tolist()) == expected


def test_a_whole_quiet_profile_asks_for_full_speed_anywhere_along_it(setup):
    """The premise of the shortcut past a whole profile's clear part: when none of its ticks is above
    ``busy_fraction`` of the fraction, the horizon's target is exactly 1 at any phase along or past it."""
    gov = setup[0]
    assert gov._quiet_is_full
    rng = np.random.default_rng(3)
    for _ in range(3000):
        n = int(rng.integers(1, gov._n_profile + 1))
        p0 = rng.uniform(0.0, 10.0)
        profile = rng.uniform(0.0, 1.0, n) * gov._busy
        profile[rng.random(n) < 0.3] = gov._busy  # at the threshold itself
        phases = p0 + gov._profile_offsets[:n]
        phase = p0 + rng.uniform(0.0, (n + gov.horizon) * gov.period)
        demand = np.interp(phase + gov._ahead, phases, profile, right=0.0)
        assert gov.scale_target(demand) == 1.0
