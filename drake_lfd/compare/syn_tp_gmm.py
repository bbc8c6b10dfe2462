"""TP-GMM trained on a demonstration augmented with synthetic ones (Syn. TP-GMM).

Re-implemented from the method's description (Prados et al. 2024): a TP-GMM
learned from few demonstrations is improved by adding synthetic demonstrations
for randomly drawn task frames, each one kept only if the model's reproduction
cost does not increase. The details chosen here:

* **Random task frames**: both of the demonstration's frames moved as the
  benchmark's environments are (translation in a random direction, heading
  turn of random sign), with distances uniform in ``[0, max_distance]`` demo
  extents and turns uniform in ``[0, max_rotation]``. The ranges are fixed
  hyperparameters, not the test cases' ranges.
* **Synthetic demonstration** for frames ``(S', G')``: the demonstration seen
  from its start frame and replayed in ``S'`` is blended into the
  demonstration seen from its goal frame and replayed in ``G'`` with the
  smooth-step weight ``w(s) = 3 s^2 - 2 s^3`` of the phase ``s``,
  ``x(s) = (1 - w) S' S^-1 q(s) + w G' G^-1 q(s)``. It keeps the human shape
  of the demonstration and, as ``w' = 0`` at both ends, starts and ends at the
  new origins along the new headings.
* **Reproduction cost** of a model: the mean DTW distance
  (:func:`~drake_lfd.compare.metrics.dtw_distance`) between the TP-GMM
  reproduction and the target over a fixed evaluation set: the real
  demonstration in its own frames plus ``n_eval`` synthetic demonstrations for
  random frames drawn once, before any candidate. A candidate is kept if the
  model refitted with it has a cost no larger than the current model's. (Costing
  the training set itself would reject every candidate: a one-demonstration
  model reproduces its only demonstration best.)

Where the synthetic demonstrations are made (``synthesize_at``):

* ``"fit"`` (this class, ``syn-tp-gmm``): the random frames are drawn around the
  demonstration's own frames once, in ``fit``; ``adapt`` is then a plain TP-GMM
  reproduction, as fast as TP-GMM's;
* ``"adapt"`` (:class:`SynTPGMMAtAdaptation`, ``syn-tp-gmm-adapt``): for each new
  pair of frames the random frames are drawn around *those* frames (the
  synthetic demonstrations are made for the task at hand), the augmentation
  runs, and the model is reproduced there; ``adapt`` then pays for the whole
  augmentation (proposals, EM refits, DTW costs). The model fitted in ``fit``
  is left as it was.

References
----------
.. [1] Prados, A., Garrido, S., Barber, R. (2024). Learning and generalization of
   task-parameterized skills through few human demonstrations. Engineering
   Applications of Artificial Intelligence, 133, 108310.
.. [2] Calinon, S. (2016). A tutorial on task-parameterized movement learning and
   retrieval. Intelligent Service Robotics, 9(1), 1-29.
"""

from __future__ import annotations

import numpy as np

from drake_lfd.compare.frames import Frame2D
from drake_lfd.compare.metrics import dtw_distance
from drake_lfd.compare.tp_gmm import TPGMM, gmr_on_time
from drake_lfd.errors import DrakeLfdError


class SynTPGMM(TPGMM):
    """TP-GMM with cost-filtered synthetic demonstrations.

    Parameters
    ----------
    n_candidates : int
        Synthetic demonstrations proposed (default 12).
    n_eval : int
        Synthetic demonstrations in the fixed evaluation set (default 6).
    max_distance : float
        Largest translation of a random frame, in demo extents (default 0.8).
    max_rotation : float
        Largest heading turn of a random frame, radians (default pi / 2).
    seed : int
        Seed of the random frames.
    n_components, reg, time_reg, n_iter, tol
        As for :class:`~drake_lfd.compare.tp_gmm.TPGMM`. ``reg = 1e-2`` was
        checked separately for this method on the validation environments
        (seed 999) among {1e-5, 1e-4, 1e-3, 1e-2, 3e-2}: mean D 0.06 against
        0.13-0.32 for the others.
    """

    name = "syn-tp-gmm"

    def __init__(self, n_candidates: int = 12, n_eval: int = 6, max_distance: float = 0.8,
                 max_rotation: float = np.pi / 2, n_components: int = 20, reg: float = 1e-2,
                 n_iter: int = 200, tol: float = 1e-6, time_reg: float = 1e-6, seed: int = 0,
                 synthesize_at: str = "fit"):
        super().__init__(n_components=n_components, reg=reg, n_iter=n_iter, tol=tol,
                         time_reg=time_reg, seed=seed)
        if synthesize_at not in ("fit", "adapt"):
            raise DrakeLfdError(f"synthesize_at must be 'fit' or 'adapt', got {synthesize_at!r}")
        self.synthesize_at = synthesize_at
        self.n_candidates = int(n_candidates)
        self.n_eval = int(n_eval)
        self.max_distance = float(max_distance)
        self.max_rotation = float(max_rotation)

    def hyperparameters(self) -> dict:
        out = super().hyperparameters()
        out.update(n_candidates=self.n_candidates, n_eval=self.n_eval, max_distance=self.max_distance,
                   max_rotation=self.max_rotation, cost="mean DTW distance",
                   synthesize_at=self.synthesize_at,
                   accepted_=getattr(self, "n_accepted_", None))
        return out

    def _fit(self, t, demo):
        if self.synthesize_at == "adapt":
            super()._fit(t, demo)  # the plain model; augmentation waits for the new frames
            return
        self._augment(t, demo, self.frames_)

    def adapt_with_cov(self, start, goal):
        if self.synthesize_at == "fit":
            return super().adapt_with_cov(start, goal)
        self._check_adapt_args(start, goal)
        saved = {k: getattr(self, k, None) for k in ("priors_", "means_", "covs_", "loglik_", "costs_",
                                                     "n_accepted_", "training_set_")}
        try:
            self._augment(self.t_, self.demo_, (start, goal))
            return super().adapt_with_cov(start, goal)
        finally:
            for k, v in saved.items():
                setattr(self, k, v)

    def _augment(self, t, demo, centre):
        """Cost-filtered augmentation with random frames drawn around ``centre`` (two frames)."""
        rng = np.random.default_rng(self.seed)
        start, goal = self.frames_
        train = [(t, demo, (start, goal))]
        evaluation = train + [self._candidate(t, demo, rng, centre) for _ in range(self.n_eval)]
        self._fit_demos(train)
        cost = self._cost(evaluation)
        self.costs_ = [cost]
        self.n_accepted_ = 0
        for _ in range(self.n_candidates):
            candidate = self._candidate(t, demo, rng, centre)
            previous = (self.priors_, self.means_, self.covs_, self.loglik_)
            try:
                self._fit_demos(train + [candidate])
                new_cost = self._cost(evaluation)
            except (np.linalg.LinAlgError, FloatingPointError):
                new_cost = np.inf
            if new_cost <= cost:
                train.append(candidate)
                cost = new_cost
                self.n_accepted_ += 1
            else:
                self.priors_, self.means_, self.covs_, self.loglik_ = previous
            self.costs_.append(cost)
        self.training_set_ = train

    def _candidate(self, t, demo, rng, centre):
        """A synthetic ``(t, demo, frames)`` for random frames around ``centre``."""
        new_frames = (self._random_frame(centre[0], rng), self._random_frame(centre[1], rng))
        return t, synthetic_demo(t, demo, self.frames_, new_frames), new_frames

    def _random_frame(self, frame: Frame2D, rng: np.random.Generator) -> Frame2D:
        direction = rng.uniform(-np.pi, np.pi)
        distance = rng.uniform(0.0, self.max_distance)
        turn = rng.uniform(-self.max_rotation, self.max_rotation)
        return frame.moved(distance * np.cos(direction), distance * np.sin(direction), turn)

    def _cost(self, evaluation) -> float:
        # The current mixture's reproduction (not self.adapt, which in "adapt" mode would augment again).
        return float(np.mean([dtw_distance(gmr_on_time(self.mixture_for(*frames), self.t_)[0], d)
                              for _, d, frames in evaluation]))


class SynTPGMMAtAdaptation(SynTPGMM):
    """:class:`SynTPGMM` with its synthetic demonstrations made at adaptation, for the new frames.

    Same parameters as :class:`SynTPGMM` (without ``synthesize_at``).
    """

    name = "syn-tp-gmm-adapt"

    def __init__(self, **kwargs):
        kwargs.pop("synthesize_at", None)
        super().__init__(synthesize_at="adapt", **kwargs)


def synthetic_demo(t: np.ndarray, demo: np.ndarray, frames, new_frames) -> np.ndarray:
    """Blend of the demo replayed in the new start and goal frames, shape (N, 2).

    Parameters
    ----------
    t : ndarray, shape (N,)
    demo : ndarray, shape (N, 2)
    frames : (Frame2D, Frame2D)
        The demonstration's own start and goal frames.
    new_frames : (Frame2D, Frame2D)
        The frames to replay it in.
    """
    s = (t - t[0]) / (t[-1] - t[0])
    w = (3.0 * s**2 - 2.0 * s**3)[:, None]
    from_start = new_frames[0].to_world(frames[0].to_local(demo))
    from_goal = new_frames[1].to_world(frames[1].to_local(demo))
    return (1.0 - w) * from_start + w * from_goal
