"""6-D pose primitives: position plus orientation in a tangent space (DESIGN.md step 6).

Poses are ``(N, 7)`` rows ``x, y, z, qx, qy, qz, qw``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_lfd.errors import DrakeLfdError
from drake_lfd.model_file import ModelFileError, prefixed, read_model, sub, take, write_model
from drake_lfd.pathwise import Anchor, PathwiseAdapter
from drake_lfd.primitive import GaussianMovementPrimitive
from drake_lfd.se3 import as_unit_quaternions, exp_map, hemisphere_continuous, log_map, mean_rotation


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

    def to_pose7(self, six: np.ndarray) -> np.ndarray:
        """(Q, 6) position + tangent rows -> (Q, 7) pose rows."""
        return np.concatenate([six[:, :3], exp_map(six[:, 3:], self.q_ref)], axis=1)

    def to_tangent(self, poses: np.ndarray, name: str = "poses") -> np.ndarray:
        """(V, 7) pose rows -> (V, 6) position + tangent rows (validated)."""
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 7:
            raise DrakeLfdError(f"{name}: expected shape (V, 7) rows x,y,z,qx,qy,qz,qw, got {poses.shape}")
        if not np.all(np.isfinite(poses)):
            raise DrakeLfdError(f"{name}: contains NaN or inf")
        q = as_unit_quaternions(poses[:, 3:], f"{name} quaternions")
        return np.concatenate([poses[:, :3], log_map(q, self.q_ref)], axis=1)

    def predict(self, t_query, include_noise: bool = True):
        """Mean pose (Q, 7) and variance (Q, 6) of position and tangent coordinates."""
        mean6, var6 = self.gmp.predict(t_query, include_noise)
        return self.to_pose7(mean6), var6

    def adapter(self, t_query, via_times, velocity_times=(), via_mask=None):
        """A :class:`PoseAdapter` for via-poses at ``via_times``.

        via_mask : ndarray of bool (V, 2), optional
            Per via-pose, whether it constrains [position, orientation].
        """
        return PoseAdapter(self, t_query, via_times, velocity_times, via_mask)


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
    """

    def __init__(self, pp: PosePrimitive, t_query, via_times, velocity_times=(), via_mask=None):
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
        self._ad = PathwiseAdapter(pp.gmp, t_query, vt, wt, mask6, vel6)

    @property
    def t_query(self):
        return self._ad.t_query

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
        six = self.pp.to_tangent(via_poses, "via_poses")
        a6 = None
        if anchor is not None:
            a6 = Anchor(anchor.time, self.pp.to_tangent(np.asarray(anchor.pose, float).reshape(1, 7), "anchor.pose")[0],
                        None if anchor.rate is None else np.asarray(anchor.rate, float))
        vel = None
        if velocity_values is not None or self._ad.velocity_times.size:
            vel = np.full((self._ad.velocity_times.size, 6), np.nan)
            vv = np.asarray(velocity_values, dtype=float) if velocity_values is not None else None
            if vv is None or vv.shape != (self._ad.velocity_times.size, 3):
                raise DrakeLfdError(f"velocity_values: expected shape ({self._ad.velocity_times.size}, 3), "
                                    f"got {None if vv is None else vv.shape}")
            vel[:, :3] = vv
        return self.pp.to_pose7(self._ad.condition(six, vel, a6))

    def condition_six(self, via_six, anchor: "Anchor | None" = None) -> np.ndarray:
        """Adapted poses (Q, 7) from via-points already in position + tangent rows (V, 6).

        For callers that map many poses to the tangent space in one call (the
        control tick); :meth:`condition` is the validating front door.
        """
        return self.pp.to_pose7(self._ad.condition(via_six, None, anchor))

    def condition_tangent(self, via_poses, velocity_values=None, anchor=None) -> np.ndarray:
        """Like :meth:`condition` but returns the (Q, 6) position + tangent rows."""
        return self.pp.to_tangent(self.condition(via_poses, velocity_values, anchor), "trajectory")
