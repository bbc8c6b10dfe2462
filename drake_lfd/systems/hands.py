"""Drake systems around the perception layer: tracked human hands -> the robot's via-points.

Human-robot transport (the paper's second robot experiment): a person holds
the far end of a box, ADAM the near end.  The person leads; the robot's
via-points come from the tracked hands through the box (eq. 9):

    X_WB  = X_W,hand * X_B,hand^-1        (box pose, averaged over both hands)
    X_W1  = X_WB * X_B,palm_left           (the robot's leader palm)
    X_W2  = X_W1 * T_obj                   (the follower palm, T_obj = X_B,palm_left^-1 X_B,palm_right)

The approach to the box is the GP primitive learned from the demonstration's
approach, placed on the nominal grasp target, in the world frame.  On every
tick its via-points -- the pre-grasp and the grasp the hands give now (eq. 9)
-- are injected into the pathwise adapter (eq. 10), with a value anchor at the
last command; once the palms are on the box the coupled via-point is
conditioned into a short receding window each tick and commanded (the closed
chain).  The method, and why the adaptation uses the learned primitive's base
kernel, is in :mod:`drake_lfd.perception.follower`.  The primitive's clock
advances at the safety filter's ``speed_scale``, so a long occlusion stops the
approach smoothly (the command then holds exactly) and it resumes when
tracking returns.

Systems (each small; ports by name):

* :class:`HandSourceSystem` -- a recording's hand observation at the context time;
* :class:`HandSafetyFilterSystem` -- the via-point safety filter, one step per tick;
* :class:`HumanLedGraspTargets` -- box pose and the two palm targets from the filtered hands;
* :class:`PhaseClock` -- the primitive's time, advancing at ``speed_scale``;
* :class:`PalmFollower` -- one palm's per-tick adaptation (approach, then carry) and command;
* :class:`CarryCommand` -- the two commands as the IK's desired poses, and the grasp signal;
* :class:`LatchEvery` -- passes a value on at a lower rate (the replay's trajectories);
* :class:`GraspTriggeredBox` -- the kinematic box, riding with the leader palm from the grasp on.
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem, ValueProducer

from drake_lfd.coupling import RoleChain
from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception import scalar_se3 as ss
from drake_lfd.perception.follower import rate_limit_pose7
from drake_lfd.perception.fusion import FusedBox, velocity_at
from drake_lfd.perception.moving_grasp import MovingGraspReplanner
from drake_lfd.perception.observation import HandObservation
from drake_lfd.perception.safety import FilterOutput, ViaPointSafetyFilter
from drake_lfd.se3 import compose_pose7, relative_pose7
from drake_lfd.systems.lfd import TICK_HZ, LatencyLog, ViaPoses, pose7_to_rigid_transform, rigid_transform_to_pose7
from drake_lfd.systems.station import KinematicBox, add_kinematic_station
from drake_lfd.trajectory import PoseTrajectory

_IDENTITY = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


class HandSourceSystem(LeafSystem):
    """The hand observation of a recording at the context time.

    Reads the source (a :class:`~drake_lfd.perception.aruco.VideoHandSource`
    or :class:`~drake_lfd.perception.keypoints.KeypointHandSource`, or any
    iterable of :class:`HandObservation` in time order) lazily: evaluating
    the output at time t consumes the frames stamped at or before t and
    reports the latest.  A frame older than ``stale_after`` seconds (the
    recording ended, or frames stopped coming) is reported invalid.
    Simulations only move forward, so the source is read once.

    Output ports
    ------------
    observation : HandObservation
    left_hand_pose, right_hand_pose : RigidTransform (identity when invalid)
    valid : BasicVector (2)
    timestamp : BasicVector (1), the frame's capture time

    Args:
        source: iterable of HandObservation.
        stale_after: seconds after which the last frame no longer counts.
    """

    def __init__(self, source, stale_after: float = 1.5 / TICK_HZ):
        super().__init__()
        self._it = iter(source)
        self._next = None
        self._done = False
        self._current = HandObservation.invalid(-np.inf, reason="no frame yet")
        self.stale_after = float(stale_after)
        self.observations = []  # every frame read, for summaries
        self.frame_ms = []  # wall time of reading + tracking each frame
        self._pull()
        self.DeclareAbstractOutputPort("observation", lambda: AbstractValue.Make(self._current), self._calc_obs)
        for k, side in enumerate(("left", "right")):
            self.DeclareAbstractOutputPort(
                f"{side}_hand_pose", lambda: AbstractValue.Make(RigidTransform()),
                lambda c, o, k=k: o.set_value(pose7_to_rigid_transform(self.observation_at(c.get_time()).poses[k])))
        self.DeclareVectorOutputPort("valid", 2, lambda c, o: o.SetFromVector(
            self.observation_at(c.get_time()).valid.astype(float)))
        self.DeclareVectorOutputPort("timestamp", 1, lambda c, o: o.SetFromVector(
            [self.observation_at(c.get_time()).time]))

    def _pull(self):
        t0 = _time.perf_counter()
        try:
            self._next = next(self._it)
        except StopIteration:
            self._next, self._done = None, True
        self.frame_ms.append((_time.perf_counter() - t0) * 1e3)

    def observation_at(self, t: float) -> HandObservation:
        # A recording's time stamps are rounded (the keypoint files': to the microsecond): a frame stamped
        # at a tick time must count at that tick, not one tick late.
        while self._next is not None and self._next.time <= t + 1e-5:
            self._current = self._next
            self.observations.append(self._current)
            self._pull()
        cur = self._current
        if t - cur.time > self.stale_after:
            return HandObservation.invalid(cur.time, cur.frame, "recording ended" if self._done else "no new frame",
                                           cur.has_orientation)
        return cur

    def _calc_obs(self, context, out):
        out.set_value(self.observation_at(context.get_time()))


class HandSafetyFilterSystem(LeafSystem):
    """One step of the via-point safety filter per tick (see :mod:`drake_lfd.perception.safety`).

    With a ``fusion`` (:class:`~drake_lfd.perception.fusion.BoxPoseFusion`),
    the tick first fuses both hands into one box pose, and the filter (one
    pose) holds, rate-limits, stops and resumes that box estimate; both in
    one update, so the filter sees this tick's fusion.  Without, the filter
    acts on the two hand poses (the per-hand pipeline).

    Input ports
    -----------
    observation : HandObservation

    Output ports
    ------------
    status : FilterOutput
        The filtered via-point poses ((1, 7) box with a fusion, else (2, 7) hands), mode, validity, speed scale.
    speed_scale : BasicVector (1)
    fused_box : FusedBox (with a fusion only)

    Args:
        filt: a :class:`ViaPointSafetyFilter` for the box (with a fusion) or the two hands.
        period: update period, s.
        fusion: a :class:`~drake_lfd.perception.fusion.BoxPoseFusion`, optional.
    """

    def __init__(self, filt: ViaPointSafetyFilter, period: float = 1.0 / TICK_HZ, fusion=None):
        super().__init__()
        self.filter = filt
        self.fusion = fusion
        self.history = []  # every FilterOutput, for summaries
        self.fused_history = []  # every FusedBox, for summaries
        self.step_ms = []  # wall time of each filter step
        self.fusion_ms = []  # wall time of each fusion step
        first = FilterOutput(0.0, filt.initial.copy(), False, "waiting", 0.0, np.inf)
        self._obs = self.DeclareAbstractInputPort("observation", AbstractValue.Make(
            HandObservation.invalid(0.0)))
        self._state = self.DeclareAbstractState(AbstractValue.Make(first))
        if fusion is not None:
            none = FusedBox(0.0, filt.initial[0].copy(), np.zeros(6), False, "waiting")
            self._fused = self.DeclareAbstractState(AbstractValue.Make(none))
            self.DeclareAbstractOutputPort("fused_box", lambda: AbstractValue.Make(none),
                                           lambda c, o: o.set_value(c.get_abstract_state(self._fused).get_value()),
                                           prerequisites_of_calc={self.abstract_state_ticket(self._fused)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(first),
                                       lambda c, o: o.set_value(c.get_abstract_state(self._state).get_value()),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        # The speed scale also as a number in the state, so the phase clock reads it without a call into Python.
        self._speed = self.DeclareDiscreteState([first.speed_scale])
        self.DeclareStateOutputPort("speed_scale", self._speed)

    def _update(self, context, state):
        obs = self._obs.Eval(context)
        t = context.get_time()
        if self.history and t <= self.history[-1].time:
            return  # one filter step per tick (initialization may run the event at t = 0 twice)
        fresh = obs.valid & (abs(t - obs.time) <= 1.5 / TICK_HZ)
        if self.fusion is not None:
            t0 = _time.perf_counter()
            fused = self.fusion.step_at(t, HandObservation(obs.time, obs.poses, fresh, obs.has_orientation, obs.frame,
                                                           obs.reason, obs.reprojection_px, obs.keypoint_confidence,
                                                           obs.depth_m))
            self.fusion_ms.append((_time.perf_counter() - t0) * 1e3)
            self.fused_history.append(fused)
            state.get_mutable_abstract_state(self._fused).set_value(fused)
            poses, fresh = fused.pose[None], np.array([fused.valid])
        else:
            poses = obs.poses
        t0 = _time.perf_counter()
        out = self.filter.step(t, poses, fresh)
        self.step_ms.append((_time.perf_counter() - t0) * 1e3)
        self.history.append(out)
        state.get_mutable_abstract_state(self._state).set_value(out)
        state.get_mutable_discrete_state(self._speed).SetAtIndex(0, out.speed_scale)


def box_from_hands(hands, X_B_hands) -> np.ndarray:
    """Box pose7 from the two hand poses (2, 7) and their grasps in the box frame (2, 7): the mean estimate."""
    est = compose_pose7(hands, relative_pose7(X_B_hands, _IDENTITY), validate=False)
    q = est[:, 3:].copy()
    if q[0] @ q[1] < 0:
        q[1] = -q[1]
    qm = q.sum(axis=0)
    return np.concatenate([est[:, :3].mean(axis=0), qm / np.linalg.norm(qm)])


class HumanLedGraspTargets(LeafSystem):
    """The robot palms' via-points from the filtered box (or hands), through the box (eq. 9), on every tick.

    With ``from_box`` the filter's one pose is the fused box estimate and
    both palms come from it (the commanded chain is exact by construction);
    the grasp velocities are then the palms' grasp points' velocities on the
    box moving with the fused estimate's twist (held to ``max_twist``; zero
    unless the filter is tracking).  Without, the box is the mean of the two
    filtered hands' boxes (the per-hand pipeline) and the velocities are zero.

    Input ports
    -----------
    status : FilterOutput
    fused_box : FusedBox (with ``from_box`` only)

    Output ports
    ------------
    box_pose : pose7 (7,) (abstract), the box as the hands place it
    leader_target, follower_target : pose7 (7,) (abstract), the palms' coupled via-points
    leader_via_poses, follower_via_poses : ViaPoses
        The approach's via-poses in the world, at its via times: the palm's
        start pose, then ``target * via_rel`` (the demonstrated pre-grasp and
        the grasp, placed on the grasp target the hands give now).  A new
        revision whenever the filtered hands moved.
    leader_grasp_velocity, follower_grasp_velocity : BasicVector (6)
        Linear and angular velocity of each palm's grasp target (world frame).

    Args:
        X_B_hands: (2, 7) grasps of the left and right hand in the box frame.
        X_B_leader: (7,) the leader (left) palm's grasp in the box frame.
        T_obj: (7,) leader-palm-to-follower-palm transform.
        via_times: (V,) via times of the approach primitive, the first 0.
        starts: (2, 7) the palms' world poses at time 0.
        via_rel: (2, V - 1, 7) the later via-poses of each palm in its grasp frame.
        from_box: the status holds the fused box (1, 7), not the two hands.
        max_twist: (m/s, rad/s) the grasp velocities are held to (the filter's limits).
    """

    def __init__(self, X_B_hands, X_B_leader, T_obj, via_times, starts, via_rel, from_box: bool = False,
                 max_twist=(np.inf, np.inf)):
        super().__init__()
        self.from_box = bool(from_box)
        self.max_twist = (float(max_twist[0]), float(max_twist[1]))
        self.X_B_hands = np.asarray(X_B_hands, float)
        self.X_B_leader = np.asarray(X_B_leader, float)
        #: the person leads through the box; on it the left palm is the chain's leader, the right its follower
        self.chain = RoleChain(T_obj, "left")
        self.T_obj = self.chain.T_obj
        self.via_times = np.asarray(via_times, float)
        self.starts = np.asarray(starts, float)
        self.via_rel = np.asarray(via_rel, float)
        self._X_B_palms = np.array([self.X_B_leader, self.chain.follower_poses(self.X_B_leader, "left")])
        self._X_B_palms_t = [tuple(r) for r in self._X_B_palms.tolist()]
        V = self.via_times.size
        if self.via_rel.shape != (2, V - 1, 7) or self.starts.shape != (2, 7):
            raise DrakeLfdError(f"via_rel, starts: expected shapes (2, {V - 1}, 7) and (2, 7), got "
                                f"{self.via_rel.shape} and {self.starts.shape}")
        self._via_rel_t = [[tuple(r) for r in palm] for palm in self.via_rel.tolist()]
        # (filtered poses bytes, (box, leader, follower), revision); the via-poses and the grasp velocities
        # of that revision are made when first asked for (the carry asks for neither).
        self._memo = (None, None, 0)
        self._via_memo = [None, None]  # per palm: (revision, ViaPoses)
        self._vel_memo = None  # (the inputs' key, (leader, follower) velocities)
        self._status = self.DeclareAbstractInputPort("status", AbstractValue.Make(
            FilterOutput(0.0, np.tile(_IDENTITY, (2, 1)), False, "waiting", 0.0, np.inf)))
        empty = ViaPoses(-1, self.via_times, np.tile(_IDENTITY, (V, 1)))
        for name, k in (("box_pose", 0), ("leader_target", 1), ("follower_target", 2)):
            self.DeclareAbstractOutputPort(name, lambda: AbstractValue.Make(_IDENTITY.copy()),
                                           lambda c, o, k=k: o.set_value(self._poses(c)[0][k]))
        for name, k in (("leader_via_poses", 0), ("follower_via_poses", 1)):
            self.DeclareAbstractOutputPort(name, lambda: AbstractValue.Make(empty),
                                           lambda c, o, k=k: o.set_value(self._vias(c, k)))
        if self.from_box:
            self._fused = self.DeclareAbstractInputPort("fused_box", AbstractValue.Make(
                FusedBox(0.0, _IDENTITY.copy(), np.zeros(6), False, "waiting")))
        for name, k in (("leader_grasp_velocity", 0), ("follower_grasp_velocity", 1)):
            self.DeclareVectorOutputPort(name, 6, lambda c, o, k=k: o.SetFromVector(self.grasp_velocities(c)[k]))

    def compute(self, hands: np.ndarray):
        """(box, leader, follower) pose7 rows for the filtered poses: the box (1, 7), or hand poses (2, 7)."""
        box = np.asarray(hands, float)[0] if self.from_box else box_from_hands(hands, self.X_B_hands)
        # eq. 9: X_W2 = X_WB X_B1 T_obj; one pose each, on floats (bitwise compose_pose7's arithmetic)
        b = box.tolist()
        leader, follower = (np.array(ss.compose_pose7(b, palm)) for palm in self._X_B_palms_t)
        return box, leader, follower

    def via_poses(self, k: int, target: np.ndarray) -> np.ndarray:
        """World via-poses (V, 7) of palm k (0 leader, 1 follower) for its grasp target."""
        t = np.asarray(target, float).tolist()
        return np.array([self.starts[k].tolist()] + [ss.compose_pose7(t, rel) for rel in self._via_rel_t[k]])

    def grasp_velocities(self, context) -> tuple[np.ndarray, np.ndarray]:
        """The leader's and follower's grasp-target velocities (6,) each (zero unless tracking the fused box)."""
        zero = np.zeros(6)
        if not self.from_box:
            return zero, zero
        status = self._status.Eval(context)
        fused = self._fused.Eval(context)
        (box, leader, follower), rev = self._poses(context)
        # Both ports ask on the same tick: the pair is made once for the inputs it is a function of.
        key = (rev, status.mode, bool(fused.valid), np.asarray(fused.twist, float).tobytes())
        if self._vel_memo is not None and self._vel_memo[0] == key:
            return self._vel_memo[1]
        if status.mode != "tracking" or not fused.valid:
            out = (zero, zero)
        else:
            tw = np.array(fused.twist, float)
            for sl, cap in ((slice(0, 3), self.max_twist[0]), (slice(3, 6), self.max_twist[1])):
                n = np.linalg.norm(tw[sl])
                if n > cap:
                    tw[sl] *= cap / n
            out = (velocity_at(box, tw, leader), velocity_at(box, tw, follower))
        self._vel_memo = (key, out)
        return out

    def _poses(self, context):
        """``((box, leader, follower), revision)`` for the filtered poses now; a new revision when they moved."""
        hands = self._status.Eval(context).poses
        key = hands.tobytes()
        if key != self._memo[0]:
            self._memo = (key, self.compute(hands), self._memo[2] + 1)
        return self._memo[1], self._memo[2]

    def _vias(self, context, k: int) -> ViaPoses:
        """Palm k's via-poses (0 leader, 1 follower) for the filtered poses now (made once per revision)."""
        poses, rev = self._poses(context)
        memo = self._via_memo[k]
        if memo is None or memo[0] != rev:
            memo = self._via_memo[k] = (rev, ViaPoses(rev, self.via_times, self.via_poses(k, poses[1 + k])))
        return memo[1]

    def targets(self, context):
        """(box, leader, follower, leader ViaPoses, follower ViaPoses) for the filtered poses now."""
        return (*self._poses(context)[0], self._vias(context, 0), self._vias(context, 1))


class PhaseClock(LeafSystem):
    """The primitive's own time: advances by ``speed_scale * dt`` per tick.

    Input ports
    -----------
    speed_scale : BasicVector (1), in [0, 1]

    Output ports
    ------------
    phase : BasicVector (1), s
    """

    def __init__(self, period: float = 1.0 / TICK_HZ):
        super().__init__()
        self.period = float(period)
        self._scale = self.DeclareVectorInputPort("speed_scale", 1)
        self._phase = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("phase", self._phase)

    def _update(self, context, state):
        s = min(max(float(self._scale.Eval(context)[0]), 0.0), 1.0)  # np.clip's value, without its call
        state.get_mutable_vector(self._phase).SetAtIndex(0, context.get_discrete_state(self._phase)[0]
                                                          + s * self.period)


@dataclass(frozen=True)
class FollowerState:
    """What a :class:`PalmFollower` keeps between ticks: the last command, the phase it was sampled at,
    the command before it, the approach's via-poses as last used (V, 7) (the frozen ones keep theirs) and
    the grasp velocity as last used (6,)."""

    phase: float
    command: np.ndarray
    before: np.ndarray
    used_vias: np.ndarray
    used_velocity: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(6))

    @classmethod
    def from_vector(cls, x) -> "FollowerState":
        x = np.asarray(x, float)
        return cls(float(x[0]), x[1:8].copy(), x[8:15].copy(), x[21:].reshape(-1, 7).copy(), x[15:21].copy())

    def vector(self) -> np.ndarray:
        return np.concatenate([[self.phase], self.command, self.before, self.used_velocity, self.used_vias.ravel()])


@dataclass
class Adaptation:
    """One tick's adaptation of a :class:`PalmFollower`, for tests and summaries.

    ``via_times`` / ``via_poses`` are exactly the via-points the adapter was
    conditioned on (approach: live and frozen ones; carry: the window's rows
    in window time), ``trajectory`` its output on ``times``; ``anchored``
    whether the value anchor was a row too.
    """

    tick: int
    mode: str
    limited: bool
    anchored: bool
    anchor_phase: float
    anchor: np.ndarray
    via_times: np.ndarray
    via_poses: np.ndarray
    times: np.ndarray
    trajectory: np.ndarray
    command: np.ndarray
    grasp_velocity: np.ndarray | None = None


class PalmFollower(LeafSystem):
    """One palm's command: the approach re-conditioned on the hand-given via-points every tick, then the carry.

    Every tick (see :mod:`drake_lfd.perception.follower` for the method):

    * before the grasp (phase < ``t_grasp``), the approach primitive is
      conditioned in the world frame on the via-poses still ahead (pre-grasp,
      grasp; eq. 9 gives them from the hands) and a value anchor at the last
      command, at the phase that command was sampled at (eq. 10); the command
      is the last one moved by the new trajectory's increment from that phase
      to the current one (so a frozen phase holds the command exactly, and the
      grid's interpolation error does not creep in);
    * from the grasp on, the coupled via-point is conditioned into the carry
      window; the command is the window at the next tick, i.e. the coupled
      via-point itself (the closed chain).  The tick commands the via-point
      (on the last command's side of the quaternion sphere, as the window's
      chart gives it) and the window is conditioned when it is asked for (the
      ``trajectory`` port, :attr:`history`).

    The adaptation runs in the output calculation (Drake caches it, once per
    tick) and a per-tick discrete update latches its command into the state.
    Discrete updates see the state after the tick's unrestricted updates (the
    safety filter's), so the command answers this tick's filtered hands.

    With a :class:`~drake_lfd.perception.moving_grasp.MovingGraspReplanner`
    the grasp via-point also carries the grasp target's velocity (input
    ``grasp_velocity``): a box the person already moves is met moving with it.

    Input ports
    -----------
    via_poses : ViaPoses (world, at the approach's via times)
    target : pose7 (7,), the coupled via-point
    phase : BasicVector (1)
    grasp_velocity : BasicVector (6) (with a MovingGraspReplanner only)

    Output ports
    ------------
    trajectory : PoseTrajectory (world), the adapted approach or the carry window
    command : pose7 (7,)
    pose_desired : RigidTransform

    Args:
        replanner: an :class:`~drake_lfd.perception.follower.ApproachReplanner`.
        carry: a :class:`~drake_lfd.perception.follower.CarryWindow`.
        start: (7,) the palm's pose at time 0.
        label: name in logs.
        latency: a :class:`~drake_lfd.systems.lfd.LatencyLog`, optional.
        keep_history: keep every tick's :class:`Adaptation` in ``history`` (its trajectory
            at the via times only).
        max_speed, max_angular_speed: the command's last safety net (m/s, rad/s): a
            step beyond them is cut back (``Adaptation.limited``), and the next tick
            re-plans from where the command is.  Binds only when the person moves
            the box faster than the approach can follow before the grasp (the
            approach ends on a moving grasp via-point with the prior's velocity,
            not the box's, and would catch up in the last ticks).
        limit_carry: whether the limiter acts in the carry too (False for a follower slaved to the
            leader's command by :class:`CoupledTarget`: cutting its step back would open the chain).
        approach_limits: (m/s, rad/s) the limiter's bounds before the grasp, if not ``max_speed``,
            ``max_angular_speed``: the approach moves the palm with the box *and* along the demonstrated
            approach.
    """

    def __init__(self, replanner, carry, start, label: str = "", latency: LatencyLog | None = None,
                 keep_history: bool = True, max_speed: float = np.inf, max_angular_speed: float = np.inf,
                 limit_carry: bool = True, approach_limits=None):
        super().__init__()
        self.max_step = (float(max_speed) / TICK_HZ, float(max_angular_speed) / TICK_HZ)
        self.carry_step = self.max_step if limit_carry else (np.inf, np.inf)
        if approach_limits is not None:
            self.max_step = (float(approach_limits[0]) / TICK_HZ, float(approach_limits[1]) / TICK_HZ)
        self.replanner, self.carry = replanner, carry
        self.t_grasp = replanner.t_grasp
        self._via_rows = {"approach": [int(np.argmin(np.abs(replanner.t_grid - t))) for t in replanner.via_times],
                          "carry": [int(np.argmin(np.abs(carry.tau - t))) for t in carry.via_times]}
        # The carry window's rows a tick maps back: those at its via times, and the command's among them
        self._carry_rows = self._via_rows["carry"]
        if carry.i_next not in self._carry_rows:
            raise DrakeLfdError(f"carry: the command's row {carry.i_next} is not at a via time of the window")
        self._carry_next = self._carry_rows.index(carry.i_next)
        self._carry_times = carry.tau[self._carry_rows]
        self._carry_times.flags.writeable = False
        self.label = label
        self._latency = latency
        self.keep_history = keep_history
        self._history = []
        self._pending = []  # (carry Adaptation, its window) whose rows are mapped back when history is read
        start = np.asarray(start, float)
        self._via = self.DeclareAbstractInputPort("via_poses", AbstractValue.Make(
            ViaPoses(-1, replanner.via_times, np.tile(start, (replanner.via_times.size, 1)))))
        self._target = self.DeclareAbstractInputPort("target", AbstractValue.Make(start.copy()))
        self._phase = self.DeclareVectorInputPort("phase", 1)
        self.moving = isinstance(replanner, MovingGraspReplanner)
        self._grasp_vel = self.DeclareVectorInputPort("grasp_velocity", 6) if self.moving else None
        V = replanner.via_times.size
        self._state = self.DeclareDiscreteState(FollowerState(0.0, start, start, np.tile(start, (V, 1))).vector())
        self._state_memo = (None, None)
        nominal = PoseTrajectory(replanner.t_grid, replanner.prior, -1, label=label)
        # The tick's adaptation, once per tick (Drake's cache, on every source like an output's): the ports and
        # the latch read it; the trajectory's poses are made when its port asks (a replay's drawing).
        self._tick = self.DeclareCacheEntry("the tick's adaptation", ValueProducer(
            allocate=lambda: AbstractValue.Make(_TickPlan(nominal, start.copy(), None, None)), calc=self._calc_tick))
        self._traj_port = self.DeclareAbstractOutputPort(
            "trajectory", lambda: AbstractValue.Make(nominal),
            lambda c, o: o.set_value(self._tick.Eval(c).trajectory(self)))
        self.DeclareAbstractOutputPort("command", lambda: AbstractValue.Make(start.copy()),
                                       lambda c, o: o.set_value(self._tick.Eval(c).command))
        self.DeclareAbstractOutputPort("pose_desired", lambda: AbstractValue.Make(RigidTransform()),
                                       lambda c, o: o.set_value(pose7_to_rigid_transform(
                                           self._tick.Eval(c).command)))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / TICK_HZ, 0.0, self._latch)

    @property
    def history(self) -> list:
        """Every tick's :class:`Adaptation` (its trajectory at the via times only).  A carry tick's rows
        are the window's, conditioned when the history is read, not on the tick (its command is the coupled
        via-point, which is the window's row there: see :meth:`_plan`)."""
        for a, window in self._pending:
            a.trajectory = window.rows(self._carry_rows)
        self._pending.clear()
        return self._history

    def _follower_state(self, context) -> FollowerState:
        """The state now, parsed once per value (a tick's output and latch read the same one)."""
        x = context.get_discrete_state(self._state).value()
        key = x.tobytes()
        if self._state_memo[0] != key:
            self._state_memo = (key, FollowerState.from_vector(x))
        return self._state_memo[1]

    def plan(self, st: FollowerState, via: np.ndarray, target: np.ndarray, phase: float, tick: int,
             grasp_velocity=None) -> Adaptation:
        """This tick's adaptation from the state, the via-poses (V, 7), the coupled target (7,), the phase and
        (moving grasp) the grasp target's velocity (6,).  The approach reads ``via`` and ``grasp_velocity``,
        the carry ``target``: the other may be None."""
        a, window = self._plan(st, via, target, phase, tick, grasp_velocity)
        if window is not None:
            a.trajectory = window.poses()
        return a

    def _plan(self, st, via, target, phase, tick, grasp_velocity):
        """:meth:`plan`, the carry's window rows not yet mapped back: ``(Adaptation, CarryWindowPoses or None)``;
        a carry's ``Adaptation.trajectory`` holds its rows at the via times only (``times`` all of them)."""
        if phase < self.t_grasp - 1e-9:
            rp = self.replanner
            if self.moving:
                used, used_v, poses, anchored, cmd = rp.step_moving(
                    via, st.used_vias, np.zeros(6) if grasp_velocity is None else grasp_velocity, st.used_velocity,
                    st.phase, st.command, phase)
            else:
                (used, poses, anchored, cmd), used_v = rp.step(via, st.used_vias, st.phase, st.command, phase), None
            cmd, lim = rate_limit_pose7(st.command, cmd, *self.max_step)
            return Adaptation(tick, "approach", lim, anchored, st.phase, st.command, rp.via_times, used, rp.t_grid,
                              poses, cmd, used_v), None
        # The carry: the window through (before, last command, coupled via-point) at (-dt, 0, dt), and the
        # command the window at dt -- which is the via-point itself (a row the window is conditioned on, met to
        # rounding: 2e-16 here), on the last command's side of the quaternion sphere, as the window's chart gives
        # it.  So the command is that via-point, and the window (the GP's forecast, drawn in a replay) is
        # conditioned only when asked for (the trajectory port, the history).
        cw = self.carry
        window = _LazyWindow(cw, st.before, st.command, target)
        cmd = _on_the_side_of(target, st.command)
        if self.carry_step != (np.inf, np.inf):
            cmd, lim = rate_limit_pose7(st.command, cmd, *self.carry_step)
        else:
            lim = False
        return Adaptation(tick, "carry", lim, True, 0.0, st.command, cw.via_times,
                          np.array((st.before, st.command, target)), cw.tau, None, cmd), window

    def _calc_tick(self, context, out):
        tick = int(round(context.get_time() * TICK_HZ))
        st = self._follower_state(context)
        # Evaluating the inputs runs the upstream stages (targets from the hands); only this one is timed.
        # Each mode reads only what it conditions on: the approach its via-poses (and the grasp's velocity),
        # the carry its coupled target.
        phase = float(self._phase.Eval(context)[0])
        via = target = vel = None
        if phase < self.t_grasp - 1e-9:
            via = self._via.Eval(context).poses
            vel = np.asarray(self._grasp_vel.Eval(context), float) if self.moving else None
        else:
            target = np.asarray(self._target.Eval(context), float)
        t0 = _time.perf_counter()
        a, window = self._plan(st, via, target, phase, tick, vel)
        if not all(map(math.isfinite, a.command.tolist())):
            raise DrakeLfdError(f"{self.label} command: NaN or inf at tick {tick} ({a.mode})")
        if a.mode == "approach":
            traj = PoseTrajectory(a.times, a.trajectory, tick, self.replanner.variance, label=self.label,
                                  meta={"command": a.command, "used_vias": a.via_poses} if a.grasp_velocity is None
                                  else {"command": a.command, "used_vias": a.via_poses,
                                        "used_velocity": a.grasp_velocity})
            out.set_value(_TickPlan(traj, a.command, a.via_poses, a.grasp_velocity))
        else:
            out.set_value(_TickPlan(None, a.command, None, None, (context.get_time(), window, tick)))
        hist = self._history
        if self.keep_history and (not hist or hist[-1].tick != tick):
            # Kept at the via times only (a live run is long): enough to check they were met.
            if a.mode == "approach":
                idx = self._via_rows["approach"]
                hist.append(Adaptation(a.tick, a.mode, a.limited, a.anchored, a.anchor_phase, a.anchor, a.via_times,
                                       a.via_poses, a.times[idx], a.trajectory[idx], a.command, a.grasp_velocity))
            else:
                a.times = self._carry_times
                hist.append(a)
                self._pending.append((a, window))
        if self._latency is not None:
            self._latency.add(context.get_time(), _time.perf_counter() - t0, f"{self.label}_adapter")

    def _latch(self, context, state):
        p = self._tick.Eval(context)
        st = self._follower_state(context)
        used = st.used_vias if p.used_vias is None else p.used_vias
        used_v = st.used_velocity if p.used_velocity is None else p.used_velocity
        # FollowerState(phase, command, st.command, used, used_v).vector(), without the object
        state.get_mutable_vector(self._state).SetFromVector(np.concatenate([
            [float(self._phase.Eval(context)[0])], p.command, st.command, used_v, np.ravel(used)]))


def _on_the_side_of(target, last) -> np.ndarray:
    """``target`` (7,), its quaternion on the side of ``last``'s (7,) that the carry window's chart puts it:
    ``exp_map(log_map(q, q0), q0)`` with ``q0`` the unit ``last`` is ``q`` when the scalar part of
    ``q0^-1 q`` is not negative, else ``-q`` (:mod:`drake_lfd.perception.scalar_se3`'s product and test)."""
    t = target.tolist()
    x, y, z, w = ss.unit4(last[3:].tolist())
    if ss._left_product((-x, -y, -z, w), t[3:])[3] < 0:
        return np.array(t[:3] + [-t[3], -t[4], -t[5], -t[6]])
    return np.array(t)


class _LazyWindow:
    """A carry window (:meth:`~drake_lfd.perception.follower.CarryWindow.window`) conditioned when first asked."""

    __slots__ = ("_args", "_window")

    def __init__(self, carry, before, last, target):
        self._args, self._window = (carry, before, last, target), None

    def _get(self):
        if self._window is None:
            carry, before, last, target = self._args
            self._window = carry.window(before, last, target)
        return self._window

    def poses(self) -> np.ndarray:
        return self._get().poses()

    def rows(self, idx) -> np.ndarray:
        return self._get().rows(idx)


class _TickPlan:
    """What one tick's :class:`PalmFollower` adaptation gives its ports and its latch.

    ``command`` (7,); ``used_vias`` / ``used_velocity``: the approach's
    via-poses and grasp velocity as used (None in the carry: the state keeps
    its own); the trajectory: made (the approach's), or ``(time, window,
    tick)`` of a carry window, made into a :class:`PoseTrajectory` when first
    asked for.  Never mutated once made but for that memo (Drake's value
    copies share it).
    """

    __slots__ = ("_traj", "command", "used_vias", "used_velocity", "_carry")

    def __init__(self, traj, command, used_vias, used_velocity, carry=None):
        self._traj, self.command, self.used_vias, self.used_velocity, self._carry = (traj, command, used_vias,
                                                                                      used_velocity, carry)

    def __deepcopy__(self, memo):
        return self

    def trajectory(self, follower) -> PoseTrajectory:
        if self._traj is None:
            t, window, tick = self._carry
            self._traj = PoseTrajectory(t + follower.carry.tau, window.poses(), tick, follower.carry.variance,
                                        label=follower.label, meta={"command": self.command})
        return self._traj


class CoupledTarget(LeafSystem):
    """The follower palm's carry target from the leader palm's command (eq. 9): ``X_W2 = X_W1 T_obj``.

    Both palms' via-points come from the one fused box pose; in the carry the
    follower's target is the leader's *command* coupled, so whatever the
    leader's command does (its last-resort limiter catching up after the
    grasp included), the two commands stay on the closed chain exactly.
    The coupling is :class:`~drake_lfd.coupling.RoleChain`'s, the one the
    robot's role swaps use (:mod:`drake_lfd.systems.roles`): with ``leader``
    the arm whose command comes in, the target is the other's through
    ``T_obj`` or ``T_obj^-1``.

    Input ports
    -----------
    leader_command : pose7 (7,)

    Output ports
    ------------
    target : pose7 (7,)

    Args:
        chain: the :class:`~drake_lfd.coupling.RoleChain` of the two palms (or a (7,) ``T_obj`` from the left palm).
        leader: the arm whose command is the input, ``"left"`` or ``"right"``.
    """

    def __init__(self, chain, leader: str = "left"):
        super().__init__()
        self.chain = chain if isinstance(chain, RoleChain) else RoleChain(chain, "left")
        self.leader = leader
        self.T_obj = self.chain.transform(leader)  # names a bad side now, not on the first tick
        self._T_t = tuple(np.asarray(self.T_obj, float).tolist())
        self._cmd = self.DeclareAbstractInputPort("leader_command", AbstractValue.Make(_IDENTITY.copy()))
        self.DeclareAbstractOutputPort("target", lambda: AbstractValue.Make(_IDENTITY.copy()), self._calc_target)

    def _calc_target(self, context, out):
        # RoleChain.follower_poses (compose_pose7 by T_obj or its inverse) for the one command, on floats
        # (drake_lfd.perception.scalar_se3: bitwise its arithmetic).
        out.set_value(np.array(ss.compose_pose7(np.asarray(self._cmd.Eval(context), float).tolist(), self._T_t)))


class CarryCommand(LeafSystem):
    """The two palms' desired poses (leader = left arm) from their followers, and the grasp signal.

    Input ports
    -----------
    phase : BasicVector (1)
    leader_command, follower_command : pose7 (7,)

    Output ports
    ------------
    left_pose_desired, right_pose_desired : RigidTransform
    grasped : BasicVector (1), 1 from the grasp on

    Args:
        t_grasp: the approach primitive's grasp time (phase), s.
    """

    def __init__(self, t_grasp: float):
        super().__init__()
        self.t_grasp = float(t_grasp)
        self.log = {}  # tick -> (left, right) desired pose7 and the phase, for summaries
        self._phase = self.DeclareVectorInputPort("phase", 1)
        self._cmd = {r: self.DeclareAbstractInputPort(f"{r}_command", AbstractValue.Make(_IDENTITY.copy()))
                     for r in ("leader", "follower")}
        # Both desired poses read the two commands once per tick (Drake's cache, on every source)
        self._desired = self.DeclareCacheEntry("the two commands", ValueProducer(
            allocate=lambda: AbstractValue.Make({"leader": _IDENTITY.copy(), "follower": _IDENTITY.copy()}),
            calc=lambda c, v: v.set_value(self.desired(c))))
        for side, role in (("left", "leader"), ("right", "follower")):
            self.DeclareAbstractOutputPort(
                f"{side}_pose_desired", lambda: AbstractValue.Make(RigidTransform()),
                lambda c, o, role=role: o.set_value(pose7_to_rigid_transform(self._desired.Eval(c)[role])))
        self.DeclareVectorOutputPort("grasped", 1, lambda c, o: o.SetFromVector(
            [float(self._phase.Eval(c)[0] >= self.t_grasp - 1e-9)]))

    def desired(self, context) -> dict:
        phase = float(self._phase.Eval(context)[0])
        out = {r: np.asarray(self._cmd[r].Eval(context), float) for r in ("leader", "follower")}
        self.log[int(round(context.get_time() * TICK_HZ))] = (out["leader"], out["follower"], phase)
        return out


class LatchEvery(LeafSystem):
    """Passes its input on every ``period`` seconds only (the replay draws adapted trajectories at a few Hz).

    Input ports
    -----------
    u : abstract (the model value's type)

    Output ports
    ------------
    y : the input's value at the last latch

    Args:
        model: a value of the port's type (the output before the first latch).
        period: latch period, s.
    """

    def __init__(self, model, period: float = 0.2):
        super().__init__()
        self._u = self.DeclareAbstractInputPort("u", AbstractValue.Make(model))
        self._s = self.DeclareAbstractState(AbstractValue.Make(model))
        self.DeclareAbstractOutputPort("y", lambda: AbstractValue.Make(model),
                                       lambda c, o: o.set_value(c.get_abstract_state(self._s).get_value()),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._s)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, lambda c, s: s.get_mutable_abstract_state(
            self._s).set_value(self._u.Eval(c)))


class GraspTriggeredBox(KinematicBox):
    """The kinematic box of :class:`~drake_lfd.systems.station.KinematicBox`, held from the grasp signal on.

    While the box rides with the holder's palm, its pose is a function of the
    arm positions: the tick keeps the arm positions (a copy of 12 numbers) and
    the box pose is computed from them when an output asks (the replay does;
    a run without one never needs it), by the same forward kinematics and
    products an eager update makes, so every value read is bitwise the same.

    Input ports
    -----------
    arm_positions : BasicVector (12)
    grasped : BasicVector (1)

    Output ports
    ------------
    plant_positions, box_pose : as KinematicBox
    """

    def __init__(self, plant, adam, box_body, X_WO0, holder="left"):
        super().__init__(plant, adam, box_body, X_WO0, (np.inf, np.inf), holder)
        self._grasped = self.DeclareVectorInputPort("grasped", 1)
        # [riding (1 once the box has ridden a tick), the arm positions of that tick (12)]
        self._ride = self.DeclareDiscreteState(13)
        self._ride_memo = (None, None)  # (the riding state's bytes and X_1O's, the box pose7 they give)

    def _update(self, context, discrete_state):
        # KinematicBox's discrete update (its state starts as the current values: returning keeps them).
        s = context.get_discrete_state(self._state).get_value().copy()
        held = self._grasped.Eval(context)[0] > 0.5
        if not held and s[0] < 0.5:
            return
        q = self._q.Eval(context)
        if held and s[0] < 0.5:
            X_W1 = self._tcp(q)
            s[1:8] = rigid_transform_to_pose7(X_W1.inverse() @ pose7_to_rigid_transform(s[8:15]))
            s[0] = 1.0
            discrete_state.get_mutable_vector(self._state).SetFromVector(s)
        elif held:
            # Riding with the holder: the pose follows from these arm positions, when asked for.
            discrete_state.get_mutable_vector(self._ride).SetFromVector(np.concatenate(([1.0], q)))
        else:
            # Released: it stays where it was let go.
            s[8:15] = self._riding_pose(q, s[1:8])
            s[0] = 0.0
            discrete_state.get_mutable_vector(self._state).SetFromVector(s)
            discrete_state.get_mutable_vector(self._ride).SetFromVector(np.zeros(13))

    def _riding_pose(self, q, X_1O) -> np.ndarray:
        return rigid_transform_to_pose7(self._tcp(q) @ pose7_to_rigid_transform(X_1O))

    def _box(self, context):
        ride = context.get_discrete_state(self._ride).get_value()
        s = context.get_discrete_state(self._state).get_value()
        if ride[0] < 0.5:
            return s[8:15]
        key = ride.tobytes() + s[1:8].tobytes()
        if self._ride_memo[0] != key:
            self._ride_memo = (key, self._riding_pose(ride[1:], s[1:8]))
        return self._ride_memo[1]


class HandMarkers(LeafSystem):
    """Draws the tracked hands, the fused box estimate and the palms' coupled targets into Meshcat and its recording.

    Input ports
    -----------
    observation : HandObservation
    leader_target, follower_target : pose7 (7,)
    fused_box : FusedBox (with ``box_size`` only): drawn as a translucent box while valid

    Args:
        meshcat, visualizer: Meshcat and the MeshcatVisualizer whose recording gets the poses.
        prefix: Meshcat path prefix.
        box_size: (3,) the box's size, m, to draw the fused estimate; None for none.
    """

    def __init__(self, meshcat, visualizer=None, prefix="/hands", box_size=None):
        super().__init__()
        self.meshcat, self.visualizer, self.prefix = meshcat, visualizer, prefix
        self._obs = self.DeclareAbstractInputPort("observation", AbstractValue.Make(HandObservation.invalid(0.0)))
        self._tg = {r: self.DeclareAbstractInputPort(f"{r}_target", AbstractValue.Make(_IDENTITY.copy()))
                    for r in ("leader", "follower")}
        for side in ("left", "right"):
            meshcat.SetObject(f"{prefix}/tracked_{side}", Box(0.08, 0.08, 0.01), Rgba(0.95, 0.2, 0.6, 0.9))
        for role in ("leader", "follower"):
            meshcat.SetObject(f"{prefix}/target_{role}", Sphere(0.012), Rgba(0.1, 0.85, 0.25, 0.9))
        self._box = None
        if box_size is not None:
            self._box = self.DeclareAbstractInputPort("fused_box", AbstractValue.Make(
                FusedBox(0.0, _IDENTITY.copy(), np.zeros(6), False, "waiting")))
            meshcat.SetObject(f"{prefix}/fused_box", Box(*[float(v) for v in box_size]), Rgba(0.95, 0.75, 0.1, 0.35))
        self.DeclarePeriodicPublishEvent(1.0 / TICK_HZ, 0.0, self._publish)

    def _set(self, path, X, visible, t):
        self.meshcat.SetTransform(path, X)
        self.meshcat.SetProperty(path, "visible", visible)
        if self.visualizer is not None:
            rec = self.visualizer.get_mutable_recording()
            rec.SetTransform(rec.frame(t), path, X)
            rec.SetProperty(rec.frame(t), path, "visible", visible)

    def _publish(self, context):
        t = context.get_time()
        obs = self._obs.Eval(context)
        for k, side in enumerate(("left", "right")):
            self._set(f"{self.prefix}/tracked_{side}", pose7_to_rigid_transform(obs.poses[k]), bool(obs.valid[k]), t)
        for role in ("leader", "follower"):
            self._set(f"{self.prefix}/target_{role}", pose7_to_rigid_transform(self._tg[role].Eval(context)), True, t)
        if self._box is not None:
            fb = self._box.Eval(context)
            self._set(f"{self.prefix}/fused_box", pose7_to_rigid_transform(fb.pose), bool(fb.valid), t)


def add_transport_station(builder, scenario, X_WO0, holder: str = "left"):
    """ADAM, the scene and the box in kinematic mode, the box held from the ``grasped`` signal on.

    :func:`drake_lfd.systems.station.add_kinematic_station` with a
    :class:`GraspTriggeredBox` (the grasp time depends on the tracking, so it
    is not known when the diagram is built): the station's ports plus the
    input ``grasped``.
    """
    return add_kinematic_station(builder, scenario, None, holder, make_box=lambda plant, adam, box_body: (
        GraspTriggeredBox(plant, adam, box_body, X_WO0, holder)))
