"""Task-parameterized Gaussian process regression (TP-GPR).

In each task frame the demonstration's local coordinates ``A_j^T (x - b_j)`` are
regressed on time by one GP per coordinate (squared-exponential kernel plus
white noise, hyperparameters by maximum marginal likelihood). For new frames each
frame's predictive Gaussian is mapped to the world, ``N(A'_j mu_j + b'_j,
A'_j diag(var_j) A'_j^T)``, and the frames are fused by the product of Gaussians,
as in the task-parameterized GPR of Calinon (2016). The local predictions do not
depend on the new frames, so they are computed once in ``fit``; ``adapt`` only
transforms and fuses.

With a single demonstration each frame's GP is equally certain everywhere along
the demonstration (its predictive variance is about the fitted noise level), so
the product gives both frames comparable weights at every time step; that is a
property of the method with one demo, not of this implementation.

References
----------
.. [1] Calinon, S. (2016). A tutorial on task-parameterized movement learning and
   retrieval. Intelligent Service Robotics, 9(1), 1-29.
.. [2] Rasmussen, C. E., Williams, C. K. I. (2006). Gaussian Processes for Machine
   Learning, MIT Press, ch. 2 and 5.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from drake_lfd.compare.base import Method
from drake_lfd.compare.frames import fuse_local_gaussians


class TPGPR(Method):
    """TP-GPR with one squared-exponential GP per frame and coordinate.

    Parameters
    ----------
    noise_floor : float
        Lower bound of the GP noise standard deviation (demo units), so the
        noise never collapses to zero on a noise-free demo (default 1e-3).
    n_restarts : int
        Marginal-likelihood optimizations started from a grid of length-scales
        (default 3: 0.05, 0.1, 0.2 of the normalized duration).
    """

    name = "tp-gpr"

    def __init__(self, noise_floor: float = 1e-3, n_restarts: int = 3, seed: int = 0):
        self.noise_floor = float(noise_floor)
        self.n_restarts = int(n_restarts)
        self.seed = int(seed)

    def hyperparameters(self) -> dict:
        return {"kernel": "SE + white", "noise_floor": self.noise_floor,
                "n_restarts": self.n_restarts, "hyperparameters_": self.gp_params_}

    def _fit(self, t, demo):
        self.local_mean_ = np.empty((2, len(t), 2))
        self.local_var_ = np.empty((2, len(t), 2))
        self.gp_params_ = {}
        for j, frame in enumerate(self.frames_):
            local = frame.to_local(demo)
            for d in range(2):
                gp = _fit_gp(t, local[:, d], self.noise_floor, self.n_restarts)
                self.local_mean_[j, :, d], self.local_var_[j, :, d] = _gp_predict(gp, t)
                self.gp_params_[f"frame{j}_dim{d}"] = {
                    k: round(float(v), 6) for k, v in gp.items() if k in ("length", "signal", "noise")}

    def adapt_with_cov(self, start, goal):
        self._check_adapt_args(start, goal)
        return fuse_local_gaussians((start, goal), self.local_mean_, self.local_var_)


def _se(t1, t2, length, signal):
    return signal**2 * np.exp(-0.5 * (t1[:, None] - t2[None, :]) ** 2 / length**2)


def _nll(log_params, t, y, noise_floor):
    length, signal, noise = np.exp(log_params)
    noise = np.hypot(noise, noise_floor)
    k = _se(t, t, length, signal) + noise**2 * np.eye(len(t))
    try:
        c, low = cho_factor(k, lower=True)
    except np.linalg.LinAlgError:
        return 1e10
    alpha = cho_solve((c, low), y)
    return float(0.5 * y @ alpha + np.log(np.diag(c)).sum() + 0.5 * len(t) * np.log(2 * np.pi))


def _fit_gp(t, y, noise_floor, n_restarts):
    """Maximum-marginal-likelihood SE GP on (t, y) with a constant prior mean."""
    offset = float(y.mean())
    yc = y - offset
    scale = float(max(yc.std(), 1e-6))
    duration = float(t[-1] - t[0])
    best = None
    for length0 in (0.05, 0.1, 0.2, 0.4)[: max(1, n_restarts)]:
        x0 = np.log([length0 * duration, scale, 0.01 * scale])
        res = minimize(_nll, x0, args=(t, yc, noise_floor), method="L-BFGS-B",
                       bounds=[(np.log(1e-3 * duration), np.log(10 * duration)),
                               (np.log(1e-4), np.log(100 * scale + 1e-3)),
                               (np.log(1e-6), np.log(scale + 1e-3))])
        if best is None or res.fun < best.fun:
            best = res
    length, signal, noise = np.exp(best.x)
    noise = float(np.hypot(noise, noise_floor))
    k = _se(t, t, length, signal) + noise**2 * np.eye(len(t))
    chol = cho_factor(k, lower=True)
    return {"t": t, "offset": offset, "length": length, "signal": signal, "noise": noise,
            "chol": chol, "alpha": cho_solve(chol, yc)}


def _gp_predict(gp, tq):
    """Predictive mean and variance (latent variance plus noise) at ``tq``."""
    ks = _se(tq, gp["t"], gp["length"], gp["signal"])
    mean = gp["offset"] + ks @ gp["alpha"]
    v = cho_solve(gp["chol"], ks.T)
    var = gp["signal"] ** 2 - np.sum(ks * v.T, axis=1) + gp["noise"] ** 2
    return mean, np.maximum(var, gp["noise"] ** 2 * 1e-6)
