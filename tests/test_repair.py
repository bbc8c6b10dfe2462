"""The clearance repair: a straight path through a sphere is pushed out, and nothing else moves."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.abc_smc import ABCSettings
from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import PosePrimitive
from drake_lfd.poses import PoseAnchor
from drake_lfd.repair import RepairSettings, RigidProbe, SdfGrid, repair, sweep

T = np.linspace(0.0, 4.0, 121)
CENTRE = np.array([0.5, 0.0, 0.0])


def _sphere(radius):
    return lambda p: np.linalg.norm(p - CENTRE, axis=1) - radius


@pytest.fixture(scope="module")
def line():
    """A pose primitive along a straight line x = 0 .. 1 (orientation fixed), and its adapter."""
    x = np.linspace(0.0, 1.0, T.size)
    x = 0.5 - 0.5 * np.cos(np.pi * x)  # at rest at both ends
    poses = np.zeros((T.size, 7))
    poses[:, 0] = x
    poses[:, 1] = 0.002 * np.sin(3 * T)   # not exactly on the sphere's axis: the gradient has a direction
    poses[:, 6] = 1.0
    pp = PosePrimitive.fit(T, poses, seed=0, abc=ABCSettings(n_particles=64, n_generations=2))
    via_t = np.array([0.0, 4.0])
    ad = pp.adapter(T, via_t)
    via = np.array([[0.0, 0.0, 0, 0, 0, 0, 1.0], [1.0, 0.0, 0, 0, 0, 0, 1.0]])
    return pp, ad, via_t, via


def _point_probe(radius=0.0):
    return [RigidProbe("point", np.zeros((1, 3)), radius, (0.0, 4.0))]


def test_grid_reads_a_sphere_and_its_gradient():
    grid = SdfGrid.from_function(_sphere(0.2), [-0.2, -0.5, -0.5], [1.2, 0.5, 0.5], 0.02)
    p = np.array([[0.5, 0.31, 0.0], [0.5, 0.0, -0.27], [0.9, 0.1, 0.1]])
    assert np.allclose(grid.distance(p), _sphere(0.2)(p), atol=2e-3)
    g = grid.gradient(p)
    exact = (p - CENTRE) / np.linalg.norm(p - CENTRE, axis=1, keepdims=True)
    assert np.all(np.sum(g * exact, axis=1) > 0.999)


def test_straight_path_through_a_sphere_is_pushed_out_to_the_margin(line):
    pp, ad, via_t, via = line
    plan = ad.condition(via)
    grid = SdfGrid.from_function(_sphere(0.15), [-0.3, -0.5, -0.5], [1.3, 0.5, 0.5], 0.01)
    probes = _point_probe()
    before = sweep(grid, T, plan, probes).minimum
    assert before < -0.1                       # the line goes through the sphere's middle
    settings = RepairSettings(margin=0.03, max_rounds=8, max_detour=0.25, allowance=0.0)
    res = repair(grid, ad, plan, probes, settings)
    assert res.ok, res.reason
    assert res.repairs >= 1
    # The repaired path's clearance, against the exact sphere, is the margin (to the grid's interpolation).
    exact = np.linalg.norm(res.poses[:, :3] - CENTRE, axis=1) - 0.15
    assert exact.min() >= settings.margin - 2e-3
    assert np.isclose(res.clearance_after, sweep(grid, T, res.poses, probes).minimum)
    # Orientations are the plan's; the repair via-points are met exactly.
    assert np.array_equal(res.poses[:, 3:], plan[:, 3:])
    for tv, pv in zip(np.r_[res.via_times, res.keep_times], np.vstack([res.via_positions, res.keep_positions])):
        k = int(np.argmin(np.abs(T - tv)))
        assert np.allclose(res.poses[k, :3], pv, atol=1e-9)


def test_the_sweep_is_the_minimum_over_every_point_of_every_probe():
    """The pruned, batched sweep against the plain reading of every point (trilinear by hand) at every sample."""
    rng = np.random.default_rng(3)
    lower, spacing = np.array([-0.4, -0.4, -0.4]), 0.02
    grid = SdfGrid.from_function(lambda p: np.minimum(np.linalg.norm(p - CENTRE, axis=1) - 0.12,
                                                      np.abs(p[:, 2] + 0.05) - 0.01),
                                 lower, [1.4, 0.4, 0.4], spacing)
    box = np.stack(np.meshgrid(*[np.linspace(-0.08, 0.08, 9)] * 3, indexing="ij"), -1).reshape(-1, 3)
    probes = [RigidProbe("box", box, 0.0, (0.0, 3.0)),
              RigidProbe("pads", rng.uniform(-0.1, 0.1, (11, 3)), rng.uniform(0.0, 0.02, 11), (1.0, 4.0))]
    t = np.linspace(0.0, 4.0, 80)
    poses = np.zeros((t.size, 7))
    poses[:, 0] = np.linspace(-0.2, 1.2, t.size)
    poses[:, 1:3] = rng.normal(0.0, 0.05, (t.size, 2))
    q = rng.normal(size=(t.size, 4))
    poses[:, 3:] = q / np.linalg.norm(q, axis=1, keepdims=True)

    def trilinear(p):
        n = np.array(grid.values.shape)
        u = np.clip((p - lower) / spacing, 0.0, n - 1.0)
        i = np.minimum(np.floor(u).astype(int), n - 2)
        f = u - i
        out = np.zeros(len(p))
        for corner in np.ndindex(2, 2, 2):
            w = np.prod(np.where(np.array(corner), f, 1.0 - f), axis=1)
            out += w * grid.values[tuple((i + corner).T)]
        return out

    R = Rotation.from_quat(poses[:, 3:]).as_matrix()
    ref = np.full(t.size, np.inf)
    for probe in probes:
        inside = (t >= probe.window[0]) & (t <= probe.window[1])
        world = np.einsum("qij,pj->qpi", R, probe.points) + poses[:, None, :3]
        d = trilinear(world.reshape(-1, 3)).reshape(t.size, -1) - probe.radii
        ref = np.where(inside, np.minimum(ref, d.min(axis=1)), ref)
    assert np.allclose(grid.distance(box), trilinear(box), rtol=0, atol=1e-12)
    exact = sweep(grid, t, poses, probes)
    assert np.allclose(exact.clearance, ref, rtol=0, atol=1e-12)
    assert ref.min() < 0.0 < ref.max()          # the box goes through the sphere and the slab, and out
    # With a cutoff: exact below it, a lower bound of the exact value above it.
    cut = sweep(grid, t, poses, probes, cutoff=0.03)
    below = ref < 0.03
    assert np.allclose(cut.clearance[below], ref[below], rtol=0, atol=1e-12)
    assert np.all(cut.clearance <= ref + 1e-12) and np.all(cut.clearance[~below] >= 0.03 - 1e-12)
    # From t_min on (an anchored plan's future), the same sweep, bitwise; before it nothing is read.
    later = sweep(grid, t, poses, probes, cutoff=0.03, t_min=t[37])
    assert np.all(np.isinf(later.clearance[:37])) and np.all(later.probe[:37] == -1)
    assert np.array_equal(later.clearance[37:], cut.clearance[37:]) and np.array_equal(later.point[37:], cut.point[37:])


def test_the_tracking_allowance_is_kept_on_top_of_the_margin(line):
    """A plan clear of the margin but not of margin + allowance is repaired; its sweep then keeps the sum."""
    pp, ad, via_t, via = line
    plan = ad.condition(via)
    centre = np.array([0.5, 0.19, 0.0])   # the line passes 4 cm from the sphere
    grid = SdfGrid.from_function(lambda p: np.linalg.norm(p - centre, axis=1) - 0.15,
                                 [-0.3, -0.5, -0.5], [1.3, 0.5, 0.5], 0.01)
    probes = _point_probe()
    assert 0.03 < sweep(grid, T, plan, probes).minimum < 0.05
    plain = repair(grid, ad, plan, probes, RepairSettings(margin=0.03, max_detour=0.25, allowance=0.0))
    assert plain.ok and plain.repairs == 0 and plain.poses is plan
    settings = RepairSettings(margin=0.03, max_detour=0.25, allowance=0.02)
    assert settings.required == pytest.approx(0.05)
    res = repair(grid, ad, plan, probes, settings)
    assert res.ok and res.repairs >= 1
    assert res.clearance_after >= 0.05 and sweep(grid, T, res.poses, probes).minimum >= 0.05
    exact = np.linalg.norm(res.poses[:, :3] - centre, axis=1) - 0.15
    assert exact.min() >= 0.05 - 2e-3
    # With no allowance the repair reads the margin alone, exactly as before.
    assert RepairSettings(margin=0.03, allowance=0.0).required == 0.03


def test_repair_keeps_the_via_points_and_the_anchor_exact(line):
    pp, ad, via_t, via = line
    ta = 0.8
    plan0 = ad.condition(via)
    k = int(np.argmin(np.abs(T - ta)))
    rate = (plan0[k + 1, :3] - plan0[k - 1, :3]) / (T[k + 1] - T[k - 1])
    anchor = PoseAnchor(ta, plan0[k] + [0.0, 0.05, 0.0, 0, 0, 0, 0], np.r_[rate, 0, 0, 0])
    plan = ad.condition(via, anchor=anchor)
    grid = SdfGrid.from_function(_sphere(0.15), [-0.3, -0.5, -0.5], [1.3, 0.5, 0.5], 0.01)
    res = repair(grid, ad, plan, _point_probe(), RepairSettings(margin=0.03, max_rounds=8, max_detour=0.25, allowance=0.0),
                 anchor_time=ta, anchor_velocity=True)
    assert res.ok and res.repairs >= 1
    for tv, pv in zip(via_t, via):
        kv = int(np.argmin(np.abs(T - tv)))
        assert np.abs(res.poses[kv, :3] - pv[:3]).max() < 1e-9
    # The anchor: its value exactly; its rate -- the correction is flat there (a Matern kernel's paths are
    # only twice differentiable, so a central difference sees their curvature): compared with a repair
    # that keeps the anchor's value only, its slope there is a small fraction.
    d = res.poses[:, :3] - plan[:, :3]
    assert np.abs(d[k]).max() < 1e-9
    value_only = repair(grid, ad, plan, _point_probe(), RepairSettings(margin=0.03, max_rounds=8, max_detour=0.25, allowance=0.0),
                        anchor_time=ta, anchor_velocity=False).poses[:, :3] - plan[:, :3]
    assert np.abs(value_only[k]).max() < 1e-9
    slope, slope_value_only = (np.abs(x[k + 1] - x[k - 1]).max() for x in (d, value_only))
    assert slope < 0.1 * slope_value_only
    # The past (before the anchor) is not replanned: repair rows only after it.
    assert np.all(res.via_times > ta)


def test_an_obstacle_far_from_the_path_changes_nothing(line):
    pp, ad, via_t, via = line
    plan = ad.condition(via)
    far = lambda p: np.linalg.norm(p - np.array([0.5, 2.0, 0.0]), axis=1) - 0.1  # noqa: E731
    grid = SdfGrid.from_function(far, [-0.3, -0.5, -0.5], [1.3, 2.5, 0.5], 0.05)
    res = repair(grid, ad, plan, _point_probe(0.01), RepairSettings(margin=0.05, allowance=0.0))
    assert res.ok and res.repairs == 0
    assert res.poses is plan and np.array_equal(res.poses, plan)


def test_a_pinned_collision_is_reported_not_repaired(line):
    pp, ad, via_t, via = line
    plan = ad.condition(via)
    # The goal itself inside the obstacle: no via-point may move it.
    grid = SdfGrid.from_function(lambda p: np.linalg.norm(p - [1.0, 0.0, 0.0], axis=1) - 0.1,
                                 [-0.3, -0.5, -0.5], [1.3, 0.5, 0.5], 0.01)
    res = repair(grid, ad, plan, _point_probe(), RepairSettings(margin=0.02, allowance=0.0))
    assert not res.ok
    assert "pinned" in res.reason and "a via-point (t = 4.00 s)" in res.reason
    assert np.all(np.isfinite(res.poses))


def test_bad_settings_and_probes_are_refused():
    with pytest.raises(DrakeLfdError, match="clearance.margin"):
        RepairSettings(margin=float("nan"))
    with pytest.raises(DrakeLfdError, match="clearance.allowance"):
        RepairSettings(allowance=-0.001)
    with pytest.raises(DrakeLfdError, match="max_rounds"):
        RepairSettings(max_rounds=0)
    with pytest.raises(DrakeLfdError, match="window"):
        RigidProbe("palm", np.zeros((1, 3)), 0.0, (2.0, 1.0))
    with pytest.raises(DrakeLfdError, match="values"):
        SdfGrid(np.zeros(3), 0.1, np.full((3, 3, 3), np.nan))


def test_extra_rows_border_the_via_rows_as_one_conditioning(line):
    """Matheron's rule in two steps (the plan, then the extra rows on K_post) is eq. 7-8 with all the rows."""
    pp, ad, via_t, via = line
    plan = ad.condition(via)
    te = np.array([1.5, 2.5])
    k = [int(np.argmin(np.abs(T - x))) for x in te]
    y = plan[k].copy()
    y[:, 1] += [0.1, -0.05]
    Kqe, Kee = ad.residual_covariance(te)
    two_step = plan.copy()
    for m in range(3):
        two_step[:, m] = plan[:, m] + Kqe[m] @ np.linalg.solve(Kee[m], y[:, m] - plan[k, m])
    joint = pp.adapter(T, np.r_[via_t, te]).condition(np.vstack([via, y]))
    assert np.abs(two_step - joint).max() < 1e-9
