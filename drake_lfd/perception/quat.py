"""Former home of the tick's quaternion helpers: the one implementation is :mod:`drake_lfd.se3`.

These names only forward to it, for the modules not yet switched
(import from :mod:`drake_lfd.se3` in new code).
"""

from __future__ import annotations

from functools import partial

from drake_lfd.se3 import compose_pose7, exp_map, log_map, quat_conjugate, quat_multiply, quat_rotate, slerp

qmul = quat_multiply
qconj = quat_conjugate
qrotate = quat_rotate
relative_rotvec = log_map
from_rotvec = exp_map
compose = partial(compose_pose7, validate=False)

__all__ = ["compose", "from_rotvec", "qconj", "qmul", "qrotate", "relative_rotvec", "slerp"]
