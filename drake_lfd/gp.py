"""Gaussian-process movement primitives and their zero-shot pathwise adaptation.

The public names live here, as DESIGN.md's contract promises; the code lives
in modules named after what they hold:

* :mod:`drake_lfd.primitive` -- :class:`GaussianMovementPrimitive` (fit, predict,
  eq. 2-6) and :class:`Hyperparameters`;
* :mod:`drake_lfd.pathwise` -- :class:`PathwiseAdapter` (eq. 7-8), :class:`Anchor`
  and the via-point checks;
* :mod:`drake_lfd.poses` -- :class:`PosePrimitive`, :class:`PoseAdapter`,
  :class:`PoseAnchor` (position + orientation in a tangent space).
"""

from drake_lfd.pathwise import MERGE_LENGTHSCALES, Anchor, PathwiseAdapter
from drake_lfd.poses import PoseAdapter, PoseAnchor, PosePrimitive
from drake_lfd.primitive import GaussianMovementPrimitive, Hyperparameters

__all__ = ["MERGE_LENGTHSCALES", "Anchor", "GaussianMovementPrimitive", "Hyperparameters", "PathwiseAdapter",
           "PoseAdapter", "PoseAnchor", "PosePrimitive"]
