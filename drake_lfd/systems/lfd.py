"""The learning-from-demonstration stages as Drake LeafSystems.

Each system is a thin adapter around the math layer (:mod:`drake_lfd.gp`,
:mod:`drake_lfd.skill`, :mod:`drake_lfd.coupling`); values between them are
Python objects on abstract ports:

* :class:`GoalCommand` -- a goal for the carried object (pick pose and carry
  keyframes to a slot), with a revision number;
* :class:`ViaPoses` -- via-poses at the skill's fixed via times;
* :class:`~drake_lfd.trajectory.PoseTrajectory` -- a sampled pose trajectory.

Every stage that does LfD work on the 30 Hz tick records its wall time in a
shared :class:`LatencyLog`, so a run can report the per-tick cost of the LfD
stages alone.
"""

from __future__ import annotations

import bisect
import functools
import math
import time as _time
from dataclasses import dataclass

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_lfd.coupling import GraspCompose
from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import Anchor
from drake_lfd.ring import TickRing
from drake_lfd.se3 import as_unit_quaternions
from drake_lfd.skill import CARRY_KEYS, DualArmSkill
from drake_lfd.trajectory import CoupledPoseTrajectory, PoseTrajectory, _time_list

#: The LfD loop's rate, Hz: every LfD stage, the IK and the station's grasp logic tick at it
#: (the rate the demonstrations are recorded at, and the hand-tracking video's frame rate).
TICK_HZ = 30.0

# An update that changed nothing returns the first, so that Drake leaves the state (and every cache
# computed from it) alone; made once, not per tick.
_DID_NOTHING = EventStatus.DidNothing()
_SUCCEEDED = EventStatus.Succeeded()


# ------------------------------------------------------------------ values
@dataclass(frozen=True)
class GoalCommand:
    """Where the object goes: pick pose plus carry keyframes (5, 7), named.

    ``release_opening``: how far the palms open when they let go at this goal, as a
    fraction of the demonstration's opening (:meth:`~drake_lfd.skill.DualArmSkill.plan`;
    below 1 where the whole opening is out of an arm's reach, see
    :mod:`drake_lfd.systems.release_reach`).
    """

    revision: int
    name: str
    keyframes: np.ndarray
    release_opening: float = 1.0

    def __deepcopy__(self, memo):  # immutable: Drake's value copies need not copy it
        return self

    @property
    def goal_pose(self) -> np.ndarray:
        return self.keyframes[-1]


@dataclass(frozen=True)
class AdaptationHistory:
    """Every adaptation of a :class:`PathwiseAdapter`: ``entries`` of (clock time, PoseTrajectory).

    Abstract state of the adapter; immutable (a new adaptation makes a new
    history), so Drake's state copies share it.
    """

    entries: tuple = ()

    def __deepcopy__(self, memo):
        return self

    def appended(self, t: float, trajectory) -> "AdaptationHistory":
        return AdaptationHistory(self.entries + ((float(t), trajectory),))


@dataclass(frozen=True)
class ViaPoses:
    """Via-poses (V, 7) at fixed times (V,), with the revision of their goal."""

    revision: int
    times: np.ndarray
    poses: np.ndarray

    def __deepcopy__(self, memo):  # immutable: Drake's value copies need not copy it
        return self


def validate_goal(goal: GoalCommand, where: str = "goal") -> GoalCommand:
    """Refuse a goal with NaN or a non-unit quaternion (clear message).

    The goal object checked last is not checked again (a goal is immutable; the task's via-points check it on
    its tick, the coupling on the next)."""
    if goal is _last_valid_goal[0]:
        return goal
    if not isinstance(goal, GoalCommand):
        raise DrakeLfdError(f"{where}: expected a GoalCommand, got {type(goal).__name__}")
    k = np.asarray(goal.keyframes, float)
    if k.shape != (1 + len(CARRY_KEYS), 7):
        raise DrakeLfdError(f"{where}: keyframes of goal {goal.name!r} must have shape ({1 + len(CARRY_KEYS)}, 7), "
                            f"got {k.shape}")
    if not np.all(np.isfinite(k)):
        raise DrakeLfdError(f"{where}: goal {goal.name!r} contains NaN or inf")
    n = np.linalg.norm(k[:, 3:], axis=1)
    if np.any(np.abs(n - 1.0) > 1e-6):
        raise DrakeLfdError(f"{where}: goal {goal.name!r} has a non-unit quaternion (norm {n[np.argmax(np.abs(n - 1))]:.6g}); "
                            "goal orientations must be unit quaternions x,y,z,w")
    _last_valid_goal[0] = goal
    return goal


_last_valid_goal: list = [None]


def pose7_to_rigid_transform(p) -> RigidTransform:
    # Scalar arithmetic: this runs for every sampled pose on every tick, where numpy's per-call
    # overhead on seven values costs more than the conversion.
    x, y, z, qx, qy, qz, qw = p.tolist() if isinstance(p, np.ndarray) else (float(v) for v in p)
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not (abs(n - 1.0) < 1e-9):  # the fast path for values this package made; validate the rest
        qx, qy, qz, qw = as_unit_quaternions(np.array([qx, qy, qz, qw]), "pose").tolist()
    else:
        qx, qy, qz, qw = qx / n, qy / n, qz / n, qw / n
    # Through a RotationMatrix and a numpy translation: the same conversion as RigidTransform(Quaternion,
    # list), bitwise, without the binding's overload search on a Python list (about 7 us of 11).
    return RigidTransform(RotationMatrix(Quaternion(qw, qx, qy, qz)), np.array([x, y, z]))


def rigid_transform_to_pose7(X: RigidTransform) -> np.ndarray:
    q = X.rotation().ToQuaternion()
    return np.array([*X.translation(), q.x(), q.y(), q.z(), q.w()])


class LatencyLog:
    """Wall time of the LfD stages, summed per 30 Hz tick, over the last ``window_s`` simulated seconds.

    The sums live in :class:`~drake_lfd.ring.TickRing` buffers (one for the
    tick, one per stage), so a run of any length holds the same memory.
    ``since`` (clock time, s) is where the default window of
    :meth:`percentiles_ms` and :meth:`stage_max_ms` starts: a run of many
    cycles moves it to each cycle's start.
    """

    def __init__(self, window_s: float = 120.0):
        self._capacity = max(int(round(float(window_s) * TICK_HZ)), 1)
        self._per_tick = TickRing(self._capacity)
        self._stages = {}
        self.since = float("-inf")

    def add(self, t: float, seconds: float, stage: str = ""):
        tick = int(round(t * TICK_HZ))
        self._per_tick.add(tick, seconds)
        if stage:
            ring = self._stages.get(stage)
            if ring is None:
                ring = self._stages[stage] = TickRing(self._capacity)
            ring.add(tick, seconds)

    def _first_tick(self, since):
        since = self.since if since is None else since
        return None if not np.isfinite(since) else int(round(since * TICK_HZ))

    @property
    def per_stage(self) -> dict:
        """``{stage: {tick: seconds}}`` of the ticks in the window (from ``since``)."""
        first = self._first_tick(None)
        return {k: v.items(first) for k, v in self._stages.items()}

    def stage_max_ms(self, since: float | None = None):
        """The largest per-tick time of each stage (ms), from ``since`` (default: :attr:`since`)."""
        first = self._first_tick(since)
        out = {}
        for k, ring in self._stages.items():
            v = ring.values(first)
            if v.size:
                out[k] = 1e3 * float(v.max())
        return out

    def timed(self, t):
        log = self

        class _T:
            def __enter__(self):
                self.t0 = _time.perf_counter()

            def __exit__(self, *exc):
                log.add(t, _time.perf_counter() - self.t0)

        return _T()

    def tick_ms(self, since: float | None = None, until: float | None = None) -> np.ndarray:
        """Per-tick totals (ms) of the ticks between clock times ``since`` and ``until`` still held."""
        last = None if until is None else int(round(until * TICK_HZ))
        return self._per_tick.values(self._first_tick(since), last) * 1e3

    def percentiles_ms(self, qs=(50, 99), since: float | None = None, until: float | None = None):
        v = self.tick_ms(since, until)
        if v.size == 0:
            return {q: float("nan") for q in qs}
        return {q: float(np.percentile(v, q)) for q in qs}

    @property
    def n_ticks(self):
        """How many ticks were timed in the whole run (not only the window)."""
        return self._per_tick.n_ticks

    @property
    def nbytes(self) -> int:
        """The memory the buffers hold, bytes (one ring per stage seen, each fixed in size)."""
        return self._per_tick.nbytes + sum(r.nbytes for r in self._stages.values())


# ----------------------------------------------------------------- systems
class DemoSource(LeafSystem):
    """Replays a recorded dual-arm demonstration (and serves it to the learner).

    Output ports
    ------------
    left_pose, right_pose : RigidTransform
        The recorded tool-centre poses at the context time (clamped to the recording).
    demonstration : dict
        ``{"left": Demo, "right": Demo}``, the whole recording.

    Args:
        left, right: :class:`~drake_lfd.demos.Demo` recordings on the same clock.
    """

    def __init__(self, left, right):
        super().__init__()
        self._demos = {"left": left, "right": right}
        self._traj = {s: PoseTrajectory(d.t, d.values, label=f"demo {s}") for s, d in self._demos.items()}
        for side in ("left", "right"):
            self.DeclareAbstractOutputPort(
                f"{side}_pose", lambda: AbstractValue.Make(RigidTransform()),
                lambda context, out, side=side: out.set_value(
                    pose7_to_rigid_transform(self._traj[side].at(context.get_time()))))
        self.DeclareAbstractOutputPort("demonstration", lambda: AbstractValue.Make(dict(self._demos)),
                                       lambda context, out: out.set_value(dict(self._demos)))


class GpPrimitive(LeafSystem):
    """Holds the learned pose primitives of both arms; outputs their nominal trajectories.

    Output ports
    ------------
    leader_nominal, follower_nominal : PoseTrajectory
        The primitives' mean on the tick grid, with their variance (Q, 6).

    Args:
        skill: the learned :class:`~drake_lfd.skill.DualArmSkill`.
        t_grid: the tick grid (Q,) trajectories are sampled on.
    """

    def __init__(self, skill: DualArmSkill, t_grid):
        super().__init__()
        self.skill = skill
        self._out = {}
        for role, pp in (("leader", skill.leader), ("follower", skill.follower)):
            mean, var = pp.predict(t_grid)
            self._out[role] = PoseTrajectory(np.asarray(t_grid), mean, 0, var, label=f"{role} nominal")
            self.DeclareAbstractOutputPort(
                f"{role}_nominal", lambda role=role: AbstractValue.Make(self._out[role]),
                lambda context, out, role=role: out.set_value(self._out[role]))


_ONCE = 1e9  # the period of an event that fires once in any run (s)


@dataclass(frozen=True)
class _EventIndex:
    """Which of a goal source's events is in effect (abstract state; immutable, so copies share it)."""

    k: int

    def __deepcopy__(self, memo):
        return self


class GoalSchedule(LeafSystem):
    """A goal source whose goal changes at scheduled times.

    Output ports
    ------------
    goal : GoalCommand
        The goal in effect at the tick: the latest whose start time has passed.

    State: which event is in effect (abstract), moved on by an update at the 30 Hz
    tick before the tick the goal changes at.  Every stage reads the goal on its tick
    (an update at a tick sees the state before that tick's updates), so the goal it
    sees is the one whose start time has passed by then -- and between the few
    changes the output is not recomputed, nor is anything downstream of it (a goal
    that depended on time invalidated the task's via-points and the coupling's ports
    on every tick).  Read after a tick's updates, the output is the next tick's goal.

    Args:
        events: list of (time, GoalCommand), the first at time 0.
    """

    def __init__(self, events):
        super().__init__()
        events = sorted(events, key=lambda e: e[0])
        if not events or events[0][0] > 0:
            raise DrakeLfdError("events: the first goal must start at time 0")
        self.events = [(float(t), validate_goal(g, f"events[{i}]")) for i, (t, g) in enumerate(events)]
        self._index = self.DeclareAbstractState(AbstractValue.Make(_EventIndex(self.index_at(0.0))))
        self.DeclareAbstractOutputPort("goal", lambda: AbstractValue.Make(self.events[0][1]), self._calc,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._index)})
        step = 1.0 / TICK_HZ
        if self.per_tick_update:
            self.DeclarePeriodicUnrestrictedUpdateEvent(step, 0.0, self._update)
        else:
            # One update at the tick before each change, at that tick's own time (``n * step``, as Drake computes
            # the 30 Hz events' times, so the simulator steps no differently): no Python call on the other ticks.
            for n in sorted({self._first_tick_of(te) for te, _ in self.events[1:]} - {0}):
                self.DeclarePeriodicUnrestrictedUpdateEvent(_ONCE, (n - 1) * step, self._update)

    #: one update every tick (a source whose goal changes at many ticks), not one per change
    per_tick_update = False

    def _first_tick_of(self, te: float) -> int:
        """The first tick ``n`` (clock ``n / TICK_HZ``) whose goal is the one starting at ``te``."""
        step = 1.0 / TICK_HZ
        n = max(int(math.floor(te / step)) - 1, 0)
        while self.index_at(n * step) < self.index_at(te):
            n += 1
        return n

    def index_at(self, t: float) -> int:
        """The index of the event in effect at clock time ``t``: the latest whose start time has passed."""
        k = 0
        for i, (te, _) in enumerate(self.events):
            if te <= t + 1e-9:
                k = i
        return k

    def goal_at(self, t: float) -> GoalCommand:
        """The goal in effect at clock time ``t``."""
        return self.events[self.index_at(t)][1]

    def _update(self, context, state):
        k = self.index_at(context.get_time() + 1.0 / TICK_HZ)  # the goal of the next tick
        if k == context.get_abstract_state(self._index).get_value().k:
            return _DID_NOTHING
        state.get_mutable_abstract_state(self._index).set_value(_EventIndex(k))
        return _SUCCEEDED

    def _calc(self, context, out):
        out.set_value(self.events[context.get_abstract_state(self._index).get_value().k][1])


class TaskViaPoints(LeafSystem):
    """Turns an object goal into the leader's via-poses (grasp offsets in the object frame).

    Input ports
    -----------
    goal : GoalCommand
        Validated here: NaN or non-unit quaternions are refused with a clear error.

    Output ports
    ------------
    leader_via_poses : ViaPoses

    Args:
        skill: the learned skill.
        leader_start, follower_start: the arms' tool-centre poses (7,) at time 0.
        latency: a :class:`LatencyLog`, optional.
    """

    def __init__(self, skill: DualArmSkill, leader_start, follower_start, latency: LatencyLog | None = None):
        super().__init__()
        self.skill = skill
        self._starts = (np.asarray(leader_start, float), np.asarray(follower_start, float))
        self._latency = latency
        self._cache = None  # (goal object, ViaPoses): a goal is planned once, not every tick
        self._goal = self.DeclareAbstractInputPort("goal", AbstractValue.Make(
            GoalCommand(0, "none", np.tile([0, 0, 0, 0, 0, 0, 1.0], (1 + len(CARRY_KEYS), 1)))))
        self.DeclareAbstractOutputPort("leader_via_poses", lambda: AbstractValue.Make(
            ViaPoses(0, skill.via_times, np.zeros((skill.via_times.size, 7)))), self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._goal.get_index())})

    def plan(self, goal: GoalCommand):
        return self.skill.plan(goal.keyframes, *self._starts, release_opening=goal.release_opening)

    def prepare(self, goals):
        """Plan goals known in advance (a schedule) now, so their tick only looks them up."""
        for g in goals:
            self.plan(validate_goal(g))

    def _calc(self, context, out):
        goal = self._goal.Eval(context)
        if self._cache is None or self._cache[0] != goal.revision:
            validate_goal(goal, "goal input port")
            t0 = _time.perf_counter()
            plan = self.plan(goal)
            if self._latency is not None:
                self._latency.add(context.get_time(), _time.perf_counter() - t0, "task_via_points")
            self._cache = (goal.revision, ViaPoses(goal.revision, plan.times, plan.leader))
        out.set_value(self._cache[1])


def _lookups(traj, times: list):
    """``traj.at(t)`` for each of a few ``times`` as rows of 7 floats, in one pass of scalar arithmetic (lerp, the
    short way round, normalize), or None where the plain lookup must decide (a subclass's own ``at``, a segment
    whose short way is within rounding of a right angle).  A goal tick's anchored update reads a handful of poses
    from the trajectory in effect; one loop costs less than a lookup call per pose."""
    if type(traj) is not PoseTrajectory:
        return None
    ts = traj.meta.get("_tlist")
    if ts is None:
        ts = traj.meta["_tlist"] = _time_list(traj.t)
    t0, t1, last = ts[0], ts[-1], len(ts) - 2
    P = traj.poses
    out = []
    for x in times:
        x = min(max(x, t0), t1)
        k = min(max(bisect.bisect_right(ts, x) - 1, 0), last)
        s = min(max((x - ts[k]) / (ts[k + 1] - ts[k]), 0.0), 1.0)
        r = 1.0 - s
        a, b = P[k].tolist(), P[k + 1].tolist()
        dot = a[3] * b[3] + a[4] * b[4] + a[5] * b[5] + a[6] * b[6]
        if abs(dot) < 1e-6:
            return None
        sb = -s if dot < 0 else s
        qx, qy, qz, qw = r * a[3] + sb * b[3], r * a[4] + sb * b[4], r * a[5] + sb * b[5], r * a[6] + sb * b[6]
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        out.append([r * a[0] + s * b[0], r * a[1] + s * b[1], r * a[2] + s * b[2], qx / n, qy / n, qz / n, qw / n])
    return out


class PathwiseAdapter(LeafSystem):
    """Adapts a pose primitive to via-poses that may change at any tick (eq. 7-8).

    The factorization for the skill's via times is built once, at
    construction; a tick only reads the input, and when its revision changed,
    conditions on the new via-poses with an anchor at the current time (so
    the new trajectory leaves from the current command at its rate) -- only
    matrix-vector work.

    Input ports
    -----------
    via_poses : ViaPoses

    Output ports
    ------------
    trajectory : PoseTrajectory
        The adapted trajectory on the tick grid, revision = the via-poses'.

    Args:
        primitive: a :class:`~drake_lfd.gp.PosePrimitive`.
        via_times: the fixed via times (V,).
        t_grid: the tick grid (Q,).
        label: name used in messages and plots.
        latency: a :class:`LatencyLog`, optional.
        prior: ``"additive"`` (eq. 7-8 on the unmoved mean) or ``"frames"`` (the
            frame-aware prior: the mean is carried by the via-poses' rigid motions
            first, see :class:`~drake_lfd.gp.PoseAdapter`).
        repair: called after each adaptation as ``repair(pose_adapter, poses, anchor_time,
            anchor_velocity, poses_in_effect) -> (poses, meta)`` (a
            :class:`~drake_lfd.systems.clearance.ClearanceRepair`): the poses it returns are
            the trajectory, ``meta`` goes into the trajectory's.
        late_change: called after each anchored adaptation, before ``repair``, as
            ``late_change(pose_adapter, poses, via_poses, anchor_time) -> (poses, meta)`` (a
            :class:`~drake_lfd.systems.late_change.LateChangeBlend`).
    """

    def __init__(self, primitive, via_times, t_grid, label="", latency: LatencyLog | None = None,
                 phase_input: bool = False, prior: str = "additive", repair=None, late_change=None):
        super().__init__()
        self.primitive = primitive
        self.label = label
        self.t_grid = np.asarray(t_grid, float)
        self.via_times = np.asarray(via_times, float)
        self._adapter = primitive.adapter(self.t_grid, self.via_times, prior=prior)
        self._rate_step = 1.0 / TICK_HZ  # half the chord the anchor's rate is measured over
        self._repair = repair
        self._late_change = late_change
        self._warm_up()
        self._latency = latency
        nominal = PoseTrajectory(self.t_grid, self._adapter.prior, -1, label=label)
        self._via = self.DeclareAbstractInputPort(
            "via_poses", AbstractValue.Make(ViaPoses(-1, self.via_times, np.zeros((self.via_times.size, 7)))))
        # State: the trajectory in effect (its revision is the via-poses') and every adaptation so far.
        self._state = self.DeclareAbstractState(AbstractValue.Make(nominal))
        self._history = self.DeclareAbstractState(AbstractValue.Make(AdaptationHistory()))
        self.DeclareAbstractOutputPort("trajectory", lambda: AbstractValue.Make(nominal), self._calc,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        # With a phase input (a SpeedGovernor's), the anchor of a re-adaptation is the phase the
        # trajectories are being read at, not the clock.
        self._phase = self.DeclareVectorInputPort("phase", 1) if phase_input else None
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / TICK_HZ, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)  # lets tests and tools step it by hand

    @property
    def adapter(self):
        """The :class:`~drake_lfd.gp.PoseAdapter` this system conditions (built once, for the fixed via times)."""
        return self._adapter

    def get_history(self, context) -> list:
        """(clock time, PoseTrajectory) of every adaptation in ``context``, oldest first.

        Each trajectory's ``meta["anchor_time"]`` is where on its own time
        axis (the phase) it was anchored.
        """
        return list(context.get_abstract_state(self._history).get_value().entries)

    def restart(self, context, via: ViaPoses) -> PoseTrajectory:
        """Start a new cycle of the task in ``context`` (this system's): the trajectory adapted to ``via``
        from the skill's start, without an anchor (the arms are at the plan's start), is the one in
        effect, and the history holds only it, so a run of many cycles keeps one cycle's adaptations."""
        traj = self.adapt(via, float(self.t_grid[0]), None)
        context.get_mutable_abstract_state(self._state).set_value(traj)
        context.get_mutable_abstract_state(self._history).set_value(
            AdaptationHistory().appended(context.get_time(), traj))
        return traj

    def set_trajectory(self, context, trajectory: PoseTrajectory) -> None:
        """Put ``trajectory`` into ``context`` as the one in effect (its revision decides re-adaptation)."""
        if not isinstance(trajectory, PoseTrajectory):
            raise DrakeLfdError(f"trajectory: expected a PoseTrajectory, got {type(trajectory).__name__}")
        context.get_mutable_abstract_state(self._state).set_value(trajectory)

    def _calc(self, context, out):
        out.set_value(context.get_abstract_state(self._state).get_value())

    def anchor_trajectory(self, context, current: PoseTrajectory) -> PoseTrajectory:
        """What a re-adaptation leaves from (its pose and rate at the anchor): the trajectory in effect.

        A subclass whose arm executes something else (a follower's command on the chain) says so here.
        """
        return current

    def _warm_up(self):
        """Run one anchored adaptation on the nominal via-poses and discard it, so the
        first real goal change does not also pay for first-call set-up in numpy/scipy."""
        prior = PoseTrajectory(self.t_grid, self._adapter.prior, 0)
        via = ViaPoses(1, self.via_times, np.array([prior.at(t) for t in self.via_times]))
        self.adapt(via, float(0.5 * (self.t_grid[0] + self.t_grid[-1])), prior)

    def adapt(self, via: ViaPoses, now: float, current: PoseTrajectory | None, since: float | None = None):
        """The adapted trajectory for ``via``, anchored to ``current`` at ``now`` (``since``: the clock time
        since the cycle's first adaptation, for ``late_change``; default ``now``)."""
        # np.allclose's test written out: allclose itself costs more than the rest of the check.
        # (The skill's plans carry the adapter's own via-time array: then there is nothing to compare.)
        times = via.times if via.times is self.via_times else np.asarray(via.times, float)
        if via.poses.shape != (self.via_times.size, 7) or times.shape != self.via_times.shape or \
                (times is not self.via_times and
                 not np.all(np.abs(times - self.via_times) <= 1e-8 + 1e-5 * np.abs(self.via_times))):
            raise DrakeLfdError(f"via_poses: {self.label} expects {self.via_times.size} via-poses at times "
                                f"{np.round(self.via_times, 3)}, got shape {via.poses.shape}")
        V = self.via_times.size
        if current is not None and current.revision >= 0 and now > self.t_grid[0]:
            # One trip to the tangent space for the via-poses, the anchor pose and the two
            # poses either side of it (its rate): the tick's cost is mostly per-call overhead.
            # The rate is the chord over one tick either side of the anchor itself, not of the grid
            # sample nearest it: a governed phase sits between samples, and a chord centred ahead
            # of it, taken again at every re-adaptation, would feed the trajectory's own
            # acceleration back into its rate and grow it tick after tick.
            lo, hi = max(now - self._rate_step, self.t_grid[0]), min(now + self._rate_step, self.t_grid[-1])
            # Via-points the anchor has passed are history: they stay where the trajectory in effect
            # went.  A goal that moves late in the carry (a stream, a slider) moves keyframes already
            # passed (above the slot, once the box slides in); conditioned on those, the short stretch
            # between them and the anchor would have to swing through the move.
            past = self.via_times < now - 1e-9
            rows = np.empty((V + 3, 7))
            rows[:V] = via.poses
            # The passed via times and the anchor's three, looked up on the trajectory in effect in one pass.
            looked = _lookups(current, self.via_times[past].tolist() + [float(now), float(lo), float(hi)])
            if looked is not None:
                if len(looked) > 3:
                    rows[:V][past] = looked[:-3]
                rows[V:] = looked[-3:]
            else:
                if past.any():
                    rows[:V][past] = current.sample(self.via_times[past])
                rows[V], rows[V + 1], rows[V + 2] = current.at(now), current.at(lo), current.at(hi)
            poses = rows[:V]
            six = self.primitive._tangent_trusted(rows)
            if six is None:                                   # not what this package makes: refused by name
                six = self.primitive.to_tangent(rows, "via_poses")
            rate = (six[V + 2] - six[V + 1]) / (hi - lo)
            # Validated above (the via-poses and the trajectory in effect, made by this package): the
            # adapter's trusted path, bitwise the validating one's arithmetic.
            via_poses = poses
            poses = self._adapter.condition_six_trusted(six[:V], Anchor(now, six[V], rate))
            anchored = float(now)
        else:
            poses = self._adapter.condition(via.poses)
            anchored = None
        meta = {"anchor_time": float(now)}
        if self._late_change is not None and anchored is not None:
            # A late change joins the demonstration's path by the next keyframe
            # (drake_lfd.systems.late_change); below its threshold the poses are the ones above.
            poses, found = self._late_change(self._adapter, poses, via_poses, anchored, current,
                                             anchored if since is None else float(since))
            meta.update(found)
        if self._repair is not None:
            in_effect = current.poses if anchored is not None and current.t.size == poses.shape[0] else None
            poses, found = self._repair(self._adapter, poses, anchored, anchored is not None, in_effect)
            meta.update(found)
        # The variance carried along (the replay's uncertainty tube) is the primitive's predictive
        # variance given the via-points: zero there, the demonstrations' variability between them.
        return PoseTrajectory(self.t_grid, poses, via.revision, self._adapter.predictive_variance, label=self.label,
                              meta=meta)

    def _update(self, context, state):
        now = context.get_time() if self._phase is None else float(self._phase.Eval(context)[0])
        t0 = _time.perf_counter()
        # Evaluating the input runs the upstream LfD stages (task via-points, coupling) when
        # their inputs changed; they time themselves, so only this stage's own work is added here.
        via = self._via.Eval(context)
        t1 = _time.perf_counter()
        current = context.get_abstract_state(self._state).get_value()
        # Most ticks nothing changed: saying so keeps Drake from writing the state back, which would
        # invalidate the trajectory output and make every consumer recompute from it.
        status = _DID_NOTHING
        if via.revision != current.revision:
            history = context.get_abstract_state(self._history).get_value()
            # The clock since this cycle's first adaptation: when the change came on the schedule's time.
            since = context.get_time() - (history.entries[0][0] if history.entries else 0.0)
            traj = self.adapt(via, now, self.anchor_trajectory(context, current), since)
            state.get_mutable_abstract_state(self._history).set_value(history.appended(context.get_time(), traj))
            state.get_mutable_abstract_state(self._state).set_value(traj)
            status = _SUCCEEDED
        if self._latency is not None:
            # Keyed by the clock's tick like every stage (the phase restarts with each cycle of a task).
            self._latency.add(context.get_time(), _time.perf_counter() - t1, f"{self.label}_adapter")
        del t0
        return status


@dataclass(frozen=True)
class _ChainGrid:
    """A grid's samples for :meth:`Se3Coupling.chain_command`: held (indices), after the release (indices)
    and the fraction of the release's offset kept at each of those."""

    t: np.ndarray
    held: "slice | np.ndarray"
    after: "slice | np.ndarray"
    keep: np.ndarray
    hold: tuple


def _as_slice(mask: np.ndarray):
    """The samples of ``mask`` as a slice when they are one run (a sorted grid's interval), else their indices:
    the same rows either way, a slice copied without gathering."""
    idx = np.flatnonzero(mask)
    if idx.size and idx[-1] - idx[0] + 1 == idx.size:
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx if idx.size else slice(0, 0)


def _offset_rotation(at_b, own_b) -> np.ndarray:
    """``quat_multiply(at_b[3:], quat_conjugate(own_b[3:]))`` for two poses (7,), in scalar arithmetic
    (the same operations in the same order)."""
    ax, ay, az, aw = at_b[3:].tolist()
    bx, by, bz, bw = (-own_b[3:6]).tolist() + [float(own_b[6])]
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _turn_rows(q_off: np.ndarray, keep: np.ndarray, rows: np.ndarray, poses: np.ndarray, after) -> None:
    """``poses[after, 3:] = slerp(identity, q_off, keep) * rows``, row by row, in a few calls.

    The turn's log once in scalars (the short way, its axis ``a`` and half-angle ``phi``); each fraction
    ``f`` of it is then ``[a sin(f phi), cos(f phi)]``, and its product with a row ``p`` is
    ``cos(f phi) p + sin(f phi) (a, 0) p`` -- the second a fixed 4x4 matrix for every row.  The same
    rotations as :func:`~drake_lfd.coupling.turn_from_identity` and
    :func:`~drake_lfd.coupling.quat_multiply_rows` (``tests/systems/test_coupling_fast.py``: to 1e-15),
    without their per-row log map and component stacks.
    """
    x, y, z, w = q_off.tolist()
    if w < 0.0:                                                                  # the short way round
        x, y, z, w = -x, -y, -z, -w
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-15:                                                                # no turn to spread
        poses[after, 3:] = rows
        return
    phi = math.atan2(s, w)
    ax, ay, az = x / s, y / s, z / s
    LaT = np.array([[0.0, az, -ay, -ax], [-az, 0.0, ax, -ay], [ay, -ax, 0.0, -az], [ax, ay, az, 0.0]])
    h = keep * phi
    out = rows @ LaT
    out *= np.sin(h)[:, None]
    out += rows * np.cos(h)[:, None]
    poses[after, 3:] = out


class Se3Coupling(LeafSystem):
    """Keeps the follower on the closed chain through the carried object (eq. 9-10).

    While the object is held the follower's command *is* the leader's
    trajectory composed with ``T_obj``; its via-poses at the held via times
    are the same composition (eq. 9), and the others (pre-grasp, released)
    come from the goal through the follower's own grasp offsets.

    Input ports
    -----------
    leader_trajectory : PoseTrajectory
    goal : GoalCommand
    follower_trajectory : PoseTrajectory
        The follower's own adapted trajectory (used outside the hold).

    Output ports
    ------------
    follower_via_poses : ViaPoses
        Made once per leader trajectory (revision), from it and the goal in effect then.
    follower_command : PoseTrajectory
        The follower's trajectory to execute.

    Args:
        skill: the learned skill (T_obj, hold interval, offsets).
        follower_start: the follower's tool-centre pose (7,) at time 0.
        T_obj: override of the skill's grasp-to-grasp transform (7,), e.g. from a box size.
        latency: a :class:`LatencyLog`, optional.
    """

    def __init__(self, skill: DualArmSkill, leader_start, follower_start, T_obj=None,
                 latency: LatencyLog | None = None):
        super().__init__()
        self.skill = skill
        self.T_obj = np.asarray(skill.T_obj if T_obj is None else T_obj, float)
        self._via_cache = self._cmd_cache = None
        self._starts = (np.asarray(leader_start, float), np.asarray(follower_start, float))
        self._latency = latency
        empty = PoseTrajectory(np.array([0.0, 1.0]), np.tile([0, 0, 0, 0, 0, 0, 1.0], (2, 1)), -1)
        self._leader = self.DeclareAbstractInputPort("leader_trajectory", AbstractValue.Make(empty))
        self._goal = self.DeclareAbstractInputPort("goal", AbstractValue.Make(
            GoalCommand(0, "none", np.tile([0, 0, 0, 0, 0, 0, 1.0], (1 + len(CARRY_KEYS), 1)))))
        self._follower = self.DeclareAbstractInputPort("follower_trajectory", AbstractValue.Make(empty))
        held = [n in ("grasp",) + CARRY_KEYS for n in skill.via_names]
        self._held = np.array(held)
        self.DeclareAbstractOutputPort(
            "follower_via_poses",
            lambda: AbstractValue.Make(ViaPoses(-1, skill.via_times, np.zeros((skill.via_times.size, 7)))),
            self._calc_via,
            prerequisites_of_calc={self.input_port_ticket(self._leader.get_index()),
                                   self.input_port_ticket(self._goal.get_index())})
        self.DeclareAbstractOutputPort("follower_command", lambda: AbstractValue.Make(empty), self._calc_command,
                                       prerequisites_of_calc={self.input_port_ticket(self._leader.get_index()),
                                                              self.input_port_ticket(self._follower.get_index())})

    def follower_via(self, leader: PoseTrajectory, goal: GoalCommand) -> ViaPoses:
        plan = self.skill.plan(goal.keyframes, *self._starts, release_opening=goal.release_opening)
        poses = plan.follower.copy()
        poses[self._held] = self.held_via_poses(leader, plan.times)
        return ViaPoses(leader.revision, plan.times, poses)

    def held_via_poses(self, leader: PoseTrajectory, times=None) -> np.ndarray:
        """eq. 9 on the leader's *adapted* trajectory at the held via times (``times``: the skill's via
        times): made once per leader trajectory, whichever needs it first -- the follower command on the
        leader plan's own tick, or the follower's via-poses a tick later."""
        times = self.skill.via_times if times is None else times
        got = self._via_rows_cache
        if got is not None and got[0] is leader and (got[1] is times or np.array_equal(got[1], times)):
            return got[2]
        rows = self.composer(self.T_obj)(np.array([leader.at(t) for t in times[self._held]]))
        self._via_rows_cache = (leader, times, rows)
        return rows

    def command(self, leader: PoseTrajectory, follower: PoseTrajectory) -> PoseTrajectory:
        return self.chain_command(leader, follower, self.T_obj)

    def chain_command(self, leader: PoseTrajectory, follower: PoseTrajectory, T_obj) -> PoseTrajectory:
        """``follower``'s command: ``leader * T_obj`` while held, its own trajectory after (the step spread out)."""
        T_obj = np.asarray(T_obj, float)
        grid = self._grid_parts(leader.t)
        held_rows, at_b = self._leader_parts(leader, T_obj, grid)
        poses = follower.poses.copy()
        poses[grid.held] = held_rows
        # After the release the command is the follower's own trajectory, and the step where the chain
        # ends (between the last held via-point and the released one the two differ by millimetres,
        # which in one tick asks a joint for most of its speed) is spread out: the offset at the
        # release decays smoothly to zero by the released via-pose.  (Not a blend towards the chain:
        # that would make the free palm follow the leader's retreat, back into the box.)
        if grid.keep.size:
            own_b = follower.at(grid.hold[1])
            after = grid.after
            poses[after, :3] += grid.keep[:, None] * (at_b[:3] - own_b[:3])
            # The rotation offset in the world frame, a decaying fraction of it applied on the left.
            _turn_rows(_offset_rotation(at_b, own_b), grid.keep, poses[after, 3:], poses, after)
        return CoupledPoseTrajectory(leader.t, poses, follower.revision, follower.variance, label="follower command",
                                     meta={"leader_revision": leader.revision}, leader=leader, T_obj=T_obj,
                                     hold=grid.hold)

    # Memos of pure functions of their keys (set up on first use: a subclass may not run this __init__).
    _grid_cache = _lead_cache = _composers = _via_rows_cache = _goal_checked = None
    #: the follower's via-poses and command come from the leader's plan (False: the follower's own)
    couples = True

    def composer(self, T_obj) -> GraspCompose:
        """:func:`~drake_lfd.coupling.couple` with ``T_obj`` (7,) as a :class:`~drake_lfd.coupling.GraspCompose`
        (bitwise the same), made once per transform."""
        T_obj = np.asarray(T_obj, float)
        if self._composers is None:
            self._composers = {}
        key = T_obj.tobytes()
        compose = self._composers.get(key)
        if compose is None:
            compose = self._composers[key] = GraspCompose(T_obj)
        return compose

    def _grid_parts(self, t) -> "_ChainGrid":
        """Which samples of the grid ``t`` are held and which spread the release's step, and by how much.

        The same for every trajectory on one grid (the run's tick grid): made once per grid array.
        """
        got = self._grid_cache
        if got is not None and got.t is t:
            return got
        t_a, t_b = self.skill.hold_interval
        t_r = float(self.skill.t_released)
        after = (t > t_b + 1e-9) & (t < t_r - 1e-9)
        if not (after.any() and t_r > t_b):
            after = np.zeros_like(after)
        u = (t[after] - t_b) / (t_r - t_b)
        got = self._grid_cache = _ChainGrid(t, _as_slice((t >= t_a - 1e-9) & (t <= t_b + 1e-9)), _as_slice(after),
                                            1.0 - u * u * (3.0 - 2.0 * u), (float(t_a), float(t_b)))
        return got

    def _leader_parts(self, leader: PoseTrajectory, T_obj: np.ndarray, grid: "_ChainGrid"):
        """The held samples composed with ``T_obj`` and the chain's pose at the release: the leader's part of
        the command, made once per leader trajectory (the follower's re-adaptation a tick later reuses it)."""
        got = self._lead_cache
        if got is not None and got[0] is leader and got[2] is grid and (got[1] is T_obj or
                                                                       np.array_equal(got[1], T_obj)):
            return got[3], got[4]
        compose = self.composer(T_obj)
        held_rows = compose(leader.poses[grid.held])
        at_b = compose(leader.at(grid.hold[1])[None, :])[0] if grid.keep.size else None
        self._lead_cache = (leader, T_obj, grid, held_rows, at_b)
        return held_rows, at_b

    # Both outputs are recomputed only when an input's revision changed, not on every tick.
    def _calc_via(self, context, out):
        # Made once per leader plan: the follower's via-poses carry the leader's revision, and its adapter
        # re-adapts only when that changes.  On a goal's tick the goal is new but the leader plan is still
        # the old one (it adapts on that tick): via-poses made then, of the old plan, would go unused and be
        # made again a tick later, from the new plan, with the goal the coupling sees then.
        leader = self._leader.Eval(context)
        key = leader.revision
        if self._via_cache is None or self._via_cache[0] != key:
            goal = self._goal.Eval(context)
            t0 = _time.perf_counter()
            if goal is not self._goal_checked:  # a goal object is checked once (the next plan's often has the same)
                self._goal_checked = validate_goal(goal)
            self._via_cache = (key, self.follower_via(leader, goal), leader, goal)
            if self._latency is not None:
                self._latency.add(context.get_time(), _time.perf_counter() - t0, "coupling_via")
        out.set_value(self._via_cache[1])

    def _calc_command(self, context, out):
        leader, follower = self._leader.Eval(context), self._follower.Eval(context)
        key = (leader.revision, follower.revision)
        if self._cmd_cache is None or self._cmd_cache[0] != key:
            t0 = _time.perf_counter()
            self._cmd_cache = (key, self.command(leader, follower), leader, follower)
            t1 = _time.perf_counter()
            if self._latency is not None:
                self._latency.add(context.get_time(), t1 - t0, "coupling_command")
            if self.couples and leader.revision >= 0 and (self._via_cache is None or
                                                          self._via_cache[0] != leader.revision):
                # A new leader plan: its part of the follower's via-poses is made now, on its own tick,
                # beside its part of the command (the follower's via-poses need the goal of the tick after).
                self.held_via_poses(leader)
                if self._latency is not None:
                    self._latency.add(context.get_time(), _time.perf_counter() - t1, "coupling_via")
        out.set_value(self._cmd_cache[1])


class UncoupledFollower(Se3Coupling):
    """:class:`Se3Coupling`'s ports without the coupling, for comparison.

    The follower is adapted on its own to its own goal
    (:meth:`~drake_lfd.skill.DualArmSkill.uncoupled_follower_via`: its own
    grasp offset composed with the goal keyframes, turned ``goal_yaw_deg``
    about the vertical as an arm with its own goal estimate would see them),
    and its command is its own adapted trajectory, never ``X_W1(t) * T_obj``.

    Args:
        As :class:`Se3Coupling`, and ``goal_yaw_deg``: the follower's own goal turn, degrees.
    """

    def __init__(self, skill: DualArmSkill, leader_start, follower_start, T_obj=None,
                 latency: LatencyLog | None = None, goal_yaw_deg: float = 0.0):
        super().__init__(skill, leader_start, follower_start, T_obj, latency)
        self.goal_yaw = float(np.deg2rad(goal_yaw_deg))

    couples = False

    def follower_via(self, leader: PoseTrajectory, goal: GoalCommand) -> ViaPoses:
        poses = self.skill.uncoupled_follower_via(goal.keyframes, *self._starts, self.goal_yaw, self.T_obj)
        return ViaPoses(leader.revision, self.skill.via_times, poses)

    def command(self, leader: PoseTrajectory, follower: PoseTrajectory) -> PoseTrajectory:
        return follower


def make_uncoupled_follower(goal_yaw_deg: float = 0.0):
    """A coupling class for :func:`~drake_lfd.systems.wiring.add_lfd_stages` (``coupling_cls``):
    :class:`UncoupledFollower` with the follower's own goal turned ``goal_yaw_deg``."""
    return functools.partial(UncoupledFollower, goal_yaw_deg=goal_yaw_deg)


class PoseSampler(LeafSystem):
    """Samples a pose trajectory at the context time plus a look-ahead.

    Input ports
    -----------
    trajectory : PoseTrajectory

    Output ports
    ------------
    pose : RigidTransform

    Args:
        lookahead: seconds ahead of the context time (one tick, so a
            discrete IK stepping now reaches the pose at the next tick).
        latency: a :class:`LatencyLog`, optional.
    """

    def __init__(self, lookahead: float = 1.0 / TICK_HZ, latency: LatencyLog | None = None,
                 phase_input: bool = False):
        super().__init__()
        self.lookahead = float(lookahead)
        self._latency = latency
        empty = PoseTrajectory(np.array([0.0, 1.0]), np.tile([0, 0, 0, 0, 0, 0, 1.0], (2, 1)), -1)
        self._traj = self.DeclareAbstractInputPort("trajectory", AbstractValue.Make(empty))
        # With a phase input the trajectory is read at that phase (a SpeedGovernor's
        # ``phase_ahead``: the next tick's phase), not at the clock plus the look-ahead.
        self._phase = self.DeclareVectorInputPort("phase", 1) if phase_input else None
        # What the pose depends on, so that Drake recomputes it only when one of them changed.
        needs = {self.input_port_ticket(self._traj.get_index()),
                 self.time_ticket() if self._phase is None else self.input_port_ticket(self._phase.get_index())}
        self.DeclareAbstractOutputPort("pose", lambda: AbstractValue.Make(RigidTransform()), self._calc,
                                       prerequisites_of_calc=needs)

    def _calc(self, context, out):
        # Evaluating the inputs runs what they depend on when it changed (the coupling's command, the
        # governor's phase, which on a goal's tick renews its profile); those are their own stages, not this one.
        traj = self._traj.Eval(context)
        at = context.get_time() + self.lookahead if self._phase is None else float(self._phase.Eval(context)[0])
        t0 = _time.perf_counter()
        out.set_value(pose7_to_rigid_transform(traj.at(at)))
        if self._latency is not None:
            self._latency.add(context.get_time(), _time.perf_counter() - t0, "samplers")
