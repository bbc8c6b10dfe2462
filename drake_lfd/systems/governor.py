"""Time scaling of the adapted motion so that both arms stay within their joint-velocity limits.

A goal that changes late in the carry leaves the adapted trajectories little
time to reach it: followed at the clock's rate, they can ask the arms for more
joint speed than the motors have.  Each arm's differential IK then saturates
on its own, the two arms fall behind by *different* amounts, and the closed
chain through the carried box opens (``docs/physical_station.md`` has the
figures).

The :class:`SpeedGovernor` keeps the chain closed by slowing the *phase* --
the time at which every trajectory is read -- instead of the arms: both arms,
the adapters' anchors, the coupling and the grasp all follow the same phase,
so slowing it is a time re-parametrization of the whole closed-chain motion,
which leaves the geometric paths (and the via-poses) exactly as adapted.

Each tick, for the next ``horizon`` ticks of both commanded trajectories at
full speed, the governor maps each arm's commanded tool-centre twist to joint
velocities through the arm's Jacobian at the current joint angles, and takes
the largest fraction of a joint's velocity limit.  The speed scale is the
largest that keeps that fraction below ``speed_fraction``, and it changes by
at most ``max_scale_step`` per tick (so the arms slow down and speed up
smoothly); the phase advances by ``scale * dt``.

The tick runs compiled (:mod:`drake_lfd.systems.governor_kernels`, numba):
this is a Python system called from C++ every tick, and inside the running
diagram each pydrake call and numpy wrapper runs with cold caches, so the
Python tick alone cost a sixth of a kinematic run.  The compiled tick makes
the same decisions in the same operation order, with the arms' kinematics
from their six-joint chains (Drake's to rounding); ``native=False`` keeps the
Python tick, which is also taken for trajectories the kernels do not read.
"""

from __future__ import annotations

import bisect
import math
import warnings
from dataclasses import replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_lfd.coupling import GraspCompose, couple
from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import as_unit_quaternions, world_rotation_vector
from drake_lfd.systems.adam import ARM_SIDES, arm_joint_indices, arm_joint_names, control_plant_instance, tcp_frame_name
from drake_lfd.systems.lfd import TICK_HZ
from drake_lfd.systems.settings import GovernorSettings, load_control_settings
from drake_lfd.trajectory import CoupledPoseTrajectory, PoseTrajectory

try:
    # numpy's batched LAPACK solve itself: np.linalg.solve is this call behind a wrapper (type checks,
    # an errstate block) that costs more than the two 6x6 solves of a Jacobian block.  The same call,
    # so the same bits; the wrapper's singular-matrix check cannot fire on a damped J J^T.
    from numpy.linalg import _umath_linalg

    def _solve(a, b):
        return _umath_linalg.solve(a, b, signature="dd->d")
except ImportError:  # pragma: no cover - another numpy's layout
    _solve = np.linalg.solve


def twists(poses: np.ndarray, dt: float) -> np.ndarray:
    """World-frame spatial velocities [w, v] (..., K-1, 6) between consecutive pose7 rows (..., K, 7), over ``dt``.

    Row by row, so a stack of trajectories (both arms at once) gives each one's twists exactly.
    """
    poses = np.asarray(poses, float)
    v = np.diff(poses[..., :3], axis=-2) / dt
    w = world_rotation_vector(poses[..., :-1, 3:], poses[..., 1:, 3:]) / dt
    return np.concatenate([w, v], axis=-1)


def trajectory_key(trajectory) -> tuple:
    """What identifies an adapted trajectory: its revision and its leader's (-1 if none), as floats."""
    lead = trajectory.meta.get("leader_revision")
    return (float(trajectory.revision), -1.0 if lead is None else float(lead))


def _as_slice(indices):
    """``indices`` as a slice where they are consecutive (a view, not a gather), else as they are."""
    indices = np.asarray(indices)
    if indices.size and np.array_equal(indices, np.arange(indices[0], indices[0] + indices.size)):
        return slice(int(indices[0]), int(indices[0]) + indices.size)
    return indices


def _composed_position(pose, T_obj) -> list:
    """The position of ``pose * T_obj`` (pose7 floats, a unit quaternion): ``trajectory._compose_one``'s
    translation, the same expression."""
    ax, ay, az, qx, qy, qz, qw = pose
    bx, by, bz = (float(v) for v in T_obj[:3])
    tx, ty, tz = 2 * (qy * bz - qz * by), 2 * (qz * bx - qx * bz), 2 * (qx * by - qy * bx)
    return [ax + bx + qw * tx + (qy * tz - qz * ty), ay + by + qw * ty + (qz * tx - qx * tz),
            az + bz + qw * tz + (qx * ty - qy * tx)]


def _interp_floats(x: float, xp: list, fp: list) -> float:
    """``np.interp(x, xp, fp, right=0.0)`` for one x on Python floats (xp ascending): numpy's own branches
    and its one expression, ``slope * (x - xp[j]) + fp[j]``, without its per-call cost on a scalar."""
    if x != x:
        return x
    if x > xp[-1]:
        return 0.0
    if x < xp[0]:
        return fp[0]
    j = bisect.bisect_right(xp, x) - 1
    if j == len(xp) - 1 or xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    value = slope * (x - xp[j]) + fp[j]
    if value != value:  # numpy's retry from the other end of the segment
        value = slope * (x - xp[j + 1]) + fp[j + 1]
        if value != value and fp[j] == fp[j + 1]:
            value = fp[j]
    return value


#: Layout of the head of the governor's discrete state: the phase clock, then the demand profile's
#: bookkeeping; the profile's joint angles, twists and demand follow it (offsets set per plant).
_PHASE, _SCALE, _TICK, _LAG, _CHEAP, _KEY, _P0, _N, _DONE, _BUSY, _HEAD = 0, 1, 2, 3, 4, 5, 9, 10, 11, 12, 13


class SpeedGovernor(LeafSystem):
    """The phase clock of the adapted motion, slowed where the arms would exceed their joint speeds.

    Input ports
    -----------
    leader_trajectory, follower_trajectory : PoseTrajectory
        What each arm will execute (leader = ``leader_side``), on the phase.
    arm_positions : BasicVector (12)
        The commanded joint angles (left then right), for the Jacobians.

    Output ports
    ------------
    phase : BasicVector (1), s -- the phase of this tick.
    phase_ahead : BasicVector (1), s -- the phase of the next tick (what the IK should reach).
    speed_scale : BasicVector (1), in [min_scale, 1].

    State
    -----
    One discrete vector (and a copy of each output, its own group), updated at
    the tick (a discrete update, so the IK stepping at the same tick reads this
    tick's phase, not the next):
    ``phase, scale, tick, lag, cheap_ticks`` (the ticks with adapted
    trajectories, the last measured tracking lag in m, how many ticks took the
    cheap path), then the demand profile: the revisions it was computed for
    (4), its first phase, its length n, how many of its ticks are computed,
    the first of them that nears the fraction (-1: none yet), the joint angles
    predicted at the last computed tick, the twists of both arms over the n
    ticks, and the demand at the n ticks (zero-padded).

    The profile is computed lazily: its twists at once when it is renewed,
    its Jacobian blocks only as far as the ticks ahead of the phase need them
    (``horizon`` ticks and a block); a profile renewed a second later, or
    replaced by the follower's adaptation on the next tick, is never computed
    to its end.  Every tick reads exactly the values the whole profile would
    give (``lazy_profile=False`` computes it whole, for comparison).
    :attr:`log` is telemetry only (one row per tick, for summaries).

    Args:
        velocity_limits: (12,) joint-velocity limits, rad/s (left then right).
        leader_side: which arm the leader trajectory drives.
        speed_fraction: the largest fraction of a velocity limit the plan may ask for.
        horizon, max_scale_step, max_scale_rise, min_scale: override the settings' values
            (ticks ahead; the largest fall and rise of the scale per tick; its floor).
        held_interval, held_speed_limit: optionally, the tool-centre speed (m/s) is also kept
            below ``held_speed_limit`` between the skill times ``held_interval`` (the carry).
        period: the tick, s.
        plant: the run's ADAM-only control plant, for the Jacobians (loaded if omitted).
        settings: a :class:`~drake_lfd.systems.settings.GovernorSettings`
            (default: ``models/scenarios/control.yaml``'s).
        lazy_profile: compute the demand profile only as far ahead as the ticks read it (the
            default; False: whole, when it is renewed -- the same scales, at more cost).
        native: take the tick in compiled code (:mod:`~drake_lfd.systems.governor_kernels`: the
            same decisions, the arms' kinematics from their chains; the default where the plant is
            ADAM's two six-joint arms); False: the Python tick and pydrake's kinematics, for
            comparison.
    """

    def __init__(self, velocity_limits, leader_side: str = "left", speed_fraction: float = 0.85,
                 horizon: int | None = None, max_scale_step: float | None = None,
                 max_scale_rise: float | None = None, min_scale: float | None = None, held_interval=None,
                 held_speed_limit: float | None = None, period: float = 1.0 / TICK_HZ, plant=None,
                 settings: GovernorSettings | None = None, lazy_profile: bool = True, native: bool = True):
        super().__init__()
        settings = load_control_settings().speed_governor if settings is None else settings
        overrides = {k: v for k, v in (("horizon", horizon), ("max_scale_step", max_scale_step),
                                        ("max_scale_rise", max_scale_rise), ("min_scale", min_scale))
                     if v is not None}
        settings = replace(settings, **overrides)
        vmax = np.asarray(velocity_limits, float)
        if vmax.shape != (12,) or not np.all(vmax > 0):
            raise DrakeLfdError(f"velocity_limits: expected 12 positive joint-velocity limits, got {vmax}")
        if leader_side not in ARM_SIDES:
            raise DrakeLfdError(f"leader_side: expected one of {ARM_SIDES}, got {leader_side!r}")
        if not 0.0 < speed_fraction <= 1.0:
            raise DrakeLfdError(f"speed_fraction: expected a value in (0, 1], got {speed_fraction}")
        if int(settings.horizon) < 1:
            raise DrakeLfdError(f"horizon: expected at least 1 tick, got {settings.horizon}")
        if not 0.0 < settings.max_scale_step <= 1.0 or not 0.0 < settings.min_scale <= 1.0:
            raise DrakeLfdError(f"max_scale_step, min_scale: expected values in (0, 1], got "
                                f"{settings.max_scale_step}, {settings.min_scale}")
        if not 0.0 < settings.max_scale_rise <= 1.0:
            raise DrakeLfdError(f"max_scale_rise: expected a value in (0, 1], got {settings.max_scale_rise}")
        if held_speed_limit is not None and not (held_speed_limit > 0 and held_interval is not None):
            raise DrakeLfdError(f"held_speed_limit: expected a speed > 0 m/s with a held_interval, got "
                                f"{held_speed_limit}, {held_interval}")
        self.settings = settings
        self.vmax = vmax
        self.leader_side = leader_side
        self.speed_fraction, self.horizon = float(speed_fraction), int(settings.horizon)
        self.max_scale_step, self.min_scale, self.period = (float(settings.max_scale_step),
                                                            float(settings.min_scale), float(period))
        self.max_scale_rise = float(settings.max_scale_rise)
        self.held_speed_limit = None if held_speed_limit is None else float(held_speed_limit) / self.speed_fraction
        self.held_interval = None if held_interval is None else tuple(float(x) for x in held_interval)
        self.jacobian_every = int(settings.jacobian_every)
        self.profile_window, self.profile_every = float(settings.profile_window), float(settings.profile_every)
        self.lag_ok, self.lag_stop = float(settings.lag_ok), float(settings.lag_stop)
        self.plant, self.adam = control_plant_instance(plant)
        self._ctx = self.plant.CreateDefaultContext()
        self._full = np.zeros(self.plant.num_positions())
        self._q_idx = {s: arm_joint_indices(self.plant, self.adam, s) for s in ARM_SIDES}
        self._v_idx = {s: np.array([self.plant.GetJointByName(n, self.adam).velocity_start()
                                    for n in arm_joint_names(s)]) for s in ARM_SIDES}
        self._frames = {s: self.plant.GetFrameByName(tcp_frame_name(s), self.adam) for s in ARM_SIDES}
        self._vmax_sides = np.stack([vmax[:6, None], vmax[6:, None]])  # (2, 6, 1), as ARM_SIDES
        # ADAM's control plant has the two arms' joints as its positions, left then right: the
        # joint angles then go to it as they are, and each arm's Jacobian columns are a slice.
        order = np.concatenate([self._q_idx[s] for s in ARM_SIDES])
        self._q_direct = self.plant.num_positions() == 12 and np.array_equal(order, np.arange(12))
        self._v_cols = [_as_slice(self._v_idx[s]) for s in ARM_SIDES]
        self._frame_pair = [self._frames[s] for s in ARM_SIDES]
        self._world, self._zero3 = self.plant.world_frame(), np.zeros(3)
        # Scratch for the demand's Jacobian blocks (overwritten by every block, never state).
        self._J = np.empty((2, 6, 6))
        self._JJt = np.empty((2, 6, 6))
        self._Jt = self._J.transpose(0, 2, 1)
        #: telemetry, per tick: (t, phase, speed scale, next tick's demand at full speed (nan on a cheap
        #: tick), IK lag in m)
        self.log = []
        empty = PoseTrajectory(np.array([0.0, 1.0]), np.tile([0, 0, 0, 0, 0, 0, 1.0], (2, 1)), -1)
        self._traj = {r: self.DeclareAbstractInputPort(f"{r}_trajectory", AbstractValue.Make(empty))
                      for r in ("leader", "follower")}
        self._q = self.DeclareVectorInputPort("arm_positions", 12)
        self._lead_in, self._follow_in = self._traj["leader"], self._traj["follower"]
        self._n_profile = int(np.ceil(self.profile_window / self.period)) + 2
        # The tick's fixed grids, made once: the horizon's phase offsets, the profile's, the slack.
        self._ahead = self.period * np.arange(self.horizon)
        self._profile_offsets = self.period * np.arange(self._n_profile)
        self._slack_steps = self.max_scale_step * np.maximum(np.arange(self.horizon) - 1, 0)
        self._slack_list = self._slack_steps.tolist()
        self._sample_offsets = self.period * np.arange(self._n_profile + 1)
        self._damping = self.settings.damping * np.eye(6)
        self._offsets = self._profile_offsets.tolist()
        self._busy = float(self.settings.busy_fraction) * self.speed_fraction
        # A whole profile with nothing above busy_fraction asks for a scale of exactly 1 anywhere along
        # it (every tick's need is above 1 / busy_fraction > 1), when that is clearly above 1.
        self._quiet_is_full = self._busy * (1.0 + 1e-9) < self.speed_fraction
        # Pure functions of immutable trajectories, remembered per trajectory object (never state): the
        # revision keys of the last pair, and the pose rows as Python floats for the lag's positions.
        self._key_memo = (None, None, None)
        self._phases_memo = (None, None, None, None)
        self._lag_memo = (None, None, None)
        self._compose_memo = (None, None)
        self._ahead_list = self._ahead.tolist()
        self._lag_every, self._lag_cheap = int(self.settings.lag_check_every), 0.5 * self.lag_ok
        self._ahead_span = self.horizon * self.period
        self._follower_side = "right" if leader_side == "left" else "left"
        self.lazy_profile = bool(lazy_profile)
        nq = self.plant.num_positions()
        self._iq, self._itw = slice(_HEAD, _HEAD + nq), _HEAD + nq
        self._idem = self._itw + 12 * self._n_profile
        x0 = np.zeros(self._idem + self._n_profile)
        x0[_SCALE], x0[_KEY:_P0], x0[_BUSY] = 1.0, -2.0, -1.0  # full speed, no profile yet
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self._x0 = x0
        # The three outputs are copies of the state, each its own group so that Drake serves them
        # without a Python call on every tick (every adapter, sampler and the station reads them).
        self._out = {name: self.DeclareDiscreteState(BasicVector([v])) for name, v in (
            ("phase", 0.0), ("phase_ahead", 0.0 + 1.0 * self.period), ("speed_scale", 1.0))}
        self._state_i = int(self._state)
        self._out_i = [int(self._out[name]) for name in ("phase", "phase_ahead", "speed_scale")]
        self.native = bool(native) and self._q_direct and nq == 12
        if self.native:
            try:
                self._init_native()
            except ImportError as e:  # numba missing or broken: the same decisions, at the Python tick's cost
                warnings.warn(f"speed governor: the compiled tick is not available ({e}); using the Python tick")
                self.native = False
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)  # lets tests and tools step it by hand
        for name, group in self._out.items():
            self.DeclareStateOutputPort(name, group)

    def _init_native(self):
        """The compiled tick's fixed arguments: the arms' chains, the settings as floats, the state's layout."""
        from drake_lfd.systems import governor_kernels as gk

        chains = gk.ArmChains(self.plant, self.adam)
        consts = np.zeros(gk.C_N)
        consts[[gk.C_PERIOD, gk.C_FRACTION, gk.C_STEP, gk.C_RISE, gk.C_MIN, gk.C_LAG_OK, gk.C_LAG_STOP]] = (
            self.period, self.speed_fraction, self.max_scale_step, self.max_scale_rise, self.min_scale,
            self.lag_ok, self.lag_stop)
        consts[gk.C_LAG_CHEAP], consts[gk.C_BUSY], consts[gk.C_SPAN] = self._lag_cheap, self._busy, self._ahead_span
        consts[gk.C_QUIET], consts[gk.C_LAZY] = float(self._quiet_is_full), float(self.lazy_profile)
        consts[gk.C_DAMPING], consts[gk.C_EVERY] = float(self.settings.damping), float(self.jacobian_every)
        consts[gk.C_LAG_EVERY], consts[gk.C_LEFT_LEADS] = float(self._lag_every), float(self.leader_side == "left")
        consts[gk.C_WINDOW], consts[gk.C_RENEW_EVERY] = self.profile_window, self.profile_every
        if self.held_speed_limit is not None:
            consts[gk.C_HELD_LIMIT] = self.held_speed_limit
            consts[gk.C_HELD_A], consts[gk.C_HELD_B] = self.held_interval
        layout = np.array([self._iq.start, self._itw, self._idem, self._n_profile, self.plant.num_positions()],
                          np.int64)
        vmax = np.ascontiguousarray(self._vmax_sides[:, :, 0])
        self._kernel = gk.governor_tick_packed
        self._kernel_fixed = gk.pack_fixed(consts, layout, self._profile_offsets, self._sample_offsets, self._ahead,
                                           self._slack_steps, chains, vmax, self._n_profile)
        self._k_pair = gk.R_KEY, gk.R_MODE, gk.R_H0, gk.R_H1, gk.R_COUPLING, gk.R_N, gk.K_T, gk.K_Q, gk.K_HOLD
        self._kernel_out = np.zeros(8)
        self._native_memo = (None, None, None)
        # Compiled (or loaded from numba's cache) now, not on the run's first tick: one tick on a scratch copy
        # of the initial state, for a resting pair of trajectories.
        rest = PoseTrajectory(np.array([0.0, 1.0]), np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (2, 1)), 0)
        plan = self._native_plan(rest, rest)
        self._kernel(self._x0.copy(), np.zeros(12), *plan, *self._kernel_fixed, self._kernel_out.copy())
        self._native_memo = (None, None, None)

    def _native_plan(self, lead, follow):
        """The compiled tick's trajectory arguments for a pair, remembered for the last pair; None where the
        Python tick must read them (a follower on another leader, a trajectory of another kind)."""
        m_lead, m_follow, plan = self._native_memo
        if lead is not m_lead or follow is not m_follow:
            coupled = getattr(follow, "leader", None)
            mode = 0 if coupled is None else (1 if coupled is lead else 2)
            plain_lead = type(lead) is PoseTrajectory or (type(lead) is CoupledPoseTrajectory and lead.leader is None)
            plan = None
            if plain_lead and type(follow) in (PoseTrajectory, CoupledPoseTrajectory) and mode != 2:
                r_key, r_mode, r_h0, r_h1, r_c, r_n, k_t, k_q, k_hold = self._k_pair
                pair = np.zeros(r_n)
                pair[r_key:r_key + 4], pair[r_mode] = self._key(lead, follow), mode
                pair[r_h0], pair[r_h1] = (follow.hold[0] - 1e-9, follow.hold[1] + 1e-9) if mode else (0.0, -1.0)
                if mode == 1:  # T_obj's translation, its quaternion as couple() normalizes it, the raw hold
                    T_obj = np.asarray(follow.T_obj, float)
                    pair[r_c + k_t:r_c + k_t + 3] = T_obj[:3]
                    pair[r_c + k_q:r_c + k_q + 4] = as_unit_quaternions(T_obj[3:], "T_obj quaternion")
                    pair[r_c + k_hold:r_c + k_hold + 2] = follow.hold
                plan = (pair, np.ascontiguousarray(lead.t, float), np.ascontiguousarray(lead.poses, float),
                        np.ascontiguousarray(follow.t, float), np.ascontiguousarray(follow.poses, float))
            self._native_memo = (lead, follow, plan)
        return plan

    def cheap_ticks(self, context) -> int:
        """How many ticks took the cheap path (nothing ahead near the limits), in ``context``."""
        return int(context.get_discrete_state(self._state).get_value()[_CHEAP])

    def set_phase(self, context, phase: float, scale: float = 1.0) -> None:
        """Put the phase and the speed scale into ``context`` (e.g. to start a run part-way)."""
        x = context.get_mutable_discrete_state(self._state).get_mutable_value()
        x[_PHASE], x[_SCALE] = float(phase), float(scale)
        self._write_outputs(context.get_mutable_state(), float(phase), float(scale))

    def _write_outputs(self, state, phase: float, scale: float) -> None:
        """The output groups from the phase and scale just written (``state``: a State or DiscreteValues)."""
        get = getattr(state, "get_mutable_discrete_state", None)
        values = get() if get is not None else state
        for name, v in (("phase", phase), ("phase_ahead", phase + scale * self.period), ("speed_scale", scale)):
            values.get_mutable_vector(self._out[name]).SetAtIndex(0, v)

    def demand(self, q, trajectories: dict, phase: float, n_ticks: int | None = None) -> np.ndarray:
        """Per tick ahead (``n_ticks``,): largest |joint velocity| / limit of both arms at full speed.

        Tick k is the motion from ``phase + k dt`` to ``phase + (k + 1) dt``.
        The joint velocities come from each arm's Jacobian along the way: the
        joint angles are carried forward from ``q`` by the predicted steps,
        and the Jacobian is re-evaluated every ``jacobian_every`` ticks (near
        a singularity it changes fast enough that the current one alone
        under-estimates the demand a few ticks ahead).
        """
        n = self.horizon if n_ticks is None else int(n_ticks)
        V, worst = self._twists_ahead(trajectories, phase, n)
        self._advance(self._positions(q).copy(), V.transpose(0, 2, 1), worst, 0, n)
        return worst

    def _twists_ahead(self, trajectories: dict, phase: float, n: int):
        """Both arms' twists (2, n, 6) (as ARM_SIDES) over the n ticks from ``phase``, and the demand the
        held-speed limit alone makes of them (n,)."""
        times = phase + self._sample_offsets[:n + 1]
        lead, follow = trajectories[self.leader_side], trajectories[self._follower_side]
        poses = {self.leader_side: lead.sample(times)}
        # A follower on the leader * T_obj composes the leader's own samples: the leader is not sampled twice.
        poses[self._follower_side] = (self._follower_samples(follow, times, poses[self.leader_side],
                                                             self._composer(follow.T_obj))
                                      if getattr(follow, "leader", None) is lead else follow.sample(times))
        V = twists(np.stack([poses[s] for s in ARM_SIDES]), self.period)  # zero past the end
        if self.held_speed_limit is None:
            return V, np.zeros(n)
        # While the object is held its speed is limited too (friction holds it, not a latch).
        t_a, t_b = self.held_interval
        held = (times[:-1] >= t_a) & (times[:-1] <= t_b)
        return V, np.where(held, np.linalg.norm(V[:, :, 3:], axis=2).max(axis=0) / self.held_speed_limit, 0.0)

    @staticmethod
    def _follower_samples(follow, times: np.ndarray, leader_poses: np.ndarray, compose=None) -> np.ndarray:
        """``follow.sample(times, leader_poses=leader_poses)`` for a coupled follower: when every time is in
        its hold, each row is the composition alone, and its own grid's samples (overwritten) are skipped.
        ``compose``: a :class:`~drake_lfd.coupling.GraspCompose` of ``follow.T_obj`` (bitwise ``couple``)."""
        t_a, t_b = follow.hold
        if times[0] >= t_a - 1e-9 and times[-1] <= t_b + 1e-9:  # times ascend: all of them held
            return couple(leader_poses, follow.T_obj) if compose is None else compose(leader_poses)
        return follow.sample(times, leader_poses=leader_poses)

    def _composer(self, T_obj) -> GraspCompose:
        """A :class:`~drake_lfd.coupling.GraspCompose` of ``T_obj``, remembered for the last T_obj (a coupling
        hands the same one to every command it makes; its values are compared, a copy is what is composed)."""
        m_T, compose = self._compose_memo
        if m_T is not T_obj or not np.array_equal(compose.T_obj, T_obj):
            compose = GraspCompose(T_obj)
            self._compose_memo = (T_obj, compose)
        return compose

    def _advance(self, full: np.ndarray, Vs: np.ndarray, worst: np.ndarray, k0: int, k1: int) -> None:
        """The Jacobian blocks of ticks ``k0`` to ``k1`` (``k0`` on a block's start): each tick's joint
        demand maxed into ``worst``, the joint angles ``full`` carried forward in place.

        ``Vs``: both arms' twists (2, 6, >= k1).  Both arms advance together: their chains share
        no joint, so one arm's Jacobian does not depend on the other's angles, one SetPositions (one
        kinematics pass) serves both, and the two damped least-squares solves are one batched call.
        Only the joint angles carry from one block to the next; the demand is read off at the end.
        """
        dq_all = np.empty((2, 6, k1 - k0))
        every, period, plant, ctx = self.jacobian_every, self.period, self.plant, self._ctx
        calc, kV, world, zero = plant.CalcJacobianSpatialVelocity, JacobianWrtVariable.kV, self._world, self._zero3
        (f_l, f_r), (c_l, c_r) = self._frame_pair, self._v_cols
        J, JJt, damping = self._J, self._JJt, self._damping
        Jt = self._Jt
        direct, q_l, q_r = self._q_direct, self._q_idx["left"], self._q_idx["right"]
        add_reduce = np.add.reduce
        for b0 in range(k0, k1, every):
            b1 = min(b0 + every, k1)
            plant.SetPositions(ctx, full)
            J[0] = calc(ctx, kV, f_l, zero, world, world)[:, c_l]
            J[1] = calc(ctx, kV, f_r, zero, world, world)[:, c_r]
            np.matmul(J, Jt, out=JJt)
            JJt += damping
            # Damped least squares: near a singularity the demand is large but finite.
            dq = Jt @ _solve(JJt, Vs[:, :, b0:b1])  # (2, 6, block)
            dq_all[:, :, b0 - k0:b1 - k0] = dq
            step = add_reduce(dq, 2) * period  # ndarray.sum's own reduction, without its wrapper
            if direct:
                full += step.reshape(12)
            else:
                full[q_l] += step[0]
                full[q_r] += step[1]
        # |dq| / limit in place, then the largest of the 12 joints per tick (a max, exact in any order).
        np.divide(np.abs(dq_all, out=dq_all), self._vmax_sides, out=dq_all)
        part = worst[k0:k1]
        np.maximum(part, np.maximum.reduce(dq_all.reshape(12, k1 - k0), 0), out=part)

    def profile(self, q, trajectories: dict, phase: float):
        """(phases, demand): the demand along the trajectories from ``phase``, at full speed.

        Over ``profile_window`` s ahead, computed once per pair of trajectory
        revisions (a goal change) and again every ``profile_every`` s, from the
        joint angles at that tick; a tick in between only reads it.
        """
        n = self._profile_length(trajectories, phase)
        return phase + self.period * np.arange(n), self.demand(q, trajectories, phase, n)

    def _profile_length(self, trajectories: dict, phase: float) -> int:
        end = min(max(tr.t[-1] for tr in trajectories.values()), phase + self.profile_window)
        return min(max(int(np.ceil((end - phase) / self.period)), 1), self._n_profile)

    def tracking_lag(self, q, trajectories: dict, phase: float) -> float:
        """How far (m) either tool-centre point at joint angles q is from its trajectory at ``phase``."""
        return self._lag(q, trajectories[self.leader_side], trajectories[self._follower_side], phase)

    def _lag(self, q, lead, follow, phase: float) -> float:
        """:meth:`tracking_lag` of the leader's and the follower's trajectories, in plain floats: the
        trajectories' own arithmetic (``at``'s lerp and normalization, the held follower's composition),
        only the positions formed, and no numpy call on three or four values."""
        plant, ctx = self.plant, self._ctx
        plant.SetPositions(ctx, q if self._q_direct and type(q) is np.ndarray else self._positions(q))
        f_l, f_r = self._frame_pair
        left = f_l.CalcPoseInWorld(ctx).translation().tolist()
        right = f_r.CalcPoseInWorld(ctx).translation().tolist()
        lead_at, follow_at, mode, h0, h1, offset = self._lag_plan(lead, follow)
        phase = float(phase)
        held = mode and h0 <= phase <= h1  # follow._held(phase)
        pose = lead_at(phase)
        if held and mode == 1:  # the follower on this leader * T_obj
            bx, by, bz = offset
            ax, ay, az, qx, qy, qz, qw = pose
            tx, ty, tz = 2 * (qy * bz - qz * by), 2 * (qz * bx - qx * bz), 2 * (qx * by - qy * bx)
            other = (ax + bx + qw * tx + (qy * tz - qz * ty), ay + by + qw * ty + (qz * tx - qx * tz),
                     az + bz + qw * tz + (qx * ty - qy * tx))  # _composed_position's expression
        elif held:  # held on a leader of its own
            other = follow.at(phase)[:3].tolist()
        else:
            other = follow_at(phase)
        if self.leader_side == "left":
            (px, py, pz), (ox, oy, oz) = pose[:3], other[:3]
        else:
            (ox, oy, oz), (px, py, pz) = pose[:3], other[:3]
        # as ARM_SIDES, the left palm first: the larger of the two distances
        dx, dy, dz = left[0] - px, left[1] - py, left[2] - pz
        lag = max(0.0, math.sqrt(dx * dx + dy * dy + dz * dz))
        dx, dy, dz = right[0] - ox, right[1] - oy, right[2] - oz
        return max(lag, math.sqrt(dx * dx + dy * dy + dz * dz))

    def _lag_plan(self, lead, follow) -> tuple:
        """How :meth:`_lag` reads a trajectory pair, remembered for the last pair: the leader's and the
        follower's float readers (:meth:`_pose_at`), whether the follower is coupled (1: on this leader,
        2: on another, 0: not), its hold with ``_held``'s margins, and T_obj's offset as floats."""
        m_lead, m_follow, plan = self._lag_memo
        if lead is not m_lead or follow is not m_follow:
            coupled = getattr(follow, "leader", None)
            mode = 0 if coupled is None else (1 if coupled is lead else 2)
            h0, h1 = (follow.hold[0] - 1e-9, follow.hold[1] + 1e-9) if mode else (0.0, -1.0)
            offset = tuple(float(v) for v in follow.T_obj[:3]) if mode == 1 else None
            plan = (self._floats_reader(lead), self._floats_reader(follow), mode, h0, h1, offset)
            self._lag_memo = (lead, follow, plan)
        return plan

    @staticmethod
    def _floats_reader(trajectory):
        """The function :meth:`_pose_at` calls for ``trajectory``."""
        at_floats = getattr(trajectory, "at_floats", None)
        return at_floats if at_floats is not None else (lambda phase: trajectory.at(phase).tolist())

    @staticmethod
    def _pose_at(trajectory, phase: float) -> list:
        """``trajectory.at(phase)`` as 7 floats (:meth:`~drake_lfd.trajectory.PoseTrajectory.at_floats` where it
        has it, else its own ``at``)."""
        at_floats = getattr(trajectory, "at_floats", None)
        return at_floats(phase) if at_floats is not None else trajectory.at(phase).tolist()

    def _positions(self, q) -> np.ndarray:
        """The control plant's positions for the arms' joint angles q (12,), left then right."""
        q = np.asarray(q, float)
        if self._q_direct:
            return q
        full = self._full
        full[self._q_idx["left"]], full[self._q_idx["right"]] = q[:6], q[6:]
        return full

    def scale_target(self, demand: np.ndarray) -> float:
        """The largest scale now from which every tick ahead can still be slowed to its own limit.

        Tick k ahead needs a scale <= ``speed_fraction / demand[k]``; the scale
        falls by at most ``max_scale_step`` per tick, so it must be no more
        than that plus ``k * max_scale_step`` now.
        """
        need = self.speed_fraction / np.maximum(demand, 1e-12)
        # One tick of slack: the scale chosen now is first applied one tick later (the commanded
        # joint speeds follow the demand of the tick before with the scale of this one).
        slack = self._slack_steps if demand.size == self.horizon else \
            self.max_scale_step * np.maximum(np.arange(demand.size) - 1, 0)
        return float(min(1.0, need[0], np.min(need + slack)))

    def _horizon_target(self, phase: float, phases: list, profile: list) -> tuple:
        """(demand now, :meth:`scale_target`) of the horizon from ``phase`` on the profile (floats), in one pass:
        ``np.interp(phase + ahead, phases, profile, right=0.0)`` point by point, then
        :meth:`_scale_target_list`'s arithmetic on it."""
        f, demand_now, need_now, sums = self.speed_fraction, None, None, []
        for a, slack in zip(self._ahead_list, self._slack_list):
            d = _interp_floats(phase + a, phases, profile)
            need = f / max(d, 1e-12)
            if demand_now is None:
                demand_now, need_now = d, need
            sums.append(need + slack)
        return demand_now, float(min(1.0, need_now, min(sums)))

    def _scale_target_list(self, demand: list) -> float:
        """:meth:`scale_target` of the horizon's demand as Python floats (the same roundings, no numpy)."""
        f = self.speed_fraction
        need = [f / max(d, 1e-12) for d in demand]
        return float(min(1.0, need[0], min([a + b for a, b in zip(need, self._slack_list)])))

    def _renew_profile(self, x, key, q, trajectories: dict, phase: float) -> int:
        """Start a new demand profile from ``phase`` and the joint angles ``q`` in the state ``x``: its
        twists and held-speed demand now, no Jacobian block yet.  Returns its length in ticks."""
        n = self._profile_length(trajectories, phase)
        V, held = self._twists_ahead(trajectories, phase, n)
        x[_KEY:_P0], x[_P0], x[_N], x[_DONE], x[_BUSY] = key, phase, n, 0, -1
        x[self._iq] = self._positions(q)
        self._profile_twists(x)[:, :, :n] = V.transpose(0, 2, 1)
        demand = x[self._idem:]
        demand[:n], demand[n:] = held, 0.0
        return n

    def _profile_twists(self, x) -> np.ndarray:
        return x[self._itw:self._idem].reshape(2, 6, self._n_profile)

    def _extend_profile(self, x, p0: float, n: int, done: int, busy: int, phase: float):
        """Compute the profile's blocks until its last computed tick is ``horizon`` ticks past ``phase``
        (or it is whole); returns (done, busy): its computed ticks and the first that nears the fraction."""
        off, span, every = self._offsets, self._ahead_span, self.jacobian_every
        target = done
        while target < n and (target == 0 or p0 + off[target - 1] - span <= phase or not self.lazy_profile):
            target = min(target + every, n)
        if target == done:
            return done, busy
        demand = x[self._idem:self._idem + n]
        self._advance(x[self._iq], self._profile_twists(x), demand, done, target)
        if busy < 0:
            hit = np.flatnonzero(demand[done:target] > self._busy)
            busy = done + int(hit[0]) if hit.size else -1
        x[_DONE], x[_BUSY] = target, busy
        return target, busy

    def _key(self, lead, follow) -> tuple:
        """The revision keys of a trajectory pair (:func:`trajectory_key` of each), remembered for the last pair."""
        m_lead, m_follow, key = self._key_memo
        if lead is not m_lead or follow is not m_follow:
            key = (*trajectory_key(lead), *trajectory_key(follow))
            self._key_memo = (lead, follow, key)
        return key

    def _update(self, context, discrete_state):
        if not self.native:
            return self._update_python(context, discrete_state)
        lead, follow = self._lead_in.Eval(context), self._follow_in.Eval(context)
        plan = None if lead.revision < 0 or follow.revision < 0 else self._native_plan(lead, follow)
        if plan is None:
            return self._update_python(context, discrete_state)
        x = discrete_state.get_mutable_value(self._state_i)
        out = self._kernel_out
        self._kernel(x, self._q.Eval(context), *plan, *self._kernel_fixed, out)
        phase_now, scale_log, demand, lag, phase, ahead, scale, cheap = out.tolist()
        if cheap < 0:  # a trajectory only the Python tick reads (its profile is renewed and extended the same)
            return self._update_python(context, discrete_state)
        self.log.append((context.get_time(), phase_now, scale_log, demand, lag))
        out_phase, out_ahead, out_scale = self._out_i
        discrete_state.get_mutable_value(out_phase)[0] = phase
        discrete_state.get_mutable_value(out_ahead)[0] = ahead
        discrete_state.get_mutable_value(out_scale)[0] = scale

    def _update_python(self, context, discrete_state):
        # Plain floats throughout: this runs every tick, and numpy's per-call overhead on a handful of
        # values costs more than the arithmetic.  ``x`` starts as a copy of the current state.
        x = discrete_state.get_mutable_value(self._state_i)
        phase_now, scale_now, tick, last_lag, cheap, k0, k1, k2, k3, p0, n, done, busy = x[:_HEAD].tolist()
        period = self.period
        phase = phase_now + scale_now * period  # the next tick's phase, at the scale this one has
        lead, follow = self._lead_in.Eval(context), self._follow_in.Eval(context)
        if lead.revision < 0 or follow.revision < 0:
            self.log.append((context.get_time(), phase_now, scale_now, 0.0, 0.0))
            x[_PHASE], x[_SCALE] = phase, 1.0  # nothing adapted yet
            self._write_outputs(discrete_state, phase, 1.0)
            return
        tick += 1  # the ticks with adapted trajectories
        key = self._key(lead, follow)
        q = None
        n, done, busy = int(n), int(done), int(busy)
        offsets, span = self._offsets, self._ahead_span
        # New trajectories, or a while since the last profile (its joint angles were predicted
        # open loop): profile the motion ahead from the joint angles of this tick.
        if key != (k0, k1, k2, k3) or phase > p0 + self.profile_every:
            q = self._q.Eval(context)
            trajectories = {self.leader_side: lead, self._follower_side: follow}
            p0, n, done, busy = phase, self._renew_profile(x, key, q, trajectories, phase), 0, -1
        if done < n and (done == 0 or p0 + offsets[done - 1] - span <= phase):
            done, busy = self._extend_profile(x, p0, n, done, busy, phase)
        # Until this phase the horizon ahead asks for well under the fraction: a tick at full speed
        # there need not look at the profile.  Not all of it computed (and none of it near the
        # fraction), the profile is clear at least until its last computed tick, which is past this one.
        clear_until = p0 + offsets[busy if busy >= 0 else done - 1] - span
        clear = scale_now == 1.0 and phase < clear_until
        if clear and last_lag < self._lag_cheap and int(tick) % self._lag_every:
            # The cheap tick (most of them): nothing ahead near the limits, the IK on its target
            # (checked every few ticks); the scale stays 1, and so does its output.
            self.log.append((context.get_time(), phase_now, 1.0, float("nan"), last_lag))
            x[_PHASE], x[_TICK], x[_CHEAP] = phase, tick, cheap + 1
            out_phase, out_ahead, _ = self._out_i
            discrete_state.get_mutable_value(out_phase)[0] = phase
            discrete_state.get_mutable_value(out_ahead)[0] = phase + 1.0 * period
            return
        memo = self._phases_memo  # the profile's phases, a pure function of its start and length
        if memo[0] != p0 or memo[1] != n:
            phases = p0 + self._profile_offsets[:n]
            memo = self._phases_memo = (p0, n, phases, phases.tolist())
        phases = memo[3]
        profile = x[self._idem:self._idem + n].tolist()
        # np.interp(..., right=0.0) and scale_target on the profile as floats (_interp_floats: the same roundings).
        if clear or (busy < 0 and done == n and self._quiet_is_full):
            # Nothing ahead nears the fraction (every tick's need is above 1 / busy_fraction), so the
            # demand's target is 1 exactly: only the lag is checked, the demand read at this tick alone.
            # So too past the clear part of a whole profile none of which nears it (the motion's end).
            demand_now, target = _interp_floats(phase, phases, profile), 1.0
        else:
            demand_now, target = self._horizon_target(phase, phases, profile)
        lag = self._lag(self._q.Eval(context) if q is None else q, lead, follow, phase_now)
        if lag > self.lag_ok:
            # The IK has fallen behind its target (out of reach, or at a limit): let the target wait for
            # it, so that it is not caught up at full joint speed when it comes back into reach.
            target = min(target, max(0.0, (self.lag_stop - lag) / (self.lag_stop - self.lag_ok)))
        new = min(max(target, scale_now - self.max_scale_step), scale_now + self.max_scale_rise)
        new = min(max(new, self.min_scale), 1.0)
        self.log.append((context.get_time(), phase_now, scale_now, demand_now, lag))
        x[_PHASE], x[_SCALE], x[_TICK], x[_LAG] = phase, new, tick, lag
        out_phase, out_ahead, out_scale = self._out_i
        discrete_state.get_mutable_value(out_phase)[0] = phase
        discrete_state.get_mutable_value(out_ahead)[0] = phase + new * period
        discrete_state.get_mutable_value(out_scale)[0] = new
