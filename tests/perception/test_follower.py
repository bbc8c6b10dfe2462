"""The follower's per-tick pathwise adaptation (drake_lfd.perception.follower): via-points met, no jumps, stops."""

import numpy as np
import pytest

from drake_lfd.se3 import compose_pose7, relative_pose7, rotation_angle_between

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def approach():
    from drake_lfd.demos import load_demo
    from drake_lfd.gp import PosePrimitive
    from drake_lfd.perception.follower import ApproachReplanner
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
    return pp, ApproachReplanner(pp, via_times, grid), world, target0, rel_pre


def _moved(target0, dx, angle):
    return compose_pose7(target0, np.array([*dx, 0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)]))


def _vias(world, target, rel_pre):
    return np.vstack([world[0], compose_pose7(target, rel_pre), target])


def test_adapted_trajectory_meets_the_via_points_it_was_conditioned_on(approach):
    _, rp, world, target0, rel_pre = approach
    via = _vias(world, _moved(target0, (0.03, -0.02, 0.02), 0.17), rel_pre)
    idx = [int(np.argmin(np.abs(rp.t_grid - t))) for t in rp.via_times]
    for phase, anchor in ((0.0, world[0]), (rp.t_grid[20], world[20] + [0.01, 0, 0, 0, 0, 0, 0]),
                          (rp.t_grid[70], world[70] + [0, 0.01, -0.005, 0, 0, 0, 0])):
        poses = rp.condition(via, phase, anchor)
        assert np.abs(poses[idx, :3] - via[:, :3]).max() < 1e-9
        assert rotation_angle_between(poses[idx, 3:], via[:, 3:]).max() < 1e-9
        ia = int(np.argmin(np.abs(rp.t_grid - phase)))  # the anchor (on a grid time here)
        assert np.abs(poses[ia, :3] - anchor[:3]).max() < 1e-9


def test_anchored_update_equals_conditioning_on_the_anchor_as_a_via_point(approach):
    """The bordered update (no refactorization) is eq. 7-8 with the anchor as one more via row."""
    _, rp, world, target0, rel_pre = approach
    via = _vias(world, _moved(target0, (-0.02, 0.04, 0.01), -0.2), rel_pre)
    for phase in (0.5, 1.7, 2.5, rp.t_grasp - 1.5 * DT):
        assert rp.anchored(phase)
        anchor = world[int(phase * 30)] + [0.005, -0.004, 0.003, 0, 0, 0, 0]
        a = rp.condition(via, phase, anchor)
        full = rp.primitive.adapter(rp.t_grid, np.r_[rp.via_times, phase])
        b = full.condition(np.vstack([via, anchor]))
        assert np.abs(a[:, :3] - b[:, :3]).max() < 1e-9
        assert rotation_angle_between(a[:, 3:], b[:, 3:]).max() < 1e-9


def test_base_kernel_does_not_amplify_a_correction(approach):
    """With the learned amplitude the correction between the via-points exceeds the via-points' own."""

    pp, rp, world, target0, rel_pre = approach
    via = _vias(world, _moved(target0, (0.03, -0.02, 0.02), 0.0), rel_pre)
    need = np.linalg.norm(via[1:, :3] - rp.prior[[int(np.argmin(np.abs(rp.t_grid - t))) for t in rp.via_times[1:]],
                                                  :3], axis=1).max()
    dev = np.linalg.norm(rp.condition(via)[:, :3] - rp.prior[:, :3], axis=1).max()
    assert dev <= 1.1 * need
    ad = pp.adapter(rp.t_grid, rp.via_times)
    dev_learned = np.linalg.norm(ad.condition(via)[:, :3] - rp.prior[:, :3], axis=1).max()
    assert dev_learned > 1.3 * need, dev_learned / need


def _run(rp, via_of_tick, scale_of_tick, n):
    """The follower's approach loop without Drake: (tick, phase, command, used via-poses) per tick."""
    phase, cmd, used, out = 0.0, via_of_tick(0)[0].copy(), via_of_tick(0), []
    for i in range(n):
        s = min(phase + scale_of_tick(i) * DT, rp.t_grasp)
        if s >= rp.t_grasp - 1e-9:
            new = via_of_tick(i)[-1].copy()
        else:
            used, poses, _, new = rp.step(via_of_tick(i), used, phase, cmd, s)
            idx = [int(np.argmin(np.abs(rp.t_grid - t))) for t in rp.via_times]
            assert np.abs(poses[idx, :3] - used[:, :3]).max() < 1e-9  # met, every tick
        out.append((i, s, new, used))
        phase, cmd = s, new
    return out


def test_per_tick_reconditioning_is_smooth_and_ends_on_the_moving_grasp(approach):
    _, rp, world, target0, rel_pre = approach
    # The grasp target sways by 2 cm and 6 degrees at 0.5 Hz, slower than the filter's limits.
    tgt = [_moved(target0, (0.02 * np.sin(np.pi * i * DT), 0.01 * np.cos(np.pi * i * DT), 0.0),
                  0.1 * np.sin(np.pi * i * DT)) for i in range(200)]
    out = _run(rp, lambda i: _vias(world, tgt[i], rel_pre), lambda i: 1.0, 100)
    cmds = np.array([o[2] for o in out])
    speed = np.linalg.norm(np.diff(cmds[:, :3], axis=0), axis=1) / DT
    ang = rotation_angle_between(cmds[1:, 3:], cmds[:-1, 3:]) / DT
    assert speed.max() < 0.5 and ang.max() < 0.8
    last = next(o for o in out if o[1] >= rp.t_grasp - 1e-9)
    # No tick's speed differs from the last one's by more than 0.12 m/s (measured: 0.10 around the
    # pre-grasp, where the command catches up with a via-point that moved while the demonstrated
    # approach slows down there; 0.02 with the target still).
    assert np.abs(np.diff(speed[:last[0]])).max() < 0.12
    # A via-point less than a tick ahead no longer moves with the hands (frozen).
    i_pre = next(o[0] for o in out if o[1] > rp.via_times[1] - DT)
    assert np.array_equal(out[i_pre][3][1], out[-1][3][1]) and not np.array_equal(out[i_pre - 3][3][1],
                                                                                     out[i_pre][3][1])
    assert np.allclose(last[2], tgt[last[0]], atol=1e-12)


def test_still_target_approach_is_smooth(approach):
    _, rp, world, target0, rel_pre = approach
    via = _vias(world, _moved(target0, (0.03, -0.02, 0.01), 0.1), rel_pre)
    cmds = np.array([o[2] for o in _run(rp, lambda i: via, lambda i: 1.0, 100)])
    speed = np.linalg.norm(np.diff(cmds[:, :3], axis=0), axis=1) / DT
    assert np.abs(np.diff(speed)).max() < 0.03 and np.allclose(cmds[-1], via[-1], atol=1e-12)


def test_frozen_phase_holds_the_command_exactly_and_resume_is_gradual(approach):
    _, rp, world, target0, rel_pre = approach
    via = _vias(world, _moved(target0, (0.01, 0.0, 0.0), 0.05), rel_pre)
    ramp = lambda i: 1.0 if i < 20 else (0.0 if i < 40 else min(1.0, (i - 40) / 15.0))  # noqa: E731
    out = _run(rp, lambda i: via, ramp, 70)
    cmds = np.array([o[2] for o in out])
    steps = np.linalg.norm(np.diff(cmds[:, :3], axis=0), axis=1)
    assert steps[20:39].max() == 0.0  # stopped: the command does not creep
    assert steps[39] < 0.2 * steps[18] and steps[41] < steps[45] < steps[52]


def test_carry_window_meets_its_rows_and_commands_the_coupled_via_point(approach):
    from drake_lfd.perception.follower import CarryWindow

    pp = approach[0]
    cw = CarryWindow(pp.gmp.kernel, pp.gmp.hyperparameters, DT)
    before = np.array([0.4, 0.1, 0.8, 0, 0, 0, 1.0])
    last = compose_pose7(before, np.array([0.005, 0, 0.002, 0, 0, np.sin(0.01), np.cos(0.01)]))
    target = compose_pose7(last, np.array([0.006, -0.001, 0.002, np.sin(0.012), 0, 0, np.cos(0.012)]))
    win = cw.condition(before, last, target)
    rows = [int(np.argmin(np.abs(cw.tau - t))) for t in cw.via_times]
    P = np.vstack([before, last, target])
    assert np.abs(win[rows, :3] - P[:, :3]).max() < 1e-9
    assert rotation_angle_between(win[rows, 3:], P[:, 3:]).max() < 1e-9
    assert cw.tau[cw.i_next] == pytest.approx(DT)


def test_carry_window_trusted_path_is_the_validating_one_and_nan_is_refused(approach):
    from drake_lfd.errors import DrakeLfdError
    from drake_lfd.perception.follower import CarryWindow

    pp = approach[0]
    cw = CarryWindow(pp.gmp.kernel, pp.gmp.hyperparameters, DT)
    rng = np.random.default_rng(2)
    for _ in range(100):
        rel = rng.normal(0, 0.01, (3, 6))
        assert np.array_equal(cw._ad.condition_trusted(rel), cw._ad.condition(rel))
    before = np.array([0.4, 0.1, 0.8, 0, 0, 0, 1.0])
    with pytest.raises(DrakeLfdError, match="NaN"):
        cw.condition(before, before, np.r_[np.nan, before[1:]])


def test_rate_limit_cuts_position_and_rotation_separately():
    from drake_lfd.perception.follower import rate_limit_pose7

    a = np.array([0, 0, 0, 0, 0, 0, 1.0])
    b = np.array([0.1, 0, 0, 0, 0, np.sin(0.25), np.cos(0.25)])  # 10 cm, 0.5 rad
    c, lim = rate_limit_pose7(a, b, 0.01, 0.1)
    assert lim and np.linalg.norm(c[:3]) == pytest.approx(0.01)
    assert rotation_angle_between(c[3:], a[3:]) == pytest.approx(0.1)
    c2, lim2 = rate_limit_pose7(a, b, 1.0, 1.0)
    assert not lim2 and np.array_equal(c2, b)


def test_carry_window_rows_on_floats_are_the_windows_rows_bitwise(approach):
    """The tick maps back only the window's rows it needs (on floats): the same rows as the whole window's numpy
    map, to the bit, on random windows (and once the whole window is made, its rows are returned)."""
    from drake_lfd.perception.follower import CarryWindow

    pp = approach[0]
    cw = CarryWindow(pp.gmp.kernel, pp.gmp.hyperparameters, DT)
    rng = np.random.default_rng(11)
    rows = [int(np.argmin(np.abs(cw.tau - t))) for t in cw.via_times]
    for _ in range(300):
        q = rng.normal(size=4)
        before = np.r_[rng.normal(0, 0.3, 3), q / np.linalg.norm(q)]
        step = rng.choice([1e-7, 1e-3, 0.02])
        last = compose_pose7(before, np.r_[rng.normal(0, step, 3), 0, 0, np.sin(step), np.cos(step)])
        target = compose_pose7(last, np.r_[rng.normal(0, step, 3), np.sin(step), 0, 0, np.cos(step)])
        idx = sorted(rng.choice(cw.tau.size, 3, replace=False).tolist()) if rng.random() < 0.5 else rows
        w = cw.window(before, last, target)
        part = w.rows(idx)
        full = cw.condition(before, last, target)
        assert np.array_equal(part, full[idx])
        assert np.array_equal(w.poses(), full) and np.array_equal(w.rows(idx), part)
