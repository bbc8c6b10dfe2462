"""The frame-aware prior: the blended rigid transform, and the adapters' frame mode."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.frame_prior import FrameBlend, check_transforms, quintic, quintic_rate, se2


def _se3(rotvec, p):
    X = np.eye(4)
    X[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    X[:3, 3] = p
    return X


def _path(d):
    t = np.linspace(0.0, 2.0, 81)
    h = np.column_stack([np.cos(t), np.sin(1.3 * t), 0.2 * t][:d])
    return t, h


def _knots(d):
    if d == 2:
        return np.stack([se2(0.3, -0.2, 0.7), se2(-0.5, 0.4, -1.9), se2(1.0, 0.1, 2.8)])
    return np.stack([_se3([0.3, -0.2, 0.5], [0.1, 0.2, 0.3]), _se3([-1.0, 0.4, 0.2], [0.5, -0.1, 0.0]),
                     _se3([0.2, 2.0, -0.4], [-0.3, 0.0, 0.4])])


def test_quintic_ends_and_rate():
    s = np.linspace(0, 1, 11)
    assert quintic(0.0) == 0.0 and quintic(1.0) == 1.0
    assert np.all(np.diff(quintic(s)) > 0)
    eps = 1e-6
    np.testing.assert_allclose(quintic_rate(s[1:-1]), (quintic(s[1:-1] + eps) - quintic(s[1:-1] - eps)) / (2 * eps),
                               atol=1e-7)
    assert quintic_rate(0.0) == 0.0 and quintic_rate(1.0) == 0.0


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("phase", ["time", "path", "progress"])
def test_blend_is_rigid_and_pinned_at_knots(d, phase):
    t, h = _path(d)
    kt = np.array([0.0, 0.8, 2.0])
    piv = np.stack([np.interp(kt, t, h[:, j]) for j in range(d)], 1)
    arc = phase != "time"
    fb = FrameBlend(kt, piv, t, path=(t, h) if arc else None, phase=phase)
    T = _knots(d)
    bt = fb.evaluate(T)
    R = bt.R
    np.testing.assert_allclose(np.einsum("pji,pjk->pik", R, R), np.broadcast_to(np.eye(d), R.shape), atol=1e-12)
    assert np.all(np.linalg.det(R) > 0)
    at = FrameBlend(kt, piv, kt, path=(t, h) if arc else None, phase=phase).evaluate(T)
    np.testing.assert_allclose(at.R, T[:, :d, :d], atol=1e-12)
    np.testing.assert_allclose(at.b, T[:, :d, d], atol=1e-12)
    # At a knot the transform is not changing: w' = 0.
    np.testing.assert_allclose(at.Rdot, 0.0, atol=1e-12)
    np.testing.assert_allclose(at.bdot, 0.0, atol=1e-12)


@pytest.mark.parametrize("d", [2, 3])
def test_rates_match_finite_differences_and_pull_back_inverts(d):
    t, h = _path(d)
    kt = np.array([0.0, 0.8, 2.0])
    piv = np.stack([np.interp(kt, t, h[:, j]) for j in range(d)], 1)
    T = _knots(d)
    tq = np.array([0.1, 0.5, 1.1, 1.7])
    eps = 1e-6
    mid, hi, lo = (FrameBlend(kt, piv, tq + e).evaluate(T) for e in (0.0, eps, -eps))
    np.testing.assert_allclose(mid.Rdot, (hi.R - lo.R) / (2 * eps), atol=1e-6)
    np.testing.assert_allclose(mid.bdot, (hi.b - lo.b) / (2 * eps), atol=1e-6)
    x = np.random.default_rng(0).normal(size=(tq.size, d))
    xd = np.random.default_rng(1).normal(size=(tq.size, d))
    z = mid.pull_back(x)
    np.testing.assert_allclose(mid.apply(z), x, atol=1e-12)
    np.testing.assert_allclose(mid.apply_rate(z, mid.pull_back_rate(z, xd)), xd, atol=1e-12)
    var = np.abs(x)
    cov = mid.covariance(var)
    np.testing.assert_allclose(cov, np.einsum("pij,pj,pkj->pik", mid.R, var, mid.R), atol=1e-12)


@pytest.mark.parametrize("d", [2, 3])
def test_common_motion_is_carried_exactly(d):
    t, h = _path(d)
    kt = np.array([0.0, 2.0])
    piv = h[[0, -1]]
    U = _knots(d)[1]
    bt = FrameBlend(kt, piv, t, path=(t, h)).evaluate(np.stack([U, U]))
    np.testing.assert_allclose(bt.apply(h), h @ U[:d, :d].T + U[:d, d], atol=1e-12)
    # Moving all the knots by one more motion V composes: T(t) -> V T(t).
    T = _knots(d)[[0, 2]]
    V = _knots(d)[1]
    a = FrameBlend(kt, piv, t).evaluate(T).apply(h)
    b = FrameBlend(kt, piv, t).evaluate(V @ T).apply(h)
    np.testing.assert_allclose(b, a @ V[:d, :d].T + V[:d, d], atol=1e-12)


def test_arc_length_phase_holds_the_transform_while_the_path_rests():
    t = np.linspace(0.0, 1.0, 101)
    h = np.zeros((101, 2))
    h[40:, 0] = np.linspace(0.0, 1.0, 61)  # at rest until t = 0.4
    fb = FrameBlend([0.0, 1.0], h[[0, -1]], t, path=(t, h))
    bt = fb.evaluate(np.stack([se2(0, 0, 0.5), se2(1, 1, -0.5)]))
    np.testing.assert_allclose(bt.R[:41], np.broadcast_to(se2(0, 0, 0.5)[:2, :2], (41, 2, 2)), atol=1e-12)


def _blend_angle(fb):
    """The blended rotation's angle when the knots turn by 0 and then 1 rad: the weight w(t) itself."""
    R = fb.evaluate(np.stack([se2(0, 0, 0.0), se2(0, 0, 1.0)])).R
    return np.arctan2(R[:, 1, 0], R[:, 0, 0])


def test_progress_phase_against_hand_computed_weights():
    # A straight line at constant speed: w(t) = int_0^t rho / int_0^1 rho, with int_0^1 rho = 1 - a = 2/3,
    # so w(a) = (a / 2) / (2 / 3) = 1/4, w(1/2) = 1/2, w(1 - a) = 3/4, and w linear in between.
    tp = np.linspace(0.0, 1.0, 3001)
    h = np.column_stack([2.0 * tp, np.zeros_like(tp)])
    tq = np.array([0.0, 1.0 / 3.0, 0.4, 0.5, 2.0 / 3.0, 1.0])
    fb = FrameBlend([0.0, 1.0], h[[0, -1]], tq, path=(tp, h), phase="progress")
    np.testing.assert_allclose(_blend_angle(fb), [0.0, 0.25, 0.25 + 1.5 * (0.4 - 1 / 3), 0.5, 0.75, 1.0], atol=2e-4)
    # Its rate is zero at the via times and (3/4 - 1/4) / (1/3) = 1.5 per unit time in the middle third.
    bt = fb.evaluate(np.stack([se2(0, 0, 0.0), se2(0, 0, 1.0)]))
    rate = bt.Rdot[:, 1, 0] / bt.R[:, 0, 0]
    np.testing.assert_allclose(rate[[0, -1]], 0.0, atol=1e-12)
    np.testing.assert_allclose(rate[[2, 3]], 1.5, rtol=1e-9)
    # The quintic of time and of the arc length (the same here: constant speed).
    for phase in ("time", "path"):
        got = _blend_angle(FrameBlend([0.0, 1.0], h[[0, -1]], tq, path=(tp, h), phase=phase))
        np.testing.assert_allclose(got, quintic(tq), atol=1e-9)


def test_progress_phase_holds_the_transform_while_the_path_rests_and_counts_distance_where_it_moves():
    t = np.linspace(0.0, 1.0, 1001)
    h = np.zeros((t.size, 2))
    moving = t >= 0.4
    h[moving, 0] = (t[moving] - 0.4) / 0.6          # at rest until t = 0.4, then constant speed
    fb = FrameBlend([0.0, 1.0], h[[0, -1]], t, path=(t, h), phase="progress")
    w = _blend_angle(fb)
    assert np.abs(w[t <= 0.4]).max() < 1e-12
    assert np.all(np.diff(w) >= -1e-15) and abs(w[-1] - 1.0) < 1e-12
    # Where the window is open (1/3 < t < 2/3 of the duration) w grows in proportion to the distance.
    mid = (t > 0.45) & (t < 0.65)
    slope = np.diff(w[mid]) / np.diff(h[mid, 0])
    np.testing.assert_allclose(slope, slope.mean(), rtol=1e-6)


def test_bad_phase_rejected():
    t, h = _path(2)
    with pytest.raises(DrakeLfdError, match="frame_phase"):
        FrameBlend([0.0, 2.0], h[[0, -1]], t, path=(t, h), phase="arc")
    with pytest.raises(DrakeLfdError, match="ramp"):
        FrameBlend([0.0, 2.0], h[[0, -1]], t, path=(t, h), phase="progress", ramp=0.7)


def test_bad_transforms_and_knots_rejected():
    with pytest.raises(DrakeLfdError, match="NaN"):
        check_transforms(np.full((2, 3, 3), np.nan), 2, 2)
    with pytest.raises(DrakeLfdError, match="rotation"):
        check_transforms(np.stack([np.diag([1.0, -1.0, 1.0])] * 2), 2, 2)
    with pytest.raises(DrakeLfdError, match="shape"):
        check_transforms(np.eye(3), 2, 2)
    with pytest.raises(DrakeLfdError, match="increasing"):
        FrameBlend([1.0, 0.0], np.zeros((2, 2)), [0.5])


# ----------------------------------------------------------------- the adapters' frame mode
from drake_lfd.gp import Anchor, GaussianMovementPrimitive, Hyperparameters  # noqa: E402


@pytest.fixture(scope="module")
def planar():
    t = np.linspace(0.0, 1.0, 120)
    demo = np.column_stack([np.sin(3 * t) + 0.1 * t, np.cos(2 * t) - t**2])
    hp = Hyperparameters(np.full(2, 0.15), np.full(2, 0.5), np.full(2, 1.0))
    return t, GaussianMovementPrimitive.fit(t, demo, hyperparameters=hp)


def _adapter(mp, t, prior="frames", vel=True):
    ends = np.array([t[0], 0.45, t[-1]])
    return mp.adapter(t, ends, velocity_times=ends[[0, 2]] if vel else (), prior=prior), ends


def test_frames_mode_meets_via_points_and_velocities(planar):
    t, mp = planar
    ad, ends = _adapter(mp, t)
    T = np.stack([se2(0.3, -0.2, 0.9), se2(-0.1, 0.5, 0.2), se2(0.7, 0.1, -1.3)])
    y = np.array([[0.1, 0.2], [0.4, -0.3], [1.5, 0.8]])
    v = np.array([[0.5, 1.0], [-2.0, 0.3]])
    np.testing.assert_allclose(ad.condition(y, v, frames=T)[[0, -1]], y[[0, 2]], atol=1e-9)
    exact = mp.adapter(ends, ends, velocity_times=ends[[0, 2]], prior="frames").condition(y, v, frames=T)
    np.testing.assert_allclose(exact, y, atol=1e-9)
    dt = 1e-6
    fine = np.array([t[0], t[0] + dt, t[-1] - dt, t[-1]])
    ends_ad = mp.adapter(fine, ends, velocity_times=ends[[0, 2]], prior="frames").condition(y, v, frames=T)
    np.testing.assert_allclose((ends_ad[1] - ends_ad[0]) / dt, v[0], rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose((ends_ad[3] - ends_ad[2]) / dt, v[1], rtol=1e-4, atol=1e-4)


def test_frames_mode_identity_reproduces_the_mean(planar):
    t, mp = planar
    ad, ends = _adapter(mp, t)
    mean_via = mp.predict(ends)[0]
    vel = mp.predict_derivative(ends[[0, 2]])
    xi = ad.condition(mean_via, vel, frames=np.stack([np.eye(3)] * 3))
    np.testing.assert_allclose(xi, mp.predict(t)[0], atol=1e-9)


@pytest.mark.parametrize("phase", ["progress", "path", "time"])
def test_frames_mode_is_equivariant_under_a_common_rigid_motion(planar, phase):
    t, mp = planar
    ends = np.array([t[0], 0.45, t[-1]])
    ad = mp.adapter(t, ends, velocity_times=ends[[0, 2]], prior="frames", frame_phase=phase)
    T = np.stack([se2(0.3, -0.2, 0.9), se2(-0.1, 0.5, 0.2), se2(0.7, 0.1, -1.3)])
    y = np.array([[0.1, 0.2], [0.4, -0.3], [1.5, 0.8]])
    v = np.array([[0.5, 1.0], [-2.0, 0.3]])
    U = se2(-2.0, 1.5, 2.4)
    base = ad.condition(y, v, frames=T)
    moved = ad.condition(y @ U[:2, :2].T + U[:2, 2], v @ U[:2, :2].T, frames=U @ T)
    np.testing.assert_allclose(moved, base @ U[:2, :2].T + U[:2, 2], atol=1e-9)
    # Shape error 0: the outputs differ by a rigid motion only.
    from drake_lfd.compare.metrics import shape_error
    assert shape_error(moved, base) < 1e-9


@pytest.mark.parametrize("phase", ["progress", "path", "time"])
def test_two_planar_frames_fused_update_is_the_general_one(planar, phase):
    # The fused update (PlanarFramePair) against eq. 7-8 on the pulled-back targets, pushed forward by
    # the blend evaluated on its own: x(t) = T(t) [h(t) + G (T_i^-1 y - h(T))].
    t, mp = planar
    ends = np.array([t[0], t[-1]])
    ad = mp.adapter(t, ends, velocity_times=ends[::-1], prior="frames", frame_phase=phase)
    assert ad.frame_pair is not None
    T = np.stack([se2(0.3, -0.2, 0.9), se2(0.7, 0.1, -2.9)])
    y = np.array([[0.1, 0.2], [1.5, 0.8]])
    v = np.array([[-2.0, 0.3], [0.5, 1.0]])                 # in the order of velocity_times: goal first
    R, b = T[:, :2, :2], T[:, :2, 2]
    z_via = np.einsum("kji,kj->ki", R, y - b)
    z_vel = np.einsum("kji,kj->ki", R[::-1], v)
    z = mp.adapter(t, ends, velocity_times=ends[::-1]).condition(z_via, z_vel)
    path = (np.linspace(t[0], t[-1], 512), mp.predict(np.linspace(t[0], t[-1], 512))[0])
    blend = FrameBlend(ends, mp.predict(ends)[0], t, path=None if phase == "time" else path, phase=phase)
    expected = blend.evaluate(T).apply(z)
    got = ad.condition(y, v, frames=T)
    np.testing.assert_allclose(got, expected, atol=1e-12)
    # Identity frames at the mean's own ends and velocities: the primitive's mean.
    mean_ends, vel_ends = mp.predict(ends)[0], mp.predict_derivative(ends[::-1])
    np.testing.assert_allclose(ad.condition(mean_ends, vel_ends, frames=np.stack([np.eye(3)] * 2)),
                               mp.predict(t)[0], atol=1e-9)
    # One rigid motion U of both frames moves the whole output by exactly U.
    U = se2(-2.0, 1.5, 2.4)
    moved = ad.condition(y @ U[:2, :2].T + U[:2, 2], v @ U[:2, :2].T, frames=U @ T)
    np.testing.assert_allclose(moved, got @ U[:2, :2].T + U[:2, 2], atol=1e-9)
    np.testing.assert_allclose(got[[0, -1]], y, atol=1e-9)
    # Called directly (trusted inputs, nested lists): the same, bit for bit.
    assert np.array_equal(ad.frame_pair.condition(T.tolist(), y.tolist(), v.tolist()), got)
    # Another call does not disturb the first result (no shared output buffer).
    ad.condition(y + 1.0, v, frames=T)
    assert np.array_equal(ad.frame_pair.condition(T, y, v), got)


def test_frames_mode_anchor_is_met(planar):
    t, mp = planar
    ad, ends = _adapter(mp, t, vel=False)
    T = np.stack([se2(0.3, -0.2, 0.9), se2(-0.1, 0.5, 0.2), se2(0.7, 0.1, -1.3)])
    y = np.array([[0.1, 0.2], [0.4, -0.3], [1.5, 0.8]])
    ta = float(t[80])
    a = Anchor(ta, np.array([0.9, 0.4]), np.array([0.3, -0.7]))
    xi = ad.condition(y, None, a, frames=T)
    np.testing.assert_allclose(xi[80], a.value, atol=1e-9)
    dt = 1e-6
    near = mp.adapter([ta - dt, ta + dt], ends, prior="frames").condition(y, None, a, frames=T)
    np.testing.assert_allclose((near[1] - near[0]) / (2 * dt), a.velocity, atol=1e-4)


def test_predictive_variance_is_the_band(planar):
    t, mp = planar
    for prior in ("frames", "additive"):
        ad, ends = _adapter(mp, t, prior)
        pv = ad.predictive_variance
        pred = mp.predict(t)[1]
        assert np.all(pv >= 0.0) and np.all(pv <= pred + 1e-15)
        assert np.abs(pv[[0, -1]]).max() < 1e-12  # position via-points at the first and last query times
        # Away from the via-points it is the primitive's own predictive variance (the demos' variability).
        far = np.abs(t - 0.25) < 0.03
        np.testing.assert_allclose(pv[far], pred[far], rtol=0.5)
    T = np.stack([se2(0.3, -0.2, 0.9), se2(-0.1, 0.5, 0.2), se2(0.7, 0.1, -1.3)])
    cov = _adapter(mp, t)[0].covariance(T)
    assert cov.shape == (t.size, 2, 2) and np.linalg.eigvalsh(cov).min() > -1e-15
    np.testing.assert_allclose(np.trace(cov, axis1=1, axis2=2), pv.sum(axis=1), atol=1e-15)


def test_frames_mode_bad_input(planar):
    t, mp = planar
    ad, ends = _adapter(mp, t)
    y = np.zeros((3, 2))
    v = np.zeros((2, 2))
    bad = np.stack([np.eye(3)] * 3)
    bad[1, 0, 2] = np.nan
    with pytest.raises(DrakeLfdError, match="frames: contains NaN"):
        ad.condition(y, v, frames=bad)
    with pytest.raises(DrakeLfdError, match="via_values"):
        ad.condition(np.full((3, 2), np.inf), v, frames=np.stack([np.eye(3)] * 3))
    with pytest.raises(DrakeLfdError, match="prior='additive'"):
        _adapter(mp, t, "additive")[0].condition(y, v, frames=np.stack([np.eye(3)] * 3))
    with pytest.raises(DrakeLfdError, match="not a via time"):
        mp.adapter(t, ends, velocity_times=[0.3], prior="frames")
    with pytest.raises(DrakeLfdError, match="prior"):
        mp.adapter(t, ends, prior="rigid")


# ----------------------------------------------------------------- poses (SE(3))
from drake_lfd.gp import PoseAnchor, PosePrimitive  # noqa: E402
from drake_lfd.se3 import compose_pose7, rotation_angle_between  # noqa: E402


@pytest.fixture(scope="module")
def poses():
    t = np.linspace(0.0, 2.0, 100)
    pos = np.column_stack([0.4 * np.sin(t), 0.3 * np.cos(1.5 * t), 0.1 * t])
    rot = Rotation.from_rotvec(np.column_stack([0.3 * t, 0.2 * np.sin(t), -0.1 * t]))
    demo = np.concatenate([pos, rot.as_quat()], axis=1)
    hp = Hyperparameters(np.full(6, 0.3), np.full(6, 0.5), np.full(6, 1.0))
    return t, PosePrimitive.fit(t, demo, hyperparameters=hp)


def _turned(pose7, rotvec, shift):
    U = np.concatenate([shift, Rotation.from_rotvec(rotvec).as_quat()])
    return compose_pose7(np.broadcast_to(U, pose7.shape), pose7)


def test_pose_frames_meet_via_poses_reproduce_the_mean_and_are_equivariant(poses):
    t, pp = poses
    vt = np.array([0.0, 0.9, 2.0])
    ad = pp.adapter(t, vt, prior="frames")
    mean7 = pp.predict(vt)[0]
    np.testing.assert_allclose(ad.condition(mean7), pp.predict(t)[0], atol=1e-9)   # identity frames
    via = mean7.copy()
    via[1] = _turned(mean7[1:2], [0.0, 0.0, 0.6], [0.05, -0.1, 0.02])[0]
    via[2] = _turned(mean7[2:3], [0.2, 0.0, -0.9], [0.2, 0.1, 0.0])[0]
    at_via = pp.adapter(vt, vt, prior="frames").condition(via)
    np.testing.assert_allclose(at_via[:, :3], via[:, :3], atol=1e-9)
    assert rotation_angle_between(at_via[:, 3:], via[:, 3:]).max() < 1e-9
    out = ad.condition(via)
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:], axis=1), 1.0, atol=1e-12)
    moved = ad.condition(_turned(via, [0.3, -0.5, 1.1], [1.0, -2.0, 0.5]))
    expect = _turned(out, [0.3, -0.5, 1.1], [1.0, -2.0, 0.5])
    np.testing.assert_allclose(moved[:, :3], expect[:, :3], atol=1e-9)
    assert rotation_angle_between(moved[:, 3:], expect[:, 3:]).max() < 1e-9


def test_pose_frames_anchor_and_six_entry(poses):
    t, pp = poses
    vt = np.array([0.0, 0.9, 2.0])
    ad = pp.adapter(t, vt, prior="frames")
    via = pp.predict(vt)[0]
    via[2] = _turned(via[2:3], [0.0, 0.0, 0.8], [0.1, 0.0, 0.0])[0]
    k = 60
    anchor_pose = _turned(pp.predict(t[k:k + 1])[0], [0.0, 0.1, 0.0], [0.01, 0.02, 0.0])[0]
    rate = np.array([0.1, -0.2, 0.05, 0.0, 0.1, 0.0])
    out = ad.condition(via, anchor=PoseAnchor(t[k], anchor_pose, rate))
    np.testing.assert_allclose(out[k, :3], anchor_pose[:3], atol=1e-7)
    assert rotation_angle_between(out[k, 3:], anchor_pose[3:]) < 1e-7
    dt = 1e-5
    near = pp.adapter([t[k] - dt, t[k] + dt], vt, prior="frames").condition(
        via, anchor=PoseAnchor(t[k], anchor_pose, rate))
    six = pp.to_tangent(near)
    np.testing.assert_allclose((six[1] - six[0]) / (2 * dt), rate, atol=1e-3)
    # The tick's entry point (position + tangent rows) gives the same trajectory.
    np.testing.assert_allclose(ad.condition_six(pp.to_tangent(via)), ad.condition(via), atol=1e-12)
    pv = ad.predictive_variance
    assert pv.shape == (t.size, 6) and np.all(pv >= 0.0) and np.abs(pv[[0, -1]]).max() < 1e-12
    with pytest.raises(DrakeLfdError, match="NaN"):
        bad = via.copy()
        bad[1, 4] = np.nan
        ad.condition(bad)
