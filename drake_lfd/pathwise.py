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

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from drake_lfd.errors import DrakeLfdError
from drake_lfd.frame_prior import FrameBlend, PlanarFramePair, check_frame_phase, check_transforms
from drake_lfd.linalg import robust_cholesky

#: via-points closer than this many length-scales are merged (the kernel cannot separate them)
MERGE_LENGTHSCALES = 1e-2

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

    Notes
    -----
    Via-points closer in time than ``MERGE_LENGTHSCALES`` length-scales are
    merged into one at their mean time (their values are averaged), with a
    warning: the kernel cannot tell them apart and their covariance would be
    singular.  Two via-points at exactly the same time must then be given the
    same value.
    """

    def __init__(self, mp, t_query, via_times, velocity_times=(), via_mask=None, velocity_mask=None,
                 prior: str = "additive", frame_phase: str = "progress"):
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
        tol = MERGE_LENGTHSCALES * float(np.min(mp.hyperparameters.length_scale))
        self._pos_groups = _group_times(vt, tol, "via_times")
        self._vel_groups = _group_times(wt, tol, "velocity_times")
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
            if eps > 0:
                self.regularized.append(m)
                warnings.warn(f"via_times: the via-point covariance of dimension {m} needed jitter {eps:.2e} to "
                              "factorize; via-points are met to that tolerance only", stacklevel=3)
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
        self._rows_t_pad = np.full((M, r_max), np.inf)
        self._rows_o_pad = np.full((M, r_max), -1)
        for m in range(M):
            self._rows_t_pad[m, :rows_t[m].size] = rows_t[m]
            self._rows_o_pad[m, :rows_t[m].size] = rows_o[m]
        self._shared_rows = M > 0 and all(np.array_equal(rt, rows_t[0]) and np.array_equal(ro, rows_o[0])
                                          for rt, ro in self._rows)
        mp._amp(self.t_query)
        self._pos_order = np.array([g[0] for g in self._pos_groups], int)
        self._vel_order = np.array([g[0] for g in self._vel_groups], int)
        self._simple = all(len(gr) == 1 for gr in self._pos_groups + self._vel_groups) and \
            self.via_mask.all() and self.velocity_mask.all()
        self._pred_var = None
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
    def prior_mean(self) -> np.ndarray:
        """The unadapted trajectory h(t) on the query grid (Q, M)."""
        return self._base_q.copy()

    def _targets(self, via_values, velocity_values):
        M = self.mp.n_dims
        vv = check_values(via_values, self.via_times.size, M, "via_values", allow_nan=True)
        wv = check_values(velocity_values, self.velocity_times.size, M, "velocity_values", allow_nan=True)
        for vals, mask, name in ((vv, self.via_mask, "via_values"), (wv, self.velocity_mask, "velocity_values")):
            bad = mask & ~np.isfinite(vals)
            if bad.any():
                r, c = np.argwhere(bad)[0]
                raise DrakeLfdError(f"{name}: NaN at row {r}, column {c}, which the mask constrains")
        if self._simple:
            y = np.zeros_like(self._base_rows)
            nv = self.via_times.size
            # Rows are in time order (the groups'), not in the caller's order.
            y[:, :nv] = vv[self._pos_order].T
            y[:, nv:nv + self.velocity_times.size] = wv[self._vel_order].T
            return y
        y = np.zeros_like(self._base_rows)
        for m in range(M):
            for j, (kind, members) in enumerate(self._gather[m]):
                vals = (vv if kind == 0 else wv)[members, m]
                times = (self.via_times if kind == 0 else self.velocity_times)[members]
                same = times == times[0]
                if same.sum() > 1 and np.ptp(vals[same]) > 1e-9 * max(1.0, float(np.abs(vals[same]).max())):
                    which = "via_values" if kind == 0 else "velocity_values"
                    raise DrakeLfdError(f"{which}: two via-points at the same time {times[0]:.6g} have different values "
                                        f"{vals[same].min():.6g} and {vals[same].max():.6g} in dimension {m}")
                y[m, j] = vals.mean()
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
        resid = y - self._base_rows
        out = self._base_q + np.einsum("mqr,mr->qm", self._G, resid)
        if anchor is not None:
            out += self._anchor_correction(anchor, resid)
        return out

    def _anchor_correction(self, anchor, resid):
        """The bordered update for a run-time anchor, all dimensions at once.

        The anchor's rows A (a value, and a velocity if given) border the
        via rows T: with ``B = K(T, T)^-1 K(T, A)`` and the Schur complement
        ``S = K(A, A) - K(A, T) B``, the correction is
        ``(K(t, A) - G K(T, A)) S^-1 (y_A - h(A) - B^T (y_T - h(T)))`` --
        eq. 7-8 with the rows ``T + A``, without refactorizing ``K(T, T)``.
        An anchor row the kernel cannot tell apart from an existing via row
        (closer than the merge tolerance, same order) adds nothing but
        ill-conditioning; it is left out in that dimension.
        """
        mp = self.mp
        M = mp.n_dims
        ta = _check_anchor_time(mp, anchor.time)
        values = [_check_anchor_row(anchor.value, M, "anchor.value")]
        if anchor.velocity is not None:
            values.append(_check_anchor_row(anchor.velocity, M, "anchor.velocity"))
        k = len(values)
        at, ao = np.full(k, ta), np.arange(k)
        zq = np.zeros(self.t_query.size, int)
        KqA = mp._prior_cov_all(self.t_query, zq, at, ao)                       # (M, Q, k)
        KAA = mp._prior_cov_all(at, ao, at, ao)                                 # (M, k, k)
        rA = np.stack(values, axis=1) - mp._post_mean_all(at, ao).T             # (M, k)
        r_max = self._G.shape[2]
        if r_max:
            if self._shared_rows:
                KTA = mp._prior_cov_all(*self._rows[0], at, ao)                 # (M, r, k)
            else:
                KTA = np.zeros((M, r_max, k))
                for m, (rt, ro) in enumerate(self._rows):
                    if rt.size:
                        KTA[m, :rt.size] = mp._prior_cov_all(rt, ro, at, ao)[m]
            B = self._Kinv @ KTA
            S = KAA - np.swapaxes(KTA, 1, 2) @ B
            Geff = KqA - self._G @ KTA
            rA = rA - np.einsum("mrk,mr->mk", B, resid)
        else:
            S, Geff = KAA, KqA
        near = np.abs(self._rows_t_pad - ta) <= self._merge_tol                   # (M, r_max), padding never near
        drop = np.any(near[:, :, None] & (self._rows_o_pad[:, :, None] == ao[None, None, :]), axis=1)   # (M, k)
        if drop.any():
            S = S.copy()
            for m, o in zip(*np.nonzero(drop)):
                S[m, o, :] = S[m, :, o] = 0.0
                S[m, o, o] = 1.0
                rA[m, o] = 0.0
                Geff[m, :, o] = 0.0
        coef = np.linalg.solve(S, rA[..., None])[..., 0]                        # (M, k)
        return np.einsum("mqk,mk->qm", Geff, coef)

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
            ta = _check_anchor_time(mp, anchor_time)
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


def _check_anchor_time(mp, time) -> float:
    """:func:`check_times_in_span` for one scalar time, in scalar arithmetic (it runs on every tick)."""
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


def _index_of(pts, t, o):
    """Row of each (t, o) in the sorted unique array pts."""
    keys = pts[:, 0] * 0.0 + pts[:, 0]
    idx = np.empty(t.size, int)
    for k, (ti, oi) in enumerate(zip(t, o)):
        hit = np.flatnonzero((keys == ti) & (pts[:, 1] == oi))
        idx[k] = hit[0]
    return idx


def _group_times(times, tol, name):
    """Group indices of times closer than tol (chained), in time order."""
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
            warnings.warn(f"{name}: via-points at times {np.array2string(ts, precision=6)} are closer than the kernel can "
                          f"separate ({MERGE_LENGTHSCALES:g} length-scales); merged into one at their mean time, values "
                          "averaged", stacklevel=4)
    return [np.array(g) for g in groups]

