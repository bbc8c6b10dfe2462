"""The follower's pathwise adaptation to hand-derived via-points, re-conditioned every tick (eq. 10).

Pure numpy/scipy (no Drake): the LeafSystems of :mod:`drake_lfd.systems.hands`
are thin adapters around :class:`ApproachReplanner` and :class:`CarryWindow`.

Approach (before the grasp).  The prior is the demonstration's approach of
the palm placed on the *nominal* grasp target (where the person is expected
to present the box), in the world frame.  On every tick the via-points -- the
pre-grasp ``X_W,target * X_target,pre`` and the grasp ``X_W,target`` that the
tracked hands give through the box (eq. 9), frozen once less than a tick
ahead -- and a value anchor at the last command (position and orientation, no
rate) condition it by the pathwise rule (eq. 7-8).  The via times are fixed,
so their factorization is computed once and a tick is matrix-vector work
plus a one-row border for the anchor (see :class:`ApproachReplanner`).

Why the stationary base kernel for the approach (:class:`~drake_lfd.primitive.BaseKernelView`):
the learned heteroscedastic kernel ``K = (a a^T) o K_base`` (eq. 3) makes the
gain of a correction at a via-point T on the query t proportional to
``a(t) / a(T)``.  The demonstration's local spread ``a`` is small where the
palm stood still (at the grasp) and large where it moved, so a few
centimetres of correction at the grasp are amplified into a much larger swing
in between, and with an anchor on every tick that amplification is fed back
tick after tick (``tests/perception/test_follower.py`` checks both kernels).  The
base kernel keeps the learned length-scale and signal variance -- the time
scale on which the motion may bend -- and drops only the amplitude
modulation, so a correction decays smoothly from its via-point and never
exceeds what the via-points ask for.  The prior *mean* stays the learned
primitive's.

Anchor.  Only the value is pinned: anchoring the rate too, on every tick,
feeds each adaptation's slope into the next and the trajectory runs away.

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
from drake_lfd.gp import Anchor, PosePrimitive
from drake_lfd.perception import scalar_se3 as ss
from drake_lfd.primitive import ZeroMeanStationaryGP
from drake_lfd.se3 import exp_map, log_map
from drake_lfd.trajectory import PoseTrajectory


def stationary_pose_primitive(pp: PosePrimitive) -> PosePrimitive:
    """The pose primitive ``pp`` adapted with its base kernel (same mean, same chart), see the module doc."""
    return pp.with_base_kernel()


class ApproachReplanner:
    """World-frame approach re-conditioned every tick on the hand-given via-poses and the last command.

    On a tick whose last command was sampled at phase ``s0``:

    * a via-point more than a tick ahead of ``s0`` takes its value from the
      hands now; one closer than that (or passed) keeps the value it had
      when it came within a tick (*frozen*): the trajectory keeps passing
      through it, so nothing is dropped from the conditioning set on the way
      (dropping a passed via-point changed the velocity by 0.1 m/s in one
      tick), and no via-point moves while it is less than a tick ahead (two
      constraints that close, moved apart since the last plan, bend the
      command by their difference per gap: a spike);
    * the value anchor at ``(s0, last command)`` is added unless ``s0`` is
      within a tick of a via time (the frozen via-point pins the trajectory
      there already, and a nearly coincident pair of rows would amplify the
      grid's interpolation error).

    Parameters
    ----------
    primitive : PosePrimitive
        The approach primitive in the world frame (its mean is the prior).
    via_times : (V,) array
        Via times, the first 0 (start), the last the grasp.
    t_grid : (Q,) array
        Query grid, containing the via times.
    """

    def __init__(self, primitive: PosePrimitive, via_times, t_grid):
        self.primitive = stationary_pose_primitive(primitive)
        self.via_times = np.asarray(via_times, float)
        self.t_grid = np.asarray(t_grid, float)
        if self.via_times.ndim != 1 or self.via_times.size < 2 or self.via_times[0] != 0.0:
            raise DrakeLfdError(f"via_times: expected (V >= 2,) times starting at 0, got {self.via_times}")
        missing = [t for t in self.via_times if np.min(np.abs(self.t_grid - t)) > 1e-12]
        if missing:
            raise DrakeLfdError(f"t_grid: must contain the via times, missing {missing}")
        self.t_grasp = float(self.via_times[-1])
        self._via_times_list = self.via_times.tolist()
        #: one tick of the grid: via-points closer than this ahead of the anchor are frozen
        self.min_gap = float(np.median(np.diff(self.t_grid)))
        self._pad = self.primitive.adapter(self.t_grid, self.via_times)  # factored once
        self.prior = self._pad.prior
        self.variance = self._pad.variance

    def live(self, anchor_phase: float) -> np.ndarray:
        """Which via-points (V,) take the hands' current value on a tick anchored at ``anchor_phase``."""
        return self.via_times > anchor_phase + self.min_gap

    def anchored(self, anchor_phase: float) -> bool:
        """Whether the anchor is far enough (a tick) from every via time to be conditioned on."""
        a = float(anchor_phase)
        return min(abs(v - a) for v in self._via_times_list) >= self.min_gap

    def condition(self, via_poses, anchor_phase=None, anchor_pose=None) -> np.ndarray:
        """Adapted poses (Q, 7) through the via-poses (V, 7), and ``anchor_pose`` at ``anchor_phase`` if given.

        An anchor within a tick of a via time is left out (see :meth:`anchored`); otherwise it borders
        the via-points' factorization (:meth:`drake_lfd.gp.PoseAdapter.condition_six` with an anchor).
        """
        via_poses = np.asarray(via_poses, float)
        if via_poses.shape != (self.via_times.size, 7):
            raise DrakeLfdError(f"via_poses: expected shape ({self.via_times.size}, 7), got {via_poses.shape}")
        # The adapter's trusted path (bitwise its validating one): the rows are checked here, finite and of
        # the right shape, and the anchor's time is clipped into the span.
        if anchor_phase is None or not self.anchored(anchor_phase):
            return self._pad.condition_six_trusted(self._tangent(via_poses))
        ta = float(np.clip(anchor_phase, 0.0, self.t_grasp))
        six = self._tangent(np.vstack([via_poses, np.asarray(anchor_pose, float)[None]]))
        return self._pad.condition_six_trusted(six[:-1], Anchor(ta, six[-1]))

    def _tangent(self, poses):
        """As :meth:`PosePrimitive.to_tangent` for the tick's own (finite, unit) poses, without its overhead."""
        if not np.all(np.isfinite(poses)):
            raise DrakeLfdError("via_poses: contains NaN or inf")
        return np.concatenate([poses[:, :3], log_map(poses[:, 3:], self.primitive.q_ref)], axis=1)

    def step(self, live_vias, used_vias, anchor_phase: float, anchor_pose, phase: float):
        """One tick: the via-poses used, the adapted trajectory, and the command at ``phase``.

        Parameters
        ----------
        live_vias : (V, 7) the via-poses the hands give now
        used_vias : (V, 7) the via-poses used on the last tick (the frozen values)
        anchor_phase, anchor_pose : where the last command was sampled, and that command
        phase : the phase to command now

        Returns
        -------
        used : (V, 7) the via-poses conditioned on (met exactly by ``poses``)
        poses : (Q, 7)
        anchored : bool
        command : (7,) the last command moved by the trajectory's increment from
            ``anchor_phase`` to ``phase`` (a frozen phase holds it exactly, and the
            grid's interpolation error does not creep in)
        """
        anchor_pose = np.asarray(anchor_pose, float)
        used = np.where(self.live(anchor_phase)[:, None], np.asarray(live_vias, float), np.asarray(used_vias, float))
        anchored = self.anchored(anchor_phase)
        poses = self.condition(used, anchor_phase if anchored else None, anchor_pose)
        traj = PoseTrajectory(self.t_grid, poses)
        return used, poses, anchored, increment_pose7(anchor_pose, traj.at(anchor_phase), traj.at(phase))


def increment_pose7(anchor, a_at, b_at) -> np.ndarray:
    """``anchor`` moved by the increment from ``a_at`` to ``b_at`` (pose7 each; rotation applied in the world)."""
    # One pose, on floats (drake_lfd.perception.scalar_se3: the numpy path's arithmetic, bitwise).
    c, a, b = (np.asarray(x, float).tolist() for x in (anchor, a_at, b_at))
    q = ss.unit4(ss.quat_multiply(ss.quat_multiply(b[3:], (-a[3], -a[4], -a[5], a[6])), c[3:]))
    return np.array([c[0] + (b[0] - a[0]), c[1] + (b[1] - a[1]), c[2] + (b[2] - a[2]), *q])


def rate_limit_pose7(prev, cmd, max_step_m: float, max_step_rad: float) -> tuple[np.ndarray, bool]:
    """``cmd`` moved back towards ``prev`` so that the step is at most ``max_step_m`` and ``max_step_rad``.

    Returns the limited pose and whether the limit bound.
    """
    prev, cmd = np.asarray(prev, float), np.asarray(cmd, float)
    # One pose pair, on floats (drake_lfd.perception.scalar_se3: the numpy path's arithmetic, bitwise).
    p, c = prev.tolist(), cmd.tolist()
    dp = ss.norm3((c[0] - p[0], c[1] - p[1], c[2] - p[2]))
    v = ss.log_map(c[3:], p[3:])
    da = ss.norm3(v)
    # A via-point that moves at exactly the filter's limit must pass: rounding is not a violation.
    fp = 1.0 if dp <= max_step_m * (1.0 + 1e-9) else max_step_m / dp
    fr = 1.0 if da <= max_step_rad * (1.0 + 1e-9) else max_step_rad / da
    if fp == 1.0 and fr == 1.0:
        return cmd, False
    return np.concatenate([prev[:3] + fp * (cmd[:3] - prev[:3]), exp_map(fr * np.array(v), prev[3:])]), True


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
        gp = ZeroMeanStationaryGP(kernel, hyperparameters, (self.tau[0], self.tau[-1]), 6)
        self.via_times = np.array([-self.dt, 0.0, self.dt])
        self._ad = gp.adapter(self.tau, self.via_times)
        self.i_next = int(np.argmin(np.abs(self.tau - self.dt)))

    def condition(self, before, last, target) -> np.ndarray:
        """Window poses (len(tau), 7) through ``before`` (-dt), ``last`` (0) and ``target`` (dt)."""
        return self.window(before, last, target).poses()

    def window(self, before, last, target) -> "CarryWindowPoses":
        """:meth:`condition`'s window, its rows mapped back to poses when asked for (:class:`CarryWindowPoses`)."""
        # Three poses relative to the last command, on floats (drake_lfd.perception.scalar_se3: the numpy
        # path's arithmetic, bitwise).
        last = np.asarray(last, float)
        lt = last.tolist()
        q0t = ss.unit4(lt[3:])
        rel = np.array([[p[0] - lt[0], p[1] - lt[1], p[2] - lt[2], *ss.log_map(p[3:], q0t)]
                        for p in (np.asarray(before, float).tolist(), lt, np.asarray(target, float).tolist())])
        if not np.isfinite(rel).all():  # checked once here: the adapter's trusted path does not check
            raise DrakeLfdError("carry window: the poses it is conditioned on contain NaN or inf")
        return CarryWindowPoses(self._ad.condition_trusted(rel), last, q0t)

    @property
    def variance(self):
        return self._ad.variance


class CarryWindowPoses:
    """A conditioned carry window (position and tangent rows relative to the last command), as poses.

    :meth:`poses` maps every row back (one numpy call, the window's
    trajectory); :meth:`rows` only the rows asked for, one at a time on
    floats (:func:`drake_lfd.perception.scalar_se3.exp_map`, bitwise the
    numpy map's rows): the tick's command and its record need three of the
    window's rows, and only a replay draws the rest.
    """

    def __init__(self, six: np.ndarray, last: np.ndarray, q0t: tuple):
        self.six, self.last, self.q0t = six, last, q0t
        self._poses = None

    def poses(self) -> np.ndarray:
        """All rows (len(tau), 7)."""
        if self._poses is None:
            six, last = self.six, self.last
            self._poses = np.concatenate([six[:, :3] + last[:3], exp_map(six[:, 3:], np.array(self.q0t))], axis=1)
        return self._poses

    def rows(self, idx) -> np.ndarray:
        """The rows ``idx`` (a list of row indices), (len(idx), 7)."""
        if self._poses is not None:
            return self._poses[idx]
        lx, ly, lz = self.last[:3].tolist()
        return np.array([(x + lx, y + ly, z + lz, *ss.exp_map((a, b, c), self.q0t))
                         for x, y, z, a, b, c in self.six[idx].tolist()])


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
