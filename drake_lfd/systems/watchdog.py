"""A watchdog on the physical run: a departure from the plan ends in a safe stop, never in a thrown box.

Every tick the :class:`Watchdog` checks what the plant measures against what
the plan expects -- the joints within their position limits and, between
ticks, within their velocity limits; each palm near where it was commanded;
the box, while held, where it sat in the leader palm at the grasp, upright,
between the palms; the box's speed; the contact forces on it; every value
finite.  The first check that fails latches a *safe stop*:

* the arms hold where they are (the command becomes the measured joint
  angles of the stop's tick, so nothing pushes further);
* the phase the station reads (the grasp's feed-forward) is frozen, so a
  squeeze that holds the box keeps holding it: the grasp is opened only
  where the plan had already opened it;
* the stop's time, phase and reason stay in the Context
  (:meth:`Watchdog.stop_record`), for the summary.

The state lives in the Context, so a simulator can be reset, a context
cloned, and a test can set or read it directly: the latched stop and the
grasp's reference in an abstract state, written by a periodic unrestricted
update only on the ticks that change them; the last tick's measurements in a
discrete state, written by a periodic discrete update after the tick's checks.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, EventStatus, InputPortIndex, LeafSystem
from pydrake.systems.primitives import PortSwitch

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import ARM_SIDES, arm_joint_indices, control_plant_instance, tcp_frame_name
from drake_lfd.systems.lfd import TICK_HZ
from drake_lfd.systems.settings import load_control_settings

_DID_NOTHING = EventStatus.DidNothing()
#: the input ports of the watchdog's switches (port 0 is the selector)
RUNNING, STOPPED = 1, 2
_SUCCEEDED = EventStatus.Succeeded()


@dataclass(frozen=True)
class WatchdogLimits:
    """What counts as a departure from the plan (each a bound that stops the run when exceeded).

    The run's bounds are ``control.yaml``'s ``watchdog`` block (:meth:`from_settings`);
    the defaults here only give the fields their types.

    Args:
        box_slip: m, the box's centre in the leader palm's frame from where it sat at the grasp, while held.
        box_tilt_deg: the box's vertical axis from the world's, while held.
        box_palm_gap: m, the box's centre from the palms' midpoint while held (it left the palms).
        box_speed: m/s, the box's speed between ticks (thrown or falling).
        palm_tracking: m, a palm's measured position from its commanded one (the arm cannot follow).
        joint_velocity_fraction: of a joint's velocity limit, between ticks.
        joint_position_margin: rad beyond a joint's position limit.
        contact_force: N, the largest contact force on the box (the simulation diverges or crushes it).
    """

    box_slip: float = 0.015
    box_tilt_deg: float = 10.0
    box_palm_gap: float = 0.03
    box_speed: float = 1.5
    palm_tracking: float = 0.04
    joint_velocity_fraction: float = 1.0
    joint_position_margin: float = 0.0
    contact_force: float = 500.0

    @classmethod
    def from_settings(cls, settings=None) -> "WatchdogLimits":
        """The bounds of ``control.yaml``'s ``watchdog`` block (or of a given :class:`ControlSettings`)."""
        w = (settings or load_control_settings()).watchdog
        return cls(**{f.name: getattr(w, f.name) for f in dataclasses.fields(cls)})

    def __post_init__(self):
        for name in ("box_slip", "box_tilt_deg", "box_palm_gap", "box_speed", "palm_tracking",
                     "joint_velocity_fraction", "contact_force"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise DrakeLfdError(f"WatchdogLimits.{name}: expected a finite value > 0, got {v!r}")
        if not (math.isfinite(self.joint_position_margin) and self.joint_position_margin >= 0):
            raise DrakeLfdError(f"WatchdogLimits.joint_position_margin: expected >= 0, got "
                                f"{self.joint_position_margin!r}")


@dataclass(frozen=True)
class WatchState:
    """The watchdog's state (in the Context).

    ``stopped``, ``stop_time``, ``stop_phase``, ``reason``: the latched stop
    (``reason`` empty while running); ``q_hold``: the joints held after it;
    ``phase_hold``: the phase the station is given after it; ``X_1O_ref``:
    the box in the leader palm's frame at the first held tick; ``q_prev``,
    ``box_prev``, ``t_prev``: the last tick's measurements (for speeds; kept in
    the watchdog's discrete state, filled in by :meth:`Watchdog.state`).
    """

    stopped: bool = False
    stop_time: float = float("nan")
    stop_phase: float = float("nan")
    reason: str = ""
    q_hold: np.ndarray | None = None
    phase_hold: float = float("nan")
    X_1O_ref: np.ndarray | None = None
    q_prev: np.ndarray | None = None
    box_prev: np.ndarray | None = None
    t_prev: float = float("nan")

    def __deepcopy__(self, memo):
        # Immutable (frozen, its arrays never written after construction): Drake copies the
        # state value on every tick, and a deep copy of the arrays would be the tick's largest cost.
        return self


class WatchdogChecks(LeafSystem):
    """The :class:`Watchdog`'s checks and state: every tick's checks, the latched stop, the held values.

    Input ports: as :class:`Watchdog`'s.

    Output ports
    ------------
    port_selector : InputPortIndex, which of a ``PortSwitch``'s inputs ("running" = 1, "stopped" = 2) to pass.
    held_command : BasicVector (12), the joints held after a stop (a state output: no Python on its tick).
    held_phase : BasicVector (1), the phase the station reads after a stop.
    stopped : BasicVector (1), 1 after a stop.

    Args:
        position_lower, position_upper, velocity_limits: (12,) joint limits, rad and rad/s (left then right).
        held_interval: (t_a, t_b), the skill times between which the box is held.
        leader_side: the arm whose palm frame the slip is measured in.
        limits: a :class:`WatchdogLimits`.
        period: the tick, s.
        plant: the run's ADAM-only control plant (loaded if omitted), for the palms' forward kinematics.
    """

    def __init__(self, position_lower, position_upper, velocity_limits, held_interval, leader_side: str = "left",
                 limits: WatchdogLimits | None = None, period: float = 1.0 / TICK_HZ, plant=None):
        super().__init__()
        lo, hi, vmax = (np.asarray(a, float) for a in (position_lower, position_upper, velocity_limits))
        if lo.shape != (12,) or hi.shape != (12,) or not np.all(lo < hi):
            raise DrakeLfdError(f"position_lower, position_upper: expected (12,) with lower < upper, got {lo}, {hi}")
        if vmax.shape != (12,) or not np.all(vmax > 0):
            raise DrakeLfdError(f"velocity_limits: expected 12 positive joint-velocity limits, got {vmax}")
        t_a, t_b = (float(x) for x in held_interval)
        if not t_a < t_b:
            raise DrakeLfdError(f"held_interval: expected (t_a, t_b) with t_a < t_b, got {held_interval}")
        if leader_side not in ARM_SIDES:
            raise DrakeLfdError(f"leader_side: expected one of {ARM_SIDES}, got {leader_side!r}")
        if not period > 0:
            raise DrakeLfdError(f"period: expected a tick > 0 s, got {period}")
        self.lo, self.hi, self.vmax = lo, hi, vmax
        self.held_interval, self.leader_side, self.period = (t_a, t_b), leader_side, float(period)
        self.limits = limits or WatchdogLimits.from_settings()
        self.plant, self.adam = control_plant_instance(plant)
        self._ctx = self.plant.CreateDefaultContext()
        self._q_idx = {s: arm_joint_indices(self.plant, self.adam, s) for s in ARM_SIDES}
        self._frames = {s: self.plant.GetFrameByName(tcp_frame_name(s), self.adam) for s in ARM_SIDES}
        self._full = np.zeros(self.plant.num_positions())
        self._phase = self.DeclareVectorInputPort("phase", 1)
        self._cmd = self.DeclareVectorInputPort("adam_position_command", 12)
        self._meas = self.DeclareVectorInputPort("adam_state_estimated", 24)
        self._box = self.DeclareVectorInputPort("box_pose", 7)
        self._force = self.DeclareVectorInputPort("box_max_contact_force", 1)
        self._state = self.DeclareAbstractState(AbstractValue.Make(WatchState()))
        # The last tick's measurements (for the speeds), numeric: [valid, t, q (12), box (7)]. A discrete
        # update stores them after the tick's checks, so the abstract state -- and with it the whole
        # diagram's, which every unrestricted update that changes something copies back -- is written
        # only when the watchdog latches a stop or takes the grasp's reference.
        self._prev = self.DeclareDiscreteState(BasicVector(np.r_[0.0, np.nan, np.zeros(19)]))
        # What the station is given after a stop, written once, when it latches (numeric, so the switches
        # read them from C++ state output ports).
        self._q_hold = self.DeclareDiscreteState(12)
        self._phase_hold = self.DeclareDiscreteState(1)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._store)
        state_ticket = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("port_selector", lambda: AbstractValue.Make(InputPortIndex(RUNNING)),
                                       lambda c, o: o.set_value(InputPortIndex(STOPPED if self._stopped(c) else RUNNING)),
                                       prerequisites_of_calc=state_ticket)
        self.DeclareStateOutputPort("held_command", self._q_hold)
        self.DeclareStateOutputPort("held_phase", self._phase_hold)
        self.DeclareVectorOutputPort("stopped", 1, lambda c, o: o.SetAtIndex(0, float(self._stopped(c))),
                                     prerequisites_of_calc=state_ticket)

    def _stopped(self, context) -> bool:
        return context.get_abstract_state(int(self._state)).get_value().stopped

    # -- reading the state ---------------------------------------------------------------------------------

    def state(self, context) -> WatchState:
        """The watchdog's :class:`WatchState` in ``context`` (its own or the root's)."""
        try:
            context = self.GetMyContextFromRoot(context)
        except RuntimeError:
            pass  # already this system's own context
        return self._with_prev(context, context.get_abstract_state(int(self._state)).get_value())

    def _with_prev(self, context, s: WatchState) -> WatchState:
        """``s`` with the last tick's measurements from the discrete state (None before the first tick)."""
        x = context.get_discrete_state(self._prev).get_value()
        if not x[0]:
            return s
        return replace(s, t_prev=float(x[1]), q_prev=x[2:14].copy(), box_prev=x[14:21].copy())

    def stop_record(self, context) -> dict:
        """``{"stopped", "stop_time_s", "stop_phase_s", "stop_reason"}`` for the summary (times None if running)."""
        s = self.state(context)
        if not s.stopped:
            return {"stopped": False, "stop_time_s": None, "stop_phase_s": None, "stop_reason": ""}
        return {"stopped": True, "stop_time_s": float(s.stop_time), "stop_phase_s": float(s.stop_phase),
                "stop_reason": s.reason}

    def rearm(self, context) -> None:
        """Start watching a new cycle of the task in ``context``: forget the grasp's reference pose and the
        last tick's measurements (the next box was just put in place), keep a latched stop."""
        try:
            context = self.GetMyMutableContextFromRoot(context)
        except RuntimeError:
            pass  # already this system's own context
        s = context.get_abstract_state(int(self._state)).get_value()
        if not s.stopped:
            context.get_mutable_abstract_state(int(self._state)).set_value(
                replace(s, X_1O_ref=None, q_prev=None, box_prev=None, t_prev=float("nan")))
            context.get_mutable_discrete_state(self._prev).SetAtIndex(0, 0.0)

    # -- the checks (pure functions of the measurements; the update only gathers them) -------------------

    def tcp_positions_and_leader(self, q):
        """Both tcps' world positions (2, 3), left then right, and the leader tcp's 4x4 pose, at joints q (12,)."""
        full = self._full
        full[self._q_idx["left"]], full[self._q_idx["right"]] = q[:6], q[6:]
        self.plant.SetPositions(self._ctx, full)
        X = {s: self._frames[s].CalcPoseInWorld(self._ctx) for s in ARM_SIDES}
        return np.array([X[s].translation() for s in ARM_SIDES]), X[self.leader_side].GetAsMatrix4()

    def check(self, t, phase, q_cmd, q, v, box, contact_force, prev: WatchState):
        """``(reason or "", X_1O_ref)`` for one tick's measurements; ``prev`` holds the last tick's."""
        L = self.limits
        if not (np.isfinite(q).all() and np.isfinite(v).all() and np.isfinite(box).all()
                and math.isfinite(contact_force)):
            return "the simulation diverged (a measured joint angle, velocity or the box's pose is not finite)", None
        outside = (q < self.lo - L.joint_position_margin) | (q > self.hi + L.joint_position_margin)
        if outside.any():
            j = int(np.flatnonzero(outside)[0])
            return (f"joint {j} ({'left' if j < 6 else 'right'} arm) at {q[j]:.3f} rad, outside its limits "
                    f"[{self.lo[j]:.3f}, {self.hi[j]:.3f}]"), prev.X_1O_ref
        if prev.q_prev is not None and t > prev.t_prev:
            frac = np.abs(q - prev.q_prev) / (t - prev.t_prev) / self.vmax
            j = int(np.argmax(frac))
            if frac[j] > L.joint_velocity_fraction:
                return (f"joint {j} ({'left' if j < 6 else 'right'} arm) moved at {frac[j]:.2f} of its velocity "
                        f"limit"), prev.X_1O_ref
            box_speed = _distance(box, prev.box_prev) / (t - prev.t_prev)
            if box_speed > L.box_speed:
                return f"the box moved at {box_speed:.2f} m/s (thrown or falling)", prev.X_1O_ref
        if contact_force > L.contact_force:
            return (f"a contact force of {contact_force:.0f} N on the box (the simulation diverges or the box is "
                    "crushed)"), prev.X_1O_ref
        tcp, X_W1 = self.tcp_positions_and_leader(q)
        tcp_cmd, _ = self.tcp_positions_and_leader(q_cmd)
        lag = [_distance(tcp[0], tcp_cmd[0]), _distance(tcp[1], tcp_cmd[1])]
        k = 0 if lag[0] >= lag[1] else 1
        if lag[k] > L.palm_tracking:
            return (f"the {ARM_SIDES[k]} palm is {lag[k] * 1e3:.0f} mm from its command (the arm cannot follow "
                    "the plan: blocked, or out of reach)"), prev.X_1O_ref
        t_a, t_b = self.held_interval
        ref = prev.X_1O_ref
        if t_a <= phase <= t_b - self.period:
            X_1O = _relative_pose(X_W1, box)
            if ref is None:
                ref = X_1O
            slip = _distance(X_1O[:3, 3], ref[:3, 3])
            if slip > L.box_slip:
                return f"the box slipped {slip * 1e3:.1f} mm in the palms (slipping out)", ref
            qx, qy = box[3], box[4]
            tilt = math.degrees(math.acos(min(1.0, max(-1.0, 1.0 - 2.0 * (qx * qx + qy * qy)))))
            if tilt > L.box_tilt_deg:
                return f"the box tilted {tilt:.1f} deg in the palms", ref
            gap = _distance(box, 0.5 * (tcp[0] + tcp[1]))
            if gap > L.box_palm_gap:
                return f"the box is {gap * 1e3:.0f} mm from between the palms (it left them)", ref
        return "", ref

    # -- Drake callbacks ---------------------------------------------------------------------------------

    def _box_measured(self, context) -> np.ndarray:
        box = np.asarray(self._box.Eval(context), float).copy()
        n = np.linalg.norm(box[3:])
        if n > 0:
            box[3:] /= n
        return box

    def _update(self, context, state):
        s = context.get_abstract_state(int(self._state)).get_value()
        if s.stopped:
            return _DID_NOTHING
        t = context.get_time()
        phase = float(self._phase.Eval(context)[0])
        q_cmd = np.asarray(self._cmd.Eval(context), float)
        x = np.asarray(self._meas.Eval(context), float)
        q, v = x[:12], x[12:]
        box = self._box_measured(context)
        # The station's contact force where it is connected (a test may leave it out).
        force = float(self._force.Eval(context)[0]) if self._force.HasValue(context) else 0.0
        prev = self._with_prev(context, s)
        reason, ref = self.check(t, phase, q_cmd, q, v, box, force, prev)
        if reason:
            hold = q if np.all(np.isfinite(q)) else (prev.q_prev if prev.q_prev is not None else q_cmd)
            new = replace(s, stopped=True, stop_time=t, stop_phase=phase, reason=reason, q_hold=hold.copy(),
                          phase_hold=phase, X_1O_ref=ref)
            state.get_mutable_discrete_state(self._q_hold).set_value(hold)
            state.get_mutable_discrete_state(self._phase_hold).set_value([phase])
        elif ref is not s.X_1O_ref:
            new = replace(s, X_1O_ref=ref)  # the grasp's reference, taken at the first held tick
        else:
            # Nothing changed: saying so keeps Drake from copying the state back (which would
            # invalidate every other system's state-dependent outputs too).
            return _DID_NOTHING
        state.get_mutable_abstract_state(int(self._state)).set_value(new)
        return _SUCCEEDED

    def _store(self, context, discrete_state):
        """The tick's measurements, for the next tick's speeds (after this tick's checks)."""
        x = np.asarray(self._meas.Eval(context), float)
        discrete_state.get_mutable_vector(self._prev).SetFromVector(
            np.concatenate([[1.0, context.get_time()], x[:12], self._box_measured(context)]))


class Watchdog(Diagram):
    """Checks the physical run every tick and latches a safe stop at the first departure from the plan.

    A sub-diagram: the checks and the latched state are a :class:`WatchdogChecks`; the command and
    the phase reach the station through two of Drake's ``PortSwitch`` systems that it selects
    ("running": the inputs passed through; "stopped": the values held since the stop), so the
    pass-through runs in C++ on every plant step and Python only at the tick's checks.

    Input ports
    -----------
    phase : BasicVector (1), the skill's time (the governor's phase, or the clock).
    adam_position_command : BasicVector (12), the IK's joint angles (left then right).
    adam_state_estimated : BasicVector (24), the plant's measured joint angles and velocities.
    box_pose : BasicVector (7), the box's pose7 in the world.
    box_max_contact_force : BasicVector (1), N, the largest contact force on the box (the physical station's,
        :class:`~drake_lfd.systems.physical_station.SqueezeMonitor`; may be left unconnected: no force check).

    Output ports
    ------------
    adam_position_command : BasicVector (12), the command passed through, or the held joints after a stop.
    phase : BasicVector (1), the phase passed through, or frozen at the stop.
    stopped : BasicVector (1), 1 after a stop.

    Args:
        As :class:`WatchdogChecks`.
    """

    def __init__(self, position_lower, position_upper, velocity_limits, held_interval, leader_side: str = "left",
                 limits: WatchdogLimits | None = None, period: float = 1.0 / TICK_HZ, plant=None):
        super().__init__()
        builder = DiagramBuilder()
        checks = builder.AddNamedSystem("checks", WatchdogChecks(
            position_lower, position_upper, velocity_limits, held_interval, leader_side, limits, period, plant))
        #: the checks and the state (:class:`WatchdogChecks`); the methods below read it
        self.checks = checks
        for name in ("adam_state_estimated", "box_pose", "box_max_contact_force"):
            builder.ExportInput(checks.GetInputPort(name), name)
        for name, size, held in (("adam_position_command", 12, "held_command"), ("phase", 1, "held_phase")):
            switch = builder.AddNamedSystem(f"{name}_switch", PortSwitch(size))
            running, stopped = switch.DeclareInputPort("running"), switch.DeclareInputPort("stopped")
            if (running.get_index(), stopped.get_index()) != (RUNNING, STOPPED):
                raise DrakeLfdError("PortSwitch: its input ports are not numbered as the watchdog's selector assumes")
            builder.ExportInput(checks.GetInputPort(name), name)
            builder.ConnectInput(name, running)
            builder.Connect(checks.GetOutputPort(held), stopped)
            builder.Connect(checks.GetOutputPort("port_selector"), switch.get_input_port(0))
            builder.ExportOutput(switch.get_output_port(), name)
        builder.ExportOutput(checks.GetOutputPort("stopped"), "stopped")
        builder.BuildInto(self)

    def __getattr__(self, name):
        # The checks' settings and pure functions (limits, lo, hi, vmax, held_interval, check,
        # tcp_positions_and_leader, ...) are the watchdog's.
        if name.startswith("_") or name == "checks":
            raise AttributeError(name)
        return getattr(self.checks, name)

    def _checks_context(self, context, mutable: bool = False):
        """The checks' context from the root's, this diagram's own, or the checks' own."""
        for get in ((self.checks.GetMyMutableContextFromRoot if mutable else self.checks.GetMyContextFromRoot),
                    lambda c: (self.GetMutableSubsystemContext if mutable else self.GetSubsystemContext)(
                        self.checks, c)):
            try:
                return get(context)
            except RuntimeError:
                pass
        return context

    def state(self, context) -> WatchState:
        """The watchdog's :class:`WatchState` in ``context`` (the root's, this system's or the checks')."""
        return self.checks.state(self._checks_context(context))

    def stop_record(self, context) -> dict:
        """``{"stopped", "stop_time_s", "stop_phase_s", "stop_reason"}`` for the summary (times None if running)."""
        return self.checks.stop_record(self._checks_context(context))

    def rearm(self, context) -> None:
        """:meth:`WatchdogChecks.rearm` in ``context`` (the root's, this system's or the checks')."""
        self.checks.rearm(self._checks_context(context, mutable=True))


def _distance(a, b) -> float:
    """|a[:3] - b[:3]| in scalar arithmetic (numpy's per-call overhead on three values is the larger cost)."""
    dx, dy, dz = float(a[0]) - float(b[0]), float(a[1]) - float(b[1]), float(a[2]) - float(b[2])
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def _relative_pose(X_W1: np.ndarray, box) -> np.ndarray:
    """``X_W1^-1 X_WO`` (4x4) for a rigid X_W1 (4x4) and the box's unit-quaternion pose7: R^T, not a solve."""
    x, y, z, w = box[3], box[4], box[5], box[6]
    R_WO = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    R_1W = X_W1[:3, :3].T
    X = np.eye(4)
    X[:3, :3] = R_1W @ R_WO
    X[:3, 3] = R_1W @ (np.asarray(box[:3], float) - X_W1[:3, 3])
    return X


def add_watchdog(builder, station, command_output, phase_output, ik, held_interval, leader_side: str = "left",
                 limits: WatchdogLimits | None = None, plant=None) -> Watchdog:
    """A :class:`Watchdog` between the IK and a physical station, and between the phase and the station.

    ``command_output``: the IK's ``arm_positions``; ``phase_output``: the
    governor's ``phase`` (or a clock's).  Both reach the station only through
    the watchdog, which reads the station's measured state, box pose and
    largest contact force on the box.  ``ik``: the run's IK (its ``limits`` and
    ``joint_velocity_limits``, the same the summary counts violations
    against).  The station must have been added with ``phase_input=True``.
    """
    lo = np.concatenate([ik.limits["left"][0], ik.limits["right"][0]])
    hi = np.concatenate([ik.limits["left"][1], ik.limits["right"][1]])
    dog = builder.AddNamedSystem("watchdog", Watchdog(
        lo, hi, ik.joint_velocity_limits, held_interval, leader_side, limits, plant=plant))
    builder.Connect(command_output, dog.GetInputPort("adam_position_command"))
    builder.Connect(phase_output, dog.GetInputPort("phase"))
    for name in ("adam_state_estimated", "box_pose", "box_max_contact_force"):
        builder.Connect(station.GetOutputPort(name), dog.GetInputPort(name))
    builder.Connect(dog.GetOutputPort("adam_position_command"), station.arm_positions_input)
    builder.Connect(dog.GetOutputPort("phase"), station.GetInputPort("phase"))
    return dog
