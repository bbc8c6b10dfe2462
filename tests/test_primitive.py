"""drake_lfd.primitive: the fit's pieces, the kernel views, and the anchored update on every path."""

import numpy as np
import pytest

from drake_lfd.abc_smc import ABCSettings
from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import Anchor, GaussianMovementPrimitive, Hyperparameters
from drake_lfd.primitive import (
    BaseKernelView,
    ZeroMeanStationaryGP,
    _as_demo_list,
    align_demonstrations,
    local_statistics,
)

FAST = ABCSettings(n_particles=12, n_generations=2, n_score_max=60)


@pytest.fixture(scope="module")
def mp():
    t = np.linspace(0.0, 2.0, 120)
    y = np.stack([np.sin(2 * t), 0.5 * np.cos(3 * t) + t, 0.2 * t**2], axis=1)
    return t, y, GaussianMovementPrimitive.fit(t, y, seed=0, abc=FAST)


def test_alignment_recovers_a_time_warped_copy():
    t = np.linspace(0, 1, 101)
    y = np.stack([np.sin(3 * t), t**2], axis=1)
    warped = np.stack([np.sin(3 * t**1.3), (t**1.3) ** 2], axis=1)
    t_ref, aligned = align_demonstrations(_as_demo_list([t, t], [y, warped]), reference=0)
    assert aligned.shape == (2, 101, 2) and np.array_equal(aligned[0], y)
    assert np.abs(aligned[1] - y).max() < 0.05 < np.abs(warped - y).max()
    with pytest.raises(DrakeLfdError, match="reference"):
        align_demonstrations(_as_demo_list(t, y), reference=3)


def test_local_statistics_never_give_zero_spread():
    y = np.stack([np.sin(np.linspace(0, 3, 80)), np.full(80, 0.7)], axis=1)[None]
    mu, sigma = local_statistics(y, np.ones((1, 80), bool))
    assert mu.shape == sigma.shape == (80, 2) and np.all(sigma > 0)
    assert np.allclose(mu[:, 1], 0.7, atol=1e-12)          # a constant column is its own mean
    two = np.stack([y[0], y[0] + 0.1])
    mu2, sigma2 = local_statistics(two, np.ones((2, 80), bool))
    assert np.allclose(mu2, y[0] + 0.05, atol=1e-2) and np.allclose(sigma2, 0.05, rtol=0.05)


def test_given_hyperparameters_skip_the_search_and_are_kept(mp):
    t, y, fitted = mp
    hp = Hyperparameters(0.3, 1.0, 0.5)
    again = GaussianMovementPrimitive.fit(t, y, hyperparameters=hp)
    assert again.abc_results == [] and np.array_equal(again.hyperparameters.length_scale, np.full(3, 0.3))
    assert len(fitted.abc_results) == 3


def test_anchor_on_dimensions_with_different_via_rows_equals_a_fresh_adapter(mp):
    t, y, g = mp
    tq = np.linspace(0, 2, 81)
    vt = np.array([0.0, 1.2, 2.0])
    mask = np.array([[True, True, True], [True, False, True], [False, True, True]])
    vals = y[[0, 72, 119]] + 0.1
    ta, va, dva = 0.7, y[42] + 0.05, np.array([0.3, -0.2, 0.1])
    got = g.adapter(tq, vt, via_mask=mask).condition(vals, anchor=Anchor(ta, va, dva))
    fresh = g.adapter(tq, np.r_[vt, ta], velocity_times=[ta], via_mask=np.vstack([mask, np.ones((1, 3), bool)]))
    want = fresh.condition(np.vstack([vals, va]), dva[None, :])
    assert np.abs(got - want).max() < 1e-9


def test_anchor_on_a_via_time_adds_nothing_there(mp):
    """An anchor the kernel cannot tell from a via row is left out (it would only ill-condition the solve)."""
    t, y, g = mp
    tq = np.linspace(0, 2, 81)
    vt = np.array([0.0, 1.0, 2.0])
    vals = y[[0, 60, 119]] + 0.1
    ad = g.adapter(tq, vt)
    plain = ad.condition(vals)
    same = ad.condition(vals, anchor=Anchor(1.0, vals[1]))
    assert np.abs(same - plain).max() < 1e-9
    # With a velocity it still pins the velocity (the value row is the via-point's).
    vel = np.array([0.5, 0.5, 0.5])
    with_vel = ad.condition(vals, anchor=Anchor(1.0, vals[1], vel))
    want = g.adapter(tq, vt, velocity_times=[1.0]).condition(vals, vel[None, :])
    assert np.abs(with_vel - want).max() < 1e-9


def test_base_kernel_view_keeps_the_mean_and_drops_the_amplitude(mp):
    t, y, g = mp
    view = g.with_base_kernel()
    assert isinstance(view, BaseKernelView) and view.base is g
    tq = np.linspace(0, 2, 33)
    assert np.array_equal(view.predict(tq)[0], g.predict(tq)[0])
    z = np.zeros(tq.size, int)
    K = view._prior_cov(0, tq, z, tq, z)
    assert np.allclose(np.diag(K), g.hyperparameters.signal_variance[0], rtol=1e-12)   # a(t) = 1
    with pytest.raises(DrakeLfdError, match="view"):
        view.save("unused.npz")


def test_zero_mean_stationary_gp_adapts_increments():
    hp = Hyperparameters(np.full(2, 0.2), np.full(2, 1.0), np.full(2, 1.0))
    gp = ZeroMeanStationaryGP("matern52", hp, (-0.1, 0.5), 2)
    tau = np.linspace(-0.1, 0.5, 19)
    ad = gp.adapter(tau, [-0.1, 0.0, 0.1])
    assert np.array_equal(ad.prior_mean, np.zeros((19, 2)))
    vals = np.array([[-0.01, 0.0], [0.0, 0.0], [0.02, 0.01]])
    out = ad.condition(vals)
    idx = [0, 3, 6]
    assert np.abs(out[idx] - vals).max() < 1e-9
    with pytest.raises(DrakeLfdError, match="t_span"):
        ZeroMeanStationaryGP("matern52", hp, (1.0, 0.0), 2)


def test_bad_anchors_are_refused_naming_the_field(mp):
    t, y, g = mp
    ad = g.adapter(np.linspace(0, 2, 21), [0.0, 2.0])
    vals = y[[0, -1]]
    with pytest.raises(DrakeLfdError, match="anchor.time.*outside"):
        ad.condition(vals, anchor=Anchor(2.5, y[0]))
    with pytest.raises(DrakeLfdError, match="anchor.time"):
        ad.condition(vals, anchor=Anchor(float("nan"), y[0]))
    with pytest.raises(DrakeLfdError, match="anchor.value.*3 values"):
        ad.condition(vals, anchor=Anchor(1.0, y[0, :2]))
    with pytest.raises(DrakeLfdError, match="anchor.velocity.*NaN"):
        ad.condition(vals, anchor=Anchor(1.0, y[0], np.array([0.0, np.nan, 0.0])))
