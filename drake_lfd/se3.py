"""SE(3) and unit-quaternion helpers (numpy/scipy only).

Conventions, used everywhere in drake-lfd:

* a *pose7* row is ``x, y, z, qx, qy, qz, qw`` (metres, unit quaternion in
  scalar-last order, as scipy's :class:`~scipy.spatial.transform.Rotation`
  and ADAM's recordings use);
* a transform ``X_AB`` is a 4x4 homogeneous matrix mapping coordinates in B to
  coordinates in A, so ``X_AC = X_AB @ X_BC``.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError

#: quaternions whose norm is within this of 1 are normalized silently
UNIT_TOL_SILENT = 1e-6
#: quaternions whose norm is within this of 1 are normalized with a warning;
#: farther from unit they are refused (they are not rotations someone meant)
UNIT_TOL_WARN = 0.1


def as_unit_quaternions(q, name: str = "quaternion") -> np.ndarray:
    """Validate quaternions (..., 4) in x,y,z,w order and return them normalized.

    Zero (or nearly zero) quaternions and ones far from unit norm raise
    :class:`DrakeLfdError`; ones close to unit are normalized, with a
    warning when the deviation is more than rounding.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1:] != (4,):
        raise DrakeLfdError(f"{name}: expected quaternions of shape (..., 4) in x,y,z,w order, got shape {q.shape}")
    n = np.sqrt(np.einsum("...i,...i->...", q, q))
    # The common case in one comparison: all finite and unit to rounding (NaN and inf fail it too).
    if q.size == 0 or float(np.max(np.abs(n - 1.0))) <= UNIT_TOL_SILENT:
        return q / n[..., None]
    if not np.all(np.isfinite(q)):
        raise DrakeLfdError(f"{name}: contains NaN or inf")
    if np.any(n < 1e-8):
        idx = np.argwhere(np.atleast_1d(n < 1e-8))[0].tolist()
        raise DrakeLfdError(f"{name}: zero quaternion at index {idx}; a rotation needs a unit quaternion")
    dev = np.abs(n - 1.0)
    worst = float(dev.max()) if dev.size else 0.0  # no quaternions at all (an empty selection) are valid
    if worst > UNIT_TOL_WARN:
        raise DrakeLfdError(
            f"{name}: quaternion norm {float(np.atleast_1d(n)[np.argmax(np.atleast_1d(dev))]):.4g} is far from 1 "
            f"(tolerance {UNIT_TOL_WARN}); pass unit quaternions"
        )
    if worst > UNIT_TOL_SILENT:
        warnings.warn(f"{name}: quaternion norms deviate from 1 by up to {worst:.2e}; normalized", stacklevel=3)
    return q / n[..., None]


def hemisphere_continuous(q: np.ndarray) -> np.ndarray:
    """Flip signs so consecutive quaternions (N, 4) have non-negative dot products.

    q and -q are the same rotation; a sign jump would look like a 360 deg turn
    to anything that interpolates or averages quaternion components.
    """
    q = np.array(q, dtype=float, copy=True)
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    # Cumulative parity of flips: sample k is flipped if an odd number of
    # sign changes happened up to it.
    flips = np.concatenate([[1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))])
    return q * flips[:, None]


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of quaternions (..., 4), x,y,z,w order (R_a R_b); broadcasts.

    Written out component by component: ``np.cross`` costs tens of
    microseconds of per-call overhead on a handful of rows, and this runs
    several times per control tick.
    """
    a, b = np.asarray(a, float), np.asarray(b, float)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Inverse rotation of unit quaternions (..., 4)."""
    q = np.asarray(q, float)
    return np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def _cross(a, b):
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _unit(q):
    return q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))


def _rotvec_of(rel):
    """Rotation vectors (..., 3) of unit quaternions (..., 4), the short way (|v| <= pi)."""
    rel = np.where(rel[..., 3:] < 0, -rel, rel)
    u = rel[..., :3]
    s = np.sqrt(np.einsum("...i,...i->...", u, u))
    angle = 2.0 * np.arctan2(s, rel[..., 3])
    # angle / sin(angle / 2), with its limit 2 / cos(angle / 2) near zero (sin(angle/2) = s).
    small = s < 1e-8
    if small.any():
        factor = np.where(small, 2.0 / np.maximum(rel[..., 3], 1e-300), angle / np.where(small, 1.0, s))
    else:
        factor = angle / s
    return u * factor[..., None]


def log_map(q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Tangent vectors (..., 3) of rotations q (..., 4) around the reference q_ref (4,) or (..., 4).

    ``v = log(R_ref^T R)`` as a rotation vector (axis * angle, |v| <= pi), in
    the reference's (body) frame.  Plain numpy: this runs on the control tick.
    """
    q_ref = np.asarray(q_ref, float)
    if q_ref.ndim == 1:
        # One reference: its conjugate's product is a 4x4 matrix, applied to all rows at once.
        return _rotvec_of(_times_matrix(np.asarray(q, float), _left_product_matrix(q_ref, conjugate=True)))
    return _rotvec_of(quat_multiply(quat_conjugate(q_ref), q))


def _times_matrix(q: np.ndarray, L: np.ndarray) -> np.ndarray:
    """``L @ q`` for every row of q (..., 4).

    einsum rather than a matrix product: BLAS picks its kernel by the number
    of rows, and with it the rounding, so a pose's tangent would depend on
    the other poses it was mapped with; einsum's sum runs the same for each row.
    """
    return np.einsum("...j,kj->...k", q, L)


_LEFT_PRODUCT_MATRICES: dict = {}


def _left_product_matrix(a: np.ndarray, conjugate: bool = False) -> np.ndarray:
    """The 4x4 matrix L with ``quat_multiply(a, b) == L @ b`` for one quaternion a (4,) (or its conjugate).

    Kept for the few references a run uses (a primitive's chart), so the tick does not rebuild it.
    """
    key = (a.tobytes(), conjugate)
    L = _LEFT_PRODUCT_MATRICES.get(key)
    if L is None:
        x, y, z, w = quat_conjugate(a) if conjugate else a
        L = np.array([[w, -z, y, x],
                      [z, w, -x, y],
                      [-y, x, w, z],
                      [-x, -y, -z, w]])
        L.flags.writeable = False
        if len(_LEFT_PRODUCT_MATRICES) > 256:
            _LEFT_PRODUCT_MATRICES.clear()
        _LEFT_PRODUCT_MATRICES[key] = L
    return L


def exp_map(v: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) of ``R_ref exp(v)`` for tangent vectors v (..., 3); inverse of :func:`log_map`."""
    v = np.asarray(v, float)
    q_ref = np.asarray(q_ref, float)
    theta = np.sqrt(np.einsum("...i,...i->...", v, v))
    half = 0.5 * theta
    small = theta < 1e-6
    # sin(theta/2) / theta, with its series near zero.
    k = np.sin(half) / np.where(small, 1.0, theta)
    if small.any():
        k = np.where(small, 0.5 - theta**2 / 48.0, k)
    rel = np.empty(v.shape[:-1] + (4,))
    np.multiply(v, k[..., None], out=rel[..., :3])
    np.cos(half, out=rel[..., 3])
    # One reference (the primitive's chart): its product is one matrix product for all rows.
    q = _times_matrix(rel, _left_product_matrix(q_ref)) if q_ref.ndim == 1 else quat_multiply(q_ref, rel)
    return q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]


def world_rotation_vector(q_a: np.ndarray, q_b: np.ndarray) -> np.ndarray:
    """Rotation vectors (..., 3) of ``R_b R_a^T``: the turn from q_a to q_b expressed in the world frame.

    ``log_map(q_b, q_a)`` is the same turn in q_a's body frame; divided by a
    time step this is the angular velocity of a world-frame twist.
    """
    return _rotvec_of(quat_multiply(q_b, quat_conjugate(q_a)))


def slerp(q_a: np.ndarray, q_b: np.ndarray, f) -> np.ndarray:
    """Rotations (..., 4) the fraction f (broadcast) of the short way from q_a to q_b."""
    return exp_map(np.asarray(f, float)[..., None] * log_map(q_b, q_a), q_a)


def mean_rotation(q: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of quaternions (N, 4), as a unit quaternion (4,)."""
    return Rotation.from_quat(q).mean().as_quat()


def pose7_to_matrix(p) -> np.ndarray:
    """4x4 transforms (..., 4, 4) from pose7 rows (..., 7)."""
    p = np.asarray(p, dtype=float)
    if p.shape[-1:] != (7,):
        raise DrakeLfdError(f"pose: expected rows x,y,z,qx,qy,qz,qw of shape (..., 7), got {p.shape}")
    q = as_unit_quaternions(p[..., 3:], "pose quaternion")
    flat = q.reshape(-1, 4)
    X = np.zeros(flat.shape[:1] + (4, 4))
    X[:, :3, :3] = Rotation.from_quat(flat).as_matrix()
    X[:, :3, 3] = p[..., :3].reshape(-1, 3)
    X[:, 3, 3] = 1.0
    return X.reshape(p.shape[:-1] + (4, 4))


def matrix_to_pose7(X) -> np.ndarray:
    """pose7 rows (..., 7) from 4x4 transforms (..., 4, 4)."""
    X = np.asarray(X, dtype=float)
    if X.shape[-2:] != (4, 4):
        raise DrakeLfdError(f"transform: expected shape (..., 4, 4), got {X.shape}")
    flat = X.reshape(-1, 4, 4)
    q = Rotation.from_matrix(flat[:, :3, :3]).as_quat()
    out = np.concatenate([flat[:, :3, 3], q], axis=1)
    return out.reshape(X.shape[:-2] + (7,))


def pose7_to_rotation(p) -> tuple[np.ndarray, Rotation]:
    """Split pose7 rows into positions (..., 3) and a scipy Rotation."""
    p = np.asarray(p, dtype=float)
    return p[..., :3], Rotation.from_quat(as_unit_quaternions(p[..., 3:], "pose quaternion"))


def rotation_to_pose7(position, rotation: Rotation) -> np.ndarray:
    """pose7 rows from positions (..., 3) and a scipy Rotation."""
    return np.concatenate([np.asarray(position, dtype=float), rotation.as_quat()], axis=-1)


def invert(X: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4), using R^T rather than a general inverse."""
    X = np.asarray(X, dtype=float)
    Xi = np.zeros_like(X)
    Rt = np.swapaxes(X[..., :3, :3], -1, -2)
    Xi[..., :3, :3] = Rt
    Xi[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, X[..., :3, 3])
    Xi[..., 3, 3] = 1.0
    return Xi


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4); broadcasts."""
    q, v = np.asarray(q, float), np.asarray(v, float)
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _pose7_pair(p_a, p_b):
    a = np.asarray(p_a, dtype=float)
    b = np.asarray(p_b, dtype=float)
    if a.shape[-1:] != (7,) or b.shape[-1:] != (7,):
        raise DrakeLfdError(f"pose: expected rows x,y,z,qx,qy,qz,qw of shape (..., 7), got {a.shape} and {b.shape}")
    a, b = np.broadcast_arrays(a, b)
    qa = as_unit_quaternions(a[..., 3:], "pose quaternion")
    qb = as_unit_quaternions(b[..., 3:], "pose quaternion")
    return a, b, qa, qb


def compose_pose7(p_a, p_b, validate: bool = True) -> np.ndarray:
    """pose7 of X_a @ X_b (eq. 9: X_W2 = X_W1 * X_12); broadcasts.

    ``validate=False`` skips the shape and unit-norm checks, for poses the
    caller produced itself (the control tick).
    """
    if validate:
        a, b, qa, qb = _pose7_pair(p_a, p_b)
    else:
        a, b = np.broadcast_arrays(np.asarray(p_a, float), np.asarray(p_b, float))
        qa, qb = a[..., 3:], b[..., 3:]
    return np.concatenate([a[..., :3] + quat_rotate(qa, b[..., :3]), _unit(quat_multiply(qa, qb))], axis=-1)


def relative_pose7(p_a, p_b) -> np.ndarray:
    """pose7 of X_a^-1 @ X_b, e.g. the grasp-to-grasp transform T_obj."""
    a, b, qa, qb = _pose7_pair(p_a, p_b)
    qi = quat_conjugate(qa)
    q = quat_multiply(qi, qb)
    return np.concatenate([quat_rotate(qi, b[..., :3] - a[..., :3]), q / np.linalg.norm(q, axis=-1, keepdims=True)],
                          axis=-1)


def rotation_angle_between(q_a, q_b) -> np.ndarray:
    """Geodesic angle (rad) between rotations given as quaternions (..., 4)."""
    # atan2 of the relative rotation's vector and scalar parts keeps full
    # precision near zero, where arccos of a dot product loses half the digits.
    # The relative rotation's angle 2 atan2(|v|, |w|) does not change with the quaternions' norms, so
    # they need no normalizing; only a zero quaternion (no rotation at all) is refused.
    qa = np.asarray(q_a, dtype=float)
    qb = np.asarray(q_b, dtype=float)
    if qa.shape[-1:] != (4,) or qb.shape[-1:] != (4,):
        raise DrakeLfdError(f"quaternions: expected shape (..., 4), got {qa.shape} and {qb.shape}")
    rel = quat_multiply(quat_conjugate(qa), qb)
    v = rel[..., :3]
    s2 = np.einsum("...i,...i->...", v, v)
    w = rel[..., 3]
    if not np.all(s2 + w * w > 0.0):
        raise DrakeLfdError("quaternions: a zero (or NaN) quaternion is not a rotation")
    return 2.0 * np.arctan2(np.sqrt(s2), np.abs(w))
