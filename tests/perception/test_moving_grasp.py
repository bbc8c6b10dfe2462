"""The approach to a moving box: the grasp via-point carries the box's velocity (drake_lfd.perception.moving_grasp)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.se3 import compose_pose7, relative_pose7, rotation_angle_between

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def approach():
    from drake_lfd.demos import load_demo
    from drake_lfd.gp import PosePrimitive
    from drake_lfd.perception.follower import ApproachReplanner
    from drake_lfd.perception.moving_grasp import MovingGraspReplanner
    from drake_lfd.systems.adam import models_dir

    demo = load_demo(models_dir() / "demos" / "box_demo_left.csv")
    t_pre, t_grasp = demo.phase_span("approach")[1], demo.phase_span("lift")[0]
    m = demo.t <= t_grasp + 1e-9
    rel = relative_pose7(demo.values[np.flatnonzero(m)[-1]], demo.values[m])
    target0 = np.array([0.39, 0.1, 0.76, 0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])
    world = compose_pose7(np.broadcast_to(target0, rel.shape), rel)
    pp = PosePrimitive.fit(demo.t[m], world, seed=0)
    via_times = np.array([0.0, t_pre, t_grasp])
    grid = np.unique(np.r_[np.arange(0.0, t_grasp, DT), via_times])
    rel_pre = rel[int(np.argmin(np.abs(demo.t[m] - t_pre)))]
    return (MovingGraspReplanner(pp, via_times, grid), ApproachReplanner(pp, via_times, grid), world, target0,
            rel_pre)


V = np.array([0.12, -0.08, 0.05])   # m/s
W = np.array([0.0, 0.0, 0.25])      # rad/s, world


def _target(target0, t, t_move):
    s = max(t - t_move, 0.0)
    q = (Rotation.from_rotvec(W * s) * Rotation.from_quat(target0[3:])).as_quat()
    return np.r_[target0[:3] + V * s, q]


def _loop(rp, world, target0, rel_pre, moving: bool):
    """The follower's approach loop (speed scale 1): commands per tick until the grasp phase."""
    t_move = rp.t_grasp - 1.0  # the person starts moving the box 1 s before the grasp
    phase, cmd = 0.0, world[0].copy()
    used = np.vstack([world[0], compose_pose7(target0, rel_pre), target0])
    used_v = np.zeros(6)
    cmds, phases, idx = [cmd], [0.0], [int(np.argmin(np.abs(rp.t_grid - t))) for t in rp.via_times]
    i = 0
    while phase < rp.t_grasp - 1e-9:
        i += 1
        s = min(phase + DT, rp.t_grasp)
        tg = _target(target0, s, t_move)
        live = np.vstack([world[0], compose_pose7(tg, rel_pre), tg])
        vel = np.r_[V if s > t_move else np.zeros(3), W if s > t_move else np.zeros(3)]
        if moving:
            used, used_v, poses, _, cmd = rp.step_moving(live, used, vel, used_v, phase, cmd, s)
        else:
            used, poses, _, cmd = rp.step(live, used, phase, cmd, s)
        assert np.abs(poses[idx, :3] - used[:, :3]).max() < 1e-9  # via-points met, every tick
        assert rotation_angle_between(poses[idx, 3:], used[:, 3:]).max() < 1e-9
        cmds.append(cmd)
        phases.append(s)
        last_plan = poses
        phase = s
    _loop.last_plan = last_plan
    return np.array(cmds), np.array(phases), _target(target0, rp.t_grasp, t_move)


def _last_tick_velocity(cmds, phases):
    # The grasp time is not on the tick grid: the last full tick before it.
    j = len(phases) - 1 if phases[-1] - phases[-2] > 0.5 * DT else len(phases) - 2
    dt = phases[j] - phases[j - 1]
    w = Rotation.from_quat(cmds[j, 3:]) * Rotation.from_quat(cmds[j - 1, 3:]).inv()
    return (cmds[j, :3] - cmds[j - 1, :3]) / dt, w.as_rotvec() / dt


def test_a_moving_grasp_is_met_with_the_box_velocity(approach):
    mg, plain, world, target0, rel_pre = approach
    cmds, phases, grasp = _loop(mg, world, target0, rel_pre, True)
    v_end, w_end = _last_tick_velocity(cmds, phases)
    # The last plan leaves the grasp at the box's velocity (what the velocity row conditions) ...
    plan, g = _loop.last_plan, mg.t_grid
    h = g[-1] - g[-2]
    np.testing.assert_allclose((plan[-1, :3] - plan[-2, :3]) / h, V, atol=1e-3)
    w_plan = (Rotation.from_quat(plan[-1, 3:]) * Rotation.from_quat(plan[-2, 3:]).inv()).as_rotvec() / h
    np.testing.assert_allclose(w_plan, W, atol=1e-3)
    # ... and the commands' last full tick is within 2 cm/s and 0.16 rad/s of it (the rest is the
    # demonstrated approach's own turn of the palm in that tick, about the other axes).
    assert np.linalg.norm(v_end - V) < 0.02, v_end
    assert np.linalg.norm(w_end - W) < 0.16, w_end
    assert np.linalg.norm(cmds[-1, :3] - grasp[:3]) < 0.005  # and at the box
    # Without them the palm arrives catching up with the box (measured: 0.47 m/s against its 0.12 m/s).
    cmds0, phases0, _ = _loop(plain, world, target0, rel_pre, False)
    v0, w0 = _last_tick_velocity(cmds0, phases0)
    assert np.linalg.norm(v0 - V) > 0.2, v0


def test_tangent_velocity_is_the_rate_of_the_tangent_coordinates(approach):
    mg = approach[0]
    q = Rotation.from_euler("ZYX", [0.5, -0.2, 0.3]) * Rotation.from_quat(mg.primitive.q_ref)
    pose = np.r_[0.4, 0.1, 0.7, q.as_quat()]
    vel = np.r_[0.1, 0.2, -0.1, 0.3, -0.2, 0.4]
    h = 1e-6
    q2 = Rotation.from_rotvec(vel[3:] * h) * q
    d = (mg._tangent(np.r_[pose[:3], q2.as_quat()][None])[0, 3:] - mg._tangent(pose[None])[0, 3:]) / h
    np.testing.assert_allclose(mg.tangent_velocity(pose, vel)[3:], d, atol=1e-5)


def test_bad_velocity(approach):
    from drake_lfd.errors import DrakeLfdError

    mg, _, world, target0, rel_pre = approach
    with pytest.raises(DrakeLfdError, match="velocity"):
        mg.tangent_velocity(target0, [0.0, np.nan, 0, 0, 0, 0])


def _carried_one_by_one(mg, vias, vel, phase):
    """The carried via-poses computed one row at a time (the definition, row by row)."""
    from drake_lfd.se3 import exp_map, quat_multiply, quat_rotate

    out = np.array(vias, float, copy=True)
    g = out[-1].copy()
    for k in range(1, len(out)):
        dt = float(np.clip(mg.via_times[k] - phase, 0.0, mg.lead))
        if dt == 0.0:
            continue
        turn = exp_map(vel[3:] * dt, np.array([0.0, 0.0, 0.0, 1.0]))
        out[k, :3] = g[:3] + vel[:3] * dt + quat_rotate(turn, out[k, :3] - g[:3])
        out[k, 3:] = quat_multiply(turn, out[k, 3:])
    return out


def test_carried_moves_all_rows_at_once_bitwise_as_one_by_one(approach):
    mg, _, world, target0, rel_pre = approach
    rng = np.random.default_rng(3)
    for _ in range(300):
        tg = np.r_[target0[:3] + rng.normal(0, 0.05, 3), Rotation.random(random_state=rng).as_quat()]
        vias = np.vstack([world[0], compose_pose7(tg, rel_pre), tg])
        vel = rng.normal(0, 1, 6) * rng.choice([0.0, 1e-6, 0.1, 1.0])
        phase = rng.uniform(-0.2, mg.t_grasp + 0.2)
        got = mg.carried(vias, vel, phase)
        assert np.array_equal(got, _carried_one_by_one(mg, vias, vel, phase))
        assert np.array_equal(got[0], vias[0])  # the start never moves
        # The grasp row is the box moved with its velocity by the clipped lead time.
        dt = float(np.clip(mg.via_times[-1] - phase, 0.0, mg.lead))
        np.testing.assert_allclose(got[-1, :3], tg[:3] + vel[:3] * dt, atol=1e-12)


def test_the_trusted_conditioning_is_the_validating_one_bitwise(approach):
    from drake_lfd.pathwise import Anchor

    mg, _, world, target0, rel_pre = approach
    rng = np.random.default_rng(5)
    for _ in range(50):
        tg = np.r_[target0[:3] + rng.normal(0, 0.05, 3), Rotation.random(random_state=rng).as_quat()]
        vias = np.vstack([world[0], compose_pose7(tg, rel_pre), tg])
        vel = rng.normal(0, 0.3, 6)
        ta = rng.uniform(0.0, mg.t_grasp)
        anchor = Anchor(ta, mg._tangent(world[int(rng.integers(len(world)))][None])[0])
        six, v6 = mg._tangent(vias), mg.tangent_velocity(vias[-1], vel)[None]
        assert np.array_equal(mg._vad.condition_trusted(six, v6, anchor), mg._vad.condition(six, v6, anchor))
        assert np.array_equal(mg._vad.condition_trusted(six, v6), mg._vad.condition(six, v6))


def test_nan_via_poses_are_refused_before_the_trusted_path(approach):
    from drake_lfd.errors import DrakeLfdError

    mg, _, world, target0, rel_pre = approach
    vias = np.vstack([world[0], compose_pose7(target0, rel_pre), target0])
    vias[1, 0] = np.nan
    with pytest.raises(DrakeLfdError, match="NaN"):
        mg.condition_moving(vias, np.zeros(6), 0.5, world[10])
    with pytest.raises(DrakeLfdError, match="NaN"):
        mg.condition_moving(vias[[0, 0, 2]], np.zeros(6), 0.5, np.full(7, np.nan))
