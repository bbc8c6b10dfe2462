"""A goal stream as the pick-and-place's goal source: a goal per tick, re-adapted on every tick it changed.

:func:`stream_goal_events` samples a :class:`~drake_lfd.goal_stream.GoalStream`
on the 30 Hz tick grid and turns every tick whose goal changed into a
:class:`~drake_lfd.systems.lfd.GoalCommand` (box keyframes from the pick pose
to the streamed goal, carried in front of the nearest named slot as the
demonstration was); :class:`GoalStreamSource` serves them, tick by tick, on
the same ``goal`` port as :class:`~drake_lfd.systems.lfd.GoalSchedule`, so the
task via-points, the leader's anchored re-adaptation and the coupling are
unchanged: one re-adaptation per changed tick, no refactorization.

A streamed goal the two arms cannot hold (outside the workspace, by the
dual-arm IK of :class:`~drake_lfd.systems.dual_arm_ik.DualArmIK`) is not
passed on: the source holds the last reachable goal, and
:class:`HeldGoals` records when and how far the stream was from it, for the
summary.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from drake_lfd.errors import DrakeLfdError
from drake_lfd.goal_stream import GoalStream, load_goal_stream
from drake_lfd.systems.dual_arm_ik import DualArmIK
from drake_lfd.systems.lfd import TICK_HZ, GoalCommand, GoalSchedule, pose7_to_rigid_transform
from drake_lfd.systems.wiring import goal_keyframes, slot_keyframes


@dataclass
class HeldGoals:
    """Spans of a stream whose goals were out of reach: the source held the last reachable goal.

    ``spans``: one dict per span, ``from_s`` (clock: the first tick whose
    streamed goal was out of reach), ``until_s`` (the tick a reachable goal
    came again; None: not before the stream ended), ``held`` (the goal kept),
    ``max_distance_m`` (how far the stream's goals got from the held one) and
    ``reason``.
    """

    spans: list = field(default_factory=list)

    def add(self, t: float, held: str, distance: float, reason: str) -> None:
        last = self.spans[-1] if self.spans else None
        if last is not None and last["until_s"] is None and last["_open"]:
            last["max_distance_m"] = max(last["max_distance_m"], float(distance))
            return
        self.spans.append({"from_s": float(t), "until_s": None, "held": held, "max_distance_m": float(distance),
                           "reason": reason, "_open": True})

    def close(self, t: float | None) -> None:
        """A reachable goal came at clock time ``t`` (None: the stream ended)."""
        for s in self.spans:
            if s["_open"]:
                s["_open"] = False
                s["until_s"] = None if t is None else float(t)

    def report(self) -> list:
        """The spans, JSON-ready."""
        return [{k: v for k, v in s.items() if not k.startswith("_")} for s in self.spans]


def nearest_slot(scenario, position) -> str:
    """The name of the scenario's slot nearest ``position`` (3,): where the box is carried in front of."""
    names = [s.name for s in scenario.slots]
    d = [np.linalg.norm(np.asarray(s.X_WO.xyz, float) - np.asarray(position, float)) for s in scenario.slots]
    return names[int(np.argmin(d))]


def stream_row_keyframes(scenario, stream: GoalStream, row: int, front: str | None = None) -> tuple[str, np.ndarray]:
    """``(name, keyframes (5, 7))`` of one row: a named slot's, or a pose carried in front of slot ``front``
    (default: the slot nearest the pose)."""
    if stream.slots[row]:
        spec = stream.slots[row]
        try:
            return spec, slot_keyframes(scenario, spec)
        except DrakeLfdError as e:
            raise DrakeLfdError(f"{stream.source}: row {row + 2}: slot {spec!r}: {e}") from None
    pose = stream.poses[row]
    front = nearest_slot(scenario, pose[:3]) if front is None else front
    X_front = scenario.slot(front).X_WO.to_rigid_transform()
    name = f"{stream.source.split()[-1]}[{row}]"
    return name, goal_keyframes(scenario, pose7_to_rigid_transform(pose), X_front)


def stream_goal_events(scenario, stream: GoalStream, *, reach=None, period: float = 1.0 / TICK_HZ):
    """The ticks whose goal changed, as ``[(time, GoalCommand), ...]``, and the :class:`HeldGoals`.

    Parameters
    ----------
    scenario : Scenario
    stream : GoalStream
    reach : callable, optional
        ``reach(keyframes) -> (ok, reason)``: whether both arms can hold the
        box at a goal.  An unreachable goal is replaced by the last reachable
        one (no event: the goal does not change); the first goal must be
        reachable.  Without it every goal is passed on.
    period : float
        The tick, s.
    """
    ticks = np.arange(0.0, float(stream.times[-1]) + period + 1e-9, period)
    events, held = [], HeldGoals()
    # Where the box is carried in front of the rack is the same for the whole stream (the slot nearest its
    # first pose): a keyframe the carry has already passed must not jump when the goal wanders between slots.
    first = next((i for i, name in enumerate(stream.slots) if not name), None)
    front = nearest_slot(scenario, stream.poses[first, :3]) if first is not None else None
    for t, row in stream.changes(ticks):
        name, keys = stream_row_keyframes(scenario, stream, row, front)
        ok, reason = (True, "") if reach is None else reach(keys)
        if not ok:
            if not events:
                raise DrakeLfdError(f"{stream.source}: the first goal (row {row + 2}) is out of reach: {reason}; "
                                    "a stream must start at a goal both arms can hold")
            last = events[-1][1]
            held.add(t, last.name, float(np.linalg.norm(keys[-1, :3] - last.goal_pose[:3])), reason)
            continue
        held.close(t)
        if events and np.array_equal(keys, events[-1][1].keyframes):
            continue  # back to the goal already held: nothing changed
        events.append((float(t), GoalCommand(len(events), name, keys)))
    held.close(None)
    return events, held


def ik_reach(scenario, q_start=None):
    """A ``reach(keyframes)`` for :func:`stream_goal_events`: the dual-arm IK at the goal pose, warm-started.

    Each solve is seeded with the previous solution (a stream moves a little
    per tick, and the run's differential IK follows it continuously), from
    ``q_start`` at first.
    """
    ik = DualArmIK(scenario)
    seed = {"q": None if q_start is None else np.asarray(q_start, float)}

    def reach(keyframes):
        X = pose7_to_rigid_transform(keyframes[-1])
        # The solver is local: a goal the warm start misses is tried again from the nominal posture.
        for q_seed in (seed["q"], None):
            res = ik.solve_box(X, q_seed=q_seed)
            if res.success:
                seed["q"] = res.q
                return True, ""
        return False, f"IK: {getattr(res, 'message', 'no solution')}"
    return reach


class GoalStreamSource(GoalSchedule):
    """A goal source for a stream: the goal of the latest changed tick at the context time.

    :class:`~drake_lfd.systems.lfd.GoalSchedule`'s ports, found by bisection
    (a stream has a change per tick, not a handful).

    Output ports
    ------------
    goal : GoalCommand

    Args:
        events: ``[(time, GoalCommand), ...]`` from :func:`stream_goal_events`, the first at time 0.
    """

    #: its goals are planned on their tick (add_lfd_stages plans a schedule's in advance)
    plans_on_tick = True
    #: a change on most ticks: one update a tick
    per_tick_update = True

    def __init__(self, events):
        self._times = [float(t) - 1e-9 for t, _ in sorted(events, key=lambda e: e[0])]  # in effect at t (to 1e-9)
        super().__init__(events)

    def index_at(self, t: float) -> int:
        return max(bisect.bisect_right(self._times, t) - 1, 0)


@dataclass
class StreamGoals:
    """A run's goal stream, prepared: its file, its changed ticks as goal events, the goals it held."""

    path: str
    rows: int
    events: list
    held: HeldGoals

    def summary(self) -> dict:
        """The summary's ``goal_stream`` entry (JSON-ready)."""
        last = self.events[-1]
        return {"file": self.path, "rows": self.rows, "changed_ticks": len(self.events) - 1,
                "last_change_s": float(last[0]), "final_goal": [float(v) for v in last[1].goal_pose],
                "held_unreachable": self.held.report()}

    def messages(self) -> list:
        """One line per span in which the stream's goal was out of reach."""
        return [f"goal stream: from {s['from_s']:.2f} s " +
                (f"to {s['until_s']:.2f} s" if s["until_s"] is not None else "on") + " its goal was out of reach (up to "
                f"{s['max_distance_m'] * 100:.1f} cm from the goal held, {s['held']!r}; {s['reason']})"
                for s in self.held.spans]


def prepare_stream_goals(path, scenario, q_start=None) -> StreamGoals:
    """Load ``path`` (:func:`~drake_lfd.goal_stream.load_goal_stream`) and make its goal events, each checked
    for reach by the dual-arm IK (:func:`ik_reach`, from ``q_start``)."""
    stream = load_goal_stream(path)
    events, held = stream_goal_events(scenario, stream, reach=ik_reach(scenario, q_start))
    return StreamGoals(str(path), len(stream), events, held)
