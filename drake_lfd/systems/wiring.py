"""Functions that add groups of systems to a DiagramBuilder and wire them by port name."""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.primitives import LogVectorOutput

from drake_lfd.errors import DrakeLfdError
from drake_lfd.skill import DualArmSkill
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators
from drake_lfd.systems.governor import SpeedGovernor
from drake_lfd.systems.late_change import LateChangeBlend
from drake_lfd.systems.lfd import (
    TICK_HZ,
    GoalSchedule,
    GpPrimitive,
    LatencyLog,
    PathwiseAdapter,
    PoseSampler,
    Se3Coupling,
    TaskViaPoints,
    rigid_transform_to_pose7,
)
from drake_lfd.systems.physical_station import add_physical_station
from drake_lfd.systems.scenario import carry_waypoints
from drake_lfd.systems.station import STATION_MODES, Station, add_kinematic_station


def goal_keyframes(scenario, X_WO_slot: RigidTransform, X_WO_in_front: RigidTransform | None = None) -> np.ndarray:
    """Box keyframes (5, 7) from the pick pose to a slot pose: :func:`~drake_lfd.systems.scenario.carry_waypoints`.

    ``X_WO_in_front`` (default: the slot pose itself) gives the box's
    orientation and sideways position where it is carried in front of the
    rack (:func:`slot_keyframes`: in front of the named slot, as demonstrated).
    """
    return np.array([rigid_transform_to_pose7(X) for X in carry_waypoints(scenario, X_WO_slot, X_WO_in_front)])


def slot_keyframes(scenario, spec: str) -> np.ndarray:
    """:func:`goal_keyframes` for a goal ``NAME[+yawDEG][+dxM][+dyM][+dzM]`` (:func:`slot_pose`).

    Carried in front of the named slot, turned and shifted while sliding in.
    """
    return goal_keyframes(scenario, slot_pose(scenario, spec), slot_pose(scenario, spec.split("+")[0]))


def slot_pose(scenario, spec: str) -> RigidTransform:
    """A slot pose from ``NAME`` with optional modifiers ``+yawDEG``, ``+dxM``, ``+dyM``, ``+dzM``.

    ``low_back+yaw12`` is the slot turned 12 degrees about the vertical;
    ``high_back+dx0.05`` the slot moved 5 cm deeper.
    """
    name, *mods = spec.split("+")
    X = scenario.slot(name).X_WO.to_rigid_transform()
    R, p = X.rotation(), X.translation().copy()
    for mod in mods:
        m = re.fullmatch(r"(yaw|dx|dy|dz)(-?[0-9]*\.?[0-9]+)", mod)
        if m is None:
            raise DrakeLfdError(f"goal: modifier {mod!r} of {spec!r} is not one of +yawDEG, +dxM, +dyM, +dzM")
        key, val = m.group(1), float(m.group(2))
        if key == "yaw":
            R = RollPitchYaw(0.0, 0.0, np.deg2rad(val)).ToRotationMatrix() @ R
        else:
            p["xyz".index(key[1])] += val
    return RigidTransform(R, p)


def lfd_time_grid(skill: DualArmSkill, duration: float) -> np.ndarray:
    """The tick grid the adapters' trajectories are sampled on: 30 Hz over the skill, plus its via times."""
    t_grid = np.unique(np.r_[np.arange(0.0, max(duration, skill.t_end) + 1e-9, 1.0 / TICK_HZ), skill.via_times])
    return t_grid[t_grid <= skill.t_end + 1e-9]


@dataclass
class LfdStages:
    """The LfD systems added by :func:`add_lfd_stages`."""

    primitive: GpPrimitive
    goals: GoalSchedule
    task: TaskViaPoints
    leader: PathwiseAdapter
    follower: PathwiseAdapter
    coupling: Se3Coupling
    leader_sampler: PoseSampler
    follower_sampler: PoseSampler
    latency: LatencyLog
    t_grid: np.ndarray

    def leader_command_port(self):
        """The output port of what the leading arm executes (its adapted trajectory)."""
        return self.leader.GetOutputPort("trajectory")


def add_lfd_stages(builder, skill: DualArmSkill, goal_events, leader_start, follower_start, duration,
                   T_obj=None, coupling_cls=None, phased: bool = False,
                   leader_prior: str = "frames", leader_repair=None, goal_source=None,
                   late_change: bool = True) -> LfdStages:
    """GP primitive, goal source, task via-points, two pathwise adapters, SE(3) coupling, samplers.

    Outputs to wire onward: ``leader_sampler`` / ``follower_sampler`` port ``pose``.
    ``coupling_cls`` replaces :class:`Se3Coupling` (same constructor and ports),
    e.g. with an uncoupled follower for comparison.  ``phased`` gives the
    adapters and samplers a ``phase`` input, for :func:`add_speed_governor`.
    ``leader_prior``: the leader is adapted with the frame-aware prior (``"frames"``,
    the default: a turned slot turns the final approach and insertion with it) or
    with eq. 7-8 on the unmoved mean (``"additive"``, for comparison); the follower
    is tied to the leader through the object and stays additive.  ``leader_repair`` (a
    :class:`~drake_lfd.systems.clearance.ClearanceRepair`) checks and repairs each of the
    leader's adaptations against the scene; the follower follows through the coupling.
    ``goal_source``: a system with a ``goal`` output in place of a :class:`GoalSchedule`
    of ``goal_events`` (e.g. :class:`~drake_lfd.systems.cycles.CycleGoals`).
    ``late_change``: a late change's plan joins the demonstration's path by the next
    keyframe (:class:`~drake_lfd.systems.late_change.LateChangeBlend`; False, for
    comparison: the anchored adaptation alone).
    """
    t_grid = lfd_time_grid(skill, duration)
    latency = LatencyLog()
    prim = builder.AddNamedSystem("gp_primitive", GpPrimitive(skill, t_grid))
    goals = builder.AddNamedSystem("goal_source", GoalSchedule(goal_events) if goal_source is None else goal_source)
    task = builder.AddNamedSystem("task_via_points", TaskViaPoints(skill, leader_start, follower_start, latency))
    # A schedule's few goals are planned now; a stream's are planned on their tick, as a live one's would be.
    task.prepare([g for _, g in (goal_events[:1] if getattr(goal_source, "plans_on_tick", False) else goal_events)])
    blend = LateChangeBlend(skill.leader, skill.via_times, skill.via_names, t_grid) if late_change else None
    leader = builder.AddNamedSystem("leader_adapter", PathwiseAdapter(skill.leader, skill.via_times, t_grid,
                                                                      "leader", latency, phased, prior=leader_prior,
                                                                      repair=leader_repair,
                                                                      late_change=blend))
    follower = builder.AddNamedSystem("follower_adapter", PathwiseAdapter(skill.follower, skill.via_times, t_grid,
                                                                          "follower", latency, phased))
    coupling = builder.AddNamedSystem("se3_coupling", (coupling_cls or Se3Coupling)(
        skill, leader_start, follower_start, T_obj, latency))
    ls = builder.AddNamedSystem("leader_sampler", PoseSampler(latency=latency, phase_input=phased))
    fs = builder.AddNamedSystem("follower_sampler", PoseSampler(latency=latency, phase_input=phased))
    builder.Connect(goals.GetOutputPort("goal"), task.GetInputPort("goal"))
    builder.Connect(goals.GetOutputPort("goal"), coupling.GetInputPort("goal"))
    builder.Connect(task.GetOutputPort("leader_via_poses"), leader.GetInputPort("via_poses"))
    builder.Connect(leader.GetOutputPort("trajectory"), coupling.GetInputPort("leader_trajectory"))
    builder.Connect(coupling.GetOutputPort("follower_via_poses"), follower.GetInputPort("via_poses"))
    builder.Connect(follower.GetOutputPort("trajectory"), coupling.GetInputPort("follower_trajectory"))
    builder.Connect(leader.GetOutputPort("trajectory"), ls.GetInputPort("trajectory"))
    builder.Connect(coupling.GetOutputPort("follower_command"), fs.GetInputPort("trajectory"))
    return LfdStages(prim, goals, task, leader, follower, coupling, ls, fs, latency, t_grid)


def add_dual_arm_diff_ik(builder, stages: LfdStages, q0, leader_side="left", cpp: bool = True,
                         velocity_scale: float = 1.0, plant=None):
    """Dual-arm differential IK fed by the samplers (leader/follower mapped to left/right).

    ``cpp`` selects Drake's C++ integrators (:class:`DualArmDiffIKIntegrators`,
    the default) or the Python :class:`DualArmDiffIK` (several passes per tick).
    ``velocity_scale``: the fraction of the joints' velocity limits the IK may command.
    ``plant``: the run's ADAM-only control plant (``ik.plant``; loaded if omitted).
    """
    if cpp:
        ik = builder.AddSystem(DualArmDiffIKIntegrators(q0, velocity_scale=velocity_scale, plant=plant))
    else:
        ik = builder.AddNamedSystem("dual_arm_diff_ik", DualArmDiffIK(q0, velocity_scale=velocity_scale, plant=plant))
    follower_side = "right" if leader_side == "left" else "left"
    builder.Connect(stages.leader_sampler.GetOutputPort("pose"), ik.GetInputPort(f"{leader_side}_pose_desired"))
    builder.Connect(stages.follower_sampler.GetOutputPort("pose"), ik.GetInputPort(f"{follower_side}_pose_desired"))
    return ik


def add_speed_governor(builder, stages: LfdStages, ik, leader_side: str = "left", speed_fraction: float = 0.85,
                       held_speed_limit: float | None = None):
    # speed_fraction is of the joints' own velocity limits (not of the IK's scaled ones)
    """A :class:`~drake_lfd.systems.governor.SpeedGovernor` driving the phase of ``phased`` LfD stages.

    Its ``phase`` goes to both adapters (their anchors), its ``phase_ahead`` to
    both samplers; it reads the leader's trajectory, the follower's command
    and the IK's joint angles.  Returns the governor (connect its ``phase`` to
    anything else that keys on the skill's time, e.g. a kinematic box).
    """
    skill = stages.task.skill
    gov = builder.AddNamedSystem("speed_governor", SpeedGovernor(
        ik.joint_velocity_limits, leader_side, speed_fraction,
        held_interval=skill.hold_interval if held_speed_limit is not None else None,
        held_speed_limit=held_speed_limit, plant=ik.plant))
    builder.Connect(stages.leader_command_port(), gov.GetInputPort("leader_trajectory"))
    builder.Connect(stages.coupling.GetOutputPort("follower_command"), gov.GetInputPort("follower_trajectory"))
    builder.Connect(ik.GetOutputPort("arm_positions"), gov.GetInputPort("arm_positions"))
    for adapter in (stages.leader, stages.follower):
        builder.Connect(gov.GetOutputPort("phase"), adapter.GetInputPort("phase"))
    for sampler in (stages.leader_sampler, stages.follower_sampler):
        builder.Connect(gov.GetOutputPort("phase_ahead"), sampler.GetInputPort("phase"))
    return gov


class Telemetry:
    """What a run's summary is computed from, recorded by Drake's C++ loggers.

    Joint angles and the box pose are logged every tick by ``VectorLogSink``
    systems; the commanded trajectories need no logging at all: the adapters
    keep every trajectory they produced with the instant it took effect
    (:meth:`PathwiseAdapter.get_history`), and the follower's command is rebuilt
    from those with the same coupling the diagram used.
    """

    def __init__(self, builder, arm_positions_port, box_pose_port, stages: "LfdStages", governor=None):
        self._q = LogVectorOutput(arm_positions_port, builder, 1.0 / TICK_HZ)
        self._box = LogVectorOutput(box_pose_port, builder, 1.0 / TICK_HZ)
        self.stages = stages
        self.governor = governor

    def phase_at(self, t):
        """The skill's time (the governor's phase) at clock times ``t``; the clock itself without a governor."""
        t = np.asarray(t, float)
        if self.governor is None or not self.governor.log:
            return t.copy()
        log = np.asarray(self.governor.log, float)
        # Past the last tick the phase goes on at the last scale.
        return np.where(t <= log[-1, 0], np.interp(t, log[:, 0], log[:, 1]),
                        log[-1, 1] + (t - log[-1, 0]) * log[-1, 2])

    def history(self, root_context, role: str = "leader"):
        """(clock time, PoseTrajectory) of every adaptation of the ``role``'s adapter in ``root_context``."""
        adapter = self.stages.leader if role == "leader" else self.stages.follower
        return adapter.get_history(adapter.GetMyContextFromRoot(root_context))

    def arm_positions(self, root_context):
        """``(t (K,), q (K, 12))``: the IK's joint angles at every tick of the run in ``root_context``."""
        log = self._q.FindLog(root_context)
        return log.sample_times().copy(), log.data().T.copy()

    def box_poses(self, root_context):
        """``(t (K,), pose7 (K, 7))``: the box at every tick."""
        log = self._box.FindLog(root_context)
        return log.sample_times().copy(), log.data().T.copy()

    def clear(self, root_context) -> None:
        """Forget the joint angles and box poses logged so far in ``root_context`` (a run of many cycles
        summarizes each cycle, then clears, so its logs hold one cycle however long the run)."""
        for logger in (self._q, self._box):
            logger.FindMutableLog(root_context).Clear()

    def rows(self, root_context):
        """One dict per tick: t, phase, q (12,), box (7,), leader_cmd (7,), follower_cmd (7,) (at the phase)."""
        ql = self._q.FindLog(root_context)
        bl = self._box.FindLog(root_context)
        t = ql.sample_times()
        q = ql.data().T
        box = bl.data().T
        lead_hist, foll_hist = self.history(root_context, "leader"), self.history(root_context, "follower")

        def in_effect(hist, tk):
            cur = hist[0][1]
            for ta, traj in hist:
                if ta <= tk + 1e-9:
                    cur = traj
            return cur

        out = []
        commands = getattr(self.stages.coupling, "commands", None)
        phase = self.phase_at(t)
        for k, tk in enumerate(t):
            lt, ft = in_effect(lead_hist, tk), in_effect(foll_hist, tk)
            # A coupling whose roles swap rebuilds both commands (drake_lfd.systems.roles).
            lc, fc = commands(lt, ft) if commands is not None else (lt, self.stages.coupling.command(lt, ft))
            out.append({"t": float(tk), "phase": float(phase[k]), "q": q[k], "box": box[min(k, len(box) - 1)],
                        "leader_cmd": lc.at(phase[k]), "follower_cmd": fc.at(phase[k])})
        return out


def add_station(builder, scenario, mode: str, grip_times, holder: str = "left", phase_input: bool = False,
                controller_plant=None) -> Station:
    """The kinematic or the physical station (``mode``), behind the same ports.

    Parameters
    ----------
    builder : DiagramBuilder
    scenario : Scenario or str or Path
    mode : {"kinematic", "physical"}
    grip_times : (t_grasp, t_slot, t_release)
        The skill's grasp, on-the-slot and release times (phase): the
        kinematic box rides with the ``holder`` from the grasp to the
        release; the physical grasp's feed-forward ramps on them.
    holder : {"left", "right"}
        Kinematic: the tcp the box rides with.
    phase_input : bool
        The caller connects ``phase`` (a speed governor's); otherwise the clock drives it.
    controller_plant : MultibodyPlant, optional
        Physical: the run's ADAM-only control plant (shared with the IK and the governor).
    """
    if mode not in STATION_MODES:
        raise DrakeLfdError(f"mode: expected one of {STATION_MODES}, got {mode!r}")
    grip_times = tuple(float(t) for t in grip_times)
    if len(grip_times) != 3:
        raise DrakeLfdError(f"grip_times: expected (t_grasp, t_slot, t_release), got {grip_times}")
    if mode == "kinematic":
        return add_kinematic_station(builder, scenario, (grip_times[0], grip_times[2]), holder, phase_input)
    return add_physical_station(builder, scenario, grip_times=grip_times, phase_input=phase_input,
                                controller_plant=controller_plant)
