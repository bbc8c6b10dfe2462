"""Hyperparameters by Approximate Bayesian Computation (ABC-SMC).

The GP hyperparameters of one output dimension are ``theta = (log ell,
log sigma_f^2, log gamma)``: length-scale, signal variance and the scale of the
heteroscedastic noise ``R(t) = gamma * sigma_in(t)^2``.  Instead of following
one gradient path on the marginal likelihood, which on demonstrations with
structure at two time scales often stops in the optimum nearest its starting
point, ABC-SMC (Toni et al. 2009; Beaumont et al. 2009, "Adaptive approximate
Bayesian computation") propagates a population:

1. draw candidates from priors grounded in the data (log-uniform length-scale
   between a few sampling intervals and the demo's duration; signal variance
   around the data variance; noise scale around 1, i.e. R = sigma_in^2);
2. score every candidate with a discrepancy -- the negative log marginal
   likelihood of the demonstration, its held-out reproduction error, or both;
3. keep the best quantile, resample it by importance weight, perturb it with a
   Gaussian whose covariance is twice the kept population's (so the proposal
   shrinks as the population concentrates), and repeat for a few generations;
4. optionally polish the best candidate with L-BFGS-B on the marginal
   likelihood, inside the prior's support.

All candidates of a generation are scored at once with batched Cholesky
factorizations.  Everything is driven by an explicit ``numpy.random.Generator``.

Comparison with plain marginal-likelihood optimization, as measured by
``tests/test_abc_smc.py::test_abc_escapes_the_local_optimum_of_plain_ml``: on a
demonstration made of a slow stroke plus a small fast oscillation, L-BFGS-B
started from a long length-scale (a common default: a fraction of the
duration) stops in the long-length-scale optimum that explains the oscillation
as noise; ABC-SMC's best candidate reaches the short-length-scale optimum with
a clearly lower negative log marginal likelihood and a held-out reproduction
error far smaller.  Measured (seed 0; the test prints them): plain ML stops at
ell = 0.78 s with NLML -167 and held-out RMSE 9.2e-2; ABC-SMC reaches
ell = 0.16 s with NLML -806 and held-out RMSE 1.2e-3 (about 75x smaller).
ABC is not always the better optimizer: on demos with a single time scale
L-BFGS from a sensible start lands within a few NLML units of ABC's best (and
``polish=True`` takes the best of both).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from drake_lfd.errors import DrakeLfdError
from drake_lfd.kernels import base_kernel
from drake_lfd.linalg import batched_cholesky

DISCREPANCIES = ("nlml", "reproduction", "both")


@dataclass(frozen=True)
class ABCSettings:
    """Settings of the ABC-SMC search (constructor defaults are the library's).

    Parameters
    ----------
    n_particles : int
        Candidates scored per generation.
    n_generations : int
        Generations, the first drawn from the prior.
    quantile : float
        Fraction of each generation kept (the adaptive tolerance).
    discrepancy : {"nlml", "reproduction", "both"}
        Negative log marginal likelihood, held-out reproduction RMSE, or the
        sum of the two ranks.
    polish : bool
        Refine the best candidate with L-BFGS-B on the marginal likelihood.
    n_score_max : int
        Training samples used for scoring (evenly subsampled beyond that).
    blas_threads : int or None
        Threads the BLAS library may use while the primitive is fitted (None:
        the library's default, all cores).  The search factorizes many small
        matrices, where BLAS threads only wait on each other: one thread
        does the same arithmetic (the same numbers) in far less CPU time,
        most of all on a machine whose cores are shared.
    """

    n_particles: int = 64
    n_generations: int = 4
    quantile: float = 0.25
    discrepancy: str = "nlml"
    polish: bool = False
    n_score_max: int = 160
    blas_threads: int | None = 1

    def validate(self):
        if self.discrepancy not in DISCREPANCIES:
            raise DrakeLfdError(f"discrepancy: {self.discrepancy!r} is not one of {DISCREPANCIES}")
        if self.n_particles < 4:
            raise DrakeLfdError(f"n_particles: need at least 4, got {self.n_particles}")
        if self.n_generations < 1:
            raise DrakeLfdError(f"n_generations: need at least 1, got {self.n_generations}")
        if not 0.0 < self.quantile < 1.0:
            raise DrakeLfdError(f"quantile: expected a fraction in (0, 1), got {self.quantile}")
        if self.blas_threads is not None and (not isinstance(self.blas_threads, int) or self.blas_threads < 1):
            raise DrakeLfdError(f"blas_threads: expected None or an int >= 1, got {self.blas_threads!r}")


@dataclass
class ABCResult:
    """Outcome of one dimension's search.

    Attributes
    ----------
    theta : ndarray (3,)
        Chosen (log ell, log sigma_f^2, log gamma).
    discrepancy : float
        Its discrepancy (negative log marginal likelihood when ``discrepancy``
        is "nlml").
    population : ndarray (K, 3)
        The last generation's kept candidates (an approximate ABC posterior).
    weights : ndarray (K,)
        Their importance weights.
    tolerances : list of float
        The tolerance (kept quantile) of each generation.
    n_evaluations : int
    """

    theta: np.ndarray
    discrepancy: float
    population: np.ndarray
    weights: np.ndarray
    tolerances: list
    n_evaluations: int


@dataclass
class ScoringData:
    """What the discrepancies need of one output dimension."""

    x: np.ndarray        # (n,) times
    r: np.ndarray        # (n,) residuals y - m(x)
    noise: np.ndarray    # (n,) sigma_in(x)^2
    amp: np.ndarray      # (n,) heteroscedastic amplitude a(x)
    kernel: str

    def subsample(self, n_max: int) -> "ScoringData":
        if self.x.size <= n_max:
            return self
        idx = np.unique(np.linspace(0, self.x.size - 1, n_max).round().astype(int))
        return ScoringData(self.x[idx], self.r[idx], self.noise[idx], self.amp[idx], self.kernel)


def _gram(data: ScoringData, theta: np.ndarray, rows=None, cols=None) -> np.ndarray:
    """Batched prior covariance (P, n, m) without noise."""
    rows = slice(None) if rows is None else rows
    cols = slice(None) if cols is None else cols
    x, a = data.x, data.amp
    ell = np.exp(theta[:, 0])[:, None]
    sf2 = np.exp(theta[:, 1])[:, None, None]
    r = x[rows][:, None] - x[cols][None, :]
    # The base kernel depends on |t - s| only, and a (nearly) even grid has few distinct distances:
    # evaluate it once per distinct distance and gather -- the same numbers, far fewer exponentials.
    dist, inv = np.unique(np.abs(r), return_inverse=True)
    out = sf2 * (a[rows][:, None] * a[cols][None, :])
    out *= np.take(base_kernel(data.kernel, dist[None, :], ell), inv.reshape(r.shape), axis=1)
    return out


def negative_log_marginal_likelihood(data: ScoringData, theta: np.ndarray) -> np.ndarray:
    """-log p(r | theta) for a batch of candidates theta (P, 3); inf where unfactorable."""
    theta = np.atleast_2d(theta)
    n = data.x.size
    K = _gram(data, theta)
    K[:, np.arange(n), np.arange(n)] += np.exp(theta[:, 2])[:, None] * data.noise
    L, ok = batched_cholesky(K)
    out = np.full(theta.shape[0], np.inf)
    if ok.any():
        Lo = L[ok]
        # Triangular solves (a general batched solve would redo an LU factorization of each L).
        z = np.stack([scipy.linalg.solve_triangular(Lb, data.r, lower=True, check_finite=False) for Lb in Lo])
        logdet = np.sum(np.log(np.einsum("bii->bi", Lo)), axis=1)
        out[ok] = 0.5 * np.sum(z**2, axis=1) + logdet + 0.5 * n * np.log(2 * np.pi)
    return out


def reproduction_error(data: ScoringData, theta: np.ndarray) -> np.ndarray:
    """Held-out RMSE: fit on even samples, predict the odd ones (P,)."""
    theta = np.atleast_2d(theta)
    n = data.x.size
    tr, te = np.arange(0, n, 2), np.arange(1, n, 2)
    K = _gram(data, theta, tr, tr)
    K[:, np.arange(tr.size), np.arange(tr.size)] += np.exp(theta[:, 2])[:, None] * data.noise[tr]
    Ks = _gram(data, theta, te, tr)
    L, ok = batched_cholesky(K)
    out = np.full(theta.shape[0], np.inf)
    if ok.any():
        Lo = L[ok]
        rb = np.broadcast_to(data.r[tr], (Lo.shape[0], tr.size))[..., None]
        alpha = np.linalg.solve(np.swapaxes(Lo, 1, 2), np.linalg.solve(Lo, rb))
        pred = (Ks[ok] @ alpha)[..., 0]
        out[ok] = np.sqrt(np.mean((pred - data.r[te]) ** 2, axis=1))
    return out


def _score(data, theta, discrepancy):
    if discrepancy == "nlml":
        return negative_log_marginal_likelihood(data, theta)
    if discrepancy == "reproduction":
        return reproduction_error(data, theta)
    a = negative_log_marginal_likelihood(data, theta)
    b = reproduction_error(data, theta)
    # Ranks put the two in common units; inf stays worst.
    return np.argsort(np.argsort(a)) + np.argsort(np.argsort(b)) + np.where(np.isfinite(a + b), 0.0, np.inf)


def prior_bounds(data: ScoringData) -> tuple[np.ndarray, np.ndarray]:
    """Support (lo, hi) of the log-uniform priors, grounded in the data."""
    x = data.x
    duration = float(x.max() - x.min())
    dt = float(np.median(np.diff(np.unique(x)))) if np.unique(x).size > 1 else duration / 10
    var = float(np.var(data.r)) + float(np.mean(data.noise))
    var = max(var, 1e-18)
    lo = np.array([np.log(2.0 * dt), np.log(1e-4 * var), np.log(1e-5)])
    hi = np.array([np.log(max(duration, 4.0 * dt)), np.log(1e2 * var), np.log(1e1)])
    return lo, hi


def abc_smc(data: ScoringData, settings: ABCSettings, rng: np.random.Generator, label: str = "",
            progress: bool = False) -> ABCResult:
    """Run ABC-SMC for one output dimension (see the module docstring)."""
    settings.validate()
    data = data.subsample(settings.n_score_max)
    lo, hi = prior_bounds(data)
    P = settings.n_particles
    keep_n = max(2, int(round(settings.quantile * P)))
    theta = rng.uniform(lo, hi, size=(P, 3))
    weights_prev = None
    pop_prev = None
    tolerances = []
    best_theta, best_d = None, np.inf
    n_eval = 0
    for g in range(settings.n_generations):
        if g > 0:
            idx = rng.choice(pop_prev.shape[0], size=P, p=weights_prev)
            cov = 2.0 * np.atleast_2d(np.cov(pop_prev.T, aweights=weights_prev)) + 1e-10 * np.eye(3)
            Lc = np.linalg.cholesky(cov)
            theta = pop_prev[idx] + rng.standard_normal((P, 3)) @ Lc.T
            # Redraw candidates that left the prior's support, then clip stragglers.
            for _ in range(5):
                out = np.any((theta < lo) | (theta > hi), axis=1)
                if not out.any():
                    break
                idx2 = rng.choice(pop_prev.shape[0], size=out.sum(), p=weights_prev)
                theta[out] = pop_prev[idx2] + rng.standard_normal((out.sum(), 3)) @ Lc.T
            theta = np.clip(theta, lo, hi)
        d = _score(data, theta, settings.discrepancy)
        n_eval += P
        order = np.argsort(d, kind="stable")
        kept = order[:keep_n]
        if not np.isfinite(d[kept[0]]):
            raise DrakeLfdError(f"demos: no hyperparameter candidate gave a factorable covariance for {label or 'a dimension'}")
        kept = kept[np.isfinite(d[kept])]
        tolerances.append(float(d[kept[-1]]))
        if d[kept[0]] < best_d:
            best_d, best_theta = float(d[kept[0]]), theta[kept[0]].copy()
        pop = theta[kept]
        if g == 0:
            w = np.full(pop.shape[0], 1.0 / pop.shape[0])
        else:
            # Importance weights for a uniform prior (Beaumont et al. 2009).
            diff = pop[:, None, :] - pop_prev[None, :, :]
            sol = np.linalg.solve(Lc, diff.reshape(-1, 3).T).T.reshape(diff.shape)
            kern = np.exp(-0.5 * np.sum(sol**2, axis=2))
            w = 1.0 / np.maximum(kern @ weights_prev, 1e-300)
            w /= w.sum()
        pop_prev, weights_prev = pop, w
        if progress:
            print(f"  ABC {label} generation {g + 1}/{settings.n_generations}: tolerance {tolerances[-1]:.4g}, "
                  f"best {best_d:.4g}", file=sys.stderr, flush=True)
    if settings.polish and settings.discrepancy == "nlml":
        best_theta, best_d = polish_marginal_likelihood(data, best_theta, lo, hi)
    return ABCResult(best_theta, best_d, pop_prev, weights_prev, tolerances, n_eval)


def polish_marginal_likelihood(data: ScoringData, theta0, lo, hi):
    """L-BFGS-B on the negative log marginal likelihood from theta0, within [lo, hi].

    This is also "plain marginal-likelihood optimization" when theta0 is a
    fixed default rather than ABC's best candidate.
    """
    def f(th):
        v = negative_log_marginal_likelihood(data, th[None, :])[0]
        return v if np.isfinite(v) else 1e300

    res = scipy.optimize.minimize(f, np.clip(theta0, lo, hi), method="L-BFGS-B", bounds=list(zip(lo, hi)))
    return res.x, float(res.fun)
