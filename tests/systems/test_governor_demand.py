"""The governor's demand profile, both arms batched, against each arm on its own.

:meth:`SpeedGovernor.demand` advances both arms through one kinematics pass and
one batched solve per Jacobian block; the reference here is the plain per-arm
loop (one arm's Jacobian at a time, the other arm left at its start), which is
what the demand means.  They agree to the last bit or two (the arms share no
joint; a batched product may take another BLAS kernel than a single one, e.g.
on a one-column block, which rounds differently by an ulp).
"""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable
from scipy.spatial.transform import Rotation

from drake_lfd.systems.adam import ARM_SIDES
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK
from drake_lfd.systems.governor import SpeedGovernor, twists
from drake_lfd.systems.lfd import rigid_transform_to_pose7
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.trajectory import PoseTrajectory


def per_arm_demand(g, q, trajectories, phase, n):
    times = phase + g.period * np.arange(n + 1)
    worst = np.zeros(n)
    world = g.plant.world_frame()
    for k, s in enumerate(ARM_SIDES):
        V = twists(trajectories[s].sample(times), g.period)
        if g.held_speed_limit is not None:
            held = (times[:-1] >= g.held_interval[0]) & (times[:-1] <= g.held_interval[1])
            worst = np.maximum(worst, np.where(held, np.linalg.norm(V[:, 3:], axis=1) / g.held_speed_limit, 0.0))
        qs = np.zeros(g.plant.num_positions())
        qs[g._q_idx["left"]], qs[g._q_idx["right"]] = q[:6], q[6:]
        vmax = g.vmax[6 * k:6 * k + 6]
        for k0 in range(0, n, g.jacobian_every):
            g.plant.SetPositions(g._ctx, qs)
            J = g.plant.CalcJacobianSpatialVelocity(g._ctx, JacobianWrtVariable.kV, g._frames[s], np.zeros(3),
                                                   world, world)[:, g._v_idx[s]]
            block = V[k0:k0 + g.jacobian_every]
            dq = J.T @ np.linalg.solve(J @ J.T + g._damping, block.T)
            worst[k0:k0 + block.shape[0]] = np.maximum(worst[k0:k0 + block.shape[0]],
                                                       np.max(np.abs(dq) / vmax[:, None], axis=0))
            qs[g._q_idx[s]] += dq.sum(axis=1) * g.period
    return worst


@pytest.fixture(scope="module")
def setup():
    q0 = load_scenario().initial_arm_q.q()
    X = DualArmDiffIK(q0).tcp_poses(q0)
    return q0, {s: rigid_transform_to_pose7(X[s]) for s in ARM_SIDES}


def random_walk(rng, start, t):
    p = start[:3] + np.cumsum(rng.normal(scale=0.02, size=(t.size, 3)), axis=0)
    R0 = Rotation.from_quat(start[3:])
    quats = (Rotation.from_rotvec(np.cumsum(rng.normal(scale=0.05, size=(t.size, 3)), axis=0)) * R0).as_quat()
    return PoseTrajectory(t, np.hstack([p, quats]), 1)


@pytest.mark.parametrize("held", [False, True])
def test_batched_demand_is_each_arm_on_its_own(setup, held):
    q0, X0 = setup
    kw = {"held_interval": (0.5, 2.0), "held_speed_limit": 0.2} if held else {}
    g = SpeedGovernor(np.full(12, 1.2), **kw)
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 3.0, 40)
    for _ in range(8):
        q = q0 + rng.normal(scale=0.2, size=12)
        trajectories = {s: random_walk(rng, X0[s], t) for s in ARM_SIDES}
        phase, n = rng.uniform(0.0, 2.5), int(rng.integers(1, 70))
        got = g.demand(q, trajectories, phase, n)
        want = per_arm_demand(g, q, trajectories, phase, n)
        assert got.shape == (n,) and np.all(want > 0)
        np.testing.assert_allclose(got, want, rtol=4e-16 * 8, atol=0.0)


def test_demand_of_one_arm_ignores_the_other(setup):
    """Moving only the right arm's plan leaves the left arm's demand (a fast left motion) unchanged."""
    q0, X0 = setup
    g = SpeedGovernor(np.full(12, 1.2))
    t = np.linspace(0.0, 2.0, 61)
    fast = X0["left"].copy() + np.zeros((t.size, 7))
    fast[:, 2] += 0.3 * t  # 0.3 m/s up: the left arm dominates the demand
    still = np.tile(X0["right"], (t.size, 1))
    slow = still.copy()
    slow[:, 0] += 0.001 * t
    a = g.demand(q0, {"left": PoseTrajectory(t, fast, 1), "right": PoseTrajectory(t, still, 1)}, 0.0, 30)
    b = g.demand(q0, {"left": PoseTrajectory(t, fast, 1), "right": PoseTrajectory(t, slow, 1)}, 0.0, 30)
    np.testing.assert_array_equal(a, b)
    assert a.max() > 0.05
