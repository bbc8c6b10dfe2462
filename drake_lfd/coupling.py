"""SE(3) coupling of two end effectors through a carried object (eq. 9-10).

Two hands holding one rigid object form a closed kinematic chain: the
follower's pose is the leader's composed with the grasp-to-grasp transform of
the object, ``X_W2 = X_W1 * X_12`` with ``X_12 = T_obj`` (eq. 9).  ``T_obj``
is measured from a demonstration (the mean relative pose while the object is
held) or built from the object's size (palms facing each other across its
width).  Poses are pose7 rows ``x, y, z, qx, qy, qz, qw``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.pathwise import _c_einsum
from drake_lfd.se3 import (
    _left_product_matrix,
    as_unit_quaternions,
    compose_pose7,
    exp_map,
    log_map,
    matrix_to_pose7,
    pose7_to_matrix,
    relative_pose7,
    rotation_angle_between,
)


def couple(leader_poses, T_obj) -> np.ndarray:
    """Follower poses (..., 7) from leader poses (..., 7) and T_obj (7,) (eq. 9)."""
    leader_poses = np.asarray(leader_poses, dtype=float)
    return compose_pose7(leader_poses, np.broadcast_to(np.asarray(T_obj, float), leader_poses.shape))


#: rows up to which :class:`GraspCompose` composes in scalar arithmetic
_SCALAR_ROWS = 8


class GraspCompose:
    """:func:`couple` for one fixed ``T_obj``, bitwise, with ``T_obj``'s half of the product made once.

    ``compose(poses)`` equals ``couple(poses, T_obj)`` to the last bit for
    rows (N, 7): the same leader-quaternion validation and normalization
    (the same call on the same layout), the same IEEE operations in the same
    order for the rotation of ``T_obj``'s offset and the quaternion product,
    written with ``T_obj``'s constants folded in, and the same final
    normalization.  What :func:`couple` spends per call -- validating and
    normalizing ``T_obj`` again, broadcasting it, stacking each product
    component by component -- is made once (the follower command's hot path:
    a few hundred rows on every goal change).  Other shapes go to
    :func:`couple`.

    Args:
        T_obj: (7,) the grasp-to-grasp transform.
    """

    def __init__(self, T_obj):
        self.T_obj = np.array(T_obj, dtype=float)
        if self.T_obj.shape != (7,) or not np.all(np.isfinite(self.T_obj)):
            raise DrakeLfdError(f"T_obj: expected a finite pose7 (7,), got shape {self.T_obj.shape}")
        as_unit_quaternions(self.T_obj[3:], "T_obj quaternion")  # refuses a non-rotation now, with its name
        v = self.T_obj[:3]
        # u x v for the fixed v, as _cross writes it: u[(1, 2, 0)] * v[(2, 0, 1)] - u[(2, 0, 1)] * v[(1, 2, 0)]
        self._va, self._vb = v[[2, 0, 1]].copy(), v[[1, 2, 0]].copy()
        self._by_rows = {}

    def _product_rows(self, n: int):
        """T_obj's normalized quaternion as compose_pose7 makes it for ``n`` rows, folded into the Hamilton
        product's four coefficient rows (None when the broadcast rows would differ: then :func:`couple`)."""
        got = self._by_rows.get(n)
        if got is None:
            qb = as_unit_quaternions(np.broadcast_to(self.T_obj, (n, 7))[..., 3:], "pose quaternion")
            if not np.all(qb == qb[:1]):
                got = False
            else:
                bx, by, bz, bw = qb[0]
                # q_a q_b = aw B1 + ax B2 + ay B3 + az B4, each component summed in quat_multiply's order
                # (a - c is a + (-c) exactly, and x (-y) is -(x y)).
                got = (np.array([bx, by, bz, bw]), np.array([bw, -bz, by, -bx]),
                       np.array([bz, bw, -bx, -by]), np.array([-by, bx, bw, -bz]))
            if len(self._by_rows) > 64:
                self._by_rows.clear()
            self._by_rows[n] = got
        return got

    def __call__(self, poses) -> np.ndarray:
        a = np.asarray(poses, dtype=float)
        rows = self._product_rows(a.shape[0]) if a.ndim == 2 and a.shape[1] == 7 and a.shape[0] else False
        if rows is False:
            return couple(a, self.T_obj)
        qa = as_unit_quaternions(a[..., 3:], "pose quaternion")
        if a.shape[0] <= _SCALAR_ROWS:
            p, q = self._scalar_rows(a, qa, rows)
        else:
            u, w = qa[:, :3], qa[:, 3:]
            u1, u2 = u[:, [1, 2, 0]], u[:, [2, 0, 1]]
            t = 2.0 * (u1 * self._va - u2 * self._vb)
            p = a[:, :3] + ((self.T_obj[:3] + w * t) + (u1 * t[:, [2, 0, 1]] - u2 * t[:, [1, 2, 0]]))
            b1, b2, b3, b4 = rows
            q = w * b1 + qa[:, 0:1] * b2 + qa[:, 1:2] * b3 + qa[:, 2:3] * b4
        return np.concatenate([p, q / np.sqrt(np.sum(q * q, axis=-1, keepdims=True))], axis=-1)

    def _scalar_rows(self, a, qa, rows):
        """The vectorized branch's positions and unnormalized quaternions for a few rows, in scalar arithmetic
        (the same operations, in the same order: numpy's per-call cost on a handful of rows exceeds them)."""
        v0, v1, v2 = self.T_obj[:3].tolist()
        b1, b2, b3, b4 = (r.tolist() for r in rows)
        ps, qs = [], []
        for (px, py, pz), (ux, uy, uz, w) in zip(a[:, :3].tolist(), qa.tolist()):
            t0, t1, t2 = 2.0 * (uy * v2 - uz * v1), 2.0 * (uz * v0 - ux * v2), 2.0 * (ux * v1 - uy * v0)
            ps.append([px + ((v0 + w * t0) + (uy * t2 - uz * t1)), py + ((v1 + w * t1) + (uz * t0 - ux * t2)),
                       pz + ((v2 + w * t2) + (ux * t1 - uy * t0))])
            qs.append([w * b1[i] + ux * b2[i] + uy * b3[i] + uz * b4[i] for i in range(4)])
        return np.array(ps), np.array(qs)


def turn_from_identity(q_off, fractions) -> np.ndarray:
    """``slerp(identity, q_off, fractions)`` (rows (F, 4)), equal to it, without its products by the identity.

    The release's offset rotation is applied a decaying fraction at a time
    (:meth:`~drake_lfd.systems.lfd.Se3Coupling.chain_command`).  With the
    identity as a (F, 4) reference :func:`~drake_lfd.se3.slerp` multiplies
    by it twice, component by component; with it as one (4,) reference the
    log and exp maps apply it as one matrix product, which gives the same
    values (``1 x + 0 y`` is ``x``; only the sign of a zero can differ).
    """
    f = np.asarray(fractions, dtype=float)
    rows = np.broadcast_to(np.asarray(q_off, float), f.shape + (4,))
    if f.ndim != 1:
        return exp_map(f[..., None] * log_map(rows, _IDENTITY_Q), _IDENTITY_Q)
    # log_map and exp_map about the identity written out (the follower command's tick): their calls on the
    # same operands -- the C einsum np.einsum calls, the same elementwise operations -- without their frames.
    rel = _c_einsum("...j,kj->...k", rows, _left_product_matrix(_IDENTITY_Q, conjugate=True))
    rel = np.where(rel[..., 3:] < 0, -rel, rel)
    u = rel[..., :3]
    s = np.sqrt(_c_einsum("...i,...i->...", u, u))
    angle = 2.0 * np.arctan2(s, rel[..., 3])
    small = s < 1e-8
    if small.any():
        factor = np.where(small, 2.0 / np.maximum(rel[..., 3], 1e-300), angle / np.where(small, 1.0, s))
    else:
        factor = angle / s
    v = f[..., None] * (u * factor[..., None])
    theta = np.sqrt(_c_einsum("...i,...i->...", v, v))
    half = 0.5 * theta
    small = theta < 1e-6
    k = np.sin(half) / np.where(small, 1.0, theta)
    if small.any():
        k = np.where(small, 0.5 - theta**2 / 48.0, k)
    rel = np.empty(v.shape[:-1] + (4,))
    np.multiply(v, k[..., None], out=rel[..., :3])
    np.cos(half, out=rel[..., 3])
    q = _c_einsum("...j,kj->...k", rel, _left_product_matrix(_IDENTITY_Q))
    return q / np.sqrt(_c_einsum("...i,...i->...", q, q))[..., None]


def quat_multiply_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """:func:`~drake_lfd.se3.quat_multiply` of two (n, 4) float arrays, bitwise (the same component sums), into
    one array made once instead of stacked."""
    ax, ay, az, aw = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bx, by, bz, bw = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    out = np.empty((a.shape[0], 4))
    out[:, 0] = aw * bx + ax * bw + ay * bz - az * by
    out[:, 1] = aw * by - ax * bz + ay * bw + az * bx
    out[:, 2] = aw * bz + ax * by - ay * bx + az * bw
    out[:, 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


_IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])
_IDENTITY_Q.flags.writeable = False


SIDES = ("left", "right")


class RoleChain:
    """The closed chain read from whichever end leads: the follower's pose from the leader's (eq. 9 both ways).

    ``T_obj`` takes the ``first`` arm's palm to the other's: with the first
    arm leading the follower is ``X_W2 = X_W1 * T_obj``, with the other
    leading the first arm follows ``X_W1 = X_W2 * T_obj^-1``.  One object
    for every leader-follower pair of the package: the robot's arms swapping
    roles (:mod:`drake_lfd.systems.roles`, the leader a planned trajectory)
    and the person leading the transport (:mod:`drake_lfd.systems.transport`,
    the leader a measured box pose, the robot's palms its followers).

    Args:
        T_obj: (7,) the first arm's palm to the other arm's palm.
        first: the arm ``T_obj`` starts from, ``"left"`` or ``"right"``.
    """

    def __init__(self, T_obj, first: str = "left"):
        if first not in SIDES:
            raise DrakeLfdError(f"first: expected 'left' or 'right', got {first!r}")
        self.T_obj = np.asarray(T_obj, float)
        if self.T_obj.shape != (7,):
            raise DrakeLfdError(f"T_obj: expected a pose7 (7,), got shape {self.T_obj.shape}")
        self.T_inv = relative_pose7(self.T_obj, np.array([0, 0, 0, 0, 0, 0, 1.0]))
        self.first = first

    def other(self, side: str) -> str:
        """The arm that is not ``side``."""
        if side not in SIDES:
            raise DrakeLfdError(f"leader: expected 'left' or 'right', got {side!r}")
        return SIDES[1 - SIDES.index(side)]

    def transform(self, leader: str) -> np.ndarray:
        """The leader-palm-to-follower-palm transform (7,) when ``leader`` leads: ``T_obj`` or ``T_obj^-1``."""
        self.other(leader)  # names a bad side
        return self.T_obj if leader == self.first else self.T_inv

    def follower_poses(self, leader_poses, leader: str, validate: bool = True) -> np.ndarray:
        """The follower's poses (..., 7) on the chain from the leading arm's (..., 7), ``leader`` naming that arm.

        ``validate=False`` skips the unit-norm checks, for poses the caller
        produced itself (the control tick).
        """
        leader_poses = np.asarray(leader_poses, float)
        T = self.transform(leader)
        return compose_pose7(leader_poses, np.broadcast_to(T, leader_poses.shape), validate=validate)


def grasp_transform_from_demo(leader_poses, follower_poses, held=None) -> tuple[np.ndarray, float, float]:
    """T_obj measured from a demonstration: the mean of X_W1^-1 X_W2 while held.

    Parameters
    ----------
    leader_poses, follower_poses : ndarray (N, 7)
    held : ndarray of bool (N,), optional
        Samples during which both hands hold the object (all by default).

    Returns
    -------
    T_obj : ndarray (7,)
    position_spread, rotation_spread : float
        The largest deviation (m, rad) of a held sample's relative pose from
        the mean: how rigid the demonstrated grasp was.
    """
    leader_poses = np.asarray(leader_poses, float)
    follower_poses = np.asarray(follower_poses, float)
    if leader_poses.shape != follower_poses.shape or leader_poses.shape[-1] != 7:
        raise DrakeLfdError(f"follower_poses: shape {follower_poses.shape} must equal leader_poses' "
                            f"{leader_poses.shape}, rows of 7")
    if held is None:
        held = np.ones(leader_poses.shape[0], bool)
    held = np.asarray(held, bool)
    if held.sum() == 0:
        raise DrakeLfdError("held: no sample is marked as holding the object")
    rel = relative_pose7(leader_poses[held], follower_poses[held])
    q_mean = Rotation.from_quat(rel[:, 3:]).mean().as_quat()
    T = np.concatenate([rel[:, :3].mean(axis=0), q_mean])
    pos_spread = float(np.linalg.norm(rel[:, :3] - T[:3], axis=1).max())
    rot_spread = float(rotation_angle_between(rel[:, 3:], q_mean).max())
    return T, pos_spread, rot_spread


def palm_grasp_in_object(side: str, width: float, press_depth: float = 0.004, palm_roll: float = 0.0,
                         clearance: float = 0.0) -> np.ndarray:
    """pose7 of a palm's tool-centre frame in the object frame, X_OT.

    The palms press on the object's +y (left) and -y (right) faces with their
    z axes (the palm normals) pointing into the object; ``press_depth`` is how
    far each target lies inside its face (the squeeze), ``clearance`` a gap
    for approach and release poses.
    """
    if side not in ("left", "right"):
        raise DrakeLfdError(f"side: expected 'left' or 'right', got {side!r}")
    if not np.isfinite(width) or width <= 0:
        raise DrakeLfdError(f"width: must be a positive length in m, got {width}")
    offset = 0.5 * width - press_depth + clearance
    if offset <= 0:
        raise DrakeLfdError(f"press_depth: {press_depth} must be less than half the width {width}")
    sign = 1.0 if side == "left" else -1.0
    z = np.array([0.0, -sign, 0.0])
    x = np.array([np.cos(palm_roll), 0.0, np.sin(palm_roll)])
    R = np.column_stack([x, np.cross(z, x), z])
    X = np.eye(4)
    X[:3, :3] = R
    X[:3, 3] = [0.0, sign * offset, 0.0]
    return matrix_to_pose7(X)


def grasp_transform_from_size(width: float, leader: str = "left", press_depth: float = 0.004,
                              palm_roll: float = 0.0) -> np.ndarray:
    """T_obj (7,) for palms squeezing an object of the given width: X_O1^-1 X_O2."""
    follower = "right" if leader == "left" else "left"
    return relative_pose7(palm_grasp_in_object(leader, width, press_depth, palm_roll),
                          palm_grasp_in_object(follower, width, press_depth, palm_roll))


def closed_chain_error(leader_poses, follower_poses, T_obj) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and rotation (rad) error of the follower vs X_W1 * T_obj, per sample."""
    leader_poses = np.asarray(leader_poses, float)
    follower_poses = np.asarray(follower_poses, float)
    if leader_poses.size == 0:  # e.g. a run too short to reach the hold
        return np.zeros(0), np.zeros(0)
    want = couple(leader_poses, T_obj)
    pos = np.linalg.norm(follower_poses[..., :3] - want[..., :3], axis=-1)
    rot = rotation_angle_between(follower_poses[..., 3:], want[..., 3:])
    return pos, rot


def object_pose_from_grasp(leader_pose, X_leader_object) -> np.ndarray:
    """Pose of a rigidly held object from its holder's pose: X_WO = X_W1 * X_1O."""
    return matrix_to_pose7(pose7_to_matrix(leader_pose) @ pose7_to_matrix(X_leader_object))
