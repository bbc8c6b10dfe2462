"""Live goals from the browser: Meshcat sliders and buttons as the pick-and-place's goal source.

With ``diagrams/pick_and_place.py --realtime --interactive`` the live Meshcat
page has, in its controls panel: sliders for the goal's offset from a slot
(``goal x (cm)``, ``goal y (cm)``, ``goal z (cm)``, ``goal yaw (deg)``), one
button per slot (the slot the offsets are from), a ``swap leader`` button (the
other arm leads from then on, while the box is held: :mod:`drake_lfd.systems.roles`)
and a ``stop`` button (the run ends at that tick; the replay and the summary
are still written).

:class:`MeshcatGoalControls` polls them every tick.  When they say something
new, it makes the goal (the slot's keyframes, turned and shifted while sliding
in, as ``--goal SLOT+yawDEG+dxM...`` would), checks that both arms can hold the
box there (:func:`~drake_lfd.systems.goal_stream.ik_reach`) and, if so, passes
it on with a new revision -- the leader re-adapts on that tick, as for a
stream.  A goal out of reach is not passed on: the last reachable one is held,
and the span is recorded.  Everything that happened is in the Context
(:class:`LiveLog`), so the summary reads it after the run
(:meth:`MeshcatGoalControls.events`).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.goal_stream import HeldGoals, ik_reach
from drake_lfd.systems.lfd import TICK_HZ
from drake_lfd.systems.roles import LedGoal
from drake_lfd.systems.wiring import slot_keyframes

#: the sliders: (name, low, high, step), offsets from the slot in cm and degrees
SLIDERS = (("goal x (cm)", -8.0, 8.0, 0.5), ("goal y (cm)", -6.0, 6.0, 0.5), ("goal z (cm)", 0.0, 3.0, 0.5),
           ("goal yaw (deg)", -15.0, 15.0, 1.0))
STOP, SWAP, START = "stop", "swap leader", "start"


def wait_for_page(meshcat, start_button: bool = False, log=None, remind_every: float = 30.0,
                  poll: float = 0.05) -> float:
    """Block until a browser has the live page open (or, with ``start_button``, until its ``start`` button is
    pressed), and return how long that took (s).

    An interactive run's goals come from the page, so its simulation starts when someone can move them: on a
    busy machine a browser can take longer to load the page than the run takes to end; the button lets the
    operator (or a test) start it once the page's controls are ready.  ``log`` (default stderr) gets a line
    now and every ``remind_every`` s of waiting; Ctrl-C ends it.
    """
    log = sys.stderr if log is None else log
    if start_button:
        meshcat.AddButton(START)
        ready, what = (lambda: meshcat.GetButtonClicks(START) > 0), f"its '{START}' button (in the controls) pressed"
    else:
        ready, what = (lambda: meshcat.GetNumActiveConnections() > 0), "opened"
    t0 = time.monotonic()
    next_reminder = t0
    while not ready():
        now = time.monotonic()
        if now >= next_reminder:
            print(f"waiting for the live page at {meshcat.web_url()} to be {what}: the run starts then ...",
                  file=log, flush=True)
            next_reminder = now + remind_every
        time.sleep(poll)
    if start_button:
        meshcat.DeleteButton(START)
    return time.monotonic() - t0


def slot_button(name: str) -> str:
    return f"slot {name}"


@dataclass(frozen=True)
class LiveLog:
    """What the controls did, in the Context: the goals passed on (``events``: (clock time, LedGoal)), the
    controls' last reading, swaps refused, whether stop was pressed, and the goals held for being out of reach."""

    events: tuple
    reading: tuple
    clicks: tuple
    refused: tuple = ()
    stopped_at: float | None = None
    held: tuple = ()

    def __deepcopy__(self, memo):  # immutable: Drake's value copies need not copy it
        return self


class MeshcatGoalControls(LeafSystem):
    """A goal source driven by Meshcat controls (see the module docstring); ``goal`` port as a GoalSchedule's.

    Input ports
    -----------
    phase : BasicVector (1), optional (``phase_input``)
        The skill's time, for refusing a leader swap while the box is not held.

    Output ports
    ------------
    goal : LedGoal

    Args:
        meshcat: the run's Meshcat (its page gets the controls).
        scenario: the scene (slots, and the IK's reach checks).
        first_goal: the goal at the start (a GoalCommand; its name's slot is the first base slot).
        hold_interval: (t_grasp, t_release) of the skill.
        leader: the arm leading at the start.
        q_start: the joints the run starts from (the reach checks' first seed).
        phase_input: declare the ``phase`` input.
    """

    def __init__(self, meshcat, scenario, first_goal, hold_interval, leader: str = "left", q_start=None,
                 phase_input: bool = True):
        super().__init__()
        self.meshcat, self.scenario = meshcat, scenario
        self.slots = [s.name for s in scenario.slots]
        base = first_goal.name.split("+")[0]
        if base not in self.slots:
            raise DrakeLfdError(f"--interactive: the first goal {first_goal.name!r} is not a slot of the scene "
                                f"({self.slots}); start from a slot")
        self.hold = tuple(float(v) for v in hold_interval)
        self._reach = ik_reach(scenario, q_start)
        for name, lo, hi, step in SLIDERS:
            meshcat.AddSlider(name, lo, hi, step, 0.0)
        for name in self.slots:
            meshcat.AddButton(slot_button(name))
        meshcat.AddButton(SWAP)
        meshcat.AddButton(STOP)
        first = LedGoal(0, first_goal.name, np.asarray(first_goal.keyframes, float), leader=leader)
        self._buttons = [slot_button(n) for n in self.slots] + [SWAP, STOP]
        log = LiveLog(((0.0, first),), (base, 0.0, 0.0, 0.0, 0.0, leader), tuple(0 for _ in self._buttons))
        self._log = self.DeclareAbstractState(AbstractValue.Make(log))
        self._phase = self.DeclareVectorInputPort("phase", 1) if phase_input else None
        self.DeclareAbstractOutputPort("goal", lambda: AbstractValue.Make(first), self._calc,
                                       prerequisites_of_calc={self.abstract_state_ticket(self._log)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / TICK_HZ, 0.0, self._update)

    def log(self, context) -> LiveLog:
        return context.get_abstract_state(self._log).get_value()

    def events(self, context) -> list:
        """``[(clock time, LedGoal), ...]``: the goals the controls passed on, the first at time 0."""
        return list(self.log(context).events)

    def held(self, context) -> list:
        """The spans whose goal was out of reach (as :class:`~drake_lfd.systems.goal_stream.HeldGoals`' report)."""
        return HeldGoals(list(map(dict, self.log(context).held))).report()

    def _calc(self, context, out):
        out.set_value(self.log(context).events[-1][1])

    def goal_for(self, slot: str, dx: float, dy: float, dz: float, yaw: float):
        """``(name, keyframes)`` of a slot with offsets (m, deg)."""
        spec = f"{slot}+dx{dx:.4f}+dy{dy:.4f}+dz{dz:.4f}+yaw{yaw:.2f}"
        return spec, slot_keyframes(self.scenario, spec)

    def _update(self, context, state):
        log = self.log(context)
        t = context.get_time()
        clicks = tuple(self.meshcat.GetButtonClicks(b) for b in self._buttons)
        slot, *_, leader = log.reading
        pressed = [b for b, now, before in zip(self._buttons, clicks, log.clicks) if now > before]
        stopped_at, refused = log.stopped_at, log.refused
        for b in pressed:
            if b == STOP and stopped_at is None:
                stopped_at = t
            elif b == SWAP:
                phase = float(self._phase.Eval(context)[0]) if self._phase is not None else t
                if self.hold[0] < phase < self.hold[1]:
                    leader = "right" if leader == "left" else "left"
                else:
                    refused = refused + ({"time_s": t, "phase_s": phase,
                                          "reason": f"the box is not held (skill time {phase:.2f} s; held from "
                                                    f"{self.hold[0]:.2f} to {self.hold[1]:.2f} s)"},)
            elif b.startswith("slot "):
                slot = b[len("slot "):]
        dx, dy, dz, yaw = (float(self.meshcat.GetSliderValue(name)) for name, *_ in SLIDERS)
        reading = (slot, 0.01 * dx, 0.01 * dy, 0.01 * dz, yaw, leader)
        events, held = log.events, log.held
        if reading != log.reading:
            name, keys = self.goal_for(*reading[:5])
            last = events[-1][1]
            ok, reason = self._reach(keys)
            spans = HeldGoals(list(map(dict, held)))
            if ok:
                spans.close(t)
                events = events + ((float(t), LedGoal(len(events), name, keys, leader=leader)),)
            else:
                # Held: the goal stays the last reachable one (a swap asked with it waits for a reachable goal).
                spans.add(t, last.name, float(np.linalg.norm(keys[-1, :3] - last.goal_pose[:3])), reason)
            held = tuple(spans.spans)
        elif pressed == [] and stopped_at == log.stopped_at:
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._log).set_value(
            LiveLog(events, reading, clicks, refused, stopped_at, held))
        if stopped_at is not None:
            return EventStatus.ReachedTermination(self, "stop pressed in the browser")
        return EventStatus.Succeeded()
