"""A time-varying rigid transform that carries a trajectory with its task frames (method step 5b).

When the via-points of an adaptation are *frames* (a position and an
orientation), the whole skill should move with them, not only the constrained
samples. The frame-aware prior maps the primitive's trajectory ``h(t)`` by a
rigid transform ``T(t) = (R(t), b(t))`` of SE(d), d = 2 or 3, that equals the
transform ``T_i`` moving the i-th via frame (``T_i = X'_i X_i^-1``: new frame
times the inverse of the frame the primitive has there) at each via time
``t_i``, and blends between consecutive ones:

* phase and weight, on the segment ``t_i <= t <= t_{i+1}``, with
  ``s(t) = (t - t_i) / (t_{i+1} - t_i)`` the fraction of its duration, in one
  of three ways (``phase`` of :class:`FrameBlend`):

  - ``"progress"`` (the default of the 2-D comparison): the weight is the
    trajectory's own progress along its path, counted through a window that
    closes at the via times,

    ``w(t) = L(t) / L(t_{i+1})``, ``L(t) = int_{t_i}^t rho(s(u)) |h'(u)| du``,
    ``rho(s) = q(min(s, 1 - s) / a)``, ``a = 1/3`` (:data:`PROGRESS_RAMP`),

    with ``q`` the quintic smooth step below: the window rises from 0 to 1
    over the first third of the segment's duration, stays 1 over the middle
    third and falls back to 0 over the last. Where it is 1 the frames carry
    the motion in proportion to the distance it travels -- the bend is spread
    evenly along the path, the least a time-varying rigid motion can deform a
    shape -- and its rate ``w' = rho(s) |h'| / L(t_{i+1})`` and second
    derivative are zero at both via times, where ``rho = rho' = 0``, and the
    rate is zero wherever the motion rests: the first and last
    strokes keep their direction in the turned frames however slowly they
    start or end;
  - ``"path"``: ``w = q(l)`` with ``l = (ell(t) - ell(t_i)) / (ell(t_{i+1}) - ell(t_i))``
    the fraction of the arc length ``ell(t) = int |h'|``: also at rest where the
    motion rests, but concentrated at mid-path, which bends a stroke that is
    straight at its ends (a peg's insertion) more than it need;
  - ``"time"``: ``w = q(s)``, the ``frame-blend`` reference's: the motion is
    deformed at its start and end by the clock, even while it barely moves;

  the quintic smooth step ``q(s) = 10 s^3 - 15 s^4 + 6 s^5`` has ``q(0) = 0``,
  ``q(1) = 1`` and ``q' = q'' = 0`` at both ends: in every phase, at a via time
  the transform is ``T_i`` and is not changing (to second order), so the
  trajectory there keeps the primitive's velocity and acceleration turned by
  ``R_i``. A segment along which the path does not move uses the time phase;
* rotation along the geodesic: ``R(t) = R_i Exp(w Log(R_i^T R_{i+1}))``
  (the shorter way round);
* translation about a pivot on the primitive's own chord,
  ``c(t) = (1 - w) h(t_i) + w h(t_{i+1})``, carried to the new chord
  ``c'(t) = (1 - w) T_i h(t_i) + w T_{i+1} h(t_{i+1})``:
  ``T(t) x = R(t) (x - c(t)) + c'(t)``, i.e. ``b(t) = c'(t) - R(t) c(t)``.
  Pivoting on the chord keeps a rotation from swinging the far side of the
  motion around a distant origin;
* before the first and after the last via time, ``T(t)`` is ``T_0`` and
  ``T_last``.

``T(t)`` is rigid at every ``t``; if every ``T_i`` is the same ``U``, then
``T(t) = U`` for all ``t`` (the output moves by exactly ``U``). Its rates are
``R' = R [Log(R_i^T R_{i+1})]_x w'`` and ``b' = c'' - R' c - R c'``, with
``c''`` meaning the rate of ``c'(t)``.

The pathwise update is then applied in the moving frame: targets are pulled
back by ``T(t)^-1`` to the primitive's coordinates, conditioned there (where the
kernel was learned) and the result pushed forward by ``T(t)``, so via-points are
met exactly and the result is exactly equivariant under a common rigid motion of
all the frames.

Everything that depends on times only (segments, ``w``, ``w'``, pivots) is
computed once, in :class:`FrameBlend`; :meth:`FrameBlend.evaluate` does the
per-adaptation part: a few vectorized operations on (Q, d) arrays.
"""

from __future__ import annotations

import math

import numpy as np

from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import exp_map, log_map, quat_multiply

_IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])

#: The blend's phases (:class:`FrameBlend`, module docstring).
FRAME_PHASES = ("progress", "path", "time")

#: Fraction of a segment's duration over which the ``"progress"`` phase's window opens (and closes).
PROGRESS_RAMP = 1.0 / 3.0


def check_frame_phase(phase) -> str:
    """``phase`` if it is one of :data:`FRAME_PHASES`, else a :class:`DrakeLfdError`."""
    if phase not in FRAME_PHASES:
        raise DrakeLfdError(f"frame_phase: expected one of {FRAME_PHASES}, got {phase!r}")
    return phase


def quintic(s):
    """The quintic smooth step ``10 s^3 - 15 s^4 + 6 s^5`` of ``s`` clipped to [0, 1]."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return s**3 * (10.0 + s * (-15.0 + 6.0 * s))


def quintic_rate(s):
    """``d/ds`` of :func:`quintic`: ``30 s^2 (1 - s)^2``, zero outside [0, 1]."""
    s = np.asarray(s, dtype=float)
    inside = (s >= 0.0) & (s <= 1.0)
    return np.where(inside, 30.0 * s**2 * (1.0 - s) ** 2, 0.0)


def _hat(v):
    """Skew matrices (..., 3, 3) of vectors (..., 3)."""
    z = np.zeros(v.shape[:-1])
    return np.stack([np.stack([z, -v[..., 2], v[..., 1]], -1),
                     np.stack([v[..., 2], z, -v[..., 0]], -1),
                     np.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _quat_to_matrix(q):
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4): each product formed once, written in place."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz, xw, yw, zw = x * y, x * z, y * z, x * w, y * w, z * w
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (yy + zz)
    R[..., 0, 1] = 2 * (xy - zw)
    R[..., 0, 2] = 2 * (xz + yw)
    R[..., 1, 0] = 2 * (xy + zw)
    R[..., 1, 1] = 1 - 2 * (xx + zz)
    R[..., 1, 2] = 2 * (yz - xw)
    R[..., 2, 0] = 2 * (xz - yw)
    R[..., 2, 1] = 2 * (yz + xw)
    R[..., 2, 2] = 1 - 2 * (xx + yy)
    return R


def _matrix_to_quat(R):
    """Unit quaternions (K, 4) of rotation matrices (K, 3, 3) (Shepperd's method)."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    out = np.empty((R.shape[0], 4))
    for k, m in enumerate(R):
        tr = np.trace(m)
        if tr > 0:
            s = 2.0 * np.sqrt(1.0 + tr)
            out[k] = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
        else:
            i = int(np.argmax(np.diag(m)))
            j, l = (i + 1) % 3, (i + 2) % 3
            s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[l, l])
            q = np.empty(4)
            q[i] = 0.25 * s
            q[j] = (m[j, i] + m[i, j]) / s
            q[l] = (m[l, i] + m[i, l]) / s
            q[3] = (m[l, j] - m[j, l]) / s
            out[k] = q
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def check_transforms(transforms, n: int, d: int, name: str = "frames") -> np.ndarray:
    """Validate ``n`` homogeneous rigid transforms of SE(d): shape (n, d+1, d+1).

    Raises
    ------
    DrakeLfdError
        On a wrong shape, NaN or inf, or a block that is not a rotation.
    """
    T = np.asarray(transforms, dtype=float)
    if T.shape != (n, d + 1, d + 1):
        raise DrakeLfdError(f"{name}: expected {n} homogeneous transforms of shape ({n}, {d + 1}, {d + 1}), "
                            f"got {T.shape}")
    if not np.isfinite(T).all():
        raise DrakeLfdError(f"{name}: contains NaN or inf")
    if d == 2 and n <= 16:
        # A handful of planar frames: plain floats, no array temporaries (this runs on every adaptation).
        for (a, b, _), (c, e, _), (z0, z1, one) in T.tolist():
            if abs(e - a) > 1e-6 or abs(b + c) > 1e-6 or abs(a * a + c * c - 1.0) > 1e-6:
                raise DrakeLfdError(f"{name}: the upper-left 2x2 blocks must be rotations (orthonormal, det +1)")
            if abs(z0) > 1e-12 or abs(z1) > 1e-12 or abs(one - 1.0) > 1e-12:
                raise DrakeLfdError(f"{name}: the last row of each transform must be (0, ..., 0, 1)")
        return T
    R = T[:, :d, :d]
    # Orthonormal with det +1 (this runs on every adaptation: no LAPACK, no (n, d, d) temporaries in 2-D).
    if d == 2:
        c, s = R[:, 0, 0], R[:, 1, 0]
        err = max(np.abs(R[:, 1, 1] - c).max(), np.abs(R[:, 0, 1] + s).max(), np.abs(c * c + s * s - 1.0).max())
        bad = err > 1e-6
    else:
        gram = np.swapaxes(R, 1, 2) @ R
        gram[:, range(d), range(d)] -= 1.0
        det = np.einsum("ki,ki->k", np.cross(R[:, :, 0], R[:, :, 1]), R[:, :, 2])
        bad = np.abs(gram).max(initial=0.0) > 1e-6 or (det < 0).any()
    if bad:
        raise DrakeLfdError(f"{name}: the upper-left {d}x{d} blocks must be rotations (orthonormal, det +1)")
    last = T[:, d, :]
    if np.abs(last[:, :d]).max(initial=0.0) > 1e-12 or np.abs(last[:, d] - 1.0).max(initial=0.0) > 1e-12:
        raise DrakeLfdError(f"{name}: the last row of each transform must be (0, ..., 0, 1)")
    return T


def se2(x: float, y: float, theta: float) -> np.ndarray:
    """Homogeneous 3x3 transform of a planar frame: rotation ``theta``, origin ``(x, y)``."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, x], [s, c, y], [0.0, 0.0, 1.0]])


def _progress_window(knot_times, times, ramp):
    """The ``"progress"`` phase's window ``rho(s(t))`` at ``times``: zero outside the knots' span."""
    kt = knot_times
    seg = np.clip(np.searchsorted(kt, times, side="right") - 1, 0, kt.size - 2)
    s = (times - kt[seg]) / (kt[seg + 1] - kt[seg])
    return quintic(np.minimum(s, 1.0 - s) / ramp)


class BlendedTransforms:
    """``T(t)`` and its rate on one time array: ``x = R h + b``, ``x' = R' h + R h' + b'``.

    Attributes
    ----------
    R, Rdot : ndarray (P, d, d)
    b, bdot : ndarray (P, d)
    q : ndarray (P, 4) or None
        In 3-D, ``R`` as unit quaternions (x, y, z, w), for carrying orientations.
    """

    __slots__ = ("R", "Rdot", "b", "bdot", "q")

    def __init__(self, R, b, Rdot, bdot, q=None):
        self.R, self.b, self.Rdot, self.bdot, self.q = R, b, Rdot, bdot, q

    def apply(self, h):
        """Points (P, d) pushed forward: ``R h + b``."""
        return np.einsum("pij,pj->pi", self.R, h) + self.b

    def apply_rate(self, h, hdot):
        """Rates (P, d) pushed forward: ``R' h + R h' + b'``."""
        return np.einsum("pij,pj->pi", self.Rdot, h) + np.einsum("pij,pj->pi", self.R, hdot) + self.bdot

    def pull_back(self, x):
        """Points (P, d) pulled back: ``R^T (x - b)``."""
        return np.einsum("pji,pj->pi", self.R, x - self.b)

    def pull_back_rate(self, z, xdot):
        """Rates (P, d) pulled back, given the pulled-back points z: ``R^T (x' - R' z - b')``."""
        return np.einsum("pji,pj->pi", self.R, xdot - np.einsum("pij,pj->pi", self.Rdot, z) - self.bdot)

    def covariance(self, var):
        """Per-coordinate variances (P, d) in the carried frame -> world covariances (P, d, d)."""
        return np.einsum("pij,pj,pkj->pik", self.R, var, self.R)


def _as_complex(points):
    """(P, 2) real points as (P,) complex numbers ``x + i y`` (a view when possible)."""
    return np.ascontiguousarray(points, dtype=float).view(complex)[:, 0]


def _as_real(z):
    """(P,) complex numbers as (P, 2) real points (a view)."""
    return np.ascontiguousarray(z).view(float).reshape(-1, 2)


class _Planar(BlendedTransforms):
    """:class:`BlendedTransforms` for d = 2 in complex form: a rotation is ``e = exp(i phi)``,
    so the per-adaptation work is a few element-wise products on (P,) arrays."""

    __slots__ = ("_bdotc", "_lazy", "_rate", "bc", "e")

    def __init__(self, e, rate, bc, bdotc, lazy=None):
        self.e, self._rate, self.bc, self._bdotc, self._lazy = e, rate, bc, bdotc, lazy

    def _rates(self):
        # The rates are only needed to pull back or push forward velocities: computed on first use.
        step, chord, wdot, cc, cdotc = self._lazy
        self._rate = wdot * step
        self._bdotc = chord * wdot - self.e * (1j * self._rate * cc + cdotc)
        self._lazy = None

    @property
    def rate(self):
        if self._lazy is not None:
            self._rates()
        return self._rate

    @property
    def bdotc(self):
        if self._lazy is not None:
            self._rates()
        return self._bdotc

    @property
    def R(self):
        c, s = self.e.real, self.e.imag
        return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)

    @property
    def Rdot(self):
        c, s = self.e.real, self.e.imag
        return self.rate[:, None, None] * np.stack([np.stack([-s, -c], -1), np.stack([c, -s], -1)], -2)

    @property
    def b(self):
        return _as_real(self.bc)

    @property
    def bdot(self):
        return _as_real(self.bdotc)

    def apply(self, h):
        return _as_real(self.e * _as_complex(h) + self.bc)

    def apply_rate(self, h, hdot):
        return _as_real(self.e * (1j * self.rate * _as_complex(h) + _as_complex(hdot)) + self.bdotc)

    def pull_back(self, x):
        return _as_real(np.conj(self.e) * (_as_complex(x) - self.bc))

    def pull_back_rate(self, z, xdot):
        return _as_real(np.conj(self.e) * (_as_complex(xdot) - self.bdotc) - 1j * self.rate * _as_complex(z))

    def covariance(self, var):
        c, s = self.e.real, self.e.imag
        out = np.empty(c.shape + (2, 2))
        out[:, 0, 0] = c * c * var[:, 0] + s * s * var[:, 1]
        out[:, 1, 1] = s * s * var[:, 0] + c * c * var[:, 1]
        out[:, 0, 1] = out[:, 1, 0] = c * s * (var[:, 0] - var[:, 1])
        return out


class FrameBlend:
    """The time-varying rigid transform of the module docstring, on fixed times.

    Parameters
    ----------
    knot_times : ndarray (K,)
        Strictly increasing via times at which the transforms are given.
    pivots : ndarray (K, d)
        The carried trajectory at the knot times, ``h(t_i)`` (d = 2 or 3).
    times : ndarray (P,)
        Where ``T(t)`` is evaluated (e.g. the query grid, or the via rows).
    path : (ndarray (N,), ndarray (N, d)), optional
        The carried trajectory sampled densely (times, points), for the phases
        that follow its progress. Without it the phase is in time.
    phase : {"path", "progress", "time"}
        How the weight runs on each segment (module docstring); ``"path"`` and
        ``"progress"`` need ``path``.
    ramp : float
        With ``phase="progress"``: the fraction of each segment's duration over
        which the window opens and closes, in (0, 1/2].

    Raises
    ------
    DrakeLfdError
        If the knot times are not finite and strictly increasing, or shapes disagree.
    """

    def __init__(self, knot_times, pivots, times, path=None, phase: str = "path", ramp: float = PROGRESS_RAMP):
        kt = np.asarray(knot_times, dtype=float).reshape(-1)
        piv = np.asarray(pivots, dtype=float)
        if kt.size == 0 or not np.all(np.isfinite(kt)) or np.any(np.diff(kt) <= 0):
            raise DrakeLfdError(f"knot_times: expected finite, strictly increasing times, got {kt}")
        if piv.shape not in ((kt.size, 2), (kt.size, 3)) or not np.all(np.isfinite(piv)):
            raise DrakeLfdError(f"pivots: expected finite points of shape ({kt.size}, 2 or 3), got {piv.shape}")
        check_frame_phase(phase)
        if not (isinstance(ramp, (int, float)) and 0.0 < ramp <= 0.5):
            raise DrakeLfdError(f"ramp: expected a fraction in (0, 0.5], got {ramp!r}")
        t = np.asarray(times, dtype=float).reshape(-1)
        self.knot_times, self.pivots, self.times = kt, piv, t
        self.d = piv.shape[1]
        self.phase = phase if path is not None else "time"
        self._path, self._ramp = path, ramp
        K = kt.size
        if K == 1:
            self._seg = np.zeros(t.size, int)
            self._w = np.zeros(t.size)
            self._wdot = np.zeros(t.size)
            self._nxt = self._seg
        else:
            seg = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, K - 2)
            span = kt[seg + 1] - kt[seg]
            s, sdot = (t - kt[seg]) / span, 1.0 / span
            w, wdot = quintic(s), quintic_rate(s) * sdot
            if self.phase != "time":
                w, wdot = self._path_weight(kt, seg, t, w, wdot, path, piv.shape[1], self.phase, float(ramp))
            self._seg, self._nxt = seg, seg + 1
            self._w, self._wdot = w, wdot
        # c(t) = W @ h(t_knots) and its rate Wd @ h(t_knots): (1 - w) on the segment's first
        # knot and w on its second, so every interpolation below is one small matrix product.
        rows = np.arange(t.size)
        self._W = np.zeros((t.size, K))
        self._Wd = np.zeros((t.size, K))
        np.add.at(self._W, (rows, self._seg), 1.0 - self._w)
        np.add.at(self._W, (rows, self._nxt), self._w)
        np.add.at(self._Wd, (rows, self._seg), -self._wdot)
        np.add.at(self._Wd, (rows, self._nxt), self._wdot)
        self._c = self._W @ piv                          # pivot c(t) (P, d)
        self._cdot = self._Wd @ piv                      # its rate
        if self.d == 2:
            self._cc, self._cdotc = _as_complex(self._c), _as_complex(self._cdot)
            self._Wc, self._Wdc = self._W.astype(complex), self._Wd.astype(complex)
            self._pivc = [complex(x, y) for x, y in piv]

    @staticmethod
    def _path_weight(kt, seg, t, w_time, wdot_time, path, d, phase, ramp):
        """The weight and its rate along the path (``"path"``, ``"progress"``; module docstring)."""
        tp, hp = (np.asarray(a, dtype=float) for a in path)
        if tp.ndim != 1 or hp.shape != (tp.size, d) or tp.size < 2 or np.any(np.diff(tp) <= 0) \
                or not (np.all(np.isfinite(tp)) and np.all(np.isfinite(hp))):
            raise DrakeLfdError(f"path: expected increasing finite times (N,) and points (N, {d}), "
                                f"got {tp.shape} and {hp.shape}")
        step = np.linalg.norm(np.diff(hp, axis=0), axis=1)
        dt = np.diff(tp)
        inside = (t >= tp[0]) & (t <= tp[-1])
        idx = np.clip(np.searchsorted(tp, t, side="right") - 1, 0, tp.size - 2)
        raw_rate = np.where(inside, step[idx] / dt[idx], 0.0)     # |h'| at t (chord speed of its step)
        if phase == "progress":
            # Each step of the dense path counts with the window at its midpoint (in its segment);
            # the rate uses the window at t itself, so that it is exactly zero at the via times.
            step = step * _progress_window(kt, 0.5 * (tp[1:] + tp[:-1]), ramp)
            rate_t = _progress_window(kt, t, ramp) * raw_rate
        else:
            rate_t = raw_rate
        # The counted length is piecewise linear between the samples.
        ell = np.concatenate([[0.0], np.cumsum(step)])
        ell_t = np.interp(t, tp, ell)
        ell_k = np.interp(kt, tp, ell)
        span = ell_k[seg + 1] - ell_k[seg]
        moving = span > 1e-9 * max(ell[-1], 1e-300)
        safe = np.where(moving, span, 1.0)
        frac = np.clip((ell_t - ell_k[seg]) / safe, 0.0, 1.0)
        if phase == "path":
            w, wdot = quintic(frac), quintic_rate(frac) * rate_t / safe
        else:
            w, wdot = frac, rate_t / safe
        return np.where(moving, w, w_time), np.where(moving, wdot, wdot_time)

    def knots(self, transforms, quaternions=None):
        """In 3-D, what :meth:`evaluate` derives from the knot transforms alone, to share between evaluations
        of one set of knots on several time arrays (:meth:`evaluate_at`): the knots' quaternions, the carried
        pivots ``T_i h(t_i)`` and the segments' rotation vectors."""
        T = np.asarray(transforms, dtype=float)
        return self.knots_of(T[:, :3, :3], T[:, :3, 3], quaternions)

    def knots_of(self, rotations, translations, quaternions=None):
        """:meth:`knots` from the knot transforms' rotations (K, 3, 3) and translations (K, 3)."""
        K = self.knot_times.size
        Rk, bk = rotations, translations
        new_piv = np.einsum("kij,kj->ki", Rk, self.pivots) + bk          # T_i h(t_i)
        qk = _matrix_to_quat(Rk) if quaternions is None else np.asarray(quaternions, dtype=float)
        omega = np.zeros((max(K - 1, 1), 3))
        if K > 1:
            rel = quat_multiply(np.concatenate([-qk[:-1, :3], qk[:-1, 3:]], 1), qk[1:])
            omega = log_map(rel, _IDENTITY_Q)
        return new_piv, qk, omega

    def evaluate_at(self, times, transforms, quaternions=None, knots=None) -> BlendedTransforms:
        """``T(t)`` without its rate (``Rdot``, ``bdot`` None) at a few other times, in 3-D: the numbers of
        ``FrameBlend(knot_times, pivots, times, path, phase).evaluate(...)``, bitwise, without building the
        blend (its weight matrices are two entries a row); ``knots`` from :meth:`knots` if the caller has them."""
        t = np.asarray(times, dtype=float).reshape(-1)
        if self.phase != "time" or self.d != 3:
            return FrameBlend(self.knot_times, self.pivots, t, self._path, self.phase, self._ramp).evaluate(
                transforms, quaternions)
        kt, K = self.knot_times, self.knot_times.size
        rows = np.arange(t.size)
        W = np.zeros((t.size, K))
        if K == 1:
            seg, w = np.zeros(t.size, int), np.zeros(t.size)
            W[rows, seg] += 1.0 - w
            W[rows, seg] += w
        else:
            seg = np.clip(np.searchsorted(kt, t, side="right") - 1, 0, K - 2)
            span = kt[seg + 1] - kt[seg]
            w = quintic((t - kt[seg]) / span)
            W[rows, seg] += 1.0 - w
            W[rows, seg + 1] += w
        new_piv, qk, omega = self.knots(transforms, quaternions) if knots is None else knots
        R, q, _ = self._rotations(qk, omega, seg, w)
        b = W @ new_piv - np.einsum("pij,pj->pi", R, W @ self.pivots)
        return BlendedTransforms(R, b, None, None, q)

    @staticmethod
    def _rotations(qk, omega, seg, w):
        """``R(t)`` (P, 3, 3) and its quaternions (P, 4): the knot's rotation turned by ``w`` of its segment's."""
        om = omega[np.minimum(seg, omega.shape[0] - 1)] * (qk.shape[0] > 1)
        q = exp_map(w[:, None] * om, _IDENTITY_Q)
        q = quat_multiply(qk[seg], q)
        return _quat_to_matrix(q), q, om

    def evaluate(self, transforms, quaternions=None, rates: bool = True, knots=None) -> BlendedTransforms:
        """``T(t)`` and its rate for knot transforms (K, d+1, d+1) (validated by the caller).

        ``quaternions`` (K, 4), in 3-D: the knots' rotations, when the caller has
        them (they are then not recovered from the matrices). ``rates=False``:
        ``Rdot`` and ``bdot`` are None (not computed). ``knots``: from
        :meth:`knots`, when the caller shares them with :meth:`evaluate_at`.
        """
        d, K = self.d, self.knot_times.size
        T = np.asarray(transforms, dtype=float)
        if d == 2:
            # K is a handful of via frames: plain floats are cheaper than tiny arrays here.
            ang = [math.atan2(T[0, 1, 0], T[0, 0, 0])]
            for k in range(1, K):
                a = math.atan2(T[k, 1, 0], T[k, 0, 0])
                ang.append(ang[-1] + (a - ang[-1] + math.pi) % (2.0 * math.pi) - math.pi)  # shorter way round
            piv = self._pivc
            new_piv = [complex(math.cos(a), math.sin(a)) * piv[k] + complex(T[k, 0, 2], T[k, 1, 2])
                       for k, a in enumerate(ang)]
            if K == 2:
                # One segment (a start and a goal frame): scalars times (P,) arrays, no matrix products.
                step, chord = ang[1] - ang[0], new_piv[1] - new_piv[0]
                e = np.exp((1j * step) * self._w + 1j * ang[0])
                bc = (chord * self._w + new_piv[0]) - e * self._cc
                return _Planar(e, None, bc, None, (step, chord, self._wdot, self._cc, self._cdotc))
            new_piv = np.array(new_piv)
            ang = np.array(ang)
            phi, rate = self._W @ ang, self._Wd @ ang
            e = np.exp(1j * phi)
            bc = self._Wc @ new_piv - e * self._cc
            bdotc = self._Wdc @ new_piv - e * (1j * rate * self._cc + self._cdotc)
            return _Planar(e, rate, bc, bdotc)
        new_piv, qk, omega = self.knots(T, quaternions) if knots is None else knots
        seg, w, wdot = self._seg, self._w, self._wdot
        R, q, om = self._rotations(qk, omega, seg, w)
        b = self._W @ new_piv - np.einsum("pij,pj->pi", R, self._c)
        if not rates:
            return BlendedTransforms(R, b, None, None, q)
        Rdot = R @ _hat(om * wdot[:, None])
        bdot = self._Wd @ new_piv - np.einsum("pij,pj->pi", Rdot, self._c) - np.einsum("pij,pj->pi", R, self._cdot)
        return BlendedTransforms(R, b, Rdot, bdot, q)


class PlanarFramePair:
    """The frame-aware update for two planar frames, fused: ``x(t) = T(t) [h(t) + G (T_i^-1 y - h(T))]``.

    The common case of the 2-D comparison -- a start and a goal frame, every row
    constrained -- done in complex arithmetic, with everything that does not
    depend on the new frames stored here: per adaptation, the targets are
    pulled back with a few float operations, the correction is one complex
    matrix-vector product, and the push-forward by ``T(t)`` (a cosine and a sine
    on the grid, and one more small product for the moving pivot) is fused with it. The same equations as the general path of
    :class:`~drake_lfd.pathwise.PathwiseAdapter` (targets pulled back by
    ``T_i^-1``, :meth:`FrameBlend.evaluate`, :meth:`BlendedTransforms.apply`),
    to rounding.

    Parameters
    ----------
    blend : FrameBlend
        On the query grid, with d = 2 and two knots.
    base : ndarray (Q, 2)
        The carried trajectory ``h`` on the grid.
    gains : ndarray (2, Q, r)
        Per dimension, the gain ``G`` on the rows: the position rows in time
        order, then the velocity rows in time order.
    base_rows : ndarray (2, r)
        ``h`` (or its rate) at the rows.
    knot_order : ndarray (2,)
        The caller's via index of the first and second knot (time order).
    velocity_knots : ndarray (W,)
        For each velocity row in the caller's order, the via index whose
        transform pulls it back (its time is that via time, where ``T' = 0``).
    velocity_order : ndarray (W,)
        The caller's velocity index of each velocity row, in time order.
    """

    def __init__(self, blend: FrameBlend, base, gains, base_rows, knot_order, velocity_knots, velocity_order):
        if blend.d != 2 or blend.knot_times.size != 2:
            raise DrakeLfdError("PlanarFramePair: expected a planar blend with two knots")
        G = np.asarray(gains, dtype=float)
        Q, r = G.shape[1], G.shape[2]
        nw = len(velocity_order)
        if G.shape[0] != 2 or r != 2 + nw or np.shape(base) != (Q, 2) or np.shape(base_rows) != (2, r):
            raise DrakeLfdError(f"PlanarFramePair: gains {G.shape}, base {np.shape(base)} and base rows "
                                f"{np.shape(base_rows)} do not describe {2 + nw} rows on one grid")
        # One real product does both dimensions and adds h - c, the carried trajectory about the moving
        # pivot (what T(t) rotates): the gains interleaved (x, y per sample; x-rows, y-rows, then a
        # column for h - c against a constant 1), so that the result read as complex numbers is
        # h - c + G r, as x + i y.
        gains2 = np.zeros((Q, 2, 2 * r + 1))
        gains2[:, 0, :r], gains2[:, 1, r:2 * r] = G[0], G[1]
        gains2[:, :, -1] = np.asarray(base, dtype=float) - blend._c
        self._gains = gains2.reshape(2 * Q, 2 * r + 1)
        self._base_rows = np.asarray(base_rows, dtype=float).reshape(-1).tolist()
        # The pivot's new chord (1 - w) q0 + w q1 as one more interleaved product.
        chord2 = np.zeros((Q, 2, 4))
        chord2[:, 0, 0] = chord2[:, 1, 1] = 1.0 - blend._w
        chord2[:, 0, 2] = chord2[:, 1, 3] = blend._w
        self._chord = chord2.reshape(2 * Q, 4)
        self._w = blend._w
        self._piv = blend._pivc
        self._order = [int(k) for k in knot_order]
        self._vel = [(int(j), int(velocity_knots[j])) for j in velocity_order]
        # Scratch for the rotation angle and e^{i angle} (never returned, so reused across calls).
        self._angle = np.empty(Q)
        self._turn = np.empty(Q, complex)

    def condition(self, T, y, velocity=None) -> np.ndarray:
        """The adapted trajectory (Q, 2) for *validated* transforms (2, 3, 3), targets (2, 2), velocities (W, 2).

        Arrays or nested lists, in the caller's via order. Nothing is checked
        here: :meth:`PathwiseAdapter.condition <drake_lfd.pathwise.PathwiseAdapter.condition>`
        validates and then calls this; a caller that built its inputs from
        validated frames may call it directly (the same output, bit for bit).
        """
        Tl = T.tolist() if isinstance(T, np.ndarray) else T
        yl = y.tolist() if isinstance(y, np.ndarray) else y
        rot = []
        for (c, ms, bx), (s, _, by), _ in Tl:
            rot.append((c, s, bx, by))
        zx, zy = [], []
        for k in self._order:                                    # position rows: R_i^T (y_i - b_i)
            c, s, bx, by = rot[k]
            dx, dy = yl[k][0] - bx, yl[k][1] - by
            zx.append(c * dx + s * dy)
            zy.append(c * dy - s * dx)
        if self._vel:
            vl = velocity.tolist() if isinstance(velocity, np.ndarray) else velocity
            for j, k in self._vel:                               # velocity rows: R_i^T v (T' = 0 there)
                c, s, _, _ = rot[k]
                vx, vy = vl[j]
                zx.append(c * vx + s * vy)
                zy.append(c * vy - s * vx)
        resid = [a - b for a, b in zip(zx + zy, self._base_rows)]
        resid.append(1.0)
        # The blend's knots: angles (the shorter way round), and the pivots carried to the new chord.
        k0, k1 = self._order
        c0, s0, bx0, by0 = rot[k0]
        c1, s1, bx1, by1 = rot[k1]
        a0 = math.atan2(s0, c0)
        a1 = math.atan2(s1, c1)
        step = (a1 - a0 + math.pi) % (2.0 * math.pi) - math.pi
        # Rotations from their angles, as FrameBlend.evaluate: unit even if the matrices are only nearly so.
        q0 = complex(math.cos(a0), math.sin(a0)) * self._piv[0] + complex(bx0, by0)
        q1 = complex(math.cos(a0 + step), math.sin(a0 + step)) * self._piv[1] + complex(bx1, by1)
        # x = R(t) (h - c + G r) + c'(t), R(t) = e^{i (a0 + step w)}, c' = (1 - w) q0 + w q1.
        angle, turn = self._angle, self._turn
        np.multiply(self._w, step, out=angle)
        angle += a0
        np.cos(angle, out=turn.real)
        np.sin(angle, out=turn.imag)
        z = self._gains.dot(resid).view(complex)
        z *= turn
        z += self._chord.dot([q0.real, q0.imag, q1.real, q1.imag]).view(complex)
        return z.view(float).reshape(-1, 2)
