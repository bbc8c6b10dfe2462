"""ABC-SMC hyperparameter search versus plain marginal-likelihood optimization."""

import numpy as np
import pytest

from drake_lfd.abc_smc import (
    ABCSettings,
    ScoringData,
    abc_smc,
    negative_log_marginal_likelihood,
    polish_marginal_likelihood,
    prior_bounds,
    reproduction_error,
)
from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import GaussianMovementPrimitive


def _two_scale_demo():
    """A slow stroke with a fast oscillation on top: two optima of the marginal likelihood."""
    t = np.linspace(0, 2, 200)
    return t, np.sin(np.pi * t) + 0.1 * np.sin(40 * t)


def test_abc_escapes_the_local_optimum_of_plain_ml(capsys):
    t, y = _two_scale_demo()
    mp = GaussianMovementPrimitive.fit(t, y[:, None], seed=0)
    ob = mp._obs[0]
    data = ScoringData(ob.t, y - y.mean(), mp._sigma_spline(ob.t)[:, 0] ** 2, mp._amp(ob.t)[0][:, 0], mp.kernel)
    lo, hi = prior_bounds(data)
    # Plain ML: L-BFGS-B from a customary start -- length-scale half the duration,
    # signal variance the data variance, noise scale 1.
    start = np.array([np.log(1.0), np.log(np.var(y)), np.log(1.0)])
    th_ml, nlml_ml = polish_marginal_likelihood(data, start, lo, hi)
    hp = mp.hyperparameters
    th_abc = np.log([hp.length_scale[0], hp.signal_variance[0], hp.noise_scale[0]])
    nlml_abc = negative_log_marginal_likelihood(data, th_abc)[0]
    rep_ml = reproduction_error(data, th_ml[None])[0]
    rep_abc = reproduction_error(data, th_abc[None])[0]
    with capsys.disabled():
        print(f"\n  plain ML: ell={np.exp(th_ml[0]):.3f} NLML={nlml_ml:.1f} held-out RMSE={rep_ml:.2e}"
              f"\n  ABC-SMC : ell={np.exp(th_abc[0]):.3f} NLML={nlml_abc:.1f} held-out RMSE={rep_abc:.2e}")
    # ML explains the oscillation as noise (long length-scale); ABC finds the short one.
    assert np.exp(th_ml[0]) > 0.5 > 0.3 > np.exp(th_abc[0])
    assert nlml_abc < nlml_ml - 100.0
    assert rep_abc < rep_ml / 10.0


def test_abc_is_seedable_and_shrinks_its_tolerance():
    t, y = _two_scale_demo()
    rng_data = ScoringData(t, y - y.mean(), np.full(t.size, 1e-4), np.ones(t.size), "se")
    a = abc_smc(rng_data, ABCSettings(n_generations=4), np.random.default_rng(5))
    b = abc_smc(rng_data, ABCSettings(n_generations=4), np.random.default_rng(5))
    np.testing.assert_array_equal(a.theta, b.theta)
    assert a.tolerances[-1] < a.tolerances[0]
    assert a.n_evaluations == 4 * 64
    lo, hi = prior_bounds(rng_data)
    assert np.all((a.population >= lo) & (a.population <= hi))
    np.testing.assert_allclose(a.weights.sum(), 1.0)


def test_polish_never_makes_the_best_candidate_worse():
    t, y = _two_scale_demo()
    data = ScoringData(t, y - y.mean(), np.full(t.size, 1e-4), np.ones(t.size), "matern52")
    plain = abc_smc(data, ABCSettings(), np.random.default_rng(0))
    polished = abc_smc(data, ABCSettings(polish=True), np.random.default_rng(0))
    assert polished.discrepancy <= plain.discrepancy + 1e-9


@pytest.mark.parametrize("disc", ["reproduction", "both"])
def test_other_discrepancies_run(disc):
    t, y = _two_scale_demo()
    mp = GaussianMovementPrimitive.fit(t, y[:, None], seed=0, abc=ABCSettings(discrepancy=disc, n_generations=2))
    assert np.abs(mp.predict(t)[0][:, 0] - y).max() < 0.05


def test_bad_settings():
    with pytest.raises(DrakeLfdError, match="discrepancy"):
        ABCSettings(discrepancy="mse").validate()
    with pytest.raises(DrakeLfdError, match="quantile"):
        ABCSettings(quantile=1.5).validate()


def test_gram_on_distinct_distances_is_the_full_kernel_bit_for_bit():
    from drake_lfd.abc_smc import _gram
    from drake_lfd.kernels import base_kernel

    rng = np.random.default_rng(3)
    x = np.r_[np.linspace(0, 1, 30), np.sort(rng.uniform(1, 2, 20))]  # part even grid, part irregular
    for kernel in ("matern52", "se"):
        data = ScoringData(x, rng.normal(size=x.size), np.full(x.size, 1e-3), rng.uniform(0.5, 2, x.size), kernel)
        th = rng.normal(size=(5, 3))
        ell, sf2 = np.exp(th[:, 0])[:, None, None], np.exp(th[:, 1])[:, None, None]
        want = sf2 * (data.amp[:, None] * data.amp[None, :]) * base_kernel(kernel, x[:, None] - x[None, :], ell)
        assert np.array_equal(_gram(data, th), want)


def test_blas_threads_change_the_cost_not_the_fit():
    t, y = _two_scale_demo()
    fast = dict(n_particles=16, n_generations=2, n_score_max=80)
    one = GaussianMovementPrimitive.fit(t, y[:, None], seed=0, abc=ABCSettings(blas_threads=1, **fast))
    default = GaussianMovementPrimitive.fit(t, y[:, None], seed=0, abc=ABCSettings(blas_threads=None, **fast))
    for a, b in zip(one.hyperparameters.__dict__.values(), default.hyperparameters.__dict__.values()):
        assert np.array_equal(a, b)
    assert np.allclose(one.predict(t)[0], default.predict(t)[0], rtol=0, atol=1e-12)
    with pytest.raises(DrakeLfdError, match="blas_threads"):
        ABCSettings(blas_threads=0).validate()


def test_nlml_of_the_fit_matches_the_search_objective_on_its_rows():
    """negative_log_marginal_likelihood is the textbook -log N(r; 0, K + R) on the primitive's own rows."""
    t, y = _two_scale_demo()
    mp = GaussianMovementPrimitive.fit(t, y[:, None], seed=0, abc=ABCSettings(n_particles=16, n_generations=2))
    x, yy, noise = mp.training_data
    r = yy[:, 0] - mp._prior_mean(0, x, np.zeros(x.size, int))
    K = mp._prior_cov(0, x, np.zeros(x.size, int), x, np.zeros(x.size, int)) + np.diag(noise[:, 0])
    sign, logdet = np.linalg.slogdet(K)
    want = 0.5 * r @ np.linalg.solve(K, r) + 0.5 * logdet + 0.5 * x.size * np.log(2 * np.pi)
    assert sign > 0 and mp.negative_log_marginal_likelihood()[0] == pytest.approx(want, rel=1e-8)
