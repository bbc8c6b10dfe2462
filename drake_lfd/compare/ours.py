"""The drake-lfd method in the 2-D comparison: GP primitive + pathwise adaptation.

The primitive is :class:`drake_lfd.gp.GaussianMovementPrimitive` fitted to the
one demonstration. Adapting to new frames imposes four exact constraints by
pathwise conditioning (paper eq. 5-8), at the end points only: the positions at
``t_0`` and ``t_N`` are the new start and goal origins, and the time derivatives
there are the fitted mean's own, turned by the frame's turn (so the motion keeps
the demonstration's pace and leaves and enters along the turned demonstration).
No window of samples is constrained: the heading comes from the frames alone.

``prior`` selects what the update starts from (:class:`drake_lfd.gp.PathwiseAdapter`):

* ``"frames"`` (default, method step 5b): the fitted mean is first carried by
  the rigid transform blended from the start frame's motion ``S' S^-1`` into the
  goal frame's ``G' G^-1`` (:mod:`drake_lfd.frame_prior`; by default the blend
  follows the mean's own progress along its path, through a window that closes
  at the end points), and the pathwise update corrects the small residual in the
  moving frame: the skill keeps its shape between the end points;
* ``"additive"``: eq. 7-8 on the unmoved mean; the whole displacement of the
  frames is spread by the kernel, which bends the shape in the far cases.

The constraints' times never change, so the adapter (its factorizations) is
built once in ``fit`` and ``adapt`` is the frame maps plus a matrix-vector
product. The covariance of :meth:`Ours.adapt_with_cov` is the primitive's
predictive uncertainty given the four constraints
(:attr:`PathwiseAdapter.predictive_variance`), turned with the frames.
"""

from __future__ import annotations

import math

import numpy as np

from drake_lfd.compare.base import Method
from drake_lfd.errors import DrakeLfdError
from drake_lfd.frame_prior import check_frame_phase
from drake_lfd.pathwise import PRIOR_MODES
from drake_lfd.primitive import GaussianMovementPrimitive


class Ours(Method):
    """GP movement primitive adapted by pathwise conditioning.

    Parameters
    ----------
    seed : int
        Seed of the primitive's hyperparameter search (ABC).
    prior : {"frames", "additive"}
        The frame-aware prior (default) or eq. 7-8 on the unmoved mean (module docstring).
    frame_phase : {"progress", "path", "time"}
        Phase of the frames' blend with ``prior="frames"``
        (:mod:`drake_lfd.frame_prior`): the mean's progress along its path through
        a window closing at the end points (default: the bend spread evenly along
        the path, and a demonstration that starts or ends nearly at rest not
        deformed there), the quintic of its arc length, or the quintic of time
        (as the ``frame-blend`` reference).
    """

    name = "ours"

    def __init__(self, seed: int = 0, prior: str = "frames", frame_phase: str = "progress"):
        if prior not in PRIOR_MODES:
            raise DrakeLfdError(f"prior must be one of {PRIOR_MODES}, got {prior!r}")
        check_frame_phase(frame_phase)
        self.seed = int(seed)
        self.prior = prior
        self.frame_phase = frame_phase

    def hyperparameters(self) -> dict:
        return {"seed": self.seed, "prior": self.prior, "frame_phase": self.frame_phase,
                "constraints": "positions and first derivatives at t_0 and t_N only",
                "gp": "drake_lfd.gp defaults (hyperparameters by ABC-SMC)"}

    def _fit(self, t, demo):
        self.primitive_ = GaussianMovementPrimitive.fit(t, demo, seed=self.seed)
        ends = np.array([t[0], t[-1]])
        # The mean's own end derivatives, expressed in the frames of their ends, so
        # that for new frames they are turned with them.
        deriv = self.primitive_.predict_derivative(ends)
        start, goal = self.frames_
        self.local_velocities_ = np.stack([deriv[0] @ start.rotation, deriv[1] @ goal.rotation])
        self.adapter_ = self.primitive_.adapter(t, ends, velocity_times=ends, prior=self.prior,
                                                frame_phase=self.frame_phase)

    def _constraints(self, start, goal):
        """Targets, velocities and frame motions as nested lists of floats, in the adapter's via order."""
        (ax, ay), (bx, by) = self.local_velocities_
        cs, ss, cg, sg = math.cos(start.theta), math.sin(start.theta), math.cos(goal.theta), math.sin(goal.theta)
        via = [[start.x, start.y], [goal.x, goal.y]]
        velocity = [[cs * ax - ss * ay, ss * ax + cs * ay], [cg * bx - sg * by, sg * bx + cg * by]]
        frames = None
        if self.prior == "frames":
            frames = [_motion(self.frames_[0], start), _motion(self.frames_[1], goal)]
        return via, velocity, frames

    def adapt(self, start, goal):
        self._check_adapt_args(start, goal)
        via, velocity, frames = self._constraints(start, goal)
        fused = self.adapter_.frame_pair
        if fused is not None:
            # Built here from validated frames (finite, rotations by construction): the adapter's fused
            # update without its checks; the same output as adapter_.condition, bit for bit.
            return fused.condition(frames, via, velocity)
        return self.adapter_.condition(np.array(via), np.array(velocity),
                                       frames=None if frames is None else np.array(frames))

    def adapt_with_cov(self, start, goal):
        self._check_adapt_args(start, goal)
        via, velocity, frames = (None if a is None else np.array(a) for a in self._constraints(start, goal))
        return self.adapter_.condition(via, velocity, frames=frames), self.adapter_.covariance(frames)


def _motion(a, b):
    """Nested list of the SE(2) motion ``X_b X_a^-1`` carrying frame ``a`` onto ``b``
    (as :meth:`Frame2D.transform_to`, without the array per frame)."""
    turn = b.theta - a.theta
    c, s = math.cos(turn), math.sin(turn)
    return [[c, -s, b.x - (c * a.x - s * a.y)], [s, c, b.y - (s * a.x + c * a.y)], [0.0, 0.0, 1.0]]
