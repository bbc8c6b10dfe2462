"""Gaussian-process movement primitives (paper eq. 2-6).

Shapes, stated once: times are ``(N,)``; trajectories are ``(N, M)`` with one
column per output dimension.

* eq. 2-3 -- a GP per output dimension with prior mean ``mu_in(t)`` and the
  heteroscedastic kernel ``K = (a a^T) o K_base`` whose amplitude ``a(t)``
  follows the demonstrations' local standard deviation ``sigma_in(t)``, plus
  noise ``R(t) = gamma * sigma_in(t)^2`` on the demonstration samples;
* eq. 4 -- hyperparameters by ABC-SMC (:mod:`drake_lfd.abc_smc`);
* eq. 5-6 -- exact via-points by refitting
  (:meth:`GaussianMovementPrimitive.condition`): the via-points become
  zero-noise rows next to the demonstrations.  The zero-shot route, eq. 7-8,
  is :mod:`drake_lfd.pathwise`.
"""

from __future__ import annotations

import bisect
import contextlib
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d, uniform_filter1d
from scipy.signal import savgol_filter
from threadpoolctl import threadpool_limits

from drake_lfd.abc_smc import ABCSettings, ScoringData, abc_smc
from drake_lfd.demos import validate_demo
from drake_lfd.errors import DrakeLfdError
from drake_lfd.kernels import KERNEL_NAMES, base_kernel, kernel_and_derivatives, typed_cov
from drake_lfd.linalg import robust_cholesky
from drake_lfd.model_file import ModelFileError, read_model, take, write_model
from drake_lfd.pathwise import PathwiseAdapter, check_via
from drake_lfd.preprocess import align_to_reference, envelope_mask


@dataclass(frozen=True)
class Hyperparameters:
    """Per-dimension GP hyperparameters, each an array of shape (M,)."""

    length_scale: np.ndarray
    signal_variance: np.ndarray
    noise_scale: np.ndarray


def _as_demo_list(t, demos):
    """Normalize (t, demos) into a list of validated (t_i, Y_i) pairs."""
    if isinstance(demos, np.ndarray) or not isinstance(demos, (list, tuple)):
        arr = np.asarray(demos, dtype=float)
        if arr.ndim == 3:
            demos = list(arr)
        elif arr.ndim in (1, 2):
            t_arr = np.asarray(t, dtype=float)
            if arr.ndim == 2 and t_arr.ndim == 1 and arr.shape[0] != t_arr.size and arr.shape[1] == t_arr.size:
                raise DrakeLfdError(
                    f"demos: array of shape {arr.shape} has {t_arr.size} columns, matching len(t), not rows. "
                    "It is ambiguous: pass one demo as an (N, M) array (transpose it), or several demos as a list "
                    "of (N, M) arrays"
                )
            demos = [arr]
        else:
            raise DrakeLfdError(f"demos: expected (N, M), a list of (N_i, M) arrays or (D, N, M); got shape {arr.shape}")
    if len(demos) == 0:
        raise DrakeLfdError("demos: no demonstration given")
    if isinstance(t, (list, tuple)) and len(t) == len(demos) and np.ndim(t[0]) == 1:
        ts = list(t)
    else:
        ts = [t] * len(demos)
    out = []
    for i, (ti, yi) in enumerate(zip(ts, demos)):
        out.append(validate_demo(ti, yi, name=f"demos[{i}]"))
    dims = {y.shape[1] for _, y in out}
    if len(dims) > 1:
        raise DrakeLfdError(f"demos: demonstrations have different dimensions {sorted(dims)}; they must all have the same M")
    return out


def _local_window(n: int, window: int | None) -> int:
    w = max(5, int(round(n / 20))) if window is None else int(window)
    w = min(w, n if n % 2 == 1 else n - 1)
    w = max(w, 3 if n >= 3 else 1)
    return w if w % 2 == 1 else w - 1


def _local_stats(aligned: np.ndarray, keep: np.ndarray, window: int):
    """mu_in, sigma_in (N, M) over the kept samples of aligned demos (D, N, M)."""
    D, N, M = aligned.shape
    if D == 1 or keep.sum(axis=0).min() < 2:
        y = aligned[0] if D == 1 else np.nanmean(np.where(keep[..., None], aligned, np.nan), axis=0)
        if N >= 3 and window >= 3:
            mu = savgol_filter(y, window, 1, axis=0, mode="interp")
        else:
            mu = y.copy()
        # One demonstration: the spread of the samples in a local window.
        var = uniform_filter1d((y - mu) ** 2, size=window, axis=0, mode="nearest")
        var += uniform_filter1d(np.gradient(y, axis=0) ** 2, size=window, axis=0, mode="nearest") * window**2 / 12.0
        var = gaussian_filter1d(var, sigma=0.5 * window, axis=0, mode="nearest")
    else:
        w = keep[..., None].astype(float)
        cnt = w.sum(axis=0)
        mu = (w * aligned).sum(axis=0) / cnt
        var = (w * (aligned - mu) ** 2).sum(axis=0) / cnt
        # The spread of a handful of demos fluctuates from sample to sample; the amplitude
        # a(t) built from it scales every adaptation, so it must be smooth on the kernel's scale.
        var = gaussian_filter1d(var, sigma=window, axis=0, mode="nearest")
        # The across-demo mean still carries each demo's sensor noise / D: smooth it over
        # twice the window so the prior mean is smooth on the kernel's scale.
        w2 = min(2 * window + 1, N if N % 2 else N - 1)
        mu = savgol_filter(mu, w2, 2, axis=0, mode="interp") if w2 > 3 else mu
    return mu, var


def align_demonstrations(pairs, reference: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Time-align validated ``(t_i, Y_i)`` demonstrations to the reference's samples.

    Each other demonstration is resampled uniformly to the reference's length
    and warped onto its samples by DTW (DESIGN.md step 1).

    Returns
    -------
    t_ref : ndarray (N,)
    aligned : ndarray (D, N, M)
    """
    if not 0 <= reference < len(pairs):
        raise DrakeLfdError(f"reference: index {reference} out of range for {len(pairs)} demonstrations")
    t_ref, y_ref = pairs[reference]
    N, M = y_ref.shape
    aligned = []
    for i, (ti, yi) in enumerate(pairs):
        if i == reference:
            aligned.append(y_ref)
            continue
        u = np.linspace(ti[0], ti[-1], N)
        yi_u = np.stack([np.interp(u, ti, yi[:, j]) for j in range(M)], axis=1)
        aligned.append(align_to_reference(y_ref, yi_u))
    return t_ref, np.stack(aligned)


def local_statistics(aligned: np.ndarray, keep: np.ndarray, window: int | None = None):
    """Local mean ``mu_in`` and standard deviation ``sigma_in`` (N, M) of aligned demos (D, N, M).

    ``keep`` (D, N) marks the samples inside the envelope.  ``sigma_in`` is
    floored at 1e-3 of each dimension's spread so it never vanishes, also on
    a constant column (DESIGN.md step 2).
    """
    N, M = aligned.shape[1:]
    mu, var = _local_stats(aligned, keep, _local_window(N, window))
    scale = aligned.reshape(-1, M).std(axis=0)
    scale = np.maximum(scale, max(1e-3 * scale.max(), 1e-9))
    return mu, np.sqrt(var + (1e-3 * scale) ** 2)


def _training_rows(aligned, keep, n_max: int, seed: int):
    """(demo, sample) indices of the kept samples, at most ``n_max`` (random, seeded), in time order."""
    d_idx, i_idx = np.nonzero(keep)
    if d_idx.size > n_max:
        sel = np.sort(np.random.default_rng(seed).choice(d_idx.size, n_max, replace=False))
        d_idx, i_idx = d_idx[sel], i_idx[sel]
    order = np.argsort(i_idx, kind="stable")
    return d_idx[order], i_idx[order]


def _blas_threads(n: int | None):
    """A context that limits the BLAS library to ``n`` threads (no limit for None)."""
    return contextlib.nullcontext() if n is None else threadpool_limits(limits=n, user_api="blas")


def _amplitude(t_ref, sigma):
    """eq. 3: a(t) from sigma_in, normalized to mean 1 and blended with 1 so it never vanishes.

    Returns the spline of a(t) and its floor (M,).
    """
    s2 = sigma**2 / np.mean(sigma**2, axis=0)
    a_ref = np.sqrt(0.5 * (1.0 + s2))
    return CubicSpline(t_ref, a_ref, axis=0), 0.5 * a_ref.min(axis=0)


def search_hyperparameters(x, y, noise_base, amp, kernel: str, settings: ABCSettings, rng, progress: bool = False):
    """eq. 4: ABC-SMC per output dimension on training rows ``x`` (n,), ``y`` (n, M).

    Each dimension is scored on the motion about its mean value, so the kernel
    describes the motion itself (time scale, amplitude): the scale on which an
    adaptation deforms it.  ``noise_base`` and ``amp`` (n, M) are
    ``sigma_in(x)^2`` and ``a(x)``.

    Returns
    -------
    Hyperparameters, list of ABCResult
    """
    results = []
    for m in range(y.shape[1]):
        data = ScoringData(x, y[:, m] - y[:, m].mean(), noise_base[:, m], amp[:, m], kernel)
        results.append(abc_smc(data, settings, rng, label=f"dim {m}", progress=progress))
    th = np.array([r.theta for r in results])
    return Hyperparameters(np.exp(th[:, 0]), np.exp(th[:, 1]), np.exp(th[:, 2])), results


class GaussianMovementPrimitive:
    """A movement primitive learned by heteroscedastic GP regression.

    Build it with :meth:`fit` (or :meth:`load`); it is immutable afterwards:
    :meth:`condition` returns a new primitive and :meth:`adapter` a new adapter.

    Parameters
    ----------
    kernel : {"matern52", "se"}
    t_ref : ndarray (N,)
        The reference demonstration's sample times.
    mean, sigma : ndarray (N, M)
        ``mu_in`` and ``sigma_in`` on ``t_ref`` (the prior mean and the noise/amplitude source).
    hyperparameters : Hyperparameters
    x : ndarray (n,)
        Training times, shared by all dimensions.
    y, noise : ndarray (n, M)
        Training values and their noise variances ``R``.
    abc_results : list of ABCResult, optional
    factors : (list of L, list of alpha, list of float), optional
        Per dimension, the Cholesky factor of the training covariance, its
        solve against the residuals and the jitter it needed -- from a
        previous factorization of the same state (a saved file, a view);
        computed when omitted.

    Attributes
    ----------
    t_span : tuple of float
        First and last demonstrated time; via-points must lie inside it.
    n_dims : int
        M, the number of output dimensions.
    hyperparameters : Hyperparameters
    abc_results : list of ABCResult
        The ABC-SMC search of each dimension (empty when the hyperparameters were given or loaded).
    """

    def __init__(self, kernel: str, t_ref, mean, sigma, hyperparameters: Hyperparameters, x, y, noise,
                 abc_results=(), *, factors=None):
        if kernel not in KERNEL_NAMES:
            raise DrakeLfdError(f"kernel: {kernel!r} is not one of {KERNEL_NAMES}")
        self._kernel = kernel
        self._t_ref = np.asarray(t_ref, float)
        self._mu_ref = np.asarray(mean, float)
        self._sigma_ref = np.asarray(sigma, float)
        M = self._mu_ref.shape[1]
        hp = hyperparameters
        self.hyperparameters = Hyperparameters(*(np.broadcast_to(np.asarray(v, float), (M,)).copy() for v in
                                                 (hp.length_scale, hp.signal_variance, hp.noise_scale)))
        self.abc_results = list(abc_results)
        self._mean_spline = CubicSpline(self._t_ref, self._mu_ref, axis=0)
        self._amp_spline, self._amp_floor = _amplitude(self._t_ref, self._sigma_ref)
        self._sigma_spline = CubicSpline(self._t_ref, self._sigma_ref, axis=0)
        self._amp_memo = {}
        self._kernel_sum = None
        self._spline_rows = None
        x = np.asarray(x, float)
        y, noise = np.asarray(y, float), np.asarray(noise, float)
        # One times array shared by every dimension: the adapter's batched updates rely on it.
        order = np.zeros(x.size, int)
        self._obs = [_Observations(x, order, y[:, m], noise[:, m]) for m in range(M)]
        if factors is None:
            self._factorize()
        else:
            self._L, self._alpha, self.jitter = (list(f) for f in factors)

    def _init_args(self) -> dict:
        """Constructor arguments that rebuild this primitive's learned state (factors shared, not recomputed)."""
        x, y, noise = self.training_data
        return dict(kernel=self._kernel, t_ref=self._t_ref, mean=self._mu_ref, sigma=self._sigma_ref,
                    hyperparameters=self.hyperparameters, x=x, y=y, noise=noise, abc_results=self.abc_results,
                    factors=(self._L, self._alpha, self.jitter))

    @property
    def training_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows the GP is conditioned on: times (n,), values (n, M), noise variances (n, M)."""
        return (self._obs[0].t, np.stack([ob.y for ob in self._obs], axis=1),
                np.stack([ob.noise for ob in self._obs], axis=1))

    # ------------------------------------------------------------------ fit
    @classmethod
    def fit(cls, t, demos, *, seed: int = 0, kernel: str = "matern52", abc: ABCSettings | None = None,
            reference: int = 0, envelope: float = 5.0, window: int | None = None, n_train_max: int = 400,
            hyperparameters: Hyperparameters | None = None, progress: bool = False):
        """Learn a primitive from one or several demonstrations.

        Parameters
        ----------
        t : ndarray (N,) or list of ndarray
            Sample times, shared, or one array per demonstration.
        demos : ndarray (N, M), list of (N_i, M) ndarrays, or ndarray (D, N, M)
        seed : int
            Seeds the ABC search and the training subsample.
        kernel : {"matern52", "se"}
            Base kernel.
        abc : ABCSettings, optional
            Search settings; the defaults of :class:`ABCSettings` otherwise.
        reference : int
            Index of the demonstration the others are DTW-aligned to.
        envelope : float
            Envelope half-width in robust standard deviations (outlier filter).
        window : int, optional
            Local window (samples) for sigma_in; about N/20 by default.
        n_train_max : int
            Training samples kept for the GP (evenly in time).
        hyperparameters : Hyperparameters, optional
            Skip the search and use these.
        progress : bool
            Print the search's progress to stderr.
        """
        if kernel not in KERNEL_NAMES:
            raise DrakeLfdError(f"kernel: {kernel!r} is not one of {KERNEL_NAMES}")
        pairs = _as_demo_list(t, demos)
        t_ref, aligned = align_demonstrations(pairs, reference)
        keep, _, _ = envelope_mask(aligned, envelope)
        mu, sigma = local_statistics(aligned, keep, window)
        d_idx, i_idx = _training_rows(aligned, keep, n_train_max, seed)
        x, y, noise_base = t_ref[i_idx], aligned[d_idx, i_idx], sigma[i_idx] ** 2
        results = []
        abc = abc or ABCSettings()
        abc.validate()
        M = y.shape[1]
        with _blas_threads(abc.blas_threads):
            if hyperparameters is None:
                amp_spline, amp_floor = _amplitude(t_ref, sigma)
                hyperparameters, results = search_hyperparameters(
                    x, y, noise_base, np.maximum(amp_spline(x), amp_floor), kernel, abc,
                    np.random.default_rng(seed), progress)
            noise_scale = np.broadcast_to(np.asarray(hyperparameters.noise_scale, float), (M,))
            self = cls(kernel, t_ref.copy(), mu, sigma, hyperparameters, x, y, noise_scale * noise_base, results)
        if progress:
            print(f"  fitted {len(pairs)} demo(s), {t_ref.size} samples, {M} dims; length-scales "
                  f"{np.array2string(self.hyperparameters.length_scale, precision=3)}", file=sys.stderr, flush=True)
        return self

    # ---------------------------------------------------------- persistence
    def save(self, path) -> Path:
        """Write the fitted primitive to ``path`` (a versioned ``.npz``, see :mod:`drake_lfd.model_file`).

        :meth:`load` of the file predicts and adapts bit-identically; the ABC
        search's diagnostics (:attr:`abc_results`) are not stored.
        """
        return write_model(path, "GaussianMovementPrimitive", self._to_arrays())

    @classmethod
    def load(cls, path) -> GaussianMovementPrimitive:
        """Read a primitive written by :meth:`save`; :class:`~drake_lfd.model_file.ModelFileError` if it
        is missing, corrupt, of another format version or another kind."""
        return cls._from_arrays(read_model(path, "GaussianMovementPrimitive"), path)

    def _to_arrays(self) -> dict:
        if type(self) is not GaussianMovementPrimitive:
            raise DrakeLfdError(f"save: a {type(self).__name__} is a view of a fitted primitive; save the fitted one")
        x, y, noise = self.training_data
        hp = self.hyperparameters
        # The factors are stored, not recomputed on load: a factorization need not round the same way
        # under another BLAS thread count, and a loaded primitive must predict bit-identically.
        il = np.tril_indices(x.size)
        return {"kernel": np.array(self._kernel), "t_ref": self._t_ref, "mean": self._mu_ref, "sigma": self._sigma_ref,
                "length_scale": hp.length_scale, "signal_variance": hp.signal_variance, "noise_scale": hp.noise_scale,
                "x": x, "y": y, "noise": noise, "cholesky_lower": np.stack([L[il] for L in self._L]),
                "alpha": np.stack(self._alpha), "jitter": np.asarray(self.jitter, float)}

    @classmethod
    def _from_arrays(cls, arrays: dict, path) -> GaussianMovementPrimitive:
        t_ref = take(arrays, path, "t_ref", (None,))
        N = t_ref.size
        mean = take(arrays, path, "mean", (N, None))
        M = mean.shape[1]
        x = take(arrays, path, "x", (None,))
        n = x.size
        packed = take(arrays, path, "cholesky_lower", (M, n * (n + 1) // 2))
        factors = []
        for m in range(M):
            L = np.zeros((n, n))
            L[np.tril_indices(n)] = packed[m]
            factors.append(L)
        alpha = take(arrays, path, "alpha", (M, n))
        factors = (factors, list(alpha), [float(v) for v in take(arrays, path, "jitter", (M,))])
        try:
            return cls(str(take(arrays, path, "kernel", ())), t_ref, mean, take(arrays, path, "sigma", (N, M)),
                       Hyperparameters(*(take(arrays, path, k, (M,)) for k in
                                         ("length_scale", "signal_variance", "noise_scale"))),
                       x, take(arrays, path, "y", (n, M)), take(arrays, path, "noise", (n, M)), factors=factors)
        except ModelFileError:
            raise
        except (DrakeLfdError, ValueError) as e:
            raise ModelFileError(f"{path}: the stored primitive is inconsistent ({e})") from e

    def negative_log_marginal_likelihood(self) -> np.ndarray:
        """-log p(y | theta) (M,) of the training rows under the fitted model, per dimension.

        The model's own prior mean ``mu_in(t)``, kernel and noise: a measure of
        how well the fitted hyperparameters explain the demonstrations (lower
        is better), on all the rows the primitive is conditioned on.
        """
        out = np.empty(self.n_dims)
        for m, ob in enumerate(self._obs):
            resid = ob.y - self._prior_mean(m, ob.t, ob.order)
            out[m] = (0.5 * resid @ self._alpha[m] + np.sum(np.log(np.diag(self._L[m])))
                      + 0.5 * resid.size * np.log(2.0 * np.pi))
        return out

    def _factorize(self):
        self._L, self._alpha, self.jitter = [], [], []
        for m, ob in enumerate(self._obs):
            K = self._prior_cov(m, ob.t, ob.order, ob.t, ob.order)
            K[np.diag_indices_from(K)] += ob.noise
            L, eps = robust_cholesky(K, f"dimension {m} covariance", where=ob.noise > 0)
            resid = ob.y - self._prior_mean(m, ob.t, ob.order)
            self._L.append(L)
            self._alpha.append(scipy.linalg.cho_solve((L, True), resid, check_finite=False))
            self.jitter.append(eps)

    # ------------------------------------------------------------ internals
    @property
    def t_span(self) -> tuple[float, float]:
        return float(self._t_ref[0]), float(self._t_ref[-1])

    @property
    def n_dims(self) -> int:
        return self._mu_ref.shape[1]

    @property
    def n_training(self) -> int:
        """How many training rows (time samples) the primitive was fitted on."""
        return int(self._obs[0].t.size) if self._obs else 0

    @property
    def kernel(self) -> str:
        return self._kernel

    def _mean_is_kernel_sum(self) -> bool:
        """Whether the mean is the spline plus one kernel sum over shared value rows (the closed form
        :meth:`_post_mean_all` evaluates for all dimensions at once); False for the variants that
        override the mean."""
        if self._kernel_sum is None:
            self._kernel_sum = type(self) is GaussianMovementPrimitive and all(
                ob.t is self._obs[0].t and not ob.order.any() for ob in self._obs)
            self._alpha_all = np.array(self._alpha) if self._kernel_sum else None
        return self._kernel_sum

    def _amp(self, t):
        """a(t), a'(t), each (Q, M); constant outside the demonstrated span.

        Memoized for the few long, never-mutated time arrays the primitive and
        its adapters evaluate again and again (query grids, training times).
        """
        memo = self._amp_memo
        if isinstance(t, np.ndarray) and t.size > 16:
            hit = memo.get(id(t))
            if hit is not None and hit[0] is t:
                return hit[1]
            out = self._amp_eval(t)
            if len(memo) > 64:
                memo.clear()
            memo[id(t)] = (t, out)
            return out
        return self._amp_eval(np.asarray(t, float))

    def _amp_values(self, t):
        """a(t) (Q, M) alone: :meth:`_amp` without the derivative for short arrays (the run-time anchor)."""
        t = np.asarray(t, float)
        if t.size > 16:
            return self._amp(t)[0]
        return self._amp_value_eval(t)

    def _amp_value_eval(self, t):
        t0, t1 = self.t_span
        return np.maximum(self._amp_spline(np.clip(t, t0, t1)), self._amp_floor)

    def _amp_eval(self, t):
        t0, t1 = self.t_span
        tc = np.clip(t, t0, t1)
        a = np.maximum(self._amp_spline(tc), self._amp_floor)
        da = self._amp_spline(tc, 1) * ((t >= t0) & (t <= t1))[:, None]
        return a, da

    def _prior_mean(self, m, t, order):
        t = np.asarray(t, float)
        out = self._mean_spline(t)[:, m]
        if np.any(order):
            out = np.where(np.asarray(order) == 1, self._mean_spline(t, 1)[:, m], out)
        return out

    def _prior_cov(self, m, t, ot, s, os_):
        at, dat = self._amp(t)
        as_, das = self._amp(s)
        hp = self.hyperparameters
        return hp.signal_variance[m] * typed_cov(self._kernel, hp.length_scale[m], t, ot, s, os_,
                                                 at[:, m], dat[:, m], as_[:, m], das[:, m])

    def _prior_cov_all(self, t, ot, s, os_, amp_t=None, amp_s=None):
        """Prior covariances of every dimension at once, (M, len(t), len(s)).

        ``amp_t``, ``amp_s``: ``(a, a')`` (each (n, M); ``a'`` may be None with values only) of
        ``t`` and ``s`` when the caller has them already -- the run-time anchor evaluates its
        amplitude once for all its blocks rather than once per block.
        """
        hp = self.hyperparameters
        if not (np.any(ot) or np.any(os_)):
            # Values only: a(t) a(s) kb(t - s), no derivative of the amplitude needed.
            at = self._amp_values(t) if amp_t is None else amp_t[0]
            as_ = self._amp_values(s) if amp_s is None else amp_s[0]
            r = np.asarray(t, float)[:, None] - np.asarray(s, float)[None, :]
            return (hp.signal_variance[:, None, None] * (at.T[:, :, None] * as_.T[:, None, :])
                    * base_kernel(self._kernel, r, hp.length_scale[:, None, None]))
        at, dat = self._amp(t) if amp_t is None else amp_t
        as_, das = self._amp(s) if amp_s is None else amp_s
        return hp.signal_variance[:, None, None] * typed_cov(
            self._kernel, hp.length_scale[:, None, None], np.asarray(t, float), ot, np.asarray(s, float), os_,
            at.T, dat.T, as_.T, das.T)

    def _post_mean_all(self, t, order, amp_t=None):
        """Posterior means of every dimension at once, (len(t), M).

        The plain primitive's mean is the spline plus one kernel sum over its
        training rows, evaluated for all dimensions together; a variant that
        changes the mean is evaluated dimension by dimension.  ``amp_t``: as
        for :meth:`_prior_cov_all`.
        """
        t = np.asarray(t, float)
        order = np.asarray(order, int)
        if not self._mean_is_kernel_sum():
            return np.stack([self._post_mean(m, t, order) for m in range(self.n_dims)], axis=1)
        ob = self._obs[0]
        out = np.where(order[:, None] == 1, self._mean_spline(t, 1), self._mean_spline(t)) if order.any() \
            else self._mean_spline(t)
        K = self._prior_cov_all(t, order, ob.t, ob.order, amp_t=amp_t)               # (M, n, n_obs)
        return out + np.einsum("mij,mj->im", K, self._alpha_all)

    def _splines_at(self, ta: float):
        """``m(ta)``, ``m'(ta)``, ``a(ta)``, ``a'(ta)`` (each (M,)) of the plain primitive at one time in its span.

        The run-time anchor's four spline rows with one knot search and one
        slice of the two splines' coefficients side by side: scipy's PPoly
        evaluation of one point written out (the same products and sums in
        the same order, so bitwise its numbers) without four calls' overhead.
        Only for :meth:`_mean_is_kernel_sum` primitives (their splines are the
        fitted ones).
        """
        if self._spline_rows is None:
            knots = self._mean_spline.x
            if not np.array_equal(knots, self._amp_spline.x):
                raise DrakeLfdError("the mean and amplitude splines need the same knots")  # never, by construction
            self._spline_rows = (knots.tolist(), np.ascontiguousarray(
                np.concatenate([self._mean_spline.c, self._amp_spline.c], axis=2)))
        xs, c = self._spline_rows
        i = min(max(bisect.bisect_right(xs, ta) - 1, 0), len(xs) - 2)
        s = ta - xs[i]
        ci = c[:, i]
        z2 = s * s
        v = ci[3] + ci[2] * s + ci[1] * z2 + ci[0] * (z2 * s)
        d = ci[2] + ci[1] * s * 2.0 + ci[0] * z2 * 3.0
        M = self.n_dims
        return v[:M], d[:M], np.maximum(v[M:], self._amp_floor), d[M:]

    def _post_mean_at(self, ta: float, k: int, amp_a):
        """:meth:`_post_mean_all` at one time ``ta``: the mean, and its derivative if k = 2, rows (k, M).

        For the run-time anchor: the same elementwise products and the same
        kernel sum as :meth:`_post_mean_all` on ``[ta] * k`` (bitwise its
        numbers), from one kernel row. ``amp_a``: ``(a, a')`` at ``[ta] * k``.
        """
        t = np.full(k, float(ta))
        if not self._mean_is_kernel_sum():
            return self._post_mean_all(t, np.arange(k), amp_t=amp_a)
        ob = self._obs[0]
        hp = self.hyperparameters
        r = t[:1, None] - ob.t[None, :]                                              # (1, n_obs)
        ell, sv = hp.length_scale[:, None, None], hp.signal_variance[:, None, None]
        aA = amp_a[0][:1].T[:, :, None]                                              # (M, 1, 1)
        if k == 1:
            a_x = self._amp_values(ob.t).T[:, None, :]
            K = sv * (aA * a_x) * base_kernel(self._kernel, r, ell)                  # (M, 1, n_obs)
            return self._mean_spline(t) + np.einsum("mij,mj->im", K, self._alpha_all)
        a_x = self._amp(ob.t)[0].T[:, None, :]
        k0, k1, _ = kernel_and_derivatives(self._kernel, r, ell, second=False)
        P = aA * a_x
        # typed_cov's value and derivative rows against the value columns: c00 and c10.
        K = sv * np.concatenate([P * k0, amp_a[1][:1].T[:, :, None] * a_x * k0 + P * k1], axis=1)
        mean = np.concatenate([self._mean_spline(t[:1]), self._mean_spline(t[:1], 1)], axis=0)
        return mean + np.einsum("mij,mj->im", K, self._alpha_all)

    def _whitened(self, m, t, order):
        """L^-1 k(X, t) for dimension m (n, Q)."""
        ob = self._obs[m]
        return scipy.linalg.solve_triangular(self._L[m], self._prior_cov(m, ob.t, ob.order, t, order),
                                             lower=True, check_finite=False)

    def _post_mean(self, m, t, order):
        ob = self._obs[m]
        return self._prior_mean(m, t, order) + self._prior_cov(m, t, order, ob.t, ob.order) @ self._alpha[m]

    def _post_cov(self, m, t, ot, s, os_, Wt=None, Ws=None):
        Wt = self._whitened(m, t, ot) if Wt is None else Wt
        Ws = self._whitened(m, s, os_) if Ws is None else Ws
        return self._prior_cov(m, t, ot, s, os_) - Wt.T @ Ws

    def _post_var(self, m, t, order, Wt=None):
        """Diagonal of the posterior covariance (Q,) for dimension m."""
        Wt = self._whitened(m, t, order) if Wt is None else Wt
        return np.maximum(self._prior_var(m, t, order) - np.sum(Wt**2, axis=0), 0.0)

    def _prior_var(self, m, t, order):
        """Diagonal of the prior covariance (Q,) for dimension m."""
        a, da = self._amp(t)
        a, da = a[:, m], da[:, m]
        hp = self.hyperparameters
        zero = np.zeros(1)
        k0 = base_kernel(self._kernel, zero, hp.length_scale[m], 0)[0]
        k2 = base_kernel(self._kernel, zero, hp.length_scale[m], 2)[0]
        # typed_cov at r = 0, where kb'(0) = 0: var f = a^2 kb(0), var f' = a'^2 kb(0) - a^2 kb''(0).
        return hp.signal_variance[m] * np.where(np.asarray(order) == 1, da**2 * k0 - a**2 * k2, a**2 * k0)

    def _check_query(self, t_query, name="t_query"):
        t_query = np.asarray(t_query, dtype=float)
        if t_query.ndim != 1 or t_query.size == 0:
            raise DrakeLfdError(f"{name}: expected a non-empty 1-D array of times, got shape {t_query.shape}")
        if not np.all(np.isfinite(t_query)):
            raise DrakeLfdError(f"{name}: contains NaN or inf")
        return t_query

    # --------------------------------------------------------------- public
    def predict(self, t_query, include_noise: bool = True):
        """Mean and variance of the primitive at t_query.

        Parameters
        ----------
        t_query : ndarray (Q,)
        include_noise : bool
            Add R(t), so the band is that of a new demonstration (the
            demonstrations' variability); False for the latent trajectory.

        Returns
        -------
        mean : ndarray (Q, M)
        var : ndarray (Q, M)
        """
        t_query = self._check_query(t_query)
        z = np.zeros(t_query.size, int)
        mean = np.stack([self._post_mean(m, t_query, z) for m in range(self.n_dims)], axis=1)
        var = np.stack([self._post_var(m, t_query, z) for m in range(self.n_dims)], axis=1)
        if include_noise:
            t0, t1 = self.t_span
            sig = self._sigma_spline(np.clip(t_query, t0, t1))
            var = var + self.hyperparameters.noise_scale * sig**2
        return mean, var

    def predict_derivative(self, t_query):
        """Time derivative of the mean (Q, M)."""
        t_query = self._check_query(t_query)
        o = np.ones(t_query.size, int)
        return np.stack([self._post_mean(m, t_query, o) for m in range(self.n_dims)], axis=1)

    def sample(self, t_query, n_samples: int = 1, seed: int = 0):
        """Draw trajectories from the (latent) primitive, shape (n_samples, Q, M)."""
        t_query = self._check_query(t_query)
        rng = np.random.default_rng(seed)
        z = np.zeros(t_query.size, int)
        out = np.empty((n_samples, t_query.size, self.n_dims))
        for m in range(self.n_dims):
            C = self._post_cov(m, t_query, z, t_query, z)
            L, _ = robust_cholesky(0.5 * (C + C.T), "sample covariance")
            out[:, :, m] = self._post_mean(m, t_query, z) + rng.standard_normal((n_samples, t_query.size)) @ L.T
        return out

    def with_base_kernel(self) -> GaussianMovementPrimitive:
        """This primitive's mean with its stationary base kernel for adaptation (a(t) = 1).

        See :class:`BaseKernelView`: for run-time corrections that must decay
        smoothly from their via-point and never be amplified by the demos'
        local spread.
        """
        return BaseKernelView(self)

    def adapter(self, t_query, via_times, velocity_times=(), via_mask=None, velocity_mask=None, *,
                prior: str = "additive", frame_phase: str = "progress", merge: bool = False):
        """Precompute the pathwise update for via-points at fixed times (eq. 7-8).

        See :class:`PathwiseAdapter` (``prior="frames"``: the frame-aware prior, step 5b).  Every via-point
        is met to ``VIA_TOLERANCE`` (1e-9) relative; via-points the kernel cannot separate (different times
        closer than ``MERGE_LENGTHSCALES`` = 0.01 of the smallest length-scale, or too close to be met
        each) raise :class:`~drake_lfd.pathwise.UnmetViaPoints` unless ``merge=True`` merges them.
        """
        return PathwiseAdapter(self, t_query, via_times, velocity_times, via_mask, velocity_mask,
                               prior=prior, frame_phase=frame_phase, merge=merge)

    def condition(self, via_times, via_values, velocity_times=(), velocity_values=None):
        """A new primitive with the via-points added as zero-noise rows (eq. 5-6).

        The closed form the pathwise adapter avoids: the joint posterior given
        the demonstrations *and* the exact via rows.  It is computed as the
        demonstrations' posterior conditioned on the via rows (the Schur
        complement of the joint covariance, mathematically the same as one
        joint solve, but without mixing zero-noise rows into the nearly
        singular demo block).  NaN entries leave a dimension unconstrained.
        """
        vt, vv, wt, wv = check_via(self, via_times, via_values, velocity_times, velocity_values)
        return _ConditionedPrimitive(self, vt, vv, wt, wv)


class _ConditionedPrimitive(GaussianMovementPrimitive):
    """A primitive's posterior further conditioned on exact via rows (eq. 5-6)."""

    def __init__(self, base, vt, vv, wt, wv):
        super().__init__(**base._init_args())
        self._base = base
        self._via = []
        for m in range(base.n_dims):
            pm, vm = np.isfinite(vv[:, m]), np.isfinite(wv[:, m])
            t = np.concatenate([vt[pm], wt[vm]])
            o = np.concatenate([np.zeros(pm.sum(), int), np.ones(vm.sum(), int)])
            y = np.concatenate([vv[pm, m], wv[vm, m]])
            if t.size == 0:
                self._via.append(None)
                continue
            C = base._post_cov(m, t, o, t, o)
            L, _ = robust_cholesky(0.5 * (C + C.T), f"via-point posterior covariance of dimension {m}")
            beta = scipy.linalg.cho_solve((L, True), y - base._post_mean(m, t, o), check_finite=False)
            self._via.append((t, o, L, beta))

    def _post_mean(self, m, t, order):
        out = self._base._post_mean(m, t, order)
        if self._via[m] is not None:
            vt, vo, _, beta = self._via[m]
            out = out + self._base._post_cov(m, t, order, vt, vo) @ beta
        return out

    def _post_var(self, m, t, order, Wt=None):
        out = self._base._post_var(m, t, order)
        if self._via[m] is not None:
            vt, vo, L, _ = self._via[m]
            A = scipy.linalg.solve_triangular(L, self._base._post_cov(m, vt, vo, t, order), lower=True)
            out = np.maximum(out - np.sum(A**2, axis=0), 0.0)
        return out

    def _post_cov(self, m, t, ot, s, os_, Wt=None, Ws=None):
        out = self._base._post_cov(m, t, ot, s, os_)
        if self._via[m] is not None:
            vt, vo, L, _ = self._via[m]
            At = scipy.linalg.solve_triangular(L, self._base._post_cov(m, vt, vo, t, ot), lower=True)
            As = scipy.linalg.solve_triangular(L, self._base._post_cov(m, vt, vo, s, os_), lower=True)
            out = out - At.T @ As
        return out



@dataclass
class _Observations:
    t: np.ndarray
    order: np.ndarray
    y: np.ndarray
    noise: np.ndarray



class BaseKernelView(GaussianMovementPrimitive):
    """A fitted primitive's mean with its *base* kernel (amplitude 1) for adaptation.

    The learned heteroscedastic kernel ``K = (a a^T) o K_base`` (eq. 3) makes
    the gain of a correction at a via-point T on the query t proportional to
    ``a(t) / a(T)``: where the demonstration stood still (small spread) and
    then moved (large spread), a small correction there is amplified in
    between.  This view keeps the learned length-scale and signal variance --
    the time scale on which the motion may bend -- and drops only the
    amplitude modulation; its mean is the base primitive's.

    Parameters
    ----------
    base : GaussianMovementPrimitive
    """

    def __init__(self, base: GaussianMovementPrimitive):
        super().__init__(**base._init_args())
        self.base = base

    def _amp_eval(self, t):
        t = np.asarray(t, float).reshape(-1)
        return np.ones((t.size, self.n_dims)), np.zeros((t.size, self.n_dims))

    def _amp_value_eval(self, t):
        return np.ones((np.asarray(t).size, self.n_dims))

    def _post_mean(self, m, t, order):
        return self.base._post_mean(m, t, order)

    def _post_mean_all(self, t, order, amp_t=None):
        return self.base._post_mean_all(t, order)  # the base's own amplitude, not this view's

    def _post_var(self, m, t, order, Wt=None):
        return self.base._post_var(m, t, order)

    def _post_cov(self, m, t, ot, s, os_, Wt=None, Ws=None):
        return self.base._post_cov(m, t, ot, s, os_)


class ZeroMeanStationaryGP(GaussianMovementPrimitive):
    """A zero-mean GP with a stationary base kernel on a time span, no demonstrations.

    For adapting increments relative to a moving reference (the follower's
    receding carry window): the prior is "no change", the kernel's
    length-scale and signal variance those of a fitted primitive.

    Parameters
    ----------
    kernel : {"matern52", "se"}
    hyperparameters : Hyperparameters
        Of shape (n_dims,) each.
    t_span : (float, float)
    n_dims : int
    """

    def __init__(self, kernel: str, hyperparameters: Hyperparameters, t_span, n_dims: int):
        if kernel not in KERNEL_NAMES:
            raise DrakeLfdError(f"kernel: {kernel!r} is not one of {KERNEL_NAMES}")
        t0, t1 = (float(v) for v in t_span)
        if not t1 > t0:
            raise DrakeLfdError(f"t_span: expected (t0, t1) with t1 > t0, got {t_span}")
        self._kernel = kernel
        self.hyperparameters = hyperparameters
        self._t_ref = np.array([t0, t1])
        self._mu_ref = np.zeros((2, int(n_dims)))
        self.abc_results = []
        self._obs = []
        self._amp_memo = {}
        self._kernel_sum = False

    def _amp_eval(self, t):
        t = np.asarray(t, float).reshape(-1)
        return np.ones((t.size, self.n_dims)), np.zeros((t.size, self.n_dims))

    def _amp_value_eval(self, t):
        return np.ones((np.asarray(t).size, self.n_dims))

    def _post_mean(self, m, t, order):
        return np.zeros(np.asarray(t).size)

    def _post_mean_all(self, t, order, amp_t=None):
        return np.zeros((np.asarray(t).size, self.n_dims))

    def _post_var(self, m, t, order, Wt=None):
        return self._prior_var(m, t, order)

    def _post_cov(self, m, t, ot, s, os_, Wt=None, Ws=None):
        return self._prior_cov(m, t, ot, s, os_)
