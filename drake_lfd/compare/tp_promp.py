"""Task-parameterized probabilistic movement primitives (TP-ProMP).

One ProMP (``movement_primitives.promp.ProMP``, normalized Gaussian basis
functions on phase ``t / t_N``) is learned in each task frame's local coordinates.
The weight mean is the ridge-regression fit of the demonstration
(``ProMP.weights``). One demonstration gives no weight covariance, so a prior
must be chosen; it decides how the frames are weighted, and therefore the
result:

* ``"isotropic"``: ``Sigma_w = sigma_w^2 I``, the usual conjugate
  prior of Bayesian linear regression. The trajectory variance is then the same
  in both frames and, being rotation invariant, stays equal after the frames
  move: the product of the frames' Gaussians is their average.
* ``"frame-distance"`` (default): a basis function's weight variance grows with the
  phase distance of its centre from the frame's own end (phase 0 for the start
  frame, 1 for the goal frame), ``sigma_w^2 (|c_i - s_j|^2 + eps)``: each frame
  is trusted near the end of the motion it is attached to. This injects the
  knowledge that frames matter at their ends, which a ProMP would otherwise have
  to learn from several demonstrations.

The default was chosen on validation environments (seed 999, 5 per case and
shape, not the benchmark's seeds): mean D 0.003 and cos_g 0.988 with
frame-distance against D 0.597 and cos_g 0.855 with isotropic (30 basis
functions), i.e. the baseline is given its better variant.

For new frames each frame's per-step Gaussian is mapped to the world and the
frames are fused by the product of Gaussians, as for TP-GMM.

References
----------
.. [1] Paraschos, A., Daniel, C., Peters, J., Neumann, G. (2013). Probabilistic
   movement primitives. Advances in Neural Information Processing Systems 26.
.. [2] Calinon, S. (2016). A tutorial on task-parameterized movement learning and
   retrieval. Intelligent Service Robotics, 9(1), 1-29 (product of frames).
"""

from __future__ import annotations

import numpy as np
from movement_primitives.promp import ProMP

from drake_lfd.compare.base import Method
from drake_lfd.compare.frames import fuse_local_gaussians
from drake_lfd.errors import DrakeLfdError

WEIGHT_PRIORS = ("isotropic", "frame-distance")


class TPProMP(Method):
    """ProMP per task frame, fused by the product of Gaussians.

    Parameters
    ----------
    n_weights_per_dim : int
        Basis functions per coordinate (default 30: of {10, 20, 30} the one
        that reproduces the demonstrations best; their corners need it).
    ridge : float
        Ridge coefficient of the weight fit (``ProMP.weights``'s ``lmbda``).
    weight_prior : {"frame-distance", "isotropic"}
        Single-demonstration weight covariance (see the module docstring;
        default "frame-distance").
    weight_std : float
        ``sigma_w`` in demo units (default 0.05, 5 % of the demo's extent).
    eps : float
        Floor of the frame-distance prior's relative variance.
    """

    name = "tp-promp"

    def __init__(self, n_weights_per_dim: int = 30, ridge: float = 1e-8,
                 weight_prior: str = "frame-distance", weight_std: float = 0.05,
                 eps: float = 1e-3, seed: int = 0):
        if weight_prior not in WEIGHT_PRIORS:
            raise DrakeLfdError(f"weight_prior must be one of {WEIGHT_PRIORS}, got {weight_prior!r}")
        self.n_weights_per_dim = int(n_weights_per_dim)
        self.ridge = float(ridge)
        self.weight_prior = weight_prior
        self.weight_std = float(weight_std)
        self.eps = float(eps)
        self.seed = int(seed)

    def hyperparameters(self) -> dict:
        return {"n_weights_per_dim": self.n_weights_per_dim, "ridge": self.ridge,
                "weight_prior": self.weight_prior, "weight_std": self.weight_std, "eps": self.eps}

    def _weight_cov(self, promp: ProMP, frame_phase: float) -> np.ndarray:
        if self.weight_prior == "isotropic":
            per_basis = np.ones(self.n_weights_per_dim)
        else:
            per_basis = (promp.centers - frame_phase) ** 2 + self.eps
        return self.weight_std**2 * np.diag(np.tile(per_basis, 2))

    def _fit(self, t, demo):
        phase = (t - t[0]) / (t[-1] - t[0])
        self.local_mean_ = np.empty((2, len(t), 2))
        self.local_var_ = np.empty((2, len(t), 2))
        for j, frame in enumerate(self.frames_):
            promp = ProMP(n_dims=2, n_weights_per_dim=self.n_weights_per_dim)
            # ProMP normalizes the phase array in place: hand it copies.
            w = promp.weights(phase.copy(), frame.to_local(demo), lmbda=self.ridge)
            promp.from_weight_distribution(w, self._weight_cov(promp, float(j)))
            self.local_mean_[j] = promp.mean_trajectory(phase.copy())
            # The prior is block-diagonal over coordinates, so each step's local
            # covariance is diagonal.
            self.local_var_[j] = promp.var_trajectory(phase.copy())

    def adapt_with_cov(self, start, goal):
        self._check_adapt_args(start, goal)
        return fuse_local_gaussians((start, goal), self.local_mean_, self.local_var_)
