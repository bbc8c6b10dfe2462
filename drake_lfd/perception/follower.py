"""The follower's pathwise adaptation to hand-derived via-points, re-conditioned every tick (eq. 10).

Pure numpy/scipy (no Drake): the LeafSystems of :mod:`drake_lfd.systems.hands`
are thin adapters around :class:`ApproachReplanner` and :class:`CarryWindow`.

Approach (before the grasp).  The prior is the demonstration's approach of
the palm placed on the *nominal* grasp target (where the person is expected
to present the box), in the world frame.  On every tick the via-points still
ahead -- the pre-grasp ``X_W,target * X_target,pre`` and the grasp
``X_W,target`` that the tracked hands give through the box (eq. 9) -- and a
value anchor at the last command (position and orientation, no rate) condition
it by the pathwise rule (eq. 7-8).  Each via-point time has its own suffix
adapter, factored once, so a tick is matrix-vector work.

Why the stationary base kernel for the approach (:class:`StationaryKernelView`):
the learned heteroscedastic kernel ``K = (a a^T) o K_base`` (eq. 3) makes the
gain of a correction at a via-point T on the query t proportional to
``a(t) / a(T)``.  The demonstration's local spread ``a`` is small where the
palm stood still (at the grasp) and large where it moved, so a few
centimetres of correction at the grasp were amplified into a 25 cm swing in
between (seen in the world-frame attempt of an earlier revision), and with an
anchor on every tick that amplification was fed back tick after tick.  The
base kernel keeps the learned length-scale and signal variance -- the time
scale on which the motion may bend -- and drops only the amplitude
modulation, so a correction decays smoothly from its via-point and never
exceeds what the via-points ask for.  The prior *mean* stays the learned
primitive's.

Anchor.  Only the value is pinned: anchoring the rate too, on every tick,
feeds each adaptation's slope into the next and the trajectory runs away
(seen: metres off within a second).

Carry (after the grasp).  The coupled via-point of the palm (eq. 9-10) is
conditioned, on every tick, into a short receding window ``tau in [-dt, H]``
of a zero-mean GP with the learned primitive's base kernel, in coordinates
relative to the last command (position difference and rotation vector):
rows at ``tau = -dt`` (the command before), ``0`` (the last command) and
``dt`` (the coupled via-point).  The window's times are fixed, so its factor
is computed once.  The command is the window at ``tau = dt``, which *is* the
coupled via-point (met exactly, so the box stays on the closed chain); the
rest of the window is the GP's short forecast, drawn in the replay.
"""

from __future__ import annotations

import numpy as np

from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import Anchor, GaussianMovementPrimitive, PosePrimitive
from drake_lfd.kernels import base_kernel
from drake_lfd.se3 import exp_map, log_map, quat_conjugate, quat_multiply
from drake_lfd.trajectory import PoseTrajectory


class StationaryKernelView(GaussianMovementPrimitive):
    """A fitted primitive's mean with its *base* kernel (amplitude 1) for adaptation.

    ``_post_mean`` is the base primitive's (the learned prior trajectory);
    ``_prior_cov`` / ``_prior_var`` use the learned length-scale and signal
    variance with ``a(t) = 1``.  See the module docstring for why.

    Parameters
    ----------
    base : GaussianMovementPrimitive
    """

    def __init__(self, base: GaussianMovementPrimitive):
        self.__dict__.update(base.__dict__)
        self._base = base
        self._amp_memo = {}  # not the base's memo: its amplitudes differ

    def _amp_eval(self, t):
        t = np.asarray(t, float).reshape(-1)
        return np.ones((t.size, self.n_dims)), np.zeros((t.size, self.n_dims))

    def _post_mean(self, m, t, order):
        return self._base._post_mean(m, t, order)


class _ZeroMeanStationaryGP(GaussianMovementPrimitive):
    """A zero-mean GP with a stationary base kernel on a time span (for :class:`CarryWindow`)."""

    def __init__(self, kernel: str, hyperparameters, t_span, n_dims: int):
        self._kernel = kernel
        self.hyperparameters = hyperparameters
        self._t_ref = np.asarray(t_span, float)
        self._mu_ref = np.zeros((2, n_dims))
        self._amp_memo = {}

    def _amp_eval(self, t):
        t = np.asarray(t, float).reshape(-1)
        return np.ones((t.size, self.n_dims)), np.zeros((t.size, self.n_dims))

    def _post_mean(self, m, t, order):
        return np.zeros(np.asarray(t).size)


def stationary_pose_primitive(pp: PosePrimitive) -> PosePrimitive:
    """The pose primitive ``pp`` with :class:`StationaryKernelView` for adaptation (same mean, same chart)."""
    return PosePrimitive(StationaryKernelView(pp.gmp), pp.q_ref)


class ApproachReplanner:
    """World-frame approach re-conditioned on the via-poses ahead and a value anchor at the last command.

    Parameters
    ----------
    primitive : PosePrimitive
        The approach primitive in the world frame (its mean is the prior).
    via_times : (V,) array
        Via times, the first 0 (start), the last the grasp.
    t_grid : (Q,) array
        Query grid, containing the via times.
    stationary : bool
        Adapt with the base kernel (:class:`StationaryKernelView`), default True.
    """

    def __init__(self, primitive: PosePrimitive, via_times, t_grid, stationary: bool = True):
        self.primitive = stationary_pose_primitive(primitive) if stationary else primitive
        self.via_times = np.asarray(via_times, float)
        self.t_grid = np.asarray(t_grid, float)
        if self.via_times.ndim != 1 or self.via_times.size < 2 or self.via_times[0] != 0.0:
            raise DrakeLfdError(f"via_times: expected (V >= 2,) times starting at 0, got {self.via_times}")
        missing = [t for t in self.via_times if np.min(np.abs(self.t_grid - t)) > 1e-12]
        if missing:
            raise DrakeLfdError(f"t_grid: must contain the via times, missing {missing}")
        self.t_grasp = float(self.via_times[-1])
        #: via-points less than a tick ahead of the anchor are dropped: two constraints that close, with
        #: values that moved apart since the last plan, would bend the command by their difference per
        #: gap (a spike), where at a tick it moves at about the via-point's own speed
        self.min_gap = float(np.median(np.diff(self.t_grid)))
        # One adapter per suffix of the via times (k = 1..V: the via-points from k on), factored now.
        self._suffix = {k: self.primitive.adapter(self.t_grid, self.via_times[k:])
                        for k in range(1, self.via_times.size + 1)}
        self.prior = self._suffix[1].prior
        self._fast, self._prior_consts = {}, None
        if not stationary:
            raise DrakeLfdError("stationary: only the base-kernel adaptation is implemented here")

    def first_ahead(self, phase: float) -> int:
        """Index of the first via-point ahead of ``phase`` by more than :attr:`min_gap`."""
        return int(np.searchsorted(self.via_times, phase + self.min_gap, side="right"))

    def condition(self, via_poses, phase: float, anchor_pose, reference: bool = False) -> tuple[np.ndarray, int]:
        """Adapted poses (Q, 7) through ``anchor_pose`` at ``phase`` and the via-poses ahead of it.

        Parameters
        ----------
        via_poses : (V, 7) world via-poses at :attr:`via_times` (the start one is ignored once passed)
        phase : float, the anchor's time (where the last command was sampled)
        anchor_pose : (7,) the last command
        reference : bool
            Use the library's bordered update (:meth:`drake_lfd.gp.PoseAdapter.condition_six`)
            instead of the vectorized one here (same result to rounding; for tests).

        Returns
        -------
        poses : (Q, 7)
        k : index of the first via-point used
        """
        via_poses = np.asarray(via_poses, float)
        if via_poses.shape != (self.via_times.size, 7):
            raise DrakeLfdError(f"via_poses: expected shape ({self.via_times.size}, 7), got {via_poses.shape}")
        phase = float(np.clip(phase, 0.0, self.t_grasp))
        k = max(self.first_ahead(phase), 1)
        six = self.primitive.to_tangent(np.vstack([via_poses[k:], np.asarray(anchor_pose, float)[None]]),
                                        "via_poses")
        if reference:
            return self._suffix[k].condition_six(six[:-1], Anchor(phase, six[-1])), k
        return self.primitive.to_pose7(self._anchored(k, six[:-1], phase, six[-1])), k

    def step(self, via_poses, anchor_phase: float, anchor_pose, phase: float):
        """One tick: the adapted trajectory from the last command and the command at ``phase``.

        The command is the last one moved by the new trajectory's increment
        from ``anchor_phase`` to ``phase`` (so a frozen phase holds it exactly,
        and the grid's interpolation error does not creep in).  In the last
        tick before the grasp (the grasp via-point less than a tick ahead of
        the anchor, so not conditioned on) the command closes the rest of the
        way to the grasp via-point in proportion to the phase.

        Returns
        -------
        poses : (Q, 7), k : first via-point index used, command : (7,)
        """
        anchor_pose = np.asarray(anchor_pose, float)
        poses, k = self.condition(via_poses, anchor_phase, anchor_pose)
        if k >= self.via_times.size:
            f = min(1.0, max(phase - anchor_phase, 0.0) / max(self.t_grasp - anchor_phase, 1e-12))
            return poses, k, interpolate_pose7(anchor_pose, np.asarray(via_poses, float)[-1], f)
        traj = PoseTrajectory(self.t_grid, poses)
        return poses, k, increment_pose7(anchor_pose, traj.at(anchor_phase), traj.at(phase))

    def _anchored(self, k: int, via_six: np.ndarray, ta: float, value: np.ndarray) -> np.ndarray:
        """eq. 7-8 with a value anchor bordering the suffix factorization, all dimensions at once.

        The same algebra as :meth:`drake_lfd.gp.PathwiseAdapter.condition` with an
        anchor (a Schur complement of one row), specialised to the base kernel
        (``K(t, s) = sigma_f^2 k_b(t - s)``): per tick a few (M, Q) array
        operations instead of a Python loop over dimensions.
        """
        ad = self._suffix[k]._ad
        c = self._fast.get(k)
        if c is None:
            c = self._fast[k] = self._fast_constants(ad)
        view = self.primitive.gmp
        hp = view.hyperparameters
        ell, sf2 = hp.length_scale[:, None], hp.signal_variance
        r = via_six.shape[0]
        resid = via_six.T - ad._base_rows[:, :r]                                    # (M, r)
        out = ad._base_q + np.einsum("mqr,mr->qm", ad._G[:, :, :r], resid)
        kqa = sf2[:, None] * base_kernel(view.kernel, self.t_grid[None, :] - ta, ell)        # (M, Q)
        if r:
            kta = sf2[:, None] * base_kernel(view.kernel, c["rt"][None, :] - ta, ell)        # (M, r)
            B = np.einsum("mij,mj->mi", c["Kinv"], kta)
            S = sf2 * c["k0"] - np.sum(kta * B, axis=1)
            geff = kqa - np.einsum("mqr,mr->mq", ad._G[:, :, :r], kta)
            rA = value - self._prior_at(ta) - np.sum(B * resid, axis=1)
        else:
            S, geff = sf2 * c["k0"], kqa
            rA = value - self._prior_at(ta)
        return out + (geff * (rA / S)[:, None]).T

    def _fast_constants(self, ad):
        view = self.primitive.gmp
        rt = ad._rows[0][0]
        r = rt.size
        Kinv = (np.stack([np.linalg.inv(ad._L[m] @ ad._L[m].T) for m in range(view.n_dims)]) if r
                else np.zeros((view.n_dims, 0, 0)))
        return {"rt": rt, "Kinv": Kinv, "k0": float(base_kernel(view.kernel, np.zeros(1), 1.0)[0])}

    def _prior_at(self, t: float) -> np.ndarray:
        """The learned primitive's mean (M,) at one time, all dimensions at once."""
        base = self.primitive.gmp._base
        c = self._prior_consts
        if c is None:
            ob = base._obs[0]
            if not all(o.t is ob.t and not o.order.any() for o in base._obs):
                c = self._prior_consts = {"generic": True}
            else:
                c = self._prior_consts = {"x": ob.t, "ax": base._amp(ob.t)[0].T, "alpha": np.array(base._alpha),
                                          "generic": False}
        if c["generic"]:
            return np.array([base._post_mean(m, np.array([t]), np.zeros(1, int))[0] for m in range(base.n_dims)])
        hp = base.hyperparameters
        tt = np.array([t])
        a_t = base._amp(tt)[0][0]
        kb = base_kernel(base.kernel, t - c["x"][None, :], hp.length_scale[:, None])
        return base._mean_spline(t) + hp.signal_variance * a_t * np.sum(c["ax"] * kb * c["alpha"], axis=1)

    def variance(self, k: int) -> np.ndarray:
        return self._suffix[k].variance


def increment_pose7(anchor, a_at, b_at) -> np.ndarray:
    """``anchor`` moved by the increment from ``a_at`` to ``b_at`` (pose7 each; rotation applied in the world)."""
    dq = quat_multiply(b_at[None, 3:], quat_conjugate(a_at[3:])[None])
    q = quat_multiply(dq, anchor[None, 3:])[0]
    return np.concatenate([anchor[:3] + (b_at[:3] - a_at[:3]), q / np.linalg.norm(q)])


def interpolate_pose7(a, b, f: float) -> np.ndarray:
    """The pose a fraction ``f`` of the way from ``a`` to ``b`` (straight line, geodesic rotation)."""
    v = log_map(b[None, 3:], a[3:])[0]
    return np.concatenate([a[:3] + f * (b[:3] - a[:3]), exp_map((f * v)[None], a[3:])[0]])


def rate_limit_pose7(prev, cmd, max_step_m: float, max_step_rad: float) -> tuple[np.ndarray, bool]:
    """``cmd`` moved back towards ``prev`` so that the step is at most ``max_step_m`` and ``max_step_rad``.

    Returns the limited pose and whether the limit bound.
    """
    prev, cmd = np.asarray(prev, float), np.asarray(cmd, float)
    dp = float(np.linalg.norm(cmd[:3] - prev[:3]))
    v = log_map(cmd[None, 3:], prev[3:])[0]
    da = float(np.linalg.norm(v))
    fp = 1.0 if dp <= max_step_m else max_step_m / dp
    fr = 1.0 if da <= max_step_rad else max_step_rad / da
    if fp == 1.0 and fr == 1.0:
        return cmd, False
    return np.concatenate([prev[:3] + fp * (cmd[:3] - prev[:3]), exp_map((fr * v)[None], prev[3:])[0]]), True


class CarryWindow:
    """The coupled via-point conditioned into a receding window relative to the last command.

    Rows at ``tau = -dt, 0, dt`` (previous command, last command, coupled
    via-point), zero prior mean in coordinates relative to the last command.

    Parameters
    ----------
    kernel : str
        Base kernel name of the primitive whose hyperparameters are used.
    hyperparameters : Hyperparameters
        Of a 6-D pose primitive (position + tangent), e.g. the approach's.
    dt : float
        Tick period, s.
    horizon : float
        Forecast length, s.
    """

    def __init__(self, kernel, hyperparameters, dt: float, horizon: float = 0.5):
        self.dt = float(dt)
        self.tau = np.arange(-1, int(round(horizon / dt)) + 1) * self.dt
        gp = _ZeroMeanStationaryGP(kernel, hyperparameters, (self.tau[0], self.tau[-1]), 6)
        self.via_times = np.array([-self.dt, 0.0, self.dt])
        self._ad = gp.adapter(self.tau, self.via_times)
        self.i_next = int(np.argmin(np.abs(self.tau - self.dt)))

    def condition(self, before, last, target) -> np.ndarray:
        """Window poses (len(tau), 7) through ``before`` (-dt), ``last`` (0) and ``target`` (dt)."""
        P = np.vstack([before, last, target]).astype(float)
        q0 = last[3:] / np.linalg.norm(last[3:])
        rel = np.concatenate([P[:, :3] - last[:3], log_map(P[:, 3:], q0)], axis=1)
        six = self._ad.condition(rel)
        out = np.concatenate([six[:, :3] + last[:3], exp_map(six[:, 3:], q0)], axis=1)
        return out

    @property
    def variance(self):
        return self._ad.variance


def palm_speed_limits(max_speed: float, max_angular_speed: float, X_B_hands, X_B_palms) -> tuple[float, float]:
    """Speed limits (m/s, rad/s) a palm's coupled via-point obeys when the hands obey the filter's.

    A palm target is the box pose from the hands composed with the palm's
    grasp (eq. 9); the box turns with the hands, so the palm moves at most at
    the hands' speed plus their angular speed times the lever from a hand's
    grasp to the palm's, and turns at most at the hands' angular speed.

    Parameters
    ----------
    max_speed, max_angular_speed : the safety filter's limits
    X_B_hands : (2, 7) the hands' grasps in the box frame
    X_B_palms : (P, 7) the palms' grasps in the box frame
    """
    hands = np.asarray(X_B_hands, float)[:, :3]
    palms = np.asarray(X_B_palms, float).reshape(-1, 7)[:, :3]
    lever = float(np.max(np.linalg.norm(palms[:, None, :] - hands[None, :, :], axis=2)))
    return float(max_speed + max_angular_speed * lever), float(max_angular_speed)
