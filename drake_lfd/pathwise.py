"""Zero-shot pathwise adaptation of a primitive to via-points (paper eq. 7-8).

The pathwise (Matheron) update
``h_post(t) = h(t) + K(t, T) K(T, T)^-1 (y - h(T))`` moves the primitive's
trajectory ``h`` (its mean, or a sample) with ``K`` the *learned* kernel.
Only the via-point *times* enter the factorization, so it is computed once
per set of times and every new target costs a matrix-vector product.  The
demonstrations' posterior covariance is deliberately not used as ``K``:
along a densely sampled demo it is nearly singular and its correlations are
short, so every correction would become a spike at the via-point.

Via-points may constrain any subset of dimensions and may constrain the time
derivative (a velocity, i.e. a heading and speed) through the kernel's
derivatives (:mod:`drake_lfd.kernels`).  The adapter works on any object with
the primitive's kernel interface (:class:`~drake_lfd.primitive.GaussianMovementPrimitive`
and its variants); it does not import it.
"""

from __future__ import annotations

import bisect
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from drake_lfd.errors import DrakeLfdError
from drake_lfd.frame_prior import FrameBlend, PlanarFramePair, check_frame_phase, check_transforms
from drake_lfd.kernels import _SQRT5, base_kernel, kernel_and_derivatives
from drake_lfd.linalg import robust_cholesky

try:  # np.einsum without optimize calls this C function; called directly, the same numbers without the wrapper
    from numpy._core.multiarray import c_einsum as _c_einsum
except ImportError:  # numpy < 2
    from numpy.core.multiarray import c_einsum as _c_einsum

try:  # np.linalg.solve's gufunc under its own error state: the same call, without the wrapper's checks
    from numpy.linalg import _umath_linalg
    from numpy.linalg._linalg import _raise_linalgerror_singular

    def _solve_stacked(a, b):
        """``np.linalg.solve(a, b)`` for float64 stacks a (..., n, n), b (..., n, k) (the tick's own arrays)."""
        with np.errstate(call=_raise_linalgerror_singular, invalid="call", over="ignore", divide="ignore",
                         under="ignore"):
            return _umath_linalg.solve(a, b, signature="dd->d")
except ImportError:  # another numpy's layout
    _solve_stacked = np.linalg.solve

#: via-points at different times closer than this many (smallest) length-scales are refused, or merged on request
MERGE_LENGTHSCALES = 1e-2
#: every accepted via-point is met to this relative tolerance (see :class:`PathwiseAdapter`, Notes)
VIA_TOLERANCE = 1e-9


class UnmetViaPoints(DrakeLfdError):
    """Via-points the kernel cannot meet each to ``VIA_TOLERANCE``; ``next_tol``: the merge tolerance that would
    merge the closest of them (None: merging cannot help)."""

    def __init__(self, message: str, next_tol: float | None = None):
        super().__init__(message)
        self.next_tol = next_tol


def check_met(Krr, Kinv, times, orders, m, tol, all_times) -> None:
    """Raise :class:`UnmetViaPoints` unless the rows ``times``/``orders`` of dimension ``m`` are each met.

    ``E = Krr Kinv - I`` maps the targets' residual to the miss at the rows;
    its largest absolute row sum (the largest miss per unit of residual) must not exceed ``VIA_TOLERANCE``.
    """
    E = Krr @ Kinv
    E[np.diag_indices_from(E)] -= 1.0
    worst = float(np.abs(E).sum(axis=1).max()) if E.size else 0.0
    if worst <= VIA_TOLERANCE:
        return
    t = np.unique(np.asarray(all_times, float))
    gaps = np.diff(t)
    larger = gaps[gaps > tol]
    st = np.unique(times)
    pair = ""
    if st.size > 1:
        i = int(np.argmin(np.diff(st)))
        pair = f" (closest: {st[i]:.9g} and {st[i + 1]:.9g} s)"
    raise UnmetViaPoints(
        f"via_times: the via-points of dimension {m} at times {np.array2string(np.sort(times), precision=6)}"
        f"{pair} cannot each be met to {VIA_TOLERANCE:g} (relative): the kernel cannot separate them (miss bound "
        f"{worst:.1e}); space them further apart, or pass merge=True to merge the closest",
        float(larger.min()) if larger.size else None)

#: What the pathwise update starts from (see :class:`PathwiseAdapter`, parameter ``prior``).
PRIOR_MODES = ("additive", "frames")


@dataclass(frozen=True)
class Anchor:
    """A via-point at a time chosen at run time (see :meth:`PathwiseAdapter.condition`).

    Attributes
    ----------
    time : float
    value : ndarray (M,)
    velocity : ndarray (M,), optional
    """

    time: float
    value: np.ndarray
    velocity: np.ndarray | None = None



def check_times_in_span(mp, times, name):
    times = np.asarray(times, dtype=float).reshape(-1)
    if not np.all(np.isfinite(times)):
        raise DrakeLfdError(f"{name}: contains NaN or inf")
    t0, t1 = mp.t_span
    tol = 1e-9 * max(1.0, abs(t1 - t0))
    bad = (times < t0 - tol) | (times > t1 + tol)
    if bad.any():
        raise DrakeLfdError(f"{name}: time {times[bad][0]:.6g} is outside the demonstration's time span [{t0:.6g}, {t1:.6g}]")
    return np.clip(times, t0, t1)


def check_values(values, n, M, name, allow_nan=False):
    if values is None:
        values = np.full((n, M), np.nan) if allow_nan else None
        if values is None:
            raise DrakeLfdError(f"{name}: missing; expected shape ({n}, {M})")
        return values
    values = np.asarray(values, dtype=float)
    if values.shape != (n, M):
        raise DrakeLfdError(f"{name}: expected shape ({n}, {M}) (one row per via time, one column per dimension), got {values.shape}")
    if not allow_nan and not np.all(np.isfinite(values)):
        raise DrakeLfdError(f"{name}: contains NaN or inf")
    if np.any(np.isinf(values)):
        raise DrakeLfdError(f"{name}: contains inf")
    return values


def _finite_rows(values, n, M, name):
    """``values`` as a finite (n, M) array; :func:`check_values` words the error."""
    arr = np.asarray(values, dtype=float) if values is not None else None
    if arr is None or arr.shape != (n, M) or not np.isfinite(arr).all():
        return check_values(values, n, M, name)
    return arr


def check_via(mp, via_times, via_values, velocity_times, velocity_values):
    vt = check_times_in_span(mp, via_times, "via_times")
    wt = check_times_in_span(mp, velocity_times, "velocity_times")
    vv = check_values(via_values, vt.size, mp.n_dims, "via_values", allow_nan=True)
    wv = check_values(velocity_values, wt.size, mp.n_dims, "velocity_values", allow_nan=True)
    return vt, vv, wt, wv


class PathwiseAdapter:
    """Zero-shot adaptation of a primitive to via-points at fixed times (eq. 7-8).

    Everything that depends only on the query grid and the via-point times --
    the Cholesky factor of ``K'(T, T)``, the cross-covariance ``K(t, T)`` and
    their product, the gain ``G = K(t, T) K'(T, T)^-1`` -- is computed here,
    once.  :meth:`condition` is then ``h(t) + G (y - h(T))``: a
    matrix-vector product per dimension.

    Parameters
    ----------
    mp : GaussianMovementPrimitive
    t_query : ndarray (Q,)
        Times at which adapted trajectories are returned.
    via_times : ndarray (V,)
        Times of position via-points, inside ``mp.t_span``.
    velocity_times : ndarray (W,)
        Times of velocity (derivative) via-points.
    via_mask, velocity_mask : ndarray of bool (V, M) / (W, M), optional
        Which dimensions each via-point constrains (all by default).
    prior : {"additive", "frames"}
        What the update starts from. ``"additive"`` (eq. 7-8 as written): the
        primitive's trajectory ``h(t)``, corrected by ``G (y - h(T))``.
        ``"frames"`` (method step 5b, :mod:`drake_lfd.frame_prior`): each
        position via-point comes with a rigid transform ``T_i`` of SE(M)
        (M = 2 or 3) that moves the task frame there; ``h`` is first carried by
        the blended transform ``T(t)``, and the pathwise update corrects only
        the residual, in the moving frame:
        ``x(t) = T(t) [h(t) + G (T(T)^-1 y - h(T))]``, targets pulled back by
        the transform at their time. Via-points stay exact, the correction
        stays small, and moving every frame by one rigid motion moves the whole
        output by exactly that motion. In this mode velocity via-points must
        be at position via times (where ``T'(t) = 0``, so a velocity is pulled
        back by ``R_i^T`` alone), and masks are not supported.
    frame_phase : {"progress", "path", "time"}
        With ``prior="frames"``: how the blend's weight runs
        (:mod:`drake_lfd.frame_prior`): with ``h``'s progress along its path
        through a window closing at the via times (default: the bend spread
        evenly along the path, the motion not deformed while it rests), with
        the quintic of its arc length, or with the quintic of time.

    merge : bool, keyword only
        What to do with via-points the kernel cannot separate.  ``False``
        (default): refuse them (:class:`UnmetViaPoints`, a DrakeLfdError) --
        two different times closer than ``MERGE_LENGTHSCALES`` times the
        smallest length-scale, or any set whose rows would not each be met to
        ``VIA_TOLERANCE``.  ``True``: merge the closest of them into one at
        their mean time (values averaged, with a warning; :attr:`merged`
        lists them) until the rest are met.

    Notes
    -----
    Every via-point an adapter accepts is met to ``VIA_TOLERANCE`` (1e-9)
    relative: ``|x(t_i) - y_i| <= 1e-9 * max(1, |y|, |y - h(T)|)`` per
    dimension (the same for velocity rows).  It is checked when the adapter
    is built, from the factorization itself: with ``E = K(T, T) K'(T, T)^-1 - I``
    the miss at the via rows is ``E (y - h(T))``, so ``max_i sum_j |E_ij| <=
    VIA_TOLERANCE`` bounds it for every value the via-points may take (the
    rounding of the update itself adds ~1e-16 of the values;
    ``benchmarks/bench_via_points.py`` measures the real misses).  Two via-points at
    exactly the same time are one row and must be given the same value.
    """

    def __init__(self, mp, t_query, via_times, velocity_times=(), via_mask=None, velocity_mask=None,
                 prior: str = "additive", frame_phase: str = "progress", *, merge: bool = False):
        if prior not in PRIOR_MODES:
            raise DrakeLfdError(f"prior: expected one of {PRIOR_MODES}, got {prior!r}")
        self.prior_mode = prior
        self.mp = mp
        M = mp.n_dims
        self.t_query = mp._check_query(t_query)
        vt = check_times_in_span(mp, via_times, "via_times")
        wt = check_times_in_span(mp, velocity_times, "velocity_times")
        self.via_times, self.velocity_times = vt, wt
        self.via_mask = self._mask(via_mask, vt.size, M, "via_mask")
        self.velocity_mask = self._mask(velocity_mask, wt.size, M, "velocity_mask")
        self.merge = bool(merge)
        #: groups of via-points merged into one (times), with ``merge=True``; each group's mean is met, not its members
        self.merged: list = []
        tol = MERGE_LENGTHSCALES * float(np.min(mp.hyperparameters.length_scale))
        while True:
            try:
                self._build(tol, prior, frame_phase, via_mask, velocity_mask)
                return
            except UnmetViaPoints as e:
                if not self.merge or e.next_tol is None:
                    raise
                tol = e.next_tol  # merge the closest pair the kernel cannot separate, and try again

    def _build(self, tol, prior, frame_phase, via_mask, velocity_mask):
        """Group the via times at ``tol``, factor, and check that every row is met (:func:`check_met`)."""
        mp, M = self.mp, self.mp.n_dims
        vt, wt = self.via_times, self.velocity_times
        self._pos_groups = _group_times(vt, tol, "via_times", self.merge)
        self._vel_groups = _group_times(wt, tol, "velocity_times", self.merge)
        self.merged = [vt[g] for g in self._pos_groups if np.ptp(vt[g]) > 0] + \
            [wt[g] for g in self._vel_groups if np.ptp(wt[g]) > 0]
        Q = self.t_query.size
        zq = np.zeros(Q, int)
        rows_t, rows_o, rows_src = [], [], []  # per dim: times, orders, (kind, group)
        for m in range(M):
            rt, ro, rs = [], [], []
            for gi, members in enumerate(self._pos_groups):
                if self.via_mask[members, m].any():
                    rt.append(vt[members].mean()), ro.append(0), rs.append((0, gi))
            for gi, members in enumerate(self._vel_groups):
                if self.velocity_mask[members, m].any():
                    rt.append(wt[members].mean()), ro.append(1), rs.append((1, gi))
            rows_t.append(np.array(rt, float)), rows_o.append(np.array(ro, int)), rows_src.append(rs)
        r_max = max([len(r) for r in rows_t] + [0])
        self._G = np.zeros((M, Q, r_max))
        self._base_rows = np.zeros((M, r_max))
        self._base_q = np.zeros((Q, M))
        self._var = np.zeros((Q, M))
        self._prior_var = np.zeros((Q, M))
        self._rows = list(zip(rows_t, rows_o))
        self._src = rows_src
        self.regularized = []
        self._L = [None] * M
        self._merge_tol = tol
        Krr_all = [None] * M
        for m in range(M):
            self._base_q[:, m] = mp._post_mean(m, self.t_query, zq)
            var_q = mp._prior_var(m, self.t_query, zq)
            self._prior_var[:, m] = var_q
            r = rows_t[m].size
            if r == 0:
                self._var[:, m] = var_q
                continue
            # eq. 7-8 with the learned kernel K (not the demos' posterior covariance, which is
            # nearly singular along a densely sampled demo and would turn every correction into a spike).
            Krr = mp._prior_cov(m, rows_t[m], rows_o[m], rows_t[m], rows_o[m])
            Kqr = mp._prior_cov(m, self.t_query, zq, rows_t[m], rows_o[m])
            L, eps = robust_cholesky(0.5 * (Krr + Krr.T), f"via-point covariance of dimension {m}")
            Krr_all[m] = Krr
            if eps > 0:
                self.regularized.append(m)
            G = scipy.linalg.cho_solve((L, True), Kqr.T, check_finite=False).T
            self._L[m] = L
            self._G[m, :, :r] = G
            self._base_rows[m, :r] = mp._post_mean(m, rows_t[m], rows_o[m])
            self._var[:, m] = np.maximum(var_q - np.sum(G * Kqr, axis=1), 0.0)
        # Gather indices for condition(): value row = mean over the group's masked members.
        self._gather = []
        for m in range(M):
            g = []
            for kind, gi in self._src[m]:
                members = (self._pos_groups if kind == 0 else self._vel_groups)[gi]
                mask = (self.via_mask if kind == 0 else self.velocity_mask)[members, m]
                g.append((kind, np.asarray(members)[mask]))
            self._gather.append(g)
        # What a run-time anchor needs that depends on the via times only, computed now
        # rather than on the tick that first uses it: K'(T, T)^-1 per dimension (zero-padded).
        self._Kinv = np.zeros((M, r_max, r_max))
        for m in range(M):
            r = rows_t[m].size
            if r:
                self._Kinv[m, :r, :r] = scipy.linalg.cho_solve((self._L[m], True), np.eye(r), check_finite=False)
                check_met(Krr_all[m], self._Kinv[m, :r, :r], rows_t[m], rows_o[m], m, tol,
                          np.concatenate([vt, wt]))
        self._rows_t_pad = np.full((M, r_max), np.inf)
        self._rows_o_pad = np.full((M, r_max), -1)
        for m in range(M):
            self._rows_t_pad[m, :rows_t[m].size] = rows_t[m]
            self._rows_o_pad[m, :rows_t[m].size] = rows_o[m]
        self._velocity_rows = any(np.any(ro) for ro in rows_o)
        self._row_times = sorted(set(float(v) for rt in rows_t for v in rt))
        self._shared_rows = M > 0 and all(np.array_equal(rt, rows_t[0]) and np.array_equal(ro, rows_o[0])
                                          for rt, ro in self._rows)
        mp._amp(self.t_query)
        self._pos_order = np.array([g[0] for g in self._pos_groups], int)
        self._vel_order = np.array([g[0] for g in self._vel_groups], int)
        self._simple = all(len(gr) == 1 for gr in self._pos_groups + self._vel_groups) and \
            self.via_mask.all() and self.velocity_mask.all()
        # Every row a via-point of its own, in the caller's order, no velocity rows: the targets are the values.
        self._rows_direct = self._simple and not wt.size and np.array_equal(self._pos_order, np.arange(vt.size)) \
            and self._G.shape[2] == vt.size
        self._pred_var = None
        # The amplitudes a run-time anchor's blocks need on the fixed rows, evaluated once here.
        self._zq = zq
        self._amp_q = mp._amp(self.t_query)
        self._amp_rows = mp._amp(rows_t[0]) if M and self._shared_rows else None
        # With shared value rows the anchor's blocks come from one kernel evaluation (_anchor_blocks).
        self._fused_rows = None
        if self._amp_rows is not None and not np.any(rows_o[0]):
            self._fused_rows = (np.concatenate([self.t_query, rows_t[0]]),
                                np.concatenate([self._amp_q[0], self._amp_rows[0]]).T)
        # The plain primitive's mean is a kernel sum over its training rows: then the anchor's mean
        # comes from the same kernel evaluation as its blocks (_anchor_row), one row against every fixed time.
        self._anchor_fixed = None
        if self._fused_rows is not None and mp._mean_is_kernel_sum():
            x_obs = mp._obs[0].t
            t_fixed = np.concatenate([self._fused_rows[0], x_obs])
            L = t_fixed.size
            a_ext = np.empty((M, L + 1))
            a_ext[:, :L] = np.concatenate([self._fused_rows[1], mp._amp(x_obs)[0].T], axis=1)
            d = np.zeros(L + 1)                                                  # t - ta; the anchor itself last, 0
            ell = mp.hyperparameters.length_scale[:, None]
            # kb''(0), the only second derivative an anchor's velocity row needs
            z2 = kernel_and_derivatives(mp.kernel, np.zeros((M, 1)), ell)[2][:, 0]
            self._anchor_fixed = (t_fixed, a_ext, d, z2, x_obs.size)
        if prior == "frames":
            self._init_frames(via_mask, velocity_mask, frame_phase)

    # ------------------------------------------------------------ frame-aware prior (step 5b)
    def _init_frames(self, via_mask, velocity_mask, phase):
        """What the frame-aware mode needs that depends on the times only."""
        mp, M = self.mp, self.mp.n_dims
        vt, wt = self.via_times, self.velocity_times
        if M not in (2, 3):
            raise DrakeLfdError(f"prior='frames' carries points of SE(2) or SE(3); this primitive has {M} dimensions")
        check_frame_phase(phase)
        if via_mask is not None or velocity_mask is not None:
            raise DrakeLfdError("prior='frames': via_mask and velocity_mask are not supported (every via-point is a "
                                "frame)")
        if vt.size == 0:
            raise DrakeLfdError("prior='frames' needs at least one position via-point (a frame)")
        order = np.argsort(vt, kind="stable")
        if np.any(np.diff(vt[order]) <= self._merge_tol):
            raise DrakeLfdError("prior='frames': via_times must be distinct (each is one frame)")
        # Each velocity row is pulled back with the transform of the via-point at its time.
        self._vel_knot = np.empty(wt.size, int)
        for j, tw in enumerate(wt):
            hit = np.flatnonzero(np.abs(vt - tw) <= self._merge_tol)
            if hit.size == 0:
                raise DrakeLfdError(f"prior='frames': velocity time {tw:.6g} is not a via time; velocity via-points "
                                    "must be at position via times in this mode")
            self._vel_knot[j] = hit[0]
        self._knot_order = order
        kt = vt[order]
        z = np.zeros(kt.size, int)
        pivots = np.stack([mp._post_mean(m, kt, z) for m in range(M)], axis=1)
        path = None
        if phase != "time":
            t0, t1 = mp.t_span
            tp = np.linspace(t0, t1, 512)
            zp = np.zeros(tp.size, int)
            path = (tp, np.stack([mp._post_mean(m, tp, zp) for m in range(M)], axis=1))
        self._frame_path = path
        self._frame_phase = phase
        self._blend = FrameBlend(kt, pivots, self.t_query, path, phase)
        self._blend_knots = (kt, pivots)
        self._planar = None
        if M == 2 and kt.size == 2 and self._simple:
            self._planar = PlanarFramePair(self._blend, self._base_q, self._G, self._base_rows, order,
                                           self._vel_knot, self._vel_order)

    @property
    def frame_pair(self):
        """With ``prior="frames"``, two planar via frames and every row constrained: the fused update
        :class:`~drake_lfd.frame_prior.PlanarFramePair` that :meth:`condition` calls after validating,
        for callers that validated their inputs themselves; None otherwise."""
        return getattr(self, "_planar", None)

    def _frames_for(self, frames, via_values):
        """Validated transforms (V, M+1, M+1) in the caller's via order; translations by default."""
        M = self.mp.n_dims
        V = self.via_times.size
        if frames is None:
            # No orientation given: the frames are translations that take the mean onto the via-points.
            T = np.broadcast_to(np.eye(M + 1), (V, M + 1, M + 1)).copy()
            kz = np.zeros(V, int)
            T[:, :M, M] = via_values - np.stack([self.mp._post_mean(m, self.via_times, kz) for m in range(M)], 1)
            return T
        return check_transforms(frames, V, M, "frames")

    def _condition_frames(self, via_values, velocity_values, anchor, frames):
        M = self.mp.n_dims
        y = _finite_rows(via_values, self.via_times.size, M, "via_values")
        T = self._frames_for(frames, y)
        nw = self.velocity_times.size
        v = None
        if nw:
            v = _finite_rows(velocity_values, nw, M, "velocity_values")
        elif velocity_values is not None:
            check_values(velocity_values, 0, M, "velocity_values")
        if anchor is None and self._planar is not None:
            # A start and a goal frame in the plane, every row constrained: the fused update.
            return self._planar.condition(T, y, v)
        R, b = T[:, :M, :M], T[:, :M, M]
        # Pull the targets back into the primitive's own coordinates (T_i^-1 at the via times).
        z_via = (np.swapaxes(R, 1, 2) @ (y - b)[:, :, None])[:, :, 0]
        if nw:
            z_vel = (np.swapaxes(R[self._vel_knot], 1, 2) @ v[:, :, None])[:, :, 0]
        blended = self._blend.evaluate(T[self._knot_order])
        if anchor is None and self._simple:
            # The common case, without the general gathering of _targets: rows in time order.
            rows = np.empty_like(self._base_rows)
            nv = self.via_times.size
            rows[:, :nv] = z_via[self._pos_order].T
            if nw:
                rows[:, nv:nv + nw] = z_vel[self._vel_order].T
            z = self._base_q + (self._G @ (rows - self._base_rows)[:, :, None])[:, :, 0].T
            return blended.apply(z)
        z_anchor = None
        if anchor is not None:
            ta = float(check_times_in_span(self.mp, [anchor.time], "anchor.time")[0])
            at = FrameBlend(*self._blend_knots, [ta], self._frame_path, self._frame_phase).evaluate(T[self._knot_order])
            xa = check_values(np.asarray(anchor.value, float).reshape(1, -1), 1, M, "anchor.value")
            za = at.pull_back(xa)
            zd = None
            if anchor.velocity is not None:
                xd = check_values(np.asarray(anchor.velocity, float).reshape(1, -1), 1, M, "anchor.velocity")
                zd = at.pull_back_rate(za, xd)[0]
            z_anchor = Anchor(ta, za[0], zd)
        return blended.apply(self._condition_additive(z_via, z_vel if nw else None, z_anchor))

    @property
    def predictive_variance(self) -> np.ndarray:
        """The primitive's predictive variance given the via-points (Q, M): the band to draw.

        The primitive predicts a new demonstration ``y(t) = f(t) + e(t)``: the
        latent posterior given the demonstrations plus the noise ``R(t)`` (the
        demonstrations' variability, :meth:`GaussianMovementPrimitive.predict`).
        Conditioning that Gaussian on the via rows (a position via-point fixes
        ``y(T)``, a velocity via-point ``f'(T)``) gives
        ``S(t, t) - S(t, T) S(T, T)^-1 S(T, t)``: zero at a via-point, nowhere
        larger than ``predict``'s variance, and away from the via-points the
        demonstrations' own variability. With ``prior="frames"`` it is the
        variance in the moving frame (:meth:`covariance` turns it with ``R(t)``).
        Computed once, on first use.

        :attr:`variance` is a different quantity: the learned kernel's variance
        given the via rows -- how much freedom eq. 7-8 leave the latent
        trajectory, as wide as the kernel's amplitude between via-points.
        """
        if self._pred_var is None:
            self._pred_var = self._compute_predictive_variance()
        return self._pred_var.copy()

    def _compute_predictive_variance(self):
        mp = self.mp
        tq = self.t_query
        zq = np.zeros(tq.size, int)
        with_noise = mp.predict(tq)[1]
        noise_q = with_noise - mp.predict(tq, include_noise=False)[1]
        out = with_noise.copy()
        for m in range(mp.n_dims):
            rt, ro = self._rows[m]
            if rt.size == 0:
                continue
            pos = ro == 0
            noise_r = np.zeros(rt.size)
            if pos.any():
                noise_r[pos] = mp.predict(rt[pos])[1][:, m] - mp.predict(rt[pos], include_noise=False)[1][:, m]
            S_rr = mp._post_cov(m, rt, ro, rt, ro) + np.diag(noise_r)
            S_qr = mp._post_cov(m, tq, zq, rt, ro)
            # The noise is white: a query sample shares it with a position row only at the same time.
            same = (np.abs(tq[:, None] - rt[None, :]) <= 1e-12 * max(1.0, float(np.ptp(tq)))) & pos[None, :]
            S_qr = S_qr + same * noise_q[:, m][:, None]
            L, _ = robust_cholesky(0.5 * (S_rr + S_rr.T), f"predictive covariance of the via rows, dimension {m}")
            A = scipy.linalg.solve_triangular(L, S_qr.T, lower=True, check_finite=False)
            out[:, m] = np.clip(with_noise[:, m] - np.sum(A**2, axis=0), 0.0, with_noise[:, m])
            # At a position via time the conditioned variance is exactly zero; the subtraction above
            # leaves the rounding of the O(1) prior terms the posterior covariance is made of.
            out[same.any(axis=1), m] = 0.0
        return out

    def covariance(self, frames=None, via_values=None) -> np.ndarray:
        """Per-sample covariances (Q, M, M) of the band: :attr:`predictive_variance`, turned by ``R(t)``.

        With ``prior="additive"`` (or no ``frames``) the dimensions are
        independent: diagonal matrices. With ``prior="frames"``, ``frames`` as
        for :meth:`condition`; ``via_values`` is needed when ``frames`` is None
        (translations then, which turn nothing).
        """
        var = self.predictive_variance
        if self.prior_mode != "frames" or frames is None:
            out = np.zeros(var.shape + (var.shape[1],))
            idx = np.arange(var.shape[1])
            out[:, idx, idx] = var
            return out
        T = check_transforms(frames, self.via_times.size, self.mp.n_dims, "frames")
        return self._blend.evaluate(T[self._knot_order]).covariance(var)

    @staticmethod
    def _mask(mask, n, M, name):
        if mask is None:
            return np.ones((n, M), bool)
        mask = np.asarray(mask)
        if mask.shape != (n, M) or mask.dtype != bool:
            raise DrakeLfdError(f"{name}: expected a boolean array of shape ({n}, {M}), got {mask.dtype} {mask.shape}")
        return mask

    @property
    def variance(self) -> np.ndarray:
        """The learned kernel's variance (Q, M) of the latent trajectory given the via rows.

        How much freedom eq. 7-8 leave the latent trajectory: zero at the via-points and
        as wide as the kernel's amplitude between them. It is not the skill's uncertainty;
        that is :attr:`predictive_variance`.
        """
        return self._var.copy()

    @property
    def band_variance(self) -> np.ndarray:
        """The band to draw (Q, M): the same as :attr:`predictive_variance`."""
        return self.predictive_variance

    @property
    def simple(self) -> bool:
        """Whether every via-point is its own row in every dimension (no merged times, no masks)."""
        return self._simple

    @property
    def prior_mean(self) -> np.ndarray:
        """The unadapted trajectory h(t) on the query grid (Q, M)."""
        return self._base_q.copy()

    def _targets(self, via_values, velocity_values):
        M = self.mp.n_dims
        vv = check_values(via_values, self.via_times.size, M, "via_values", allow_nan=True)
        wv = check_values(velocity_values, self.velocity_times.size, M, "velocity_values", allow_nan=True)
        for vals, mask, name in ((vv, self.via_mask, "via_values"), (wv, self.velocity_mask, "velocity_values")):
            finite = np.isfinite(vals)
            if finite.all():
                continue
            bad = mask & ~finite
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise DrakeLfdError(f"{name}: NaN at row {r}, column {c}, which the mask constrains")
        if self._simple:
            return self._rows_simple(vv, wv)
        for m in range(M):
            for kind, members in self._gather[m]:
                vals = (vv if kind == 0 else wv)[members, m]
                times = (self.via_times if kind == 0 else self.velocity_times)[members]
                same = times == times[0]
                if same.sum() > 1 and np.ptp(vals[same]) > 1e-9 * max(1.0, float(np.abs(vals[same]).max())):
                    which = "via_values" if kind == 0 else "velocity_values"
                    raise DrakeLfdError(f"{which}: two via-points at the same time {times[0]:.6g} have different values "
                                        f"{vals[same].min():.6g} and {vals[same].max():.6g} in dimension {m}")
        return self._rows_general(vv, wv)

    def _rows_simple(self, vv, wv):
        """Target rows (M, r_max) when every via-point is its own row in every dimension."""
        y = np.zeros_like(self._base_rows)
        nv = self.via_times.size
        # Rows are in time order (the groups'), not in the caller's order.
        y[:, :nv] = vv[self._pos_order].T
        if self.velocity_times.size:
            y[:, nv:nv + self.velocity_times.size] = wv[self._vel_order].T
        return y

    def _rows_general(self, vv, wv):
        """Target rows (M, r_max): per dimension, each row the mean of its group's masked members."""
        y = np.zeros_like(self._base_rows)
        for m in range(self.mp.n_dims):
            for j, (kind, members) in enumerate(self._gather[m]):
                y[m, j] = (vv if kind == 0 else wv)[members, m].mean()
        return y

    def condition(self, via_values, velocity_values=None, anchor: "Anchor | None" = None, frames=None) -> np.ndarray:
        """The adapted trajectory (Q, M) through the given via-point values (eq. 7).

        Parameters
        ----------
        via_values : ndarray (V, M)
            Target values at ``via_times``; entries outside ``via_mask`` are ignored.
        velocity_values : ndarray (W, M), optional
            Target time derivatives at ``velocity_times``.
        anchor : Anchor, optional
            An extra via-point (value, and velocity if given) at a time that is
            not known in advance -- the current time when a goal changes
            mid-motion, so the new trajectory leaves from where the old one is,
            at its velocity.  It borders the precomputed factorization (a
            Schur complement of one or two rows), so no refactorization.
        frames : ndarray (V, M+1, M+1), optional
            With ``prior="frames"``: the rigid transform moving the task frame
            at each via-point (new frame times the inverse of the primitive's
            own frame there), in the order of ``via_times``. Without it the
            frames are the translations taking the mean onto the via-points.
            Refused with ``prior="additive"``.
        """
        if self.prior_mode == "frames":
            return self._condition_frames(via_values, velocity_values, anchor, frames)
        if frames is not None:
            raise DrakeLfdError("frames: given to an adapter built with prior='additive'; build it with "
                                "prior='frames'")
        return self._condition_additive(via_values, velocity_values, anchor)

    def _condition_additive(self, via_values, velocity_values=None, anchor=None):
        y = self._targets(via_values, velocity_values)
        if anchor is None:
            return self._update(y)
        ta = check_anchor_time(self.mp, anchor.time)
        values = [_check_anchor_row(anchor.value, self.mp.n_dims, "anchor.value")]
        if anchor.velocity is not None:
            values.append(_check_anchor_row(anchor.velocity, self.mp.n_dims, "anchor.velocity"))
        return self._update(y, ta, np.stack(values, axis=1))

    def condition_trusted(self, via_values, velocity_values=None, anchor: "Anchor | None" = None) -> np.ndarray:
        """:meth:`condition` (additive prior) without its checks, for callers that made the values themselves.

        The control tick's path: the values come from this package's own
        stages, already finite and of the right shape, so they are not checked
        again on every tick. The arithmetic is :meth:`condition`'s, bitwise;
        what :meth:`condition` would refuse is undefined here (garbage in,
        garbage out), so the systems validate once where values enter.
        """
        if self.prior_mode == "frames":
            return self.condition(via_values, velocity_values, anchor)
        if self._rows_direct:
            y = np.asarray(via_values, float).T                                  # the rows as given: no copy
        elif self._simple:
            y = self._rows_simple(np.asarray(via_values, float),
                                  None if velocity_values is None else np.asarray(velocity_values, float))
        else:
            y = self._rows_general(np.asarray(via_values, float), _nan_rows(velocity_values, self.velocity_times.size,
                                                                            self.mp.n_dims))
        if anchor is None:
            return self._update(y)
        t0, t1 = self.mp.t_span
        ta = min(max(float(anchor.time), t0), t1)
        value = np.asarray(anchor.value, float).reshape(-1)
        if anchor.velocity is None:
            return self._update(y, ta, value[:, None])
        values = np.empty((value.size, 2))                   # np.stack([value, velocity], axis=1), without its frames
        values[:, 0] = value
        values[:, 1] = np.asarray(anchor.velocity, float).reshape(-1)
        return self._update(y, ta, values)

    def _update(self, y, ta=None, anchor_rows=None):
        """eq. 7 on the target rows y (M, r_max), bordered by anchor rows (M, k) at time ta if given."""
        if ta is not None and anchor_rows.shape[1] == 2:
            fast = self._update_value_and_rate(y, ta, anchor_rows)
            if fast is not None:
                return fast
        resid = y - self._base_rows
        out = self._base_q + np.einsum("mqr,mr->qm", self._G, resid)
        if ta is not None:
            out += self._anchor_correction(ta, anchor_rows, resid)
        return out

    def _update_value_and_rate(self, y, ta, values):
        """:meth:`_update` with an anchor's value and rate (``values`` (M, 2)) at ``ta``, in few calls on the
        least data; None where it does not apply (then the general path runs).

        The goal-change tick's anchored update, cold in the loop: its cost is the number of numpy calls
        and the bytes they touch, not its arithmetic.  For the plain Matern 5/2 primitive with shared value
        rows (:meth:`_anchor_row`'s case) and an anchor no via row is close to, it is eq. 7-8 bordered by the
        anchor's two rows (:meth:`_anchor_correction`) rearranged -- the same quantities, other roundings
        (``tests/test_fast_path.py`` checks it against the general path to 1e-12 on random inputs):

        * one kernel row of the anchor against every fixed time (the query grid, the via rows, the training
          rows): ``k0 = kb(t - ta)`` and ``k1 = kb'(t - ta)``, with the constant factors folded in at build;
        * every covariance with the anchor is ``s a(t) [aA k0, dA k0 - aA k1]`` (``aA``, ``dA``: the amplitude
          and its rate at ``ta``): the mean's kernel part at the anchor is two dot products of ``k0``, ``k1``
          with the training weights times ``s a(x)`` (made once), ``K(T, A)`` a 2x2 mixing of the via rows'
          ``k0``, ``k1``, and ``K(A, A)`` is closed form;
        * the correction folded into the gain product, ``G (r - K(T, A) c) + K(t, A) c`` with
          ``K(t, A) c = s a(t) (l0 k0 + l1 k1)`` (less work than forming ``K(t, A) - G K(T, A)``).
        """
        fx = self._anchor_fixed
        mp = self.mp
        if fx is None or mp.kernel != "matern52" or self._G.shape[2] == 0:
            return None
        # An anchor a via row is close to is left out in that dimension (the general path's drop).
        rt = self._row_times
        i = bisect.bisect_left(rt, ta)
        if (i > 0 and abs(rt[i - 1] - ta) <= self._merge_tol) or (i < len(rt) and abs(rt[i] - ta) <= self._merge_tol):
            return None
        kb = self._fast_bufs
        if kb is None:
            kb = self._fast_bufs = self._value_and_rate_parts()
        t_fixed, cu, c1, sa_q, sa_T, beta, sv, z2, baseT, d, U, E, K, KT, C, Q, nT = kb
        m0, m1, aA, dA = mp._splines_at(ta)
        # the kernel row: u = sqrt5 |d| / ell, e = exp(-u), k0 = (1 + u + u^2 / 3) e, k1 = -5 d (1 + u) e / (3 ell^2)
        np.subtract(t_fixed, ta, out=d)
        np.multiply(np.abs(d), cu, out=U)
        np.negative(U, out=E)
        np.exp(E, out=E)
        K0, K1 = K[:, 0], K[:, 1]
        np.multiply(U, 1.0 / 3.0, out=K0)
        K0 += 1.0
        K0 *= U
        K0 += 1.0
        K0 *= E
        U += 1.0
        U *= E
        np.multiply(U, d, out=K1)
        K1 *= c1
        # the mean at the anchor: its splines and the kernel sum over the training rows
        hb = _c_einsum("mkl,ml->mk", K[:, :, nT:], beta)
        # K(T, A) (M, r, 2), as its transpose (M, 2, r): C @ [k0; k1] at the via rows, times s a(T)
        C[:, 0, 0] = aA
        C[:, 1, 0] = dA
        np.negative(aA, out=C[:, 1, 1])
        np.matmul(C, K[:, :, Q:nT], out=KT)
        KT *= sa_T
        KTA = KT.swapaxes(1, 2)
        B = self._Kinv @ KTA                                                     # K(T, T)^-1 K(T, A)
        aa, ad_ = aA * aA, aA * dA
        S = KT @ B
        np.subtract(sv * aa, S[:, 0, 0], out=S[:, 0, 0])                         # K(A, A) - K(A, T) B
        np.subtract(sv * ad_, S[:, 0, 1], out=S[:, 0, 1])
        np.subtract(sv * ad_, S[:, 1, 0], out=S[:, 1, 0])
        np.subtract(sv * (dA * dA - aa * z2), S[:, 1, 1], out=S[:, 1, 1])
        resid = y - self._base_rows
        rA = values - (B.swapaxes(1, 2) @ resid[:, :, None])[..., 0]
        rA[:, 0] -= m0 + aA * hb[:, 0]
        rA[:, 1] -= m1 + dA * hb[:, 0] - aA * hb[:, 1]
        coef = _solve_stacked(S, rA[..., None])                                 # (M, 2, 1)
        z = resid[:, :, None] - KTA @ coef                                       # (M, r, 1)
        # K(t, A) c = s a(t) ((c0 aA + c1 dA) k0 - c1 aA k1), all dimensions in one product
        lam = coef.swapaxes(1, 2) @ C                                            # (M, 1, 2)
        kq = (lam @ K[:, :, :Q])[:, 0]
        kq *= sa_q
        gz = (self._G @ z)[..., 0]                                               # G (r - K(T, A) c)
        gz += kq
        gz += baseT
        return gz.T

    _fast_bufs = None

    def _value_and_rate_parts(self):
        """What :meth:`_update_value_and_rate` reads that depends on the times only, and its buffers."""
        mp = self.mp
        t_fixed, a_ext, _, z2, n_obs = self._anchor_fixed
        hp = mp.hyperparameters
        ell, sv = hp.length_scale[:, None], hp.signal_variance[:, None]
        M, L = a_ext.shape[0], t_fixed.size
        Q = self.t_query.size
        nT = L - n_obs
        sa = sv * a_ext[:, :L]
        C = np.zeros((M, 2, 2))
        return (t_fixed, _SQRT5 / ell, -5.0 / (3.0 * ell**2), np.ascontiguousarray(sa[:, :Q]),
                np.ascontiguousarray(sa[:, None, Q:nT]), mp._alpha_all * sa[:, nT:], sv[:, 0], z2,
                np.ascontiguousarray(self._base_q.T), np.empty(L), np.empty((M, L)), np.empty((M, L)),
                np.empty((M, 2, L)), np.empty((M, 2, nT - Q)), C, Q, nT)

    def _anchor_correction(self, ta, values, resid):
        """The bordered update for a run-time anchor, all dimensions at once.

        The anchor's rows A (a value, and a velocity if given) border the
        via rows T: with ``B = K(T, T)^-1 K(T, A)`` and the Schur complement
        ``S = K(A, A) - K(A, T) B``, the correction is
        ``(K(t, A) - G K(T, A)) S^-1 (y_A - h(A) - B^T (y_T - h(T)))`` --
        eq. 7-8 with the rows ``T + A``, without refactorizing ``K(T, T)``.
        An anchor row the kernel cannot tell apart from an existing via row
        (closer than the merge tolerance, same order) adds nothing but
        ill-conditioning; it is left out in that dimension.

        ``values`` (M, k): the anchor's value column, then its velocity
        column if k = 2.  The anchor's amplitude is evaluated once for all
        its blocks, and ``K(t, A)`` only for the query grid's value rows.
        """
        mp = self.mp
        M = mp.n_dims
        k = values.shape[1]
        at, ao = np.full(k, ta), np.arange(k)
        r_max = self._G.shape[2]
        if self._anchor_fixed is not None:
            hA, KqA, KTA, KAA = self._anchor_row(ta, k)
            rA = values - hA.T                                                   # (M, k)
        else:
            # a'(ta) only where a typed (velocity) covariance needs it.
            amp_a = mp._amp(at) if k > 1 or self._velocity_rows else (mp._amp_values(at), None)
            rA = values - mp._post_mean_at(ta, k, amp_a).T                      # (M, k)
        if self._anchor_fixed is not None:
            pass
        elif self._fused_rows is not None:
            KqA, KTA, KAA = self._anchor_blocks(ta, k, amp_a)
        else:
            KqA = self._cross_to_anchor(at, ao, amp_a)                           # (M, Q, k)
            KAA = mp._prior_cov_all(at, ao, at, ao, amp_a, amp_a)               # (M, k, k)
        if r_max:
            if self._fused_rows is not None:
                pass
            elif self._shared_rows:
                KTA = mp._prior_cov_all(*self._rows[0], at, ao, self._amp_rows, amp_a)   # (M, r, k)
            else:
                KTA = np.zeros((M, r_max, k))
                for m, (rt, ro) in enumerate(self._rows):
                    if rt.size:
                        KTA[m, :rt.size] = mp._prior_cov_all(rt, ro, at, ao, amp_s=amp_a)[m]
            B = self._Kinv @ KTA
            S = KAA - np.swapaxes(KTA, 1, 2) @ B
            Geff = KqA - self._G @ KTA
            rA = rA - np.einsum("mrk,mr->mk", B, resid)
        else:
            S, Geff = KAA, KqA
        # Most anchors are nowhere near a via row: one scalar test before the per-row one.
        i = bisect.bisect_left(self._row_times, ta)
        close = any(abs(self._row_times[j] - ta) <= self._merge_tol
                    for j in (i - 1, i) if 0 <= j < len(self._row_times))
        drop = None
        if close:
            near = np.abs(self._rows_t_pad - ta) <= self._merge_tol               # (M, r_max), padding never near
            drop = np.any(near[:, :, None] & (self._rows_o_pad[:, :, None] == ao[None, None, :]), axis=1)   # (M, k)
        if drop is not None and drop.any():
            S = S.copy()
            for m, o in zip(*np.nonzero(drop)):
                S[m, o, :] = S[m, :, o] = 0.0
                S[m, o, o] = 1.0
                rA[m, o] = 0.0
                Geff[m, :, o] = 0.0
        coef = np.linalg.solve(S, rA[..., None])[..., 0]                        # (M, k)
        return np.einsum("mqk,mk->qm", Geff, coef)

    def _anchor_row(self, ta, k):
        """The prior mean at the anchor (k, M) and ``K(t, A)`` (M, Q, k), ``K(T, A)`` (M, r, k), ``K(A, A)`` (M, k, k).

        One kernel row of the anchor against every fixed time -- the query
        grid, the via rows and the primitive's training rows -- gives the
        blocks and, summed against the training weights, the mean's kernel
        part: one vector of time differences, one exp. Elementwise it is
        :meth:`_anchor_blocks` and :meth:`~drake_lfd.primitive.GaussianMovementPrimitive._post_mean_at`
        (their products in their order; ``|t - s|`` and the sign of ``kb'``
        are exact under swapping t and s), so bitwise their numbers.
        """
        mp = self.mp
        hp = mp.hyperparameters
        t_fixed, a_ext, d, z2, n_obs = self._anchor_fixed
        Q, L = self.t_query.size, t_fixed.size
        nT = L - n_obs                                                           # query grid + via rows
        np.subtract(t_fixed, ta, out=d[:L])
        m0, m1, aA, dA = mp._splines_at(ta)
        a_ext[:, L] = aA
        ell, sv = hp.length_scale[:, None], hp.signal_variance[:, None]
        alpha = mp._alpha_all
        if k == 1:
            # _prior_cov_all's values-only branch, its association kept: (s a(t) a(s)) kb(t - s).
            blk = (sv * (a_ext * aA[:, None])) * base_kernel(mp.kernel, d, ell)    # (M, L + 1)
            hA = m0[None, :] + np.einsum("mij,mj->im", blk[:, None, nT:L], alpha)
            return hA, blk[:, :Q, None], blk[:, Q:nT, None], blk[:, L:, None]
        k0, k1, _ = kernel_and_derivatives(mp.kernel, d, ell, second=False)
        # kernels.typed_cov with value rows against [value, velocity] columns: c00 and c01 ...
        P = a_ext * aA[:, None]
        W = np.empty((aA.size, 2, L + 1))
        np.multiply(sv, P * k0, out=W[:, 0])
        np.multiply(sv, a_ext * dA[:, None] * k0 - P * k1, out=W[:, 1])
        # ... (at the training rows, c00 and c10 of the mean's row: kb' is odd) ...
        hA = np.stack([m0, m1]) + np.einsum("mij,mj->im", W[:, :, nT:L], alpha)
        V = W.transpose(0, 2, 1)                                                # (M, L + 1, 2)
        # ... and the anchor's velocity row against itself: c10 and c11 at r = 0.
        z0, z1, a, da = k0[:, L], k1[:, L], aA, dA
        c10 = da * a * z0 + a * a * z1
        c11 = da * da * z0 - da * a * z1 + a * da * z1 - a * a * z2
        KAA = np.stack([V[:, L], sv * np.stack([c10, c11], axis=1)], axis=1)    # (M, 2, 2)
        return hA, V[:, :Q], np.ascontiguousarray(V[:, Q:nT]), KAA

    def _anchor_blocks(self, ta, k, amp_a):
        """``K(t, A)`` (M, Q, k), ``K(T, A)`` (M, r, k), ``K(A, A)`` (M, k, k) from one kernel evaluation.

        The query grid and the via rows (all value rows, shared by every
        dimension) against the anchor's rows at ``ta``: one vector of time
        differences, one exp, and the same elementwise products as the
        primitive's ``_prior_cov_all`` -- so bitwise its numbers, at a
        fraction of the calls.
        """
        mp = self.mp
        hp = mp.hyperparameters
        t_fixed, a_fixed = self._fused_rows                                     # (Q + r,), (M, Q + r)
        Q, n = self.t_query.size, t_fixed.size
        d = np.concatenate([t_fixed - ta, [ta - ta]])                           # t - s, the anchor itself last
        aA = amp_a[0][0][:, None]                                                # (M, 1)
        a_t = np.concatenate([a_fixed, aA], axis=1)                             # (M, Q + r + 1)
        ell, sv = hp.length_scale[:, None], hp.signal_variance[:, None]
        if k == 1:
            # _prior_cov_all's values-only branch, its association kept: (s a(t) a(s)) kb(t - s).
            blk = (sv * (a_t * aA)) * base_kernel(mp.kernel, d, ell)             # (M, Q + r + 1)
            return blk[:, :Q, None], blk[:, Q:n, None], blk[:, n:, None]
        k0, k1, k2 = kernel_and_derivatives(mp.kernel, d, ell)
        dA = amp_a[1][0][:, None]
        # kernels.typed_cov with value rows against [value, velocity] columns: c00 and c01 ...
        P = a_t * aA
        V = sv[:, :, None] * np.stack([P * k0, a_t * dA * k0 - P * k1], axis=2)   # (M, Q + r + 1, 2)
        # ... and the anchor's velocity row against itself: c10 and c11 at r = 0.
        z0, z1, z2, a, da = k0[:, n], k1[:, n], k2[:, n], aA[:, 0], dA[:, 0]
        c10 = da * a * z0 + a * a * z1
        c11 = da * da * z0 - da * a * z1 + a * da * z1 - a * a * z2
        KAA = np.stack([V[:, n], sv * np.stack([c10, c11], axis=1)], axis=1)    # (M, 2, 2)
        return V[:, :Q], V[:, Q:n], KAA

    def _cross_to_anchor(self, at, ao, amp_a):
        """``K(t_query, A)`` (M, Q, k): the primitive's ``_prior_cov_all`` for value rows against the anchor.

        The query rows are values, so of the typed covariances only the
        value-value and value-velocity ones are needed, and the anchor's rows
        share one time: the same elementwise products as the general
        function, on a (M, Q, 1) grid instead of all four typed blocks on
        (M, Q, k) -- bitwise the same numbers.
        """
        mp = self.mp
        if at.size == 1:
            return mp._prior_cov_all(self.t_query, self._zq, at, ao, self._amp_q, amp_a)
        hp = mp.hyperparameters
        r = self.t_query[:, None] - at[None, :1]
        ell = hp.length_scale[:, None, None]
        k0 = base_kernel(mp.kernel, r, ell, 0)
        k1 = base_kernel(mp.kernel, r, ell, 1)
        aq = self._amp_q[0].T[:, :, None]                                         # (M, Q, 1)
        as_, das = amp_a[0].T[:, None, :1], amp_a[1].T[:, None, :1]              # (M, 1, 1)
        c00 = aq * as_ * k0
        c01 = aq * das * k0 - aq * as_ * k1
        return hp.signal_variance[:, None, None] * np.concatenate([c00, c01], axis=2)

    def residual_covariance(self, extra_times, anchor_time: float | None = None, anchor_velocity: bool = False):
        """The learned kernel given the via rows (and an anchor), at extra position rows.

        For rows ``E`` at ``extra_times`` (on top of the via rows ``T`` and, if
        ``anchor_time`` is given, the anchor's rows ``A``: a value, and a
        velocity with ``anchor_velocity``), returns
        ``K_post(t, E)`` (M, Q, e) on the query grid and ``K_post(E, E)`` (M, e, e) with
        ``K_post = K - K(., C) K(C, C)^-1 K(C, .)``, ``C = T + A``. Conditioning a
        trajectory ``x`` already through ``C`` on new targets ``y_E`` by
        ``x + K_post(t, E) K_post(E, E)^-1 (y_E - x(E))`` is eq. 7-8 with the rows
        ``C + E`` (Matheron's rule applied in two steps), and it leaves every row of
        ``C`` exact: ``K_post(C, .) = 0``. It borders the precomputed factorization
        of ``K(T, T)`` (Schur complements, as the anchor does): no refactorization.
        An anchor row within the merge tolerance of a via row is left out, as in
        :meth:`condition`.
        """
        mp = self.mp
        M = mp.n_dims
        te = check_times_in_span(mp, extra_times, "extra_times")
        e = te.size
        zq = np.zeros(self.t_query.size, int)
        ze = np.zeros(e, int)
        Kqe = mp._prior_cov_all(self.t_query, zq, te, ze)                       # (M, Q, e)
        Kee = mp._prior_cov_all(te, ze, te, ze)                                 # (M, e, e)
        r_max = self._G.shape[2]
        if r_max:
            KTe = np.zeros((M, r_max, e))
            for m, (rt, ro) in enumerate(self._rows):
                if rt.size:
                    KTe[m, :rt.size] = mp._prior_cov_all(rt, ro, te, ze)[m]
            Kqe = Kqe - self._G @ KTe
            Kee = Kee - np.swapaxes(KTe, 1, 2) @ (self._Kinv @ KTe)
        if anchor_time is not None:
            ta = check_anchor_time(mp, anchor_time)
            k = 2 if anchor_velocity else 1
            at, ao = np.full(k, ta), np.arange(k)
            KqA = mp._prior_cov_all(self.t_query, zq, at, ao)                   # (M, Q, k)
            KAA = mp._prior_cov_all(at, ao, at, ao)                             # (M, k, k)
            KeA = mp._prior_cov_all(te, ze, at, ao)                             # (M, e, k)
            if r_max:
                KTA = np.zeros((M, r_max, k))
                for m, (rt, ro) in enumerate(self._rows):
                    if rt.size:
                        KTA[m, :rt.size] = mp._prior_cov_all(rt, ro, at, ao)[m]
                B = self._Kinv @ KTA
                KAA = KAA - np.swapaxes(KTA, 1, 2) @ B
                KqA = KqA - self._G @ KTA
                KeA = KeA - np.swapaxes(KTe, 1, 2) @ B
            near = np.abs(self._rows_t_pad - ta) <= self._merge_tol
            drop = np.any(near[:, :, None] & (self._rows_o_pad[:, :, None] == ao[None, None, :]), axis=1)
            keep = ~drop                                                        # (M, k)
            for m in range(M):
                kk = keep[m]
                if not kk.any():
                    continue
                S = KAA[m][np.ix_(kk, kk)]
                u_q, u_e = KqA[m][:, kk], KeA[m][:, kk]
                Sinv_ue = np.linalg.solve(S, u_e.T)                             # (k', e)
                Kqe[m] = Kqe[m] - u_q @ Sinv_ue
                Kee[m] = Kee[m] - u_e @ Sinv_ue
        return Kqe, 0.5 * (Kee + np.swapaxes(Kee, 1, 2))

    def sample(self, via_values, velocity_values=None, n_samples: int = 1, seed: int = 0) -> np.ndarray:
        """Pathwise samples through the via-points (Matheron's rule), (n_samples, Q, M).

        A joint sample f of GP(h, K) over the query grid and the via rows is
        moved by ``G (y - f(T))``, so every sample meets the via-points
        exactly and the samples are distributed as the closed-form posterior.
        """
        y = self._targets(via_values, velocity_values)
        rng = np.random.default_rng(seed)
        mp = self.mp
        Q = self.t_query.size
        out = np.empty((n_samples, Q, mp.n_dims))
        zq = np.zeros(Q, int)
        for m in range(mp.n_dims):
            rt, ro = self._rows[m]
            # Sample the joint over the distinct points only: a via time that is also a query
            # time must be one random variable, not two that jitter would make differ.
            pts = np.unique(np.concatenate([np.stack([self.t_query, zq], 1), np.stack([rt, ro], 1)]), axis=0)
            t_all, o_all = pts[:, 0], pts[:, 1].astype(int)
            C = mp._prior_cov(m, t_all, o_all, t_all, o_all)
            L, _ = robust_cholesky(0.5 * (C + C.T), "sample covariance")
            f = mp._post_mean(m, t_all, o_all) + rng.standard_normal((n_samples, t_all.size)) @ L.T
            iq = _index_of(pts, self.t_query, zq)
            ir = _index_of(pts, rt, ro)
            r = rt.size
            out[:, :, m] = f[:, iq] + (y[m, :r] - f[:, ir]) @ self._G[m, :, :r].T
        return out


def check_anchor_time(mp, time) -> float:
    """:func:`check_times_in_span` for one scalar time, in scalar arithmetic (it runs on every tick);
    the time clipped to the span."""
    try:
        ta = float(time)
    except (TypeError, ValueError):
        raise DrakeLfdError(f"anchor.time: expected a time in s, got {time!r}") from None
    t0, t1 = mp.t_span
    tol = 1e-9 * max(1.0, abs(t1 - t0))
    if not t0 - tol <= ta <= t1 + tol:  # also refuses NaN
        raise DrakeLfdError(f"anchor.time: time {ta:.6g} is outside the demonstration's time span [{t0:.6g}, {t1:.6g}]")
    return min(max(ta, t0), t1)


def _check_anchor_row(values, M: int, name: str) -> np.ndarray:
    v = np.asarray(values, dtype=float).reshape(-1)
    if v.shape != (M,):
        raise DrakeLfdError(f"{name}: expected {M} values (one per dimension), got shape {np.shape(values)}")
    if not np.isfinite(v).all():
        raise DrakeLfdError(f"{name}: contains NaN or inf")
    return v


def _nan_rows(values, n, M):
    """``values`` as a float array, or (n, M) NaN (no targets) when None."""
    return np.full((n, M), np.nan) if values is None else np.asarray(values, float)


def _index_of(pts, t, o):
    """Row of each (t, o) in the sorted unique array pts."""
    keys = pts[:, 0] * 0.0 + pts[:, 0]
    idx = np.empty(t.size, int)
    for k, (ti, oi) in enumerate(zip(t, o)):
        hit = np.flatnonzero((keys == ti) & (pts[:, 1] == oi))
        idx[k] = hit[0]
    return idx


def _group_times(times, tol, name, merge=False):
    """Group indices of times closer than tol (chained), in time order.

    Different times in one group are refused (:class:`UnmetViaPoints`)
    unless ``merge``: then they are merged, with a warning.
    """
    if times.size == 0:
        return []
    order = np.argsort(times, kind="stable")
    groups = [[order[0]]]
    for a, b in zip(order[:-1], order[1:]):
        if times[b] - times[a] <= tol:
            groups[-1].append(b)
        else:
            groups.append([b])
    for g in groups:
        ts = times[g]
        if len(g) > 1 and np.ptp(ts) > 0:
            if not merge:
                raise UnmetViaPoints(
                    f"{name}: via-points at times {np.array2string(ts, precision=9)} are {np.ptp(ts):.3g} s apart, "
                    f"closer than the kernel can separate ({MERGE_LENGTHSCALES:g} length-scales = {tol:.3g} s): "
                    "neither could be met; space them further apart, or pass merge=True to merge them into one at "
                    "their mean time (values averaged)")
            warnings.warn(f"{name}: via-points at times {np.array2string(ts, precision=6)} are closer than the kernel can "
                          f"separate ({tol:.3g} s); merged into one at their mean time, values "
                          "averaged (merge=True)", stacklevel=5)
    return [np.array(g) for g in groups]
