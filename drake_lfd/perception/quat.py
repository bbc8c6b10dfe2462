"""Quaternion products for the 30 Hz tick, rows x, y, z, w (the order of :mod:`drake_lfd.se3`).

The same maths as :func:`drake_lfd.se3.quat_multiply` / ``slerp`` written out
component by component: ``np.cross`` and ``np.linalg.norm`` on a handful of
rows cost tens of microseconds of per-call overhead each, which the
per-tick path of the transport diagram paid a few dozen times per tick.
"""

from __future__ import annotations

import numpy as np


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions (..., 4) (broadcasting)."""
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def qconj(q: np.ndarray) -> np.ndarray:
    out = np.array(q, dtype=float, copy=True)
    out[..., :3] *= -1.0
    return out


def qrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    qv = q[..., :3]
    w = q[..., 3:]
    t = 2.0 * _cross(qv, v)
    return v + w * t + _cross(qv, t)


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _unit(q):
    return q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))


def compose(p_a: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """pose7 rows of ``X_a X_b`` (broadcasting), as :func:`drake_lfd.se3.compose_pose7`."""
    a, b = np.broadcast_arrays(np.asarray(p_a, float), np.asarray(p_b, float))
    return np.concatenate([a[..., :3] + qrotate(a[..., 3:], b[..., :3]), _unit(qmul(a[..., 3:], b[..., 3:]))],
                          axis=-1)


def relative_rotvec(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of ``q_ref^-1 q``, the short way (|v| <= pi)."""
    rel = qmul(qconj(q_ref), q)
    rel = np.where(rel[..., 3:] < 0, -rel, rel)
    s = np.sqrt(np.sum(rel[..., :3] ** 2, axis=-1))
    angle = 2.0 * np.arctan2(s, rel[..., 3])
    small = s < 1e-8
    factor = np.where(small, 2.0 / np.maximum(rel[..., 3], 1e-300), angle / np.where(small, 1.0, s))
    return rel[..., :3] * factor[..., None]


def from_rotvec(v: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Unit quaternions of ``q_ref exp(v)`` for rotation vectors v (..., 3)."""
    theta = np.sqrt(np.sum(v * v, axis=-1))
    small = theta < 1e-6
    k = np.where(small, 0.5 - theta ** 2 / 48.0, np.sin(0.5 * theta) / np.where(small, 1.0, theta))
    rel = np.concatenate([v * k[..., None], np.cos(0.5 * theta)[..., None]], axis=-1)
    return _unit(qmul(q_ref, rel))


def slerp(q_a: np.ndarray, q_b: np.ndarray, f) -> np.ndarray:
    """Rows of q_a moved the fraction f (broadcast) of the short way to q_b."""
    return from_rotvec(np.asarray(f, float)[..., None] * relative_rotvec(q_b, q_a), q_a)
