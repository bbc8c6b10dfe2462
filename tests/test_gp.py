"""Properties of the GP primitive and its pathwise adapter (eq. 5-8)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import MERGE_LENGTHSCALES, GaussianMovementPrimitive, Hyperparameters
from drake_lfd.kernels import base_kernel
from drake_lfd.pathwise import UnmetViaPoints


def _closed_form(mp, t_query, via_times, via_values, velocity_times=(), velocity_values=None):
    """Posterior mean of GP(h, K) given exact via rows, from the joint Gaussian.

    Written independently of the adapter: no cached gain, no padding or
    gathering -- the textbook conditional mu_q + S_qT S_TT^-1 (y - mu_T) of
    the joint covariance S over query and via rows, with a generic solver.
    """
    Q = t_query.size
    vt = np.asarray(via_times, float)
    wt = np.asarray(velocity_times, float)
    out = np.empty((Q, mp.n_dims))
    for m in range(mp.n_dims):
        ts = np.concatenate([t_query, vt, wt])
        os_ = np.concatenate([np.zeros(Q + vt.size, int), np.ones(wt.size, int)])
        S = mp._prior_cov(m, ts, os_, ts, os_)
        mu = mp._post_mean(m, ts, os_)
        y = np.concatenate([via_values[:, m], velocity_values[:, m] if wt.size else np.zeros(0)])
        out[:, m] = mu[:Q] + S[:Q, Q:] @ np.linalg.solve(S[Q:, Q:], y - mu[Q:])
    return out


def test_fit_reproduces_the_demo_and_predicts_shapes(s_primitive):
    t, y, mp = s_primitive
    mean, var = mp.predict(t)
    assert mean.shape == var.shape == y.shape
    assert np.max(np.abs(mean - y)) < 1e-3 * np.ptp(y)
    assert np.all(var > 0)
    assert mp.t_span == (t[0], t[-1])


def test_single_demo_noise_is_never_zero():
    # A demo with a constant column and a still segment: sigma_in must stay positive.
    t = np.linspace(0, 1, 100)
    y = np.stack([np.where(t < 0.5, 0.0, (t - 0.5) ** 2), np.zeros_like(t)], axis=1)
    mp = GaussianMovementPrimitive.fit(t, y, seed=0)
    assert np.all(mp._sigma_ref > 0)
    _, var = mp.predict(t)
    assert np.all(var > 0) and np.all(np.isfinite(var))


def test_fit_is_seedable(s_primitive):
    t, y, mp = s_primitive
    again = GaussianMovementPrimitive.fit(t, y, seed=0)
    other = GaussianMovementPrimitive.fit(t, y, seed=1)
    np.testing.assert_array_equal(again.hyperparameters.length_scale, mp.hyperparameters.length_scale)
    assert not np.array_equal(other.hyperparameters.length_scale, mp.hyperparameters.length_scale)


def test_several_demos_give_a_band_that_follows_their_spread():
    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 120)
    demos = []
    for _ in range(6):
        # The demos agree at the start and spread towards the end.
        spread = 0.002 + 0.05 * t**2
        demos.append(np.stack([np.sin(3 * t), t], axis=1) + rng.standard_normal((t.size, 1)) * spread[:, None])
    mp = GaussianMovementPrimitive.fit(t, demos, seed=0)
    _, var = mp.predict(t)
    assert var[-10:, 0].mean() > 20 * var[:10, 0].mean()


def test_dtw_aligns_a_time_warped_demo():
    t = np.linspace(0, 1, 150)
    a = np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)], axis=1)
    warped = t**1.6  # the same motion, slow at first then fast
    b = np.stack([np.sin(2 * np.pi * warped), np.cos(2 * np.pi * warped)], axis=1)
    mp = GaussianMovementPrimitive.fit(t, [a, b], seed=0)
    # Aligned by DTW, the demos agree, so the band stays as narrow as the curve's local spread.
    naive = np.abs(a - b).max()
    mean, _ = mp.predict(t)
    assert np.abs(mean - a).max() < 0.2 * naive


@pytest.mark.parametrize("fixture", ["s_primitive", "s_primitive_se"])
def test_pathwise_equals_closed_form_posterior_mean(fixture, request):
    """Matheron identity: the adapter's update equals the closed-form conditional, to 1e-8."""
    t, y, mp = request.getfixturevalue(fixture)
    tq = np.linspace(0, 2, 97)
    vt = np.array([0.0, 0.7, 1.3, 2.0])
    vals = y[[0, 70, 130, 199]] + np.array([[0.1, -0.2], [0.3, 0.1], [-0.2, 0.2], [0.4, -0.3]])
    wt = np.array([0.0, 2.0])
    vel = np.array([[1.0, 0.5], [-0.5, 1.0]])
    ad = mp.adapter(tq, vt, velocity_times=wt)
    got = ad.condition(vals, vel)
    want = _closed_form(mp, tq, vt, vals, wt, vel)
    assert np.max(np.abs(got - want)) <= 1e-8 * max(1.0, np.abs(want).max())


def test_pathwise_samples_have_the_closed_form_posterior_covariance(s_primitive):
    """Matheron's rule for samples: f + G (y - f(T)) has covariance K_qq - K_qT K_TT^-1 K_Tq exactly."""
    t, y, mp = s_primitive
    tq = np.linspace(0, 2, 40)
    vt = np.array([0.3, 1.1, 1.9])
    ad = mp.adapter(tq, vt)
    z = np.zeros(tq.size, int)
    zv = np.zeros(vt.size, int)
    for m in range(2):
        G = ad._G[m, :, :3]
        Kqq = mp._prior_cov(m, tq, z, tq, z)
        Kqt = mp._prior_cov(m, tq, z, vt, zv)
        Ktt = mp._prior_cov(m, vt, zv, vt, zv)
        # Cov of f_q - G f_T for (f_q, f_T) jointly Gaussian:
        pathwise = Kqq - G @ Kqt.T - Kqt @ G.T + G @ Ktt @ G.T
        closed = Kqq - Kqt @ np.linalg.solve(Ktt, Kqt.T)
        np.testing.assert_allclose(pathwise, closed, atol=1e-8 * np.abs(Kqq).max())
    # And the drawn samples all pass through the via-points.
    vals = y[[30, 110, 190]] + 0.2
    samples = ad.sample(vals, n_samples=5, seed=1)
    ad2 = mp.adapter(vt, vt)
    s2 = ad2.sample(vals, n_samples=5, seed=1)
    np.testing.assert_allclose(s2, np.broadcast_to(vals, s2.shape), atol=1e-8)
    assert samples.shape == (5, tq.size, 2)


def test_refit_route_eq5_passes_through_via_points(s_primitive):
    t, y, mp = s_primitive
    vt = np.array([0.5, 1.5])
    vals = y[[50, 150]] + 0.05
    refit = mp.condition(vt, vals)
    mean, var = refit.predict(vt, include_noise=False)
    np.testing.assert_allclose(mean, vals, atol=1e-6)
    assert np.all(var < 1e-8 * mp.hyperparameters.signal_variance)
    assert mp.predict(vt)[0][0, 0] != pytest.approx(vals[0, 0])  # the original is untouched




@st.composite
def via_sets(draw):
    n = draw(st.integers(1, 5))
    kinds = draw(st.sampled_from(["start", "end", "start-end", "free"]))
    times = list(draw(st.lists(st.floats(0.0, 2.0), min_size=n, max_size=n)))
    if "start" in kinds:
        times[0] = 0.0
    if "end" in kinds:
        times[-1] = 2.0
    vals = draw(st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), min_size=n, max_size=n))
    return np.array(times), np.array(vals)


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(via_sets())
def test_via_points_are_met_to_1e9(s_primitive, case):
    t, y, mp = s_primitive
    times, vals = case
    tq = np.concatenate([np.linspace(0, 2, 50), times])
    try:
        ad = mp.adapter(tq, times)
    except UnmetViaPoints:
        return  # refused: the kernel cannot meet them (tested separately); never a silent miss
    try:
        traj = ad.condition(vals)
    except DrakeLfdError as e:
        assert "same time" in str(e)  # two values at one time: refused
        return
    # Met to 1e-9 relative (PathwiseAdapter, Notes): of max(1, |y|, |y - h(T)|) per dimension.
    h = mp.predict(times)[0]
    scale = np.maximum(1.0, np.maximum(np.abs(vals).max(axis=0), np.abs(vals - h).max(axis=0)))
    assert np.all(np.abs(traj[50:] - vals).max(axis=0) <= 1e-9 * scale)


def test_velocity_via_points_impose_a_heading_exactly(s_primitive):
    t, y, mp = s_primitive
    heading = np.array([[np.cos(0.3), np.sin(0.3)], [np.cos(2.0), np.sin(2.0)]])
    vel = 1.7 * heading
    h = 1e-6
    tq = np.array([0.0, h, 2.0 - h, 2.0])
    traj = mp.adapter(tq, [0.0, 2.0], velocity_times=[0.0, 2.0]).condition(y[[0, -1]] + 0.2, vel)
    # One-sided differences: error O(h * |f''|), far below the tolerance.
    np.testing.assert_allclose((traj[1] - traj[0]) / h, vel[0], atol=1e-4)
    np.testing.assert_allclose((traj[3] - traj[2]) / h, vel[1], atol=1e-4)
    np.testing.assert_allclose(traj[[0, 3]], y[[0, -1]] + 0.2, atol=1e-9)


def test_subset_of_dimensions_constrains_only_those(s_primitive):
    t, y, mp = s_primitive
    tq = np.array([1.0])
    mask = np.array([[True, False]])
    ad = mp.adapter(tq, [1.0], via_mask=mask)
    out = ad.condition(np.array([[5.0, np.nan]]))
    assert out[0, 0] == pytest.approx(5.0, abs=1e-9)
    assert out[0, 1] == pytest.approx(ad.prior_mean[0, 1], abs=1e-12)


def test_posterior_variance_vanishes_at_via_points_and_is_positive_elsewhere(s_primitive):
    t, y, mp = s_primitive
    vt = np.array([0.0, 0.9, 2.0])
    tq = np.concatenate([vt, np.linspace(0.05, 1.95, 60)])
    ad = mp.adapter(tq, vt)
    prior = ad._prior_var
    assert np.all(ad.variance[:3] <= 1e-10 * prior[:3])
    assert np.all(ad.variance[3:] > 0)
    assert np.all(ad.band_variance[:3] <= 1e-10 * mp.predict(vt)[1])


@pytest.mark.parametrize("kernel,decay_ls", [("se", np.sqrt(2 * np.log(1e3))), ("matern52", 4.9)])
def test_correction_decays_away_from_the_via_point(kernel, decay_ls):
    """One via-point displaced by delta: the correction is delta * k(d) / k(0).

    With the usual parameterizations the kernel falls to 1e-3 at 3.72 length-
    scales (SE) and 4.85 (Matern 5/2) -- not at 3, where it is still 0.011 and
    0.028; both statements are checked.  A straight-line demo makes the
    heteroscedastic amplitude constant, so the bound is the kernel's own.
    """
    t = np.linspace(0, 10, 400)
    y = np.stack([t, 2 * t], axis=1)
    hp = Hyperparameters(np.array([0.8, 0.8]), np.array([1.0, 1.0]), np.array([1e-4, 1e-4]))
    mp = GaussianMovementPrimitive.fit(t, y, kernel=kernel, hyperparameters=hp)
    tq = np.linspace(0, 10, 2001)
    delta = np.array([[0.5, -0.3]])
    ad = mp.adapter(tq, [5.0])
    corr = ad.condition(mp.predict([5.0])[0] + delta) - ad.prior_mean
    d = np.abs(tq - 5.0) / 0.8
    k3 = base_kernel(kernel, np.array([3.0 * 0.8]), 0.8)[0]
    far3 = d >= 3.0
    assert np.all(np.abs(corr[far3]) <= k3 * np.abs(delta) * (1 + 1e-6))
    far = d >= decay_ls
    assert np.all(np.abs(corr[far]) <= 1e-3 * np.abs(delta))
    assert np.abs(corr[np.argmin(d)]) == pytest.approx(np.abs(delta[0]), rel=1e-9)


def test_close_via_points_are_merged_with_a_warning_when_asked(s_primitive):
    t, y, mp = s_primitive
    ell = mp.hyperparameters.length_scale.min()
    vt = np.array([1.0, 1.0 + 0.1 * MERGE_LENGTHSCALES * ell])
    with pytest.raises(DrakeLfdError, match="merge=True"):
        mp.adapter(np.array([1.0]), vt)
    with pytest.warns(UserWarning, match="merged"):
        ad = mp.adapter(np.array([1.0]), vt, merge=True)
    out = ad.condition(np.array([[0.2, 0.4], [0.4, 0.6]]))
    assert np.all(np.isfinite(out))
    np.testing.assert_allclose(out[0], [0.3, 0.5], atol=1e-3)


def test_condition_is_fast_path_only_matrix_vector(s_primitive):
    """condition() must not refactorize: it touches only the precomputed gain."""
    t, y, mp = s_primitive
    ad = mp.adapter(np.linspace(0, 2, 300), [0.0, 1.0, 2.0])
    import scipy.linalg

    calls = []
    orig = scipy.linalg.cholesky
    scipy.linalg.cholesky = lambda *a, **k: calls.append(1) or orig(*a, **k)
    try:
        ad.condition(y[[0, 100, 199]])
    finally:
        scipy.linalg.cholesky = orig
    assert calls == []
    assert ad._G.shape == (2, 300, 3)


def test_anchor_equals_adding_the_via_point_to_the_factorization(s_primitive):
    """The bordered (Schur) anchor update gives what a fresh adapter with the anchor row would."""
    from drake_lfd.gp import Anchor

    t, y, mp = s_primitive
    tq = np.linspace(0, 2, 121)
    vt = np.array([0.0, 1.6, 2.0])
    vals = y[[0, 160, 199]] + np.array([[0.0, 0.0], [0.2, -0.1], [0.3, 0.3]])
    ta, va, dva = 0.83, np.array([0.9, 0.7]), np.array([0.4, -1.0])
    got = mp.adapter(tq, vt).condition(vals, anchor=Anchor(ta, va, dva))
    fresh = mp.adapter(tq, np.r_[vt, ta], velocity_times=[ta])
    want = fresh.condition(np.vstack([vals, va]), dva[None, :])
    np.testing.assert_allclose(got, want, atol=1e-9)
    # Position-only anchor too.
    got = mp.adapter(tq, vt).condition(vals, anchor=Anchor(ta, va))
    want = mp.adapter(tq, np.r_[vt, ta]).condition(np.vstack([vals, va]))
    np.testing.assert_allclose(got, want, atol=1e-9)
