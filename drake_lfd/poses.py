"""6-D pose primitives: position plus orientation in a tangent space (DESIGN.md step 6).

Poses are ``(N, 7)`` rows ``x, y, z, qx, qy, qz, qw``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_lfd.errors import DrakeLfdError
from drake_lfd.frame_prior import FrameBlend
from drake_lfd.model_file import ModelFileError, prefixed, read_model, sub, take, write_model
from drake_lfd.pathwise import PRIOR_MODES, Anchor, PathwiseAdapter, _c_einsum, check_anchor_time
from drake_lfd.primitive import GaussianMovementPrimitive
from drake_lfd.se3 import (
    UNIT_TOL_SILENT,
    _left_product_matrix,
    as_unit_quaternions,
    exp_map,
    hemisphere_continuous,
    log_map,
    mean_rotation,
    quat_conjugate,
    quat_multiply,
)


def _scipy_matrix(q):
    """``Rotation.from_quat(q).as_matrix()`` for quaternions (V, 4), bitwise (its normalization and its
    products, in its order) without the Rotation object's per-call overhead on a handful of rows."""
    n = np.sqrt(((q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1]) + q[:, 2] * q[:, 2]) + q[:, 3] * q[:, 3])
    x, y, z, w = (q / n[:, None]).T
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    m = np.empty((q.shape[0], 3, 3))
    m[:, 0, 0] = x2 - y2 - z2 + w2
    m[:, 1, 0] = 2 * (xy + zw)
    m[:, 2, 0] = 2 * (xz - yw)
    m[:, 0, 1] = 2 * (xy - zw)
    m[:, 1, 1] = -x2 + y2 - z2 + w2
    m[:, 2, 1] = 2 * (yz + xw)
    m[:, 0, 2] = 2 * (xz + yw)
    m[:, 1, 2] = 2 * (yz - xw)
    m[:, 2, 2] = -x2 - y2 + z2 + w2
    return m


class PosePrimitive:
    """A 6-D pose primitive: position plus orientation in a tangent space.

    Quaternions are made sign-continuous, mapped by the log map to rotation
    vectors around a reference rotation (the demonstrations' chordal mean),
    learned and conditioned there as three GP dimensions next to the three
    position dimensions, and mapped back by the exp map -- so outputs are
    always unit quaternions, and since ``exp(log(R)) = R`` a via-pose's
    orientation is met exactly.

    Poses are rows ``x, y, z, qx, qy, qz, qw``.  The demonstrations' rotations
    must stay within ``pi`` of their mean (one tangent chart).
    """

    def __init__(self, gmp: GaussianMovementPrimitive, q_ref: np.ndarray):
        self.gmp = gmp
        self.q_ref = q_ref

    @classmethod
    def fit(cls, t, poses, *, seed: int = 0, **kwargs):
        """Learn from one pose trajectory (N, 7) or a list of them; kwargs go to
        :meth:`GaussianMovementPrimitive.fit`."""
        if isinstance(poses, np.ndarray) and poses.ndim == 2:
            poses = [poses]
        poses = [np.asarray(p, dtype=float) for p in poses]
        for i, p in enumerate(poses):
            if p.ndim != 2 or p.shape[1] != 7:
                raise DrakeLfdError(f"poses[{i}]: expected shape (N, 7) rows x,y,z,qx,qy,qz,qw, got {p.shape}")
            if not np.all(np.isfinite(p)):
                raise DrakeLfdError(f"poses[{i}]: contains NaN or inf")
        quats = [hemisphere_continuous(as_unit_quaternions(p[:, 3:], f"poses[{i}] quaternions")) for i, p in enumerate(poses)]
        q_ref = mean_rotation(np.concatenate(quats))
        six = []
        for p, q in zip(poses, quats):
            v = log_map(q, q_ref)
            if np.linalg.norm(v, axis=1).max() > 0.9 * np.pi:
                warnings.warn("poses: orientations come within 10% of pi from their mean; the tangent chart is "
                              "stretched there", stacklevel=2)
            six.append(np.concatenate([p[:, :3], v], axis=1))
        gmp = GaussianMovementPrimitive.fit(t, six if len(six) > 1 else six[0], seed=seed, **kwargs)
        return cls(gmp, q_ref)

    @property
    def t_span(self):
        return self.gmp.t_span

    def save(self, path) -> Path:
        """Write the fitted pose primitive to ``path`` (versioned ``.npz``, see :mod:`drake_lfd.model_file`)."""
        return write_model(path, "PosePrimitive", self._to_arrays())

    @classmethod
    def load(cls, path) -> PosePrimitive:
        """Read a pose primitive written by :meth:`save` (:class:`~drake_lfd.model_file.ModelFileError` if unusable)."""
        return cls._from_arrays(read_model(path, "PosePrimitive"), path)

    def _to_arrays(self) -> dict:
        return {"q_ref": self.q_ref, **prefixed("gmp", self.gmp._to_arrays())}

    @classmethod
    def _from_arrays(cls, arrays: dict, path) -> PosePrimitive:
        gmp = GaussianMovementPrimitive._from_arrays(sub(arrays, "gmp"), path)
        if gmp.n_dims != 6:
            raise ModelFileError(f"{path}: a pose primitive needs 6 dimensions (position + tangent), got {gmp.n_dims}")
        return cls(gmp, take(arrays, path, "q_ref", (4,)))

    def with_base_kernel(self) -> PosePrimitive:
        """The same mean and chart, adapted with the stationary base kernel
        (:meth:`GaussianMovementPrimitive.with_base_kernel`)."""
        return PosePrimitive(self.gmp.with_base_kernel(), self.q_ref)

    def to_pose7(self, six: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(Q, 6) position + tangent rows -> (Q, 7) pose rows (into ``out`` (Q, 7) if given)."""
        if out is None:
            out = np.empty((six.shape[0], 7))
        out[:, :3] = six[:, :3]
        out[:, 3:] = exp_map(six[:, 3:], self.q_ref)
        return out

    def to_tangent(self, poses: np.ndarray, name: str = "poses") -> np.ndarray:
        """(V, 7) pose rows -> (V, 6) position + tangent rows (validated)."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 7:
            raise DrakeLfdError(f"{name}: expected shape (V, 7) rows x,y,z,qx,qy,qz,qw, got {poses.shape}")
        if not np.isfinite(poses).all():
            raise DrakeLfdError(f"{name}: contains NaN or inf")
        out = np.empty((poses.shape[0], 6))
        out[:, :3] = poses[:, :3]
        out[:, 3:] = log_map(as_unit_quaternions(poses[:, 3:], f"{name} quaternions"), self.q_ref)
        return out

    def _tangent_trusted(self, rows):
        """:meth:`to_tangent` of pose rows (n, 7) the tick made itself (finite, unit quaternions to rounding): the
        same calls on the same layouts, so bitwise its numbers, without its checks' and the maps' Python frames
        (cold in the loop, each frame and wrapper costs more than its arithmetic); None when a row fails the fast
        test, and then :meth:`to_tangent` refuses it with its message (or warns and normalizes)."""
        q = rows[:, 3:]
        n = np.sqrt(_c_einsum("...i,...i->...", q, q))
        if not (np.isfinite(rows).all() and float(np.abs(n - 1.0).max()) <= UNIT_TOL_SILENT):
            return None
        out = np.empty((rows.shape[0], 6))
        out[:, :3] = rows[:, :3]
        self._log_rows(q / n[:, None], out[:, 3:])
        return out

    def _log_rows(self, q_unit, out):
        """``log_map(q_unit, self.q_ref)`` of unit quaternion rows (n, 4) written into ``out`` (n, 3): its calls
        on the same layouts (the conjugate reference's product as one matrix, then ``_rotvec_of``), so bitwise
        its numbers, in one Python frame (in the loop a frame costs more than its arithmetic)."""
        rel = _c_einsum("...j,kj->...k", q_unit, _left_product_matrix(self.q_ref, conjugate=True))
        rel = np.where(rel[:, 3:] < 0, -rel, rel)
        u = rel[:, :3]
        s = np.sqrt(_c_einsum("...i,...i->...", u, u))
        angle = 2.0 * np.arctan2(s, rel[:, 3])
        small = s < 1e-8
        if small.any():
            factor = np.where(small, 2.0 / np.maximum(rel[:, 3], 1e-300), angle / np.where(small, 1.0, s))
        else:
            factor = angle / s
        np.multiply(u, factor[:, None], out=out)

    def _pose7_trusted(self, six):
        """:meth:`to_pose7` of (Q, 6) rows, bitwise (exp_map's calls on the same layouts), in one frame."""
        v = six[:, 3:]
        theta = np.sqrt(_c_einsum("...i,...i->...", v, v))
        half = 0.5 * theta
        small = theta < 1e-6
        if small.any():
            k = np.where(small, 0.5 - theta**2 / 48.0, np.sin(half) / np.where(small, 1.0, theta))
        else:
            k = np.sin(half) / theta
        rel = np.empty((six.shape[0], 4))
        np.multiply(v, k[:, None], out=rel[:, :3])
        np.cos(half, out=rel[:, 3])
        q = _c_einsum("...j,kj->...k", rel, _left_product_matrix(self.q_ref))
        out = np.empty((six.shape[0], 7))
        out[:, :3] = six[:, :3]
        np.divide(q, np.sqrt(_c_einsum("...i,...i->...", q, q))[:, None], out=out[:, 3:])
        return out

    def _tangent_rows(self, rows, rate=None, first: int = 0, with_norms: bool = False):
        """:meth:`to_tangent` of pose rows (n, 7) that pass one fast test -- every number finite (``rate``'s
        too, if given), every quaternion unit to rounding -- or None (then the caller's named checks run).

        The same numbers as :meth:`to_tangent` (its normalization and log map, bitwise, a row's
        independent of the others); rows before ``first`` are only tested, and left unset in the result.
        ``with_norms``: ``(norms (n,), rows)``, the quaternions' norms the test computed beside them.
        """
        q = rows[:, 3:]
        n = np.sqrt(_c_einsum("...i,...i->...", q, q))
        if not (np.isfinite(rows).all() and (rate is None or np.isfinite(rate).all())
                and float(np.abs(n - 1.0).max()) <= UNIT_TOL_SILENT):
            return None
        out = np.empty((rows.shape[0], 6))
        if first < rows.shape[0]:
            out[first:, :3] = rows[first:, :3]
            self._log_rows(q[first:] / n[first:, None], out[first:, 3:])
        return (n, out) if with_norms else out

    def predict(self, t_query, include_noise: bool = True):
        """Mean pose (Q, 7) and variance (Q, 6) of position and tangent coordinates."""
        mean6, var6 = self.gmp.predict(t_query, include_noise)
        return self.to_pose7(mean6), var6

    def adapter(self, t_query, via_times, velocity_times=(), via_mask=None, *, prior: str = "additive",
                frame_phase: str = "time", merge: bool = False):
        """A :class:`PoseAdapter` for via-poses at ``via_times``.

        via_mask : ndarray of bool (V, 2), optional
            Per via-pose, whether it constrains [position, orientation].
        prior : {"additive", "frames"}
            See :class:`PoseAdapter` (``"frames"``: the frame-aware prior, step 5b).
        """
        return PoseAdapter(self, t_query, via_times, velocity_times, via_mask, prior=prior, frame_phase=frame_phase,
                           merge=merge)


@dataclass(frozen=True)
class PoseAnchor:
    """A run-time via-pose: time, pose (7,), and optionally the rate (6,) of
    the position and tangent coordinates there."""

    time: float
    pose: np.ndarray
    rate: np.ndarray | None = None


class PoseAdapter:
    """Pathwise adaptation of a :class:`PosePrimitive` to via-poses.

    Velocity via-points, when given, constrain the linear velocity (W, 3).

    ``prior="frames"`` (method step 5b, :mod:`drake_lfd.frame_prior` on SE(3)):
    each via-pose ``X'_i`` defines the rigid motion ``T_i = X'_i X_i^-1`` of the
    primitive's own mean pose ``X_i`` there (rotation only if the position is
    masked out, translation only if the orientation is); the mean pose
    trajectory is carried by the blended ``T(t)`` -- positions
    ``R(t) p(t) + b(t)``, orientations ``R(t) R_h(t)`` -- and the pathwise update
    (in position + tangent coordinates) corrects only what is left in the moving
    frame: the via-poses pulled back by ``T_i^-1`` are the mean's own, so it acts
    on the run-time anchor and velocity via-points alone. A goal turned by yaw
    thus turns the approach and the insertion with it, rather than only their
    end poses. Velocity via-points must then be at via-pose times.

    The blend's phase is in time by default (``frame_phase="time"``): the arc
    length of the *position* path does not measure the progress of a hand that
    turns in place (a grasp, an insertion), and a phase that stalls there
    compresses the turn into the translation that follows -- a fast rotation
    the arms' IK lags behind. ``"path"`` is selectable.
    """

    def __init__(self, pp: PosePrimitive, t_query, via_times, velocity_times=(), via_mask=None,
                 prior: str = "additive", frame_phase: str = "time", merge: bool = False):
        if prior not in PRIOR_MODES:
            raise DrakeLfdError(f"prior: expected one of {PRIOR_MODES}, got {prior!r}")
        self.prior_mode = prior
        self.pp = pp
        vt = np.asarray(via_times, dtype=float).reshape(-1)
        wt = np.asarray(velocity_times, dtype=float).reshape(-1)
        if via_mask is None:
            mask6 = np.ones((vt.size, 6), bool)
        else:
            via_mask = np.asarray(via_mask)
            if via_mask.shape != (vt.size, 2) or via_mask.dtype != bool:
                raise DrakeLfdError(f"via_mask: expected booleans of shape ({vt.size}, 2) [position, orientation], "
                                    f"got {via_mask.dtype} {via_mask.shape}")
            mask6 = np.repeat(via_mask, 3, axis=1)
        vel6 = np.zeros((wt.size, 6), bool)
        vel6[:, :3] = True
        self._ad = PathwiseAdapter(pp.gmp, t_query, vt, wt, mask6, vel6, merge=merge)
        if prior == "frames":
            self._init_frames(mask6, frame_phase)

    # ------------------------------------------------------------ frame-aware prior (step 5b)
    def _init_frames(self, mask6, phase):
        ad, gmp = self._ad, self.pp.gmp
        vt, wt = ad.via_times, ad.velocity_times
        if phase not in ("path", "time"):
            raise DrakeLfdError(f"frame_phase: expected 'path' or 'time', got {phase!r}")
        if vt.size == 0:
            raise DrakeLfdError("prior='frames' needs at least one via-pose (a frame)")
        order = np.argsort(vt, kind="stable")
        if np.any(np.diff(vt[order]) <= 0):
            raise DrakeLfdError("prior='frames': via_times must be distinct (each via-pose is one frame)")
        self._vel_knot = np.empty(wt.size, int)
        for j, tw in enumerate(wt):
            hit = np.flatnonzero(np.isclose(vt, tw, rtol=0.0, atol=1e-9 * max(1.0, float(np.ptp(vt)))))
            if hit.size == 0:
                raise DrakeLfdError(f"prior='frames': velocity time {tw:.6g} is not a via time")
            self._vel_knot[j] = hit[0]
        self._knot_order = order
        self._knots_sorted = bool(np.array_equal(order, np.arange(order.size)))
        self._mask_pos, self._mask_rot = mask6[:, 0], mask6[:, 3]
        self._all_pos, self._all_rot = bool(self._mask_pos.all()), bool(self._mask_rot.all())
        mean_six = gmp.predict(vt)[0]
        self._mean_six_via = mean_six                      # what every via-pose pulls back to
        self._plain_z7 = None
        mean7 = self.pp.to_pose7(mean_six)
        self._mean_p, self._mean_q = mean7[:, :3], mean7[:, 3:]
        self._mean_q_conj = quat_conjugate(self._mean_q)
        path = None
        if phase == "path":
            t0, t1 = gmp.t_span
            tp = np.linspace(t0, t1, 512)
            path = (tp, gmp.predict(tp)[0][:, :3])
        self._frame_path = path
        self._blend_knots = (vt[order], self._mean_p[order])
        self._blend = FrameBlend(*self._blend_knots, ad.t_query, path)

    def _frames_from_poses(self, poses7, norms=None):
        """Knot rotations (V, 3, 3), translations (V, 3) and quaternions (V, 4) from validated via-poses.

        ``norms`` (V,): the quaternions' norms when the caller's test found them unit to rounding
        (:func:`~drake_lfd.se3.as_unit_quaternions` would then only divide by them).
        """
        q_new = as_unit_quaternions(poses7[:, 3:], "via_poses quaternions") if norms is None else \
            poses7[:, 3:] / norms[:, None]
        qT = quat_multiply(q_new, self._mean_q_conj)
        if not self._all_rot:
            qT = np.where(self._mask_rot[:, None], qT, [0.0, 0.0, 0.0, 1.0])
        R = _scipy_matrix(qT)
        Rp = np.einsum("vij,vj->vi", R, self._mean_p)
        # A masked-out position keeps the mean's point fixed (the turn is about it).
        b = poses7[:, :3] - Rp if self._all_pos else \
            np.where(self._mask_pos[:, None], poses7[:, :3] - Rp, self._mean_p - Rp)
        return R, b, qT

    def _condition_frames(self, via_poses7, vel3, anchor6, norms=None):
        """The frame-aware adaptation: via-poses (V, 7), linear velocities (W, 3) or None, an Anchor in six or
        None; ``norms`` as for :meth:`_frames_from_poses`."""
        R, b, qT = self._frames_from_poses(via_poses7, norms)
        o = self._knot_order
        Ro, bo, qo = (R, b, qT) if self._knots_sorted else (R[o], b[o], qT[o])
        # The knots' pivots and rotation vectors once, for the grid and the anchor's times; the blend's
        # rates are not needed to carry a trajectory.
        knots = self._blend.knots_of(Ro, bo, qo)
        To = None
        if self._blend.phase != "time":
            # (a path phase evaluates the anchor's times on a blend of their own, from the transforms)
            To = np.zeros((Ro.shape[0], 4, 4))
            To[:, :3, :3], To[:, :3, 3], To[:, 3, 3] = Ro, bo, 1.0
        blended = self._blend.evaluate(To, qo, rates=False, knots=knots)
        vel6 = None
        if self._ad.velocity_times.size:
            vel6 = np.full((self._ad.velocity_times.size, 6), np.nan)
            vel6[:, :3] = np.einsum("wji,wj->wi", R[self._vel_knot], vel3)
        z_anchor = None
        if anchor6 is not None:
            z_anchor = self._pull_back_anchor(anchor6, To, qo, knots)
        if z_anchor is None and vel6 is None:
            # Without an anchor or rates the pulled-back targets are the mean's own, whatever the frames:
            # the residual trajectory is the same for every adaptation, made once.
            if self._plain_z7 is None:
                self._plain_z7 = self.pp.to_pose7(self._ad.condition_trusted(self._mean_six_via, None, None))
                self._plain_z7.flags.writeable = False
            z7 = self._plain_z7
        else:
            # Every target is made here from validated inputs: the adapter's trusted path (bitwise its condition).
            z7 = self.pp.to_pose7(self._ad.condition_trusted(self._mean_six_via, vel6, z_anchor))
        out = np.empty_like(z7)
        np.add(np.einsum("qij,qj->qi", blended.R, z7[:, :3]), blended.b, out=out[:, :3])
        quat = quat_multiply(blended.q, z7[:, 3:])
        # np.linalg.norm(quat, axis=1)'s own arithmetic (the square, the reduction, the root) without its overhead
        np.divide(quat, np.sqrt(np.add.reduce(quat * quat, axis=1, keepdims=True)), out=out[:, 3:])
        return out

    def _pull_back_anchor(self, anchor6, T, qT, knots=None):
        """An anchor (time, six, rate6) in world coordinates, pulled back to the moving frame.

        The pose is pulled back by ``T(t_a)^-1``; its rate by differencing the
        poses a short time either side, each pulled back by the transform at its
        own time (second-order accurate).
        """
        ta = check_anchor_time(self.pp.gmp, anchor6.time)
        six = np.asarray(anchor6.value, float).reshape(1, 6)
        if anchor6.velocity is None:
            times, sixes = np.array([ta]), six
        else:
            rate = np.asarray(anchor6.velocity, float).reshape(1, 6)
            dt = 1e-4 * max(float(np.ptp(self._ad.t_query)), 1e-6)
            times, sixes = np.array([ta, ta - dt, ta + dt]), np.vstack([six, six - dt * rate, six + dt * rate])
        bt = self._blend.evaluate_at(times, T, qT, knots)
        x7 = self.pp.to_pose7(sixes)
        p = np.einsum("pji,pj->pi", bt.R, x7[:, :3] - bt.b)
        q = quat_multiply(quat_conjugate(bt.q), x7[:, 3:])
        rows = np.concatenate([p, q], axis=1)
        z6 = self.pp._tangent_rows(rows)
        if z6 is None:
            z6 = self.pp.to_tangent(rows, "anchor.pose")                                # words the error
        if anchor6.velocity is None:
            return Anchor(ta, z6[0], None)
        return Anchor(ta, z6[0], (z6[2] - z6[1]) / (2.0 * dt))

    @property
    def predictive_variance(self):
        """The primitive's predictive variance given the via-poses (Q, 6), see
        :attr:`PathwiseAdapter.predictive_variance`; with ``prior="frames"``, in the
        moving frame (its position trace is the same in the world)."""
        return self._ad.predictive_variance

    @property
    def t_query(self):
        return self._ad.t_query

    @property
    def via_times(self) -> np.ndarray:
        return self._ad.via_times

    def residual_covariance(self, extra_times, anchor_time: float | None = None, anchor_velocity: bool = False):
        """:meth:`PathwiseAdapter.residual_covariance` of the six position + tangent dimensions.

        Its first three dimensions are the positions: extra position rows there
        (in the world frame) border the via-poses and the anchor of either prior.
        """
        return self._ad.residual_covariance(extra_times, anchor_time, anchor_velocity)

    @property
    def variance(self):
        """Posterior variance (Q, 6) of position and tangent coordinates."""
        return self._ad.variance

    @property
    def band_variance(self):
        """Display band (Q, 6), see :attr:`PathwiseAdapter.band_variance`."""
        return self._ad.band_variance

    @property
    def prior(self) -> np.ndarray:
        """The unadapted pose trajectory (Q, 7)."""
        return self.pp.to_pose7(self._ad.prior_mean)

    def condition(self, via_poses, velocity_values=None, anchor: "PoseAnchor | None" = None) -> np.ndarray:
        """Adapted poses (Q, 7) through the via-poses (V, 7); unit quaternions.

        ``anchor`` pins the trajectory to a pose (and a rate of change of the
        position/tangent coordinates) at a run-time instant, see
        :meth:`PathwiseAdapter.condition`.
        """
        V = self._ad.via_times.size
        P = np.asarray(via_poses, dtype=float)
        A = None if anchor is None else np.asarray(anchor.pose, dtype=float)
        rate = None if anchor is None or anchor.rate is None else np.asarray(anchor.rate, dtype=float)
        # Validated once: one isfinite and one norm test over the via-poses and the anchor's pose and rate
        # stacked; only a failure goes through the per-argument checks that word the error.
        frames = self.prior_mode == "frames"
        fast = None
        if P.shape == (V, 7) and (A is None or A.size == 7) and (rate is None or rate.shape == (6,)):
            rows = P if A is None else np.concatenate([P, A.reshape(1, 7)])
            # The frame-aware prior reads the via-poses as poses: only the anchor's row goes to the tangent space.
            fast = self.pp._tangent_rows(rows, rate, V if frames else 0, with_norms=True)
        six = fast[1] if fast is not None else self._checked_rows(P, A, anchor, rate, V)
        a6 = None
        if anchor is not None:
            ta = anchor.time if frames else check_anchor_time(self.pp.gmp, anchor.time)
            a6 = Anchor(ta, six[-1].copy(), rate)
            six = six[:V]
        vel = None
        if velocity_values is not None or self._ad.velocity_times.size:
            vel = np.full((self._ad.velocity_times.size, 6), np.nan)
            vv = np.asarray(velocity_values, dtype=float) if velocity_values is not None else None
            if vv is None or vv.shape != (self._ad.velocity_times.size, 3):
                raise DrakeLfdError(f"velocity_values: expected shape ({self._ad.velocity_times.size}, 3), "
                                    f"got {None if vv is None else vv.shape}")
            vel[:, :3] = vv
            if not np.all(np.isfinite(vv)):
                raise DrakeLfdError("velocity_values: contains NaN or inf")
        if frames:
            norms = fast[0][:V] if fast is not None else None
            return self._condition_frames(P, None if vel is None else vel[:, :3], a6, norms)
        if vel is None and self._ad.simple:
            # Everything the adapter would check is checked above (finite rows, the anchor's time);
            # its trusted path is the same arithmetic.
            return self.pp._pose7_trusted(self._ad.condition_trusted(six, None, a6))
        # (_pose7_trusted: to_pose7's arithmetic, bitwise, in one frame; the adapter's output is finite.)
        return self.pp._pose7_trusted(self._ad.condition(six, vel, a6))

    def _checked_rows(self, P, A, anchor, rate, V):
        """The per-argument checks of :meth:`condition`, each naming its argument: raises, or returns the
        tangent rows (the via-poses', then the anchor pose's) when only the fast test was too strict
        (quaternions a little off unit, normalized with a warning)."""
        six = self.pp.to_tangent(P, "via_poses")
        if six.shape[0] != V:
            raise DrakeLfdError(f"via_poses: expected {V} rows (one per via time), got shape {P.shape}")
        if anchor is None:
            return six
        if rate is not None and (rate.shape != (6,) or not np.all(np.isfinite(rate))):
            raise DrakeLfdError(f"anchor.rate: expected 6 finite numbers, got {anchor.rate!r}")
        return np.concatenate([six, self.pp.to_tangent(A.reshape(1, 7), "anchor.pose")])

    def condition_six(self, via_six, anchor: "Anchor | None" = None) -> np.ndarray:
        """Adapted poses (Q, 7) from via-points already in position + tangent rows (V, 6).

        For callers that map many poses to the tangent space in one call (the
        control tick); :meth:`condition` is the validating front door.
        """
        if self.prior_mode == "frames":
            if self._ad.velocity_times.size:
                raise DrakeLfdError("condition_six: this adapter has velocity via-points; use condition")
            via = np.asarray(via_six, float)
            if via.shape != (self._ad.via_times.size, 6) or not np.all(np.isfinite(via)):
                raise DrakeLfdError(f"via_six: expected finite rows of shape ({self._ad.via_times.size}, 6), "
                                    f"got {via.shape}")
            return self._condition_frames(self.pp.to_pose7(via), None, anchor)
        return self.pp.to_pose7(self._ad.condition(via_six, None, anchor))

    def condition_six_trusted(self, via_six, anchor: "Anchor | None" = None, out: np.ndarray | None = None):
        """:meth:`condition_six` without its checks, written into ``out`` (Q, 7) if given.

        The control tick's path (:class:`~drake_lfd.systems.lfd.PathwiseAdapter`):
        ``via_six`` (V, 6) and the anchor come from this package's own stages,
        finite and of the right shapes, so they are not checked again on every
        tick; the arithmetic is :meth:`condition_six`'s, bitwise
        (:meth:`PathwiseAdapter.condition_trusted`).
        """
        if self.prior_mode == "frames":
            if self._ad.velocity_times.size:
                raise DrakeLfdError("condition_six: this adapter has velocity via-points; use condition")
            poses = self._condition_frames(self.pp.to_pose7(np.asarray(via_six, float)), None, anchor)
            if out is None:
                return poses
            out[...] = poses
            return out
        six = self._ad.condition_trusted(via_six, None, anchor)
        return self.pp._pose7_trusted(six) if out is None else self.pp.to_pose7(six, out)

    def condition_tangent(self, via_poses, velocity_values=None, anchor=None) -> np.ndarray:
        """Like :meth:`condition` but returns the (Q, 6) position + tangent rows."""
        return self.pp.to_tangent(self.condition(via_poses, velocity_values, anchor), "trajectory")
