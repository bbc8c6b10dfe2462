"""Single-pose SE(3) arithmetic on Python floats, for the transport tick: :mod:`drake_lfd.se3`'s, row for row.

The transport's tick maps one box pose, two palms and a few via-poses; each
:mod:`drake_lfd.se3` call on such a row costs several numpy calls of a few
microseconds each, more than its arithmetic.  These are the same formulas on
floats (tuples in, tuples out), with the sums in the order numpy's own
kernels take them on this kind of machine (``einsum`` over 3 or 4 terms: the
even terms, then the odd ones; ``np.sum`` and ``np.linalg.norm``: in order),
so on x86-64 with AVX2 they give :mod:`drake_lfd.se3`'s results to the bit
(``tests/perception/test_scalar_se3.py`` checks them against it, exactly where
the machine's numpy sums that way and to an ulp elsewhere).  Quaternions are
``(x, y, z, w)``; inputs are trusted (finite, unit quaternions where said).

Pure Python (no numpy, no Drake).
"""

from __future__ import annotations

import math


def quat_multiply(a, b) -> tuple:
    """Hamilton product ``a * b`` (:func:`drake_lfd.se3.quat_multiply`)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _cross(a, b) -> tuple:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def quat_rotate(q, v) -> tuple:
    """The vector v (3,) rotated by the unit quaternion q (:func:`drake_lfd.se3.quat_rotate`)."""
    w = q[3]
    c = _cross(q, v)
    t = (2.0 * c[0], 2.0 * c[1], 2.0 * c[2])
    c = _cross(q, t)
    return (v[0] + w * t[0] + c[0], v[1] + w * t[1] + c[1], v[2] + w * t[2] + c[2])


def norm3(v) -> float:
    """``np.linalg.norm`` of a 3-vector."""
    return math.sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2])


def unit4(q) -> tuple:
    """``q / np.linalg.norm(q)`` (and ``q / sqrt(np.sum(q * q))``, the same sum)."""
    n = math.sqrt(((q[0] * q[0] + q[1] * q[1]) + q[2] * q[2]) + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _unit4_einsum(q) -> tuple:
    n = math.sqrt((q[0] * q[0] + q[2] * q[2]) + (q[1] * q[1] + q[3] * q[3]))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _left_product(a, b) -> tuple:
    """``L(a) @ b`` as :mod:`drake_lfd.se3` applies one reference's product matrix (an ``einsum`` per row)."""
    x, y, z, w = a
    b0, b1, b2, b3 = b
    return ((b0 * w + b2 * y) + (b1 * (-z) + b3 * x),
            (b0 * z + b2 * (-x)) + (b1 * w + b3 * y),
            (b0 * (-y) + b2 * w) + (b1 * x + b3 * z),
            (b0 * (-x) + b2 * (-z)) + (b1 * (-y) + b3 * w))


def rotvec_of(q) -> tuple:
    """Rotation vector of a unit quaternion, the short way (|v| <= pi)."""
    x, y, z, w = q
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt((x * x + z * z) + y * y)
    f = 2.0 / max(w, 1e-300) if s < 1e-8 else 2.0 * math.atan2(s, w) / s
    return (x * f, y * f, z * f)


def log_map(q, q_ref) -> tuple:
    """Tangent vector of q around one reference q_ref (:func:`drake_lfd.se3.log_map` with a (4,) reference)."""
    x, y, z, w = q_ref
    return rotvec_of(_left_product((-x, -y, -z, w), q))


def log_map_rows(q, q_ref) -> tuple:
    """:func:`drake_lfd.se3.log_map` with a reference per row (its product written out, not a matrix)."""
    x, y, z, w = q_ref
    return rotvec_of(quat_multiply((-x, -y, -z, w), q))


def _exp_rel(v) -> tuple:
    v0, v1, v2 = v
    theta = math.sqrt((v0 * v0 + v2 * v2) + v1 * v1)
    half = 0.5 * theta
    k = 0.5 - theta ** 2 / 48.0 if theta < 1e-6 else math.sin(half) / theta
    return (v0 * k, v1 * k, v2 * k, math.cos(half))


def exp_map(v, q_ref) -> tuple:
    """Unit quaternion ``R_ref exp(v)`` for one reference (:func:`drake_lfd.se3.exp_map` with a (4,) reference)."""
    return _unit4_einsum(_left_product(q_ref, _exp_rel(v)))


def exp_map_rows(v, q_ref) -> tuple:
    """:func:`drake_lfd.se3.exp_map` with a reference per row."""
    return _unit4_einsum(quat_multiply(q_ref, _exp_rel(v)))


def compose_pose7(a, b) -> tuple:
    """pose7 of ``X_a X_b`` (:func:`drake_lfd.se3.compose_pose7`, ``validate=False``)."""
    p = quat_rotate(a[3:], b[:3])
    return (a[0] + p[0], a[1] + p[1], a[2] + p[2]) + unit4(quat_multiply(a[3:], b[3:]))
