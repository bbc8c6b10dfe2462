"""The pick-and-place task cycle after cycle, in one simulation whose memory does not grow with its length.

One cycle is the skill's span: pick the box, carry it, place it, retreat to
the demonstration's rest pose.  After it the arms hold there and, when
another cycle follows, return to their start posture along a straight,
smoothly timed path of both tool-centre points (:func:`return_trajectory`,
paced by the speed governor like the skill; the retreat's own path away
from the shelf is the demonstration's).  The next goal then starts a new
cycle, exactly as the first started:

* the next box appears at the pick pose (the scenario has one box body: the
  placed one is taken off the shelf and put back on the table, as an operator
  clearing the shelf would);
* the phase (the skill's time, the :class:`~drake_lfd.systems.governor.SpeedGovernor`'s)
  starts again at 0, and both adapters are re-planned from the start poses
  without an anchor (:meth:`~drake_lfd.systems.lfd.PathwiseAdapter.restart`),
  so nothing reads the last cycle's trajectory at the new phase;
* the watchdog forgets the last grasp (a physical run); the logs the summary
  reads were summarized for the cycle and cleared.

A goal schedule is split into cycles by :func:`split_cycles`: an item at or
after the current cycle's start plus the skill's span starts a new cycle, the
others change the current cycle's goal (times relative to its start).  A
cycle starts at its item's time or when the last one is done, whichever is
later.  :func:`soak_cycles` draws cycles from a seeded generator.

:class:`CycleRunner` drives the simulator from boundary to boundary; it
changes the Context only between two ``AdvanceTo`` calls, at a tick.  Every
per-tick record of the run is either in a fixed-size ring
(:class:`~drake_lfd.systems.lfd.LatencyLog`, the tick timer here) or cleared
at each cycle's end (the loggers, the adapters' histories, the governor's
and the squeeze monitor's logs), so a run of hours holds one cycle's records.
"""

from __future__ import annotations

import dataclasses
import gc
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_lfd.errors import DrakeLfdError
from drake_lfd.memory import bound_heap_growth, memory
from drake_lfd.ring import TickRing
from drake_lfd.se3 import rotation_angle_between, slerp
from drake_lfd.systems.clearance import run_clearance
from drake_lfd.systems.lfd import TICK_HZ, GoalCommand, rigid_transform_to_pose7, validate_goal
from drake_lfd.systems.physical_station import SqueezeLog
from drake_lfd.systems.pick_and_place_summary import summarize
from drake_lfd.systems.simulation import SimulationResult
from drake_lfd.systems.wiring import slot_keyframes
from drake_lfd.targets import TARGETS
from drake_lfd.trajectory import PoseTrajectory

#: clock seconds the arms hold at the rest pose after the phase passed the skill's end, before a cycle is done
HOLD_AFTER_SPAN = 0.5
#: how much longer than the skill's span (clock seconds) a cycle may take before the run gives it up
CYCLE_OVERRUN = 10.0
#: the return to the start posture: the tool-centre points' mean speed (m/s) and turn rate (rad/s) along it
RETURN_SPEED, RETURN_TURN_RATE = 0.15, 0.5
#: how far the return first backs away from the rack (and comes forward at the end), m
RETURN_BACK = 0.10
#: the placed box moved more than this (m) while the arms returned: the return disturbed it
RETURN_BOX_MOVED = 0.005
#: the figures ``diagrams/pick_and_place.py`` prints of a run of many cycles, in this order
CYCLE_KEYS = ("mode", "cycles_completed", "cycles_met_every_target", "cycles_missed", "cycles_stopped",
              "cycles_overran", "cycles_unfinished", "success_rate", "joint_limit_violations",
              "cycles_with_nonfinite_joint_commands", "realtime_factor", "rss_mb_start", "rss_mb_end", "rss_anon_mb_start", "rss_anon_mb_end",
              "stopped")
#: how long before the box is due in front of the rack (s) a soak's last goal change comes, per mode: the
#: kinematic run takes any change the pre-run check allows (``pre_run.level_change_lead``); a physical
#: carry asked to change board within a second or two of it can slip the box past the watchdog's bound
SOAK_CHANGE_LEAD = {"kinematic": 0.0, "physical": 2.0}
#: the soak's slot turns, degrees (each mode's: the physical carry turns the box away from the left arm)
SOAK_YAWS = {"kinematic": (-10.0, -5.0, 0.0, 5.0), "physical": (-10.0, -5.0, 0.0)}


# ------------------------------------------------------------------ schedules
@dataclass(frozen=True)
class Cycle:
    """One cycle of the task: goal items ``((t, spec), ...)``, ``t`` relative to the cycle's start (the
    first at 0); it starts at the clock time ``not_before`` or when the last cycle is done, the later."""

    items: tuple
    not_before: float = 0.0


def split_cycles(items, span: float) -> list:
    """A goal schedule ``[(spec, t), ...]`` (:func:`~drake_lfd.systems.pick_and_place.parse_goals`) as cycles.

    Items are taken in time order; one at or after the current cycle's start
    plus ``span`` (the skill's duration) starts a new cycle at its time, any
    other changes the current cycle's goal.
    """
    if not span > 0:
        raise DrakeLfdError(f"span: expected the skill's duration > 0 s, got {span}")
    ordered = sorted(((float(t), spec) for spec, t in items), key=lambda e: e[0])
    if not ordered:
        raise DrakeLfdError("--goal: give at least one SLOT[@TIME]")
    if ordered[0][0] != 0.0:
        raise DrakeLfdError(f"--goal: the first goal must start at time 0, got {ordered[0][0]:g} s")
    cycles, start, current = [], None, []
    for t, spec in ordered:
        if start is None or t >= start + span:
            if current:
                cycles.append(Cycle(tuple(current), start))
            start, current = t, [(0.0, spec)]
        else:
            current.append((t - start, spec))
    cycles.append(Cycle(tuple(current), start))
    return cycles


def repeat_cycles(cycles, n: int) -> list:
    """The cycles ``n`` times over; the repeats start as soon as the cycle before them is done."""
    if not (isinstance(n, int) and n >= 1):
        raise DrakeLfdError(f"--cycles: expected a whole number of cycles >= 1, got {n!r}")
    return list(cycles) + [dataclasses.replace(c, not_before=0.0) for _ in range(n - 1) for c in cycles]


def soak_goal_specs(scenario, mode: str) -> list:
    """The goals a soak draws from: every slot of the scenario, at each of the mode's turns (:data:`SOAK_YAWS`)."""
    return [f"{s.name}+yaw{y:g}" if y else s.name for s in scenario.slots for y in SOAK_YAWS[mode]]


def soak_cycles(specs, rng, t_change_max: float, change_probability: float = 0.5):
    """An endless supply of random cycles: a goal drawn from ``specs`` at 0 and, with ``change_probability``,
    a change to another at a time drawn in ``[1, t_change_max]`` s (early enough for any change of board)."""
    specs = list(specs)
    if len(specs) < 2:
        raise DrakeLfdError(f"specs: a soak needs at least two goals to draw from, got {specs}")
    while True:
        first = specs[int(rng.integers(len(specs)))]
        items = [(0.0, first)]
        if t_change_max > 1.0 and rng.random() < change_probability:
            other = [s for s in specs if s != first]
            items.append((float(np.round(rng.uniform(1.0, t_change_max), 2)), other[int(rng.integers(len(other)))]))
        yield Cycle(tuple(items), 0.0)


def return_duration(start, goal, speed: float = RETURN_SPEED, turn_rate: float = RETURN_TURN_RATE) -> float:
    """How long a straight move from pose7 ``start`` to ``goal`` takes at mean ``speed`` (m/s) and mean
    ``turn_rate`` (rad/s) at most: at least a second."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    if start.shape != (7,) or goal.shape != (7,) or not (np.all(np.isfinite(start)) and np.all(np.isfinite(goal))):
        raise DrakeLfdError(f"start, goal: expected finite pose7 rows, got {start}, {goal}")
    if not (speed > 0 and turn_rate > 0):
        raise DrakeLfdError(f"speed, turn_rate: expected values > 0, got {speed}, {turn_rate}")
    dist = float(np.linalg.norm(goal[:3] - start[:3]))
    turn = float(rotation_angle_between(start[3:], goal[3:]))
    return max(1.0, dist / speed, turn / turn_rate)


def return_waypoints(here, home, back: float = RETURN_BACK) -> np.ndarray:
    """The return's corners (4, 7): back from ``here`` by ``back`` m along the world's -x (away from the rack),
    across to as far behind ``home``, forward to ``home``; the orientation turns on the middle leg only."""
    here, home = np.asarray(here, float), np.asarray(home, float)
    dx = np.array([back, 0.0, 0.0])
    return np.array([here, np.r_[here[:3] - dx, here[3:]], np.r_[home[:3] - dx, home[3:]], home])


def return_trajectory(waypoints, t0: float, durations, revision: int, label: str = "return") -> PoseTrajectory:
    """Straight moves through pose7 ``waypoints`` (W, 7) on the phase from ``t0``, each minimum-jerk in time.

    Leg ``i`` takes ``durations[i]`` s: position along the segment,
    orientation along the short arc (slerp), both at the same fraction
    ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` (at rest at every corner),
    sampled at the tick.
    """
    w = np.asarray(waypoints, float)
    durations = np.asarray(durations, float)
    if w.ndim != 2 or w.shape[1] != 7 or len(w) < 2 or not np.all(np.isfinite(w)):
        raise DrakeLfdError(f"waypoints: expected finite pose7 rows (W >= 2, 7), got shape {w.shape}")
    if durations.shape != (len(w) - 1,) or not np.all(np.isfinite(durations) & (durations > 0)):
        raise DrakeLfdError(f"durations: expected {len(w) - 1} times > 0 s, got {durations}")
    times, poses, t = [np.array([t0])], [w[:1]], float(t0)
    for (a, b), T in zip(zip(w[:-1], w[1:]), durations):
        n = max(int(math.ceil(T * TICK_HZ)), 1)
        tau = np.arange(1, n + 1) / n
        f = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
        poses.append(np.hstack([a[:3] + f[:, None] * (b[:3] - a[:3]),
                                slerp(np.broadcast_to(a[3:], (n, 4)), np.broadcast_to(b[3:], (n, 4)), f)]))
        times.append(t + tau * n / TICK_HZ)
        t += n / TICK_HZ
    return PoseTrajectory(np.concatenate(times), np.vstack(poses), revision, label=label)


# ------------------------------------------------------------------ the goal source
@dataclass(frozen=True)
class CycleEvents:
    """The current cycle's goal events ``((clock time, GoalCommand), ...)``, immutable (Drake copies share it)."""

    events: tuple

    def __deepcopy__(self, memo):
        return self


class CycleGoals(LeafSystem):
    """The goal source of a run of many cycles: the current cycle's scheduled goals.

    Output ports
    ------------
    goal : GoalCommand
        The latest of the cycle's events whose clock time has passed.

    State: the cycle's events (:class:`CycleEvents`, abstract), set at each
    cycle's start by :meth:`set_events`.

    Args:
        events: the first cycle's ``[(clock time, GoalCommand), ...]``, the first at 0.
    """

    def __init__(self, events):
        super().__init__()
        first = self._checked(events)
        self._state = self.DeclareAbstractState(AbstractValue.Make(first))
        self.DeclareAbstractOutputPort("goal", lambda: AbstractValue.Make(first.events[0][1]), self._calc,
                                       prerequisites_of_calc={self.time_ticket(),
                                                              self.abstract_state_ticket(self._state)})

    @staticmethod
    def _checked(events) -> CycleEvents:
        events = sorted(((float(t), g) for t, g in events), key=lambda e: e[0])
        if not events:
            raise DrakeLfdError("events: a cycle needs at least one goal")
        return CycleEvents(tuple((t, validate_goal(g, f"events[{i}]")) for i, (t, g) in enumerate(events)))

    def set_events(self, context, events) -> None:
        """Make ``events`` (``[(clock time, GoalCommand), ...]``) the cycle's in ``context`` (this system's)."""
        context.get_mutable_abstract_state(self._state).set_value(self._checked(events))

    def events(self, context) -> tuple:
        return context.get_abstract_state(self._state).get_value().events

    def _calc(self, context, out):
        t = context.get_time()
        events = context.get_abstract_state(self._state).get_value().events
        current = events[0][1]
        for te, g in events:
            if te <= t + 1e-9:
                current = g
        out.set_value(current)


# ------------------------------------------------------------------ measuring
class TickTimer:
    """Wall time of the whole simulation per 30 Hz tick (plant, IK, LfD stages), in a ring buffer.

    Installed as the simulator's monitor; each step's wall time is added to
    the tick it ends in.
    """

    def __init__(self, window_s: float = 120.0):
        self.ring = TickRing(max(int(round(window_s * TICK_HZ)), 1))
        self._last = None

    def __call__(self, context):
        now = time.perf_counter()
        if self._last is not None:
            self.ring.add(int(math.ceil(context.get_time() * TICK_HZ - 1e-6)), now - self._last)
        self._last = now
        return EventStatus.Succeeded()

    def restart(self):
        """The next step's time counts from now (not from before a pause of the simulation)."""
        self._last = time.perf_counter()

    def percentiles_ms(self, qs, since: float, until: float) -> dict:
        v = self.ring.values(int(round(since * TICK_HZ)) + 1, int(round(until * TICK_HZ))) * 1e3
        return {q: (float(np.percentile(v, q)) if v.size else float("nan")) for q in qs}


# ------------------------------------------------------------------ the runner
@dataclass
class CycleRecord:
    """A finished (or given up) cycle: what the run keeps of it."""

    index: int
    start_s: float
    end_s: float
    goals: list
    outcome: str  # "met" (every target), "missed", "stopped" (watchdog), "unfinished" (run ended first)
    targets_missed: list
    summary: dict | None = None  # the full summary of the cycle (kept only when asked)


@dataclass
class CycleTotals:
    """Running totals over the cycles: counts per outcome, per target how often it was met and its worst value."""

    mode: str
    outcomes: dict = field(default_factory=dict)
    met: dict = field(default_factory=dict)
    judged: dict = field(default_factory=dict)
    worst: dict = field(default_factory=dict)
    nonfinite: int = 0
    limit_violations: int = 0
    returns: int = 0
    returns_failed: int = 0
    holds_disturbed: int = 0

    def add(self, record: CycleRecord, summary: dict) -> None:
        self.outcomes[record.outcome] = self.outcomes.get(record.outcome, 0) + 1
        if record.outcome in ("unfinished", "overran"):
            return
        for t in TARGETS[self.mode]:
            v = summary.get(t.key)
            if v is None:
                continue
            v = float(v)
            self.judged[t.key] = self.judged.get(t.key, 0) + 1
            self.met[t.key] = self.met.get(t.key, 0) + int(math.isfinite(v) and v <= t.bound)
            self.worst[t.key] = max(self.worst.get(t.key, -math.inf), v if math.isfinite(v) else math.inf)
        for key in ("box_dropped",):
            if key in summary:
                self.judged[key] = self.judged.get(key, 0) + 1
                self.met[key] = self.met.get(key, 0) + int(not summary[key])
        self.nonfinite += int(bool(summary.get("nonfinite_joint_commands")))
        self.limit_violations += int(summary.get("joint_limit_violations", 0) or 0)

    @property
    def completed(self) -> int:
        return sum(n for k, n in self.outcomes.items() if k != "unfinished")

    def as_dict(self) -> dict:
        done = self.completed
        return {
            "cycles_completed": done,
            "cycles_met_every_target": self.outcomes.get("met", 0),
            "cycles_missed": self.outcomes.get("missed", 0),
            "cycles_stopped": self.outcomes.get("stopped", 0),
            "cycles_overran": self.outcomes.get("overran", 0),
            "cycles_unfinished": self.outcomes.get("unfinished", 0),
            "success_rate": (self.outcomes.get("met", 0) / done) if done else None,
            "per_target": {k: {"met": self.met[k], "of": n, "rate": self.met[k] / n,
                               **({"worst": self.worst[k]} if k in self.worst else {})}
                           for k, n in self.judged.items()},
            "cycles_with_nonfinite_joint_commands": self.nonfinite,
            "joint_limit_violations": self.limit_violations,
            "returns_to_start": self.returns,
            "returns_to_start_failed": self.returns_failed,
            "holds_that_moved_the_placed_box": self.holds_disturbed,
        }


class CycleRunner:
    """Runs a pick-and-place diagram built with a :class:`CycleGoals` source cycle after cycle.

    Args:
        task: the :class:`~drake_lfd.systems.pick_and_place.PickAndPlaceTask` (governed).
        carry: what :func:`~drake_lfd.systems.pick_and_place.add_pick_and_place` added.
        simulator: the run's simulator (not initialized yet).
        keep_summaries: keep each cycle's full summary (a run of a few cycles); a soak keeps only totals.
        log: where progress lines go (default: stderr).
        on_cycle: called with each :class:`CycleRecord` as the cycle is summarized, while the Context
            still holds its records (for tests and tools).
    """

    def __init__(self, task, carry, simulator, *, keep_summaries: bool = True, log=None, on_cycle=None):
        if carry.governor is None:
            raise DrakeLfdError("--cycles: a run of many cycles needs the speed governor (its phase restarts "
                                "with each cycle): leave out --no-governor")
        if not isinstance(carry.stages.goals, CycleGoals):
            raise DrakeLfdError("carry: the diagram's goal source must be a CycleGoals (add_pick_and_place with "
                                "task.cycles)")
        self.task, self.carry, self.simulator = task, carry, simulator
        self.keep_summaries = keep_summaries
        self.log = sys.stderr if log is None else log
        self.root = simulator.get_mutable_context()
        self.span = float(task.skill.t_end)
        self.records: list = []
        self.totals = CycleTotals("physical" if task.physical else "kinematic")
        self.minutes: list = []
        self.timer = TickTimer()
        # Revisions new to the run (the adapters re-adapt on a new one): after the task's own goals'.
        self._revision = 1 + max(g.revision for _, g in task.goal_events)
        self._wall = self._cpu = 0.0
        self._X_pick = task.scenario.pick.X_WO.to_rigid_transform()
        # How far the palms open at each goal's release, as checked before the run (release_reach.py).
        self._openings = {g.name: g.release_opening for _, g in task.goal_events}
        self._home = None  # the start poses (leader, follower) of the first cycle's plan
        self.return_notes: list = []
        self.on_cycle = on_cycle
        self.not_started = 0  # cycles of a finite schedule the run ended before
        self.held_s = 0.0  # clock seconds the arms held at the rest pose between (and after) cycles

    # -- contexts and state ---------------------------------------------------------------------------
    def _ctx(self, system):
        return system.GetMyMutableContextFromRoot(self.root)

    def phase(self) -> float:
        gov = self.carry.governor
        return float(gov.GetOutputPort("phase").Eval(self._ctx(gov))[0])

    def stopped(self) -> bool:
        dog = self.carry.watchdog
        return dog is not None and dog.state(self.root).stopped

    def goal_events(self, cycle: Cycle, start: float) -> list:
        """The cycle's ``[(clock time, GoalCommand), ...]``, from clock time ``start``: revisions new to the run."""
        out = []
        for t, spec in cycle.items:
            out.append((start + float(t), GoalCommand(self._revision, spec, slot_keyframes(self.task.scenario, spec),
                                                      release_opening=self._openings.get(spec, 1.0))))
            self._revision += 1
        return out

    def _next_box(self) -> None:
        """The next box at the pick pose, at rest."""
        station = self.carry.station
        if station.mode == "kinematic":
            box = station.systems["box"]
            box.place(self._ctx(box), rigid_transform_to_pose7(self._X_pick))
        else:
            plant = station.plant
            pc = plant.GetMyMutableContextFromRoot(self.root)
            plant.SetFreeBodyPose(pc, station.box_body, self._X_pick)
            plant.SetFreeBodySpatialVelocity(pc, station.box_body, SpatialVelocity.Zero())

    def _clear_records(self) -> None:
        carry = self.carry
        carry.telemetry.clear(self.root)
        if carry.measured_log is not None:
            carry.measured_log.FindMutableLog(self.root).Clear()
        carry.governor.log.clear()
        monitor = carry.station.systems.get("squeeze_monitor")
        if monitor is not None:
            monitor.log = SqueezeLog()

    def begin(self, events, first: bool) -> None:
        """At a tick between two advances: the cycle's goals in effect, planned and adapted now."""
        carry, stages = self.carry, self.carry.stages
        t = self.root.get_time()
        stages.goals.set_events(self._ctx(stages.goals), events)
        stages.task.prepare([g for _, g in events])  # planned now, so the cycle's ticks only look the plans up
        stages.latency.since = t
        if first:
            plan = stages.task.plan(events[0][1])
            self._home = (plan.leader[0].copy(), plan.follower[0].copy())
            return
        self._clear_records()
        self._next_box()
        if carry.watchdog is not None:
            carry.watchdog.rearm(self.root)
        carry.governor.set_phase(self._ctx(carry.governor), 0.0, 1.0)
        # Both adapters start the cycle now, from where the arms are (the plan's start), so nothing
        # reads the last cycle's trajectory at the new phase.
        leader_via = stages.task.GetOutputPort("leader_via_poses").Eval(self._ctx(stages.task))
        stages.leader.restart(self._ctx(stages.leader), leader_via)
        follower_via = stages.coupling.GetOutputPort("follower_via_poses").Eval(self._ctx(stages.coupling))
        stages.follower.restart(self._ctx(stages.follower), follower_via)

    def _finish(self, index, start, events, wall, cpu, status: str) -> CycleRecord:
        """Summarize the cycle that started at ``start`` (:func:`~drake_lfd.systems.pick_and_place_summary.summarize`
        on its own records and goals) and add it to the totals."""
        task, carry = self.task, self.carry
        now = self.root.get_time()
        view = dataclasses.replace(task, goal_events=[(t - start, g) for t, g in events], messages=[])
        result = SimulationResult(self.simulator, now - start, self.span, wall, cpu)
        summary, _ = summarize(view, carry, result)
        if summary.get("stopped") or status == "stopped":
            outcome = "stopped"
        elif status in ("ended", "overran"):
            outcome = "unfinished" if status == "ended" else "overran"
        else:
            outcome = "missed" if summary["targets_missed"] else "met"
        if outcome == "overran":
            summary["targets_missed"].append(f"the cycle took over {self.span + CYCLE_OVERRUN:.0f} s")
        summary.update(cycle=index, cycle_start_s=start, cycle_end_s=now, outcome=outcome)
        record = CycleRecord(index, start, now, [{"time": t - start, "slot": g.name} for t, g in events], outcome,
                             list(summary["targets_missed"]) if outcome != "unfinished" else [],
                             summary if self.keep_summaries else None)
        self.totals.add(record, summary)
        if self.keep_summaries:
            self.records.append(record)
        return record

    # -- the run --------------------------------------------------------------------------------------
    def run(self, cycles, duration: float | None = None, *, report_every: float | None = None,
            step: float = 0.5) -> dict:
        """Run ``cycles`` (an iterable of :class:`Cycle`, possibly endless) until they are done or the clock
        reaches ``duration``; every ``report_every`` simulated seconds print a progress line.  Returns
        :meth:`summary`.

        A cycle is done when the phase has passed the skill's end by
        :data:`HOLD_AFTER_SPAN`; the run ends early at a safe stop (run on a
        second, to show the box stays held) or a cycle that overran the span
        by :data:`CYCLE_OVERRUN`.  ``step``: clock seconds between the checks
        (whole ticks).
        """
        if duration is None and not isinstance(cycles, (list, tuple)):
            raise DrakeLfdError("duration: an endless supply of cycles needs a duration")
        if duration is not None and not (math.isfinite(duration) and duration > 0):
            raise DrakeLfdError(f"duration: expected a finite time > 0 s, got {duration}")
        step = max(round(step * TICK_HZ), 1) / TICK_HZ
        end = math.inf if duration is None else float(duration)
        self.simulator.set_monitor(self.timer)
        self._report_every = report_every
        self._next_report = report_every if report_every else math.inf
        self._last_report = (0.0, 0.0)
        it = iter(cycles)
        cycle, index = next(it, None), 0
        if cycle is None:
            raise DrakeLfdError("cycles: expected at least one cycle")
        # Before anything of the run is allocated: large transient arrays are mapped and returned, so
        # the heap does not keep the largest cycle's peak (drake_lfd.memory).
        self.heap_bounded = bound_heap_growth()
        # The first cycle's goals are in the Context before the initialization adapts to them.
        start = 0.0
        events = self.goal_events(cycle, start)
        self.begin(events, True)
        self.simulator.Initialize()
        self._warm_up_clearance()
        gc.collect()
        gc.freeze()  # the set-up's objects: a collection in the loop walks only what the ticks allocate
        self.memory_start = memory()  # set up, the simulator initialized; before the first tick
        try:
            while True:
                w0, c0 = self._wall, self._cpu
                status = self._cycle(start, end, step)
                record = self._finish(index, start, events, self._wall - w0, self._cpu - c0, status)
                if self.on_cycle is not None:
                    self.on_cycle(record)
                self._progress(record)
                index += 1
                cycle = next(it, None) if status == "done" else None
                if cycle is None:
                    if status == "done" and math.isfinite(end):
                        self._hold(end)  # the schedule is done: the arms hold at the rest pose to the end
                    break
                # Hold at the rest pose until the cycle's time comes (the ticks go on: the arms are held).
                self._hold(min(_tick_ceil(cycle.not_before), end))
                if self.root.get_time() >= end - 1e-9 or self.stopped():
                    break
                if self.return_to_start(events[-1][1], end) != "done":
                    break
                if self.root.get_time() >= end - 1e-9:
                    break  # back at the start posture just as the run ends: no tick is left for a cycle
                start = self.root.get_time()
                events = self.goal_events(cycle, start)
                self.begin(events, False)
        finally:
            gc.unfreeze()
        if cycle is not None and isinstance(cycles, (list, tuple)):
            self.not_started = len(cycles) - index
        if self._report_every and self.root.get_time() > self._last_report[0] + 1e-6:
            self._report(self.root.get_time())
        self.memory_end = memory()  # after the last tick and the last cycle's summary
        return self.summary()

    def _warm_up_clearance(self) -> None:
        """Run the summary's clearance check (:func:`~drake_lfd.systems.clearance.run_clearance`) once, on
        the arms and the box as they start, and discard it.

        The check's scene is built on its first call and SceneGraph allocates its
        distance queries' structures on the first query: about 2 MB that the
        run needs from its first cycle's summary on, whatever its length.  Done
        here, it is part of the set-up, not of the first cycle.
        """
        if getattr(self.carry, "clearance", None) is None:
            return
        station = self.carry.station
        sc = station.diagram.GetMyContextFromRoot(self.root)
        q = np.asarray(station.arm_positions_output.Eval(sc), float)[:12]
        box = np.asarray(station.box_pose_output.Eval(sc), float)
        run_clearance(self.task.scenario, np.zeros(1), q[None], box[None], np.ones(1, bool))

    def _box_pose(self) -> np.ndarray:
        station = self.carry.station
        return np.array(station.GetOutputPort("box_pose").Eval(station.diagram.GetMyContextFromRoot(self.root)), float)

    def _hold(self, until: float, step: float = 0.5) -> None:
        """Hold at the rest pose until the clock reaches ``until`` (the ticks go on; a safe stop ends it).

        The hold's records are not kept (cleared every ``step``, so a long
        wait holds no more than a step's); what is kept is how long it lasted
        and whether the placed box stayed where it was.
        """
        t0 = self.root.get_time()
        if t0 + 1e-9 >= until:
            return
        box0 = self._box_pose()
        while self.root.get_time() + 1e-9 < until and not self.stopped():
            self._clear_records()
            self._advance(min(self.root.get_time() + step, until))
        self._clear_records()
        self.held_s += self.root.get_time() - t0
        moved = float(np.linalg.norm(self._box_pose()[:3] - box0[:3]))
        if moved > RETURN_BOX_MOVED:
            self.totals.holds_disturbed += 1
            note = (f"while the arms held from {t0:.1f} to {self.root.get_time():.1f} s the placed box moved "
                    f"{moved * 1e3:.0f} mm")
            if self.keep_summaries or len(self.return_notes) < 20:
                self.return_notes.append(note)
            print(note, file=self.log, flush=True)

    def return_to_start(self, last_goal: GoalCommand, end: float, step: float = 0.5) -> str:
        """From the rest pose back to the start poses (:func:`return_trajectory` for both arms, on the phase);
        ``"done"`` when the phase has passed its end by :data:`HOLD_AFTER_SPAN`, else how it ended.

        The move is checked on its own (the cycle was summarized before it):
        every joint finite and within its position and velocity limits, and
        the placed box left where it was.
        """
        stages = self.carry.stages
        self._clear_records()
        phase = self.phase()
        revision = self._revision
        self._revision += 1
        lead = stages.leader.GetOutputPort("trajectory").Eval(self._ctx(stages.leader))
        foll = stages.coupling.GetOutputPort("follower_command").Eval(self._ctx(stages.coupling))
        (home_l, home_f), here_l, here_f = self._home, lead.at(phase), foll.at(phase)
        # Back from the rack first, across, then forward to the start poses; both arms on one clock
        # (each leg as long as the slower arm's).
        way_l, way_f = return_waypoints(here_l, home_l), return_waypoints(here_f, home_f)
        legs = [max(return_duration(way_l[i], way_l[i + 1]), return_duration(way_f[i], way_f[i + 1]))
                for i in range(len(way_l) - 1)]
        traj_l = return_trajectory(way_l, phase, legs, revision, label="leader return")
        traj_f = return_trajectory(way_f, phase, legs, revision, label="follower return")
        # The goal again, with the return's revision: the adapters see nothing new to adapt to, and the
        # coupling (outside the hold) passes the follower's move through.
        now = self.root.get_time()
        stages.goals.set_events(self._ctx(stages.goals), [(now, dataclasses.replace(last_goal, revision=revision))])
        stages.leader.set_trajectory(self._ctx(stages.leader), traj_l)
        stages.follower.set_trajectory(self._ctx(stages.follower), traj_f)
        box_before = self._box_pose()
        done_at = traj_l.t[-1] + HOLD_AFTER_SPAN
        limit = now + (done_at - phase) + CYCLE_OVERRUN
        status = "ended"
        while self.root.get_time() < end - 1e-9:
            self._advance(min(self.root.get_time() + step, end))
            if self.stopped():
                status = "stopped"
                break
            if self.phase() >= done_at:
                status = "done"
                break
            if self.root.get_time() >= limit:
                status = "overran"
                break
        self._check_return(status, box_before, now)
        return status

    def _check_return(self, status: str, box_before, start: float) -> None:
        carry, ik = self.carry, self.carry.ik
        log = carry.measured_log.FindLog(self.root) if carry.measured_log is not None else None
        t, q = (log.sample_times(), log.data().T) if log is not None else carry.telemetry.arm_positions(self.root)
        lo = np.concatenate([ik.limits["left"][0], ik.limits["right"][0]])
        hi = np.concatenate([ik.limits["left"][1], ik.limits["right"][1]])
        finite = bool(np.all(np.isfinite(q)))
        dq = np.abs(np.diff(q, axis=0)) / np.maximum(np.diff(t), 1e-9)[:, None] if len(t) > 1 else np.zeros((0, 12))
        violations = int(np.sum(np.any((q < lo - 1e-9) | (q > hi + 1e-9), axis=1)) +
                         np.sum(np.any(dq > ik.joint_velocity_limits * (1 + 1e-6) + 1e-9, axis=1)))
        box = self._box_pose()
        moved = float(np.linalg.norm(box[:3] - box_before[:3]))
        self.totals.returns += int(status != "ended")  # one the run's end cut short is not counted
        self.totals.limit_violations += violations
        self.totals.nonfinite += int(not finite)
        problems = []
        if status in ("stopped", "overran"):
            problems.append("the watchdog stopped it" if status == "stopped" else "it overran its time")
        if violations:
            problems.append(f"{violations} joint-limit violations")
        if not finite:
            problems.append("a joint angle was not finite")
        if moved > RETURN_BOX_MOVED:
            problems.append(f"the placed box moved {moved * 1e3:.0f} mm")
        if problems:
            self.totals.returns_failed += 1
            note = f"the return to the start posture at {start:.1f} s: " + "; ".join(problems)
            if self.keep_summaries or len(self.return_notes) < 20:
                self.return_notes.append(note)
            print(note, file=self.log, flush=True)

    def _cycle(self, start: float, end: float, step: float) -> str:
        """Advance through one cycle: ``"done"``, ``"stopped"`` (safe stop), ``"overran"`` or ``"ended"``."""
        limit = start + self.span + CYCLE_OVERRUN
        while True:
            self._advance(min(self.root.get_time() + step, end))
            now = self.root.get_time()
            if self.stopped():
                self._advance(min(now + 1.0, end))
                return "stopped"
            if self.phase() >= self.span + HOLD_AFTER_SPAN:
                return "done"
            if now >= end - 1e-9:
                return "ended"
            if now >= limit:
                return "overran"

    def _advance(self, t: float) -> None:
        self.timer.restart()  # what ran between two advances (summaries, a new cycle) is not a tick's
        w0, c0 = time.perf_counter(), time.process_time()
        self.simulator.AdvanceTo(t)
        self._wall += time.perf_counter() - w0
        self._cpu += time.process_time() - c0
        now = self.root.get_time()
        if now >= self._next_report - 1e-9:
            self._report(now)

    def _progress(self, record: CycleRecord) -> None:
        if not self.keep_summaries and record.outcome == "met":
            return  # a soak names only the cycles that did not meet every target
        miss = "; ".join(record.targets_missed)
        goals = ",".join(f"{g['slot']}@{g['time']:g}" for g in record.goals)  # as --goal takes them
        print(f"cycle {record.index + 1}: {record.outcome} ({goals}, "
              f"{record.start_s:.1f}-{record.end_s:.1f} s){': ' + miss if miss else ''}", file=self.log, flush=True)

    def _report(self, now) -> None:
        t0, wall0 = self._last_report
        self._last_report = (now, self._wall)
        self._next_report += self._report_every
        lfd = self.carry.stages.latency.percentiles_ms((50, 99), since=t0 + 1e-9, until=now)
        tick = self.timer.percentiles_ms((50, 99), t0, now)
        totals = self.totals
        row = {"minute_end_s": round(now, 3), **memory().as_dict(suffix="_mb"),
               "tick_ms_p50": tick[50], "tick_ms_p99": tick[99], "lfd_ms_p50": lfd[50], "lfd_ms_p99": lfd[99],
               "realtime_factor": (now - t0) / max(self._wall - wall0, 1e-9),
               "cycles_completed": totals.completed, "cycles_met": totals.outcomes.get("met", 0),
               "cycles_missed": totals.outcomes.get("missed", 0), "cycles_stopped": totals.outcomes.get("stopped", 0)}
        self.minutes.append(row)
        print(f"[{now / 60:5.1f} min] rss {row['rss_mb']:.1f} MB (anon {_mb(row['rss_anon_mb'])}, file "
              f"{_mb(row['rss_file_mb'])}, heap in use {_mb(row['heap_in_use_mb'])}) | tick p50 {tick[50]:.2f} ms p99 {tick[99]:.2f} ms "
              f"(lfd {lfd[50]:.3f}/{lfd[99]:.3f}) | x{row['realtime_factor']:.1f} realtime | cycles "
              f"{row['cycles_completed']} done, {row['cycles_met']} met every target, {row['cycles_missed']} missed, "
              f"{row['cycles_stopped']} stopped", file=self.log, flush=True)

    def summary(self) -> dict:
        """The run's totals, per-minute rows (if reporting) and, when kept, each cycle's summary."""
        now = self.root.get_time()
        out = {"mode": self.totals.mode, "cycles": True, "duration_s": now,
               **self.totals.as_dict(),
               "realtime_factor": now / self._wall if self._wall > 0 else None,
               "realtime_factor_cpu": now / self._cpu if self._cpu > 0 else None,
               **self.memory_start.as_dict(suffix="_mb_start"),
               **getattr(self, "memory_end", memory()).as_dict(suffix="_mb_end"),
               "heap_bounded": self.heap_bounded}
        if self.minutes:
            out["minutes"] = self.minutes
        if self.keep_summaries:
            out["cycle_summaries"] = [r.summary for r in self.records]
        misses = [f"cycle {r.index + 1}: {m}" for r in self.records for m in r.targets_missed]
        out["targets_missed"] = misses if self.keep_summaries else (
            [] if self.totals.completed == self.totals.outcomes.get("met", 0) else
            [f"{self.totals.completed - self.totals.outcomes.get('met', 0)} of {self.totals.completed} cycles "
             "missed a target"])
        out["stopped"] = self.stopped()
        out["cycles_not_started"] = self.not_started
        out["held_at_rest_s"] = self.held_s
        if self.not_started:
            out["notes"] = [f"{self.not_started} cycle(s) of the schedule not started: the run ended at {now:.1f} s "
                            "(--duration)"]
        if self.return_notes:
            out["return_notes"] = self.return_notes
        return out


def _mb(v) -> str:
    return "n/a" if v is None else f"{v:.1f}"


def _tick_ceil(t: float) -> float:
    """The first tick at or after ``t``."""
    return math.ceil(t * TICK_HZ - 1e-6) / TICK_HZ


__all__ = ["CYCLE_KEYS", "Cycle", "CycleGoals", "CycleRunner", "CycleTotals", "TickTimer", "repeat_cycles", "return_trajectory", "return_waypoints",
           "soak_cycles", "soak_goal_specs", "split_cycles"]
