"""The ``frame-blend`` reference: what carrying the demonstration with the frames does, with no learning.

The demonstration ``q(t)`` is mapped by the rigid transform ``T(t)`` of
:mod:`drake_lfd.frame_prior` that is the start frame's motion
``T_s = S' S^-1`` at ``t_0``, the goal frame's ``T_g = G' G^-1`` at ``t_N``, and
blends between them with the quintic smooth step *in time*,
``w(s) = 10 s^3 - 15 s^4 + 6 s^5``, ``s = (t - t_0) / (t_N - t_0)``:
``xi(t) = T(t) q(t)``. It meets both origins exactly and leaves and enters along
the turned demonstration; its shape error is what the frames' motion alone
costs. It is a reference row of the tables, not one of the compared methods
(:data:`~drake_lfd.compare.methods.METHOD_NAMES`).
"""

from __future__ import annotations

import numpy as np

from drake_lfd.compare.base import Method
from drake_lfd.frame_prior import FrameBlend


class FrameBlendReference(Method):
    """The demonstration carried rigidly by the task frames (module docstring); no parameters."""

    name = "frame-blend"

    def __init__(self, seed: int = 0):
        self.seed = int(seed)  # unused: the reference is deterministic; kept for a uniform constructor

    def hyperparameters(self) -> dict:
        return {"blend": "quintic in time between the start and goal frames' rigid motions"}

    def _fit(self, t, demo):
        self.blend_ = FrameBlend([t[0], t[-1]], demo[[0, -1]], t)

    def adapt(self, start, goal):
        self._check_adapt_args(start, goal)
        s, g = self.frames_
        return self.blend_.evaluate(np.stack([s.transform_to(start), g.transform_to(goal)])).apply(self.demo_)

    def adapt_with_cov(self, start, goal):
        # No model, no uncertainty: a zero covariance, drawn as no band.
        return self.adapt(start, goal), np.zeros((len(self.t_), 2, 2))
