"""Either arm leads, and the roles swap mid-carry (eq. 9 read both ways).

The LfD stages of :func:`~drake_lfd.systems.wiring.add_lfd_stages` have a
fixed leader: its adapter takes the task's via-points and the other arm's
come from ``X_W2 = X_W1 * T_obj``.  Here the roles follow the goals: a
:class:`LedGoal` names the arm that leads from it on, and a schedule item
``SIDE[+dxM][+dyM][+dzM]@TIME`` (:func:`swap_events`) makes that arm the
leader at ``TIME`` while the box is held -- its palm constrained directly:
the rest of its carry shifted by the offset (a person pushing that side) --
so that its adapter takes the constraint and the other arm's via-points and
command come from ``X_W1 = X_W2 * T_obj^-1``.

The hand-over is exact and smooth: the new leader re-adapts anchored at the
pose and rate of what it was *executing* (its command on the chain, not its
own adapted trajectory: :class:`CommandAnchoredAdapter`), and the other arm's
command is the new leader's composed with ``T_obj^-1``, so both commands
leave the swap tick where they were, at their rates, on the closed chain to
rounding; the speed governor reads both commands and keeps the joints within
their limits.

Two adapters are kept for the whole run, one per arm (``first``: the arm
leading at the start, with the skill's leader primitive; ``second``: the
other), on the same via times: a swap changes which via-points each one is
given, never a factorization.
"""

from __future__ import annotations

import re
import time as _time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from drake_lfd.coupling import RoleChain
from drake_lfd.errors import DrakeLfdError
from drake_lfd.skill import CARRY_KEYS, DualArmSkill
from drake_lfd.systems.late_change import LateChangeBlend
from drake_lfd.systems.lfd import (
    GoalCommand,
    GoalSchedule,
    GpPrimitive,
    LatencyLog,
    PathwiseAdapter,
    PoseSampler,
    Se3Coupling,
    TaskViaPoints,
    ViaPoses,
    validate_goal,
)
from drake_lfd.systems.wiring import LfdStages, lfd_time_grid
from drake_lfd.trajectory import PoseTrajectory

_IDENTITY7 = np.array([0, 0, 0, 0, 0, 0, 1.0])


@dataclass(frozen=True)
class LedGoal(GoalCommand):
    """A :class:`~drake_lfd.systems.lfd.GoalCommand` that also names the arm leading from it on."""

    leader: str = "left"


def parse_swaps(text: str) -> list:
    """``SIDE[+dxM][+dyM][+dzM]@TIME`` items, comma-separated, as ``[(time, side, offset (3,)), ...]``."""
    out = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        spec, at, t = item.partition("@")
        side, *mods = spec.split("+")
        if side not in ("left", "right") or not at:
            raise DrakeLfdError(f"--swap: {item!r}: expected SIDE[+dxM][+dyM][+dzM]@TIME with SIDE left or right")
        try:
            when = float(t)
        except ValueError:
            raise DrakeLfdError(f"--swap: {item!r}: TIME {t!r} is not a number of seconds") from None
        offset = np.zeros(3)
        for mod in mods:
            m = re.fullmatch(r"(dx|dy|dz)(-?[0-9]*\.?[0-9]+)", mod)
            if m is None:
                raise DrakeLfdError(f"--swap: {item!r}: modifier {mod!r} is not one of +dxM, +dyM, +dzM")
            offset["xyz".index(m.group(1)[1])] += float(m.group(2))
        if not np.isfinite(when):
            raise DrakeLfdError(f"--swap: {item!r}: TIME must be finite")
        out.append((when, side, offset))
    if not out:
        raise DrakeLfdError("--swap: give at least one SIDE@TIME")
    return sorted(out, key=lambda s: s[0])


def swap_events(goal_events, swaps, skill: DualArmSkill, first_leader: str) -> list:
    """The goal events with the swaps merged in, every goal a :class:`LedGoal` (revisions renumbered in time order).

    A swap at clock time ``t`` is refused unless the box is held then
    (``skill.hold_interval``, on the skill's clock: the run's phase never
    runs ahead of the clock, so before the grasp it surely is not), and it
    must change the leader.  Its offset shifts the goal's keyframes that lie
    ahead of it (the carry still to come), so the new leader's palm -- and
    the box with it -- pass the constrained via-poses.
    """
    t_a, t_b = skill.hold_interval
    key_times = np.r_[skill.t_grasp, skill.carry_times]  # when each box keyframe is due (pick = the grasp)
    merged = [(float(t), g, None) for t, g in goal_events] + [(float(t), None, (side, off)) for t, side, off in swaps]
    merged.sort(key=lambda e: (e[0], e[1] is None))  # a goal and a swap at the same time: the goal first
    out, leader, keys, name = [], first_leader, None, None
    offset = np.zeros(3)
    for t, goal, swap in merged:
        if goal is not None:
            keys, name = np.array(goal.keyframes, float), goal.name
        else:
            side, off = swap
            if not (t_a + 1e-9 < t < t_b - 1e-9):
                raise DrakeLfdError(f"--swap: {side}@{t:g}: the box is not held then (it is held from {t_a:.2f} to "
                                    f"{t_b:.2f} s of the skill): a swap hands the carried box over from one arm's "
                                    "lead to the other's")
            if side == leader:
                raise DrakeLfdError(f"--swap: {side}@{t:g}: the {side} arm already leads then")
            leader = side
            offset = offset + off
            name = f"{name}, {side} leads" + (f" (+{np.round(off, 3).tolist()} m)" if np.any(off) else "")
        shifted = keys.copy()
        if np.any(offset):
            ahead = key_times > t + 1e-9
            shifted[ahead, :3] += offset
        out.append((t, LedGoal(len(out), name, shifted, leader=leader)))
    return out


class CommandAnchoredAdapter(PathwiseAdapter):
    """A :class:`~drake_lfd.systems.lfd.PathwiseAdapter` anchored on the arm's *command*, not its own trajectory.

    A follower executes the leader's trajectory composed with ``T_obj``
    while the box is held; when it becomes the leader its re-adaptation must
    leave from that.  Port ``command`` (a PoseTrajectory, what this arm
    executes) gives the anchor's pose and rate; everything else is the
    parent's.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        empty = PoseTrajectory(np.array([0.0, 1.0]), np.tile(_IDENTITY7, (2, 1)), -1)
        self._command = self.DeclareAbstractInputPort("command", AbstractValue.Make(empty))

    def anchor_trajectory(self, context, current):
        command = self._command.Eval(context)
        return command if command.revision >= 0 else current


class RoleCoupling(Se3Coupling):
    """The SE(3) coupling with the leading arm chosen by the goal (:class:`LedGoal`), either way round.

    ``leader`` here is the arm that leads at the start (the skill's leader),
    its adapter the skill's leader primitive; ``follower`` the other arm.
    Which of them leads at a tick is the goal's of the newer of the two
    trajectories' revisions.  :meth:`command` and :meth:`chain_command` are
    :class:`~drake_lfd.systems.lfd.Se3Coupling`'s; the ports are its own.

    Input ports
    -----------
    leader_trajectory, follower_trajectory : PoseTrajectory
        The two adapters' trajectories.
    goal : GoalCommand (a LedGoal; a plain goal keeps the first arm leading)
    task_via_poses : ViaPoses
        The first arm's task via-poses (:class:`~drake_lfd.systems.lfd.TaskViaPoints`).

    Output ports
    ------------
    leader_via_poses, follower_via_poses : ViaPoses
        The leading arm's: its task via-points; the other's: the leading
        arm's trajectory through ``T_obj`` (or ``T_obj^-1``) at the held via times.
    leader_command, follower_command : PoseTrajectory
        What each arm executes: the leading arm its trajectory, the other the
        chain while held.

    Args:
        As :class:`~drake_lfd.systems.lfd.Se3Coupling`, and ``events``: the
        run's ``[(time, LedGoal), ...]`` (the leader of each revision, for the
        commands rebuilt after the run).
    """

    def __init__(self, skill: DualArmSkill, leader_start, follower_start, T_obj=None,
                 latency: LatencyLog | None = None, events=()):
        LeafSystem.__init__(self)  # the parent's ports are not these: only its state is set up here
        self.skill = skill
        self.first_side = skill.leader_side
        #: the chain read from either end (shared with the human-led transport)
        self.chain = RoleChain(skill.T_obj if T_obj is None else T_obj, self.first_side)
        self.T_obj, self.T_inv = self.chain.T_obj, self.chain.T_inv
        self._starts = (np.asarray(leader_start, float), np.asarray(follower_start, float))
        self._latency = latency
        self._held = np.array([n in ("grasp",) + CARRY_KEYS for n in skill.via_names])
        self._leader_of = {g.revision: getattr(g, "leader", self.first_side) for _, g in events}
        self._caches = {}
        self._now = 0.0
        empty = PoseTrajectory(np.array([0.0, 1.0]), np.tile(_IDENTITY7, (2, 1)), -1)
        empty_via = ViaPoses(-1, skill.via_times, np.zeros((skill.via_times.size, 7)))
        self._first = self.DeclareAbstractInputPort("leader_trajectory", AbstractValue.Make(empty))
        self._second = self.DeclareAbstractInputPort("follower_trajectory", AbstractValue.Make(empty))
        self._goal = self.DeclareAbstractInputPort("goal", AbstractValue.Make(
            GoalCommand(0, "none", np.tile(_IDENTITY7, (1 + len(CARRY_KEYS), 1)))))
        self._task = self.DeclareAbstractInputPort("task_via_poses", AbstractValue.Make(empty_via))
        trajs = {self.input_port_ticket(p.get_index()) for p in (self._first, self._second)}
        vias = trajs | {self.input_port_ticket(self._goal.get_index()), self.input_port_ticket(self._task.get_index())}
        for k, arm in enumerate(("leader", "follower")):
            self.DeclareAbstractOutputPort(f"{arm}_via_poses", lambda: AbstractValue.Make(empty_via),
                                           lambda c, o, k=k: o.set_value(self._via_out(c)[k]),
                                           prerequisites_of_calc=vias)
            self.DeclareAbstractOutputPort(f"{arm}_command", lambda: AbstractValue.Make(empty),
                                           lambda c, o, k=k: o.set_value(self._commands_out(c)[k]),
                                           prerequisites_of_calc=trajs)

    def leader_of(self, revision: int) -> str:
        """The arm leading for goal ``revision`` (the first arm for one not in the run's events)."""
        return self._leader_of.get(int(revision), self.first_side)

    def commands(self, first: PoseTrajectory, second: PoseTrajectory) -> tuple:
        """``(first_command, second_command)``: the leader's trajectory and the follower's chain."""
        leader = self.leader_of(max(first.revision, second.revision))
        if leader == self.first_side:
            return first, self.chain_command(first, second, self.chain.transform(leader))
        return self.chain_command(second, first, self.chain.transform(leader)), second

    def vias(self, first: PoseTrajectory, second: PoseTrajectory, goal: GoalCommand, task: ViaPoses) -> tuple:
        """``(first_via_poses, second_via_poses)`` for ``goal``."""
        plan = self.skill.plan(goal.keyframes, *self._starts, release_opening=goal.release_opening)
        held_times = plan.times[self._held]
        leader = getattr(goal, "leader", self.first_side)
        if leader == self.first_side:
            poses = plan.follower.copy()
            poses[self._held] = self.chain.follower_poses(np.array([first.at(t) for t in held_times]), leader)
            return task, ViaPoses(first.revision, plan.times, poses)
        # The second arm leads: its own task via-points (the plan's follower rows are its palm on the
        # box), and the first arm's held via-points from it through T_obj^-1.
        poses = plan.leader.copy()
        poses[self._held] = self.chain.follower_poses(np.array([second.at(t) for t in held_times]), leader)
        return ViaPoses(second.revision, plan.times, poses), ViaPoses(goal.revision, plan.times, plan.follower)

    def _cached(self, name, key, make, stage):
        hit = self._caches.get(name)
        if hit is None or hit[0] != key:
            t0 = _time.perf_counter()
            hit = (key, make())
            self._caches[name] = hit
            if self._latency is not None:
                self._latency.add(self._now, _time.perf_counter() - t0, stage)
        return hit[1]

    def _via_out(self, context):
        first, second = self._first.Eval(context), self._second.Eval(context)
        goal, task = self._goal.Eval(context), self._task.Eval(context)
        self._now = context.get_time()
        key = (first.revision, second.revision, goal.revision, task.revision)
        # A live goal source's goals are known only as they come: remember who leads for each.
        self._leader_of.setdefault(int(goal.revision), getattr(goal, "leader", self.first_side))
        return self._cached("via", key, lambda: self.vias(first, second, validate_goal(goal), task), "coupling_via")

    def _commands_out(self, context):
        first, second = self._first.Eval(context), self._second.Eval(context)
        self._now = context.get_time()
        return self._cached("command", (first.revision, second.revision), lambda: self.commands(first, second),
                            "coupling_command")


@dataclass
class RoleStages(LfdStages):
    """:class:`~drake_lfd.systems.wiring.LfdStages` whose arms' commands come from the :class:`RoleCoupling`."""

    def leader_command_port(self):
        return self.coupling.GetOutputPort("leader_command")


def add_role_lfd_stages(builder, skill: DualArmSkill, goal_events, leader_start, follower_start, duration,
                        T_obj=None, phased: bool = False, goal_source=None, late_change: bool = True,
                        prior: str = "frames") -> RoleStages:
    """:func:`~drake_lfd.systems.wiring.add_lfd_stages` with the roles following the goals (:class:`LedGoal`).

    ``leader`` / ``follower`` of the result are the adapters of the arm that
    leads at the start and of the other (``skill.leader_side`` first); their
    samplers (and the speed governor, :meth:`RoleStages.leader_command_port`) read the two arms' commands from
    the :class:`RoleCoupling`.  Either arm may lead a late change, so each adapter joins a late
    change's plan to its own arm's demonstration (``late_change``,
    :class:`~drake_lfd.systems.late_change.LateChangeBlend`; False: the anchored adaptation alone).
    While an arm follows, what it executes is the chain through the box, not its own plan.
    ``prior``: both adapters' (``"frames"``, the frame-aware prior the leader has without
    roles, since either arm may take the task's via-points; ``"additive"``: eq. 7-8).
    """
    t_grid = lfd_time_grid(skill, duration)
    latency = LatencyLog()
    prim = builder.AddNamedSystem("gp_primitive", GpPrimitive(skill, t_grid))
    goals = builder.AddNamedSystem("goal_source", GoalSchedule(goal_events) if goal_source is None else goal_source)
    task = builder.AddNamedSystem("task_via_points", TaskViaPoints(skill, leader_start, follower_start, latency))
    task.prepare([g for _, g in (goal_events[:1] if getattr(goal_source, "plans_on_tick", False) else goal_events)])

    def blend(pp):
        return LateChangeBlend(pp, skill.via_times, skill.via_names, t_grid) if late_change else None

    adapters = [builder.AddNamedSystem(f"{role}_adapter", CommandAnchoredAdapter(
        pp, skill.via_times, t_grid, role, latency, phased, prior=prior, late_change=blend(pp)))
        for role, pp in (("leader", skill.leader), ("follower", skill.follower))]
    coupling = builder.AddNamedSystem("se3_coupling", RoleCoupling(skill, leader_start, follower_start, T_obj,
                                                                   latency, goal_events))
    samplers = [builder.AddNamedSystem(f"{role}_sampler", PoseSampler(latency=latency, phase_input=phased))
                for role in ("leader", "follower")]
    builder.Connect(goals.GetOutputPort("goal"), task.GetInputPort("goal"))
    builder.Connect(goals.GetOutputPort("goal"), coupling.GetInputPort("goal"))
    builder.Connect(task.GetOutputPort("leader_via_poses"), coupling.GetInputPort("task_via_poses"))
    for arm, adapter, sampler in zip(("leader", "follower"), adapters, samplers):
        builder.Connect(adapter.GetOutputPort("trajectory"), coupling.GetInputPort(f"{arm}_trajectory"))
        builder.Connect(coupling.GetOutputPort(f"{arm}_via_poses"), adapter.GetInputPort("via_poses"))
        builder.Connect(coupling.GetOutputPort(f"{arm}_command"), adapter.GetInputPort("command"))
        builder.Connect(coupling.GetOutputPort(f"{arm}_command"), sampler.GetInputPort("trajectory"))
    return RoleStages(prim, goals, task, adapters[0], adapters[1], coupling, samplers[0], samplers[1], latency, t_grid)


def check_held_keys(skill: DualArmSkill) -> None:
    """The skill's carry keyframes are the ones :func:`swap_events` shifts (a guard for other skills)."""
    if len(skill.carry_times) != len(CARRY_KEYS):
        raise DrakeLfdError(f"skill: expected {len(CARRY_KEYS)} carry times, got {len(skill.carry_times)}")
