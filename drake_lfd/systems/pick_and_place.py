"""The dual-arm pick-and-place run: its settings, the task it is given, and the diagram's parts in one call.

:func:`prepare_task` turns :class:`PickAndPlaceOptions` into a
:class:`PickAndPlaceTask` (scenario, the learned skill, the goal schedule,
the start posture), refusing bad settings before the (slow) fit;
:func:`add_pick_and_place` adds the LfD stages, the dual-arm IK, the speed
governor and the station (kinematic or physical) to a builder, wired by port
name; :func:`add_trajectory_drawer` draws the adapted paths into a replay.
``diagrams/pick_and_place.py`` is these calls in a row.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from drake_lfd.checks import goal_schedule_times
from drake_lfd.demos import load_demo
from drake_lfd.errors import DrakeLfdError
from drake_lfd.pathwise import PRIOR_MODES
from drake_lfd.skill import DualArmSkill
from drake_lfd.skill_cache import fit_or_load
from drake_lfd.systems.adam import load_adam_plant, models_dir
from drake_lfd.systems.clearance import prepare_clearance
from drake_lfd.systems.cycles import (
    CYCLE_OVERRUN,
    SOAK_CHANGE_LEAD,
    CycleGoals,
    CycleRunner,
    repeat_cycles,
    soak_cycles,
    soak_goal_specs,
    split_cycles,
)
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK
from drake_lfd.systems.dual_arm_ik import DualArmIK
from drake_lfd.systems.goal_check import carry_clearance, shortfall
from drake_lfd.systems.goal_stream import GoalStreamSource, StreamGoals, prepare_stream_goals
from drake_lfd.systems.interactive import MeshcatGoalControls
from drake_lfd.systems.lfd import (
    TICK_HZ,
    GoalCommand,
    make_uncoupled_follower,
    pose7_to_rigid_transform,
    rigid_transform_to_pose7,
)
from drake_lfd.systems.meshcat_replay import add_meshcat_replay
from drake_lfd.systems.physical_station import (
    PhysicalSetupError,
    check_physical_scenario,
    initialize_physical_station,
    load_simulation_spec,
)
from drake_lfd.systems.pick_and_place_summary import summarize
from drake_lfd.systems.release_reach import release_openings, slot_key
from drake_lfd.systems.replay import TrajectoryDrawer
from drake_lfd.systems.roles import add_role_lfd_stages, parse_swaps, swap_events
from drake_lfd.systems.scenario import load_scenario, validate_scenario
from drake_lfd.systems.settings import load_control_settings
from drake_lfd.systems.simulation import make_simulator, simulate
from drake_lfd.systems.station import Clock
from drake_lfd.systems.watchdog import add_watchdog
from drake_lfd.systems.wiring import (
    LfdStages,
    Telemetry,
    add_dual_arm_diff_ik,
    add_lfd_stages,
    add_speed_governor,
    add_station,
    goal_keyframes,
    lfd_time_grid,
    slot_keyframes,
    slot_pose,
)

DEFAULT_GOALS = "high_front@0,low_back@4.5,low_back+yaw12@6.0"
#: The physical default: the rotated slot turned the other way (+12 deg brings the box into the left upper arm).
PHYSICAL_DEFAULT_GOALS = "high_front@0,low_back@4.5,low_back+yaw-10@6.0"
#: where the replay opens: the robot, the table and the shelf from the front right (camera, target), m
CAMERA = ((1.35, -0.95, 1.55), (0.38, -0.02, 1.0))


@dataclass
class PickAndPlaceOptions:
    """The run's settings; each field is the command-line flag of the same name (``diagrams/pick_and_place.py``)."""

    goal: str | None = None
    kinematic: bool = False
    scenario: str | None = None
    sim: str | None = None
    box_width: float | None = None
    press_depth: float | None = None
    uncoupled: bool = False
    #: kinematic only: run a schedule the pre-run check finds out of reach (the IK saturates; to study that)
    allow_unreachable: bool = False
    follower_goal_yaw: float = 0.0
    demo: str = "box_demo"
    duration: float | None = None
    seed: int = 0
    governor: bool = False
    no_governor: bool = False
    carry_speed_limit: float | None = None
    python_ik: bool = False
    no_watchdog: bool = False
    #: the leader adapter's prior: "frames" (the frame-aware prior) or "additive" (eq. 7-8 on the unmoved mean)
    leader_prior: str = "frames"
    #: check each adaptation's clearance but do not repair it (for comparison)
    no_repair: bool = False
    #: directory of fitted skills keyed by the demonstration files and fit settings (None: always fit)
    cache_dir: str | Path | None = None
    refit: bool = False
    #: a goal stream CSV (drake_lfd.goal_stream), instead of ``goal``
    goal_stream: str | Path | None = None
    #: the arm whose adapter takes the task's via-points; the other follows through T_obj
    leader: str = "left"
    #: role swaps while the box is held, ``SIDE[+dxM][+dyM][+dzM]@TIME`` items (drake_lfd.systems.roles)
    swap: str | None = None
    #: the goal from the live Meshcat page's controls (drake_lfd.systems.interactive), from the first goal on
    interactive: bool = False
    #: run the goal schedule this many times over, a new box each cycle (None: the schedule as given)
    cycles: int | None = None
    #: simulated minutes of random cycles (:func:`~drake_lfd.systems.cycles.soak_cycles`), goals drawn with soak_seed
    soak: float | None = None
    soak_seed: int = 0

    @classmethod
    def from_namespace(cls, ns) -> "PickAndPlaceOptions":
        """The fields of an argparse namespace that are settings of the run (outputs and viewing are not)."""
        return cls(**{f.name: getattr(ns, f.name) for f in dataclasses.fields(cls) if hasattr(ns, f.name)})


@dataclass
class PickAndPlaceTask:
    """Everything the diagram is built from."""

    options: PickAndPlaceOptions
    scenario: object
    skill: DualArmSkill
    T_obj: np.ndarray | None
    goal_events: list
    duration: float
    q0: np.ndarray
    physical: bool
    governed: bool
    carry_speed_limit: float | None
    coupling_cls: type | None
    messages: list = field(default_factory=list)
    #: one line for the user: the skill was fitted (in how long, cached where) or loaded from the cache
    fit_report: str = ""
    #: a run of many cycles: the :class:`~drake_lfd.systems.cycles.Cycle` list (or a soak's endless supply);
    #: None: one cycle, the goal schedule as given
    cycles: object = None
    #: the goal stream the goals came from (None: the ``--goal`` schedule)
    goal_stream: StreamGoals | None = None


def parse_goals(text: str) -> list:
    """``SLOT[+mods]@TIME`` items, comma-separated, as ``[(spec, time), ...]`` (a missing time is 0).

    Times must be finite, >= 0 and in order (not decreasing): the schedule is
    run, and scored, as written (:func:`drake_lfd.checks.goal_schedule_times`).
    """
    events = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        spec, _, t = item.partition("@")
        if not spec.strip():
            raise DrakeLfdError(f"--goal: got {item!r}, expected SLOT[+yawDEG]@TIME (the slot is missing)")
        events.append((spec.strip(), t))
    if not events:
        raise DrakeLfdError(f"--goal: got {text!r}, expected at least one SLOT[@TIME]")
    times = goal_schedule_times("--goal", [f"{spec}@{t}" for spec, t in events], [t for _, t in events])
    return [(spec, t) for (spec, _), t in zip(events, times)]


def goal_events_from_text(scenario, text: str) -> list:
    """``[(time, GoalCommand), ...]`` of a ``--goal`` schedule: each slot's box keyframes along the carry path."""
    out = []
    for i, (spec, t) in enumerate(parse_goals(text)):
        try:
            keys = slot_keyframes(scenario, spec)
        except DrakeLfdError as e:
            raise DrakeLfdError(f"--goal: {spec!r}: {e}") from e
        out.append((t, GoalCommand(i, spec, keys)))
    return out


def reachability_report(scenario, goals, check_pick: bool = False, q_start=None, defer=(), solutions=None) -> list:
    """Check before the run that both arms can hold the box at every goal's slot (and at the pick pose).

    With ``q_start`` (the joints the run starts from), each goal's carry is
    also followed along its keyframes from there
    (:func:`~drake_lfd.systems.goal_check.carry_clearance`): a goal whose
    carry would bring the box into an arm, or an arm into the robot, is
    reported too; ``defer``: fixed models whose collisions between keyframes are
    the clearance repair's to remove (:func:`~drake_lfd.systems.goal_check.carry_clearance`).
    ``solutions``: a dict that gets both arms' joints holding the box at each reached slot
    (``{release_reach.slot_key(goal): q (12,)}``), for :func:`~drake_lfd.systems.release_reach.release_openings`.
    """
    msgs = []
    ik = DualArmIK(scenario)
    if check_pick:
        res = ik.solve_box(scenario.pick.X_WO.to_rigid_transform())
        if not res.success:
            msgs.append(f"the box ({scenario.box.width:.3f} m wide) cannot be held at the pick pose by both arms "
                        f"at once (IK: {getattr(res, 'message', 'no solution')}): too wide or too narrow for the palms")
    for g in goals:
        # The carry first (from the run's start posture): where it reaches the slot, its joints seed the
        # slot's own check, so that is made in the elbow family the run's IK will be in.
        clear = (carry_clearance(ik, g.keyframes, q_start, margin=load_control_settings().pre_run.carry_clearance,
                                 defer=defer)
                 if q_start is not None else None)
        res = ik.solve_box(pose7_to_rigid_transform(g.goal_pose),
                           q_seed=clear.q if clear is not None and clear.ok else None)
        if res.success and solutions is not None:
            solutions[slot_key(g)] = np.asarray(res.q, float)
        if not res.success:
            why = res.collisions and "a collision: " + ", ".join(
                f"{a.split('::')[-1]} / {b.split('::')[-1]} at {d * 1e3:.1f} mm" for a, b, d in res.collisions[:3])
            msgs.append(f"goal {g.name!r} looks unreachable for both arms at once "
                        f"(IK: {why or shortfall(res)}); the IK would saturate and the closed chain open")
        elif clear is not None and not clear.ok:
            msgs.append(f"the carry to goal {g.name!r} would not be clear: {clear.describe()}")
    return msgs


def _opened_releases(scenario, skill, goal_events, slot_solutions: dict, messages: list) -> list:
    """The goal events with each goal's release opened only as far as both arms reach
    (:mod:`~drake_lfd.systems.release_reach`); a message names each goal that opens less."""
    openings = release_openings(DualArmIK(scenario), skill, [g for _, g in goal_events], slot_solutions)
    out, told = [], set()
    for t, g in goal_events:
        f = openings.get(slot_key(g), 1.0)
        if f < 1.0:
            g = dataclasses.replace(g, release_opening=f)
            if g.name not in told:
                told.add(g.name)
                messages.append(f"goal {g.name!r}: the palms let go opening {f:.2f} of the demonstrated release "
                                "(the whole opening would stretch an arm's elbow straight, out of the IK's reach)")
        out.append((t, g))
    return out


def _refuse_unreachable(reach: list, physical: bool, allowed: bool) -> None:
    """Refuse, before the run, a schedule whose goal or carry :func:`reachability_report` found out of reach.

    A physical run would drop or crush the box; a kinematic one would saturate its IK and open the closed
    chain through the box by centimetres. ``allowed`` (``--allow-unreachable``, kinematic only) runs it anyway.
    """
    if not reach:
        return
    if physical:
        raise PhysicalSetupError("physical run refused: " + "; ".join(reach))
    if not allowed:
        raise DrakeLfdError("--goal: refused before the run: " + "; ".join(reach)
                            + " (--allow-unreachable runs it anyway, to study the IK's saturation)")


def late_change_report(goal_events, via_names, via_times) -> list:
    """Goal changes too late to make: to another board less than ``pre_run.level_change_lead`` (control.yaml)
    before the box is in front -- or, down from a board that has been the goal for at least
    ``pre_run.down_board_carry``, after the box is due in front.

    ``goal_events``: ``[(time, GoalCommand), ...]``; ``via_names``, ``via_times``:
    the skill's (``in_front`` is when the box is due in front of the rack, on
    its way in).  A change of slot on the same board, or a turn or shift of the
    slot, can come at any time: the box slides to it.  The times are the
    schedule's (the clock); what the change needs is phase, which is never ahead
    of the clock, and a carry to the upper board is slowed by the speed governor
    (the phase 0.36-0.74 s behind the clock by the time the box is due in front,
    measured), so a change down from it has that much more of the phase.
    """
    names = list(via_names)
    if "in_front" not in names:
        return []
    t_front = float(via_times[names.index("in_front")])
    pre = load_control_settings().pre_run
    msgs = []
    for (t_before, before), (t, goal) in zip(goal_events[:-1], goal_events[1:]):
        rise = float(goal.goal_pose[2] - before.goal_pose[2])
        carried_down = rise < 0.0 and t - t_before >= pre.down_board_carry and t <= t_front
        if abs(rise) > pre.level_change_height and t > t_front - pre.level_change_lead and not carried_down:
            msgs.append(f"the change at {t:g} s from {before.name!r} to {goal.name!r} ({rise * 100:+.0f} cm, another "
                        f"board) is too late: the box is due in front of the rack at {t_front:.2f} s, at the old "
                        f"board's height, and a change of board needs at least {pre.level_change_lead:g} s before that")
    return msgs


def _scenarios(o: PickAndPlaceOptions, meta: dict):
    """The run's scenario (with the options' overrides and plant settings) and the demonstration's own."""
    scenario = load_scenario(o.scenario)
    # The demonstration's keyframes are where *its* box went, in *its* scene.
    demo_scenario = load_scenario(models_dir() / meta["scenario"]) if meta.get("scenario") else scenario
    if o.box_width is not None or o.press_depth is not None:
        if o.box_width is not None:
            scenario.box.size[1] = float(o.box_width)
        if o.press_depth is not None:
            scenario.grasp.press_depth = float(o.press_depth)
        validate_scenario(scenario)
    if not o.kinematic:
        if o.sim != "scenario":
            scenario.simulation = load_simulation_spec(o.sim)
        check_physical_scenario(scenario)
    return scenario, demo_scenario


def _resized(skill, scenario, demo_scenario, meta, messages):
    """The skill for the run's box and grasp, and its T_obj (None: the demonstration's)."""
    demo_width = float(meta.get("box_size", demo_scenario.box.size)[1])
    demo_press = float(meta.get("press_depth", demo_scenario.grasp.press_depth))
    demo_clearance = float(meta.get("approach_clearance", demo_scenario.grasp.approach_clearance))
    g = scenario.grasp
    if (abs(scenario.box.width - demo_width) <= 1e-9 and abs(g.press_depth - demo_press) <= 1e-9
            and abs(g.approach_clearance - demo_clearance) <= 1e-9):
        return skill, None
    # A box of another size: T_obj and the grasp offsets from its width, the GPs unchanged (no retraining).
    skill = skill.for_box_width(demo_width, scenario.box.width, g.press_depth, demo_press,
                                g.approach_clearance, demo_clearance)
    T_obj = skill.T_obj
    messages.append(f"box width {scenario.box.width:.3f} m, press {g.press_depth * 1e3:.1f} mm "
                    f"(demo {demo_width:.3f} m, {demo_press * 1e3:.1f} mm): T_obj from the size")
    return skill, T_obj


def default_cache_dir() -> Path:
    """Where the main job caches fitted skills: ``$XDG_CACHE_HOME/drake-lfd`` (``~/.cache/drake-lfd``)."""
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "drake-lfd"


def fit_skill(left, right, keyframes, seed: int = 0):
    """The dual-arm skill fitted on the demonstration; returns ``(skill, message)``."""
    t0 = time.perf_counter()
    skill = DualArmSkill.fit(left, right, keyframes, seed=seed)
    return skill, f"fit {time.perf_counter() - t0:.1f} s"


def _cached_fit(o: PickAndPlaceOptions, fit, demo_files, left, right, keyframes):
    """``fit`` through the skill cache of ``o.cache_dir``: ``(skill, summary note, report line)``."""
    if o.cache_dir is None:
        skill, note = fit(left, right, keyframes, o.seed)
        return skill, note, f"fitted skill ({note}), not cached"
    fitted = {}

    def fit_now():
        t0 = time.perf_counter()
        fitted["skill"], fitted["note"] = fit(left, right, keyframes, o.seed)
        fitted["seconds"] = time.perf_counter() - t0
        return fitted["skill"]

    # Everything the fit reads besides the files: the seed and the demonstration's box keyframes.
    settings = {"fit": "DualArmSkill.fit", "seed": int(o.seed), "object_keyframes": np.asarray(keyframes).tolist()}
    skill, loaded, reason = fit_or_load(o.cache_dir, demo_files, settings, fit_now, refit=o.refit)
    if loaded:
        return skill, "cached skill loaded (fit skipped)", f"{reason.replace('skill ', 'skill from ', 1)} (fit skipped)"
    return skill, fitted["note"], f"fitted skill in {fitted['seconds']:.1f} s {reason.removeprefix('fitted ')}"


def _start_posture(scenario, demo_scenario, demo: str, demo_width: float) -> np.ndarray:
    joints = models_dir() / "demos" / f"{demo}_joints.csv"
    same_scene = (np.allclose(scenario.pick.X_WO.xyz, demo_scenario.pick.X_WO.xyz)
                  and abs(scenario.box.width - demo_width) < 1e-9)
    if joints.exists() and same_scene:
        # Start where the demonstration started (its recorded joint angles).
        return np.loadtxt(joints, delimiter=",", skiprows=1, max_rows=1)[1:13]
    return scenario.initial_arm_q.q()


def prepare_task(options: PickAndPlaceOptions, fit=fit_skill) -> PickAndPlaceTask:
    """Scenario, demonstration, the fitted skill (``fit(left, right, keyframes, seed)``), goals and start.

    With ``options.cache_dir`` the skill comes from the cache
    (:func:`drake_lfd.skill_cache.fit_or_load`, keyed by the demonstration's
    files, the seed and the keyframes) when one was fitted on the same bytes
    and settings, and ``fit`` runs only otherwise (or with ``options.refit``);
    a corrupt or stale cache file is refitted, with the reason in
    ``task.fit_report``.

    Bad settings and goals raise :class:`~drake_lfd.errors.DrakeLfdError`
    before the fit; a physical run whose hold is out of reach raises
    :class:`~drake_lfd.systems.physical_station.PhysicalSetupError`.
    """
    o = options
    demo_dir = models_dir() / "demos"
    left_path, right_path = demo_dir / f"{o.demo}_left.csv", demo_dir / f"{o.demo}_right.csv"
    left, right = load_demo(left_path), load_demo(right_path)
    meta = yaml.safe_load((demo_dir / f"{o.demo}.yaml").read_text())
    check_cycle_options(o)
    scenario, demo_scenario = _scenarios(o, meta)
    physical = not o.kinematic
    if o.goal_stream is not None and o.goal is not None:
        raise DrakeLfdError("--goal-stream: give either --goal or --goal-stream, not both")
    if o.leader not in ("left", "right"):
        raise DrakeLfdError(f"--leader: expected 'left' or 'right', got {o.leader!r}")
    swaps = parse_swaps(o.swap) if o.swap is not None else None
    if o.interactive and (o.goal_stream is not None or swaps is not None):
        raise DrakeLfdError("--interactive: the goal and the swaps come from the browser; not with "
                            + ("--goal-stream" if o.goal_stream is not None else "--swap"))
    if swaps is not None and o.uncoupled:
        raise DrakeLfdError("--swap: the roles swap through the coupling; not with --uncoupled")
    if (o.cycles is not None or o.soak is not None) and (o.goal_stream is not None or swaps is not None
                                                         or o.interactive):
        raise DrakeLfdError(f"{'--soak' if o.soak is not None else '--cycles'}: runs its schedule cycle after cycle; "
                            "not with --goal-stream, --swap or --interactive")
    # A scene that needs its own goals (an obstacle scenario) carries them.
    goal_text = o.goal if o.goal is not None else scenario.goals or (PHYSICAL_DEFAULT_GOALS if physical
                                                                     else DEFAULT_GOALS)
    if o.soak is not None:
        # Every goal a soak may draw, checked for reach below like a schedule's.
        goal_text = ",".join(f"{spec}@0" for spec in soak_goal_specs(scenario, "physical" if physical else "kinematic"))
    carry_speed_limit = o.carry_speed_limit
    if carry_speed_limit is None and physical and scenario.grasp.carry_speed_limit > 0:
        carry_speed_limit = scenario.grasp.carry_speed_limit
    if carry_speed_limit is not None and not carry_speed_limit > 0:
        raise DrakeLfdError(f"--carry-speed-limit: expected a speed > 0 m/s, got {carry_speed_limit}")
    if o.leader_prior not in PRIOR_MODES:
        raise DrakeLfdError(f"--leader-prior: expected one of {PRIOR_MODES}, got {o.leader_prior!r}")

    demo_width = float(meta.get("box_size", demo_scenario.box.size)[1])
    q0 = _start_posture(scenario, demo_scenario, o.demo, demo_width)
    stream = prepare_stream_goals(o.goal_stream, scenario, q0) if o.goal_stream is not None else None
    if stream is None:
        goal_events = goal_events_from_text(scenario, goal_text)
        # Each distinct goal once (a schedule may name one slot twice).
        goals = list({g.name: g for _, g in goal_events}.values())
    else:
        # Every streamed goal was checked for reach as it was made; the carries to the first and the last are
        # checked here as a schedule's are.
        goal_events = stream.events
        goals = [goal_events[0][1], goal_events[-1][1]][:len(goal_events)]
    # Before the (slow) fit: none of this depends on it.
    # With the clearance check on, the fixed models between keyframes are the repair's to clear (it checks the
    # arms along the repaired path before the run, prepare_clearance).  The --no-repair comparison run takes
    # the same path: its plans run as adapted, and prepare_clearance reports how close they come.
    checked = scenario.clearance.enabled
    slot_solutions = {}
    reach = reachability_report(scenario, goals, check_pick=physical, q_start=q0,
                                defer=scenario.fixed_model_names if checked else (), solutions=slot_solutions)
    _refuse_unreachable(reach, physical, o.allow_unreachable)
    keys_demo = goal_keyframes(demo_scenario, slot_pose(demo_scenario, meta["slot"]))

    def learn(*args):
        print(f"learning from {left_path.name} + {right_path.name} (simulated kinesthetic demonstration) ...",
              file=sys.stderr, flush=True)
        return fit(*args)

    skill, fit_note, fit_report = _cached_fit(o, learn, [left_path, right_path, demo_dir / f"{o.demo}.yaml"],
                                              left, right, keys_demo)
    messages = [f"simulated demonstration '{o.demo}' (slot {meta['slot']}); {fit_note}"]
    skill, T_obj = _resized(skill, scenario, demo_scenario, meta, messages)
    if o.leader != skill.leader_side:
        # The other arm leads: the same primitives, the roles and T_obj swapped (no refit).
        skill = skill.with_leader(o.leader)
        T_obj = None if T_obj is None else skill.T_obj
        messages.append(f"the {o.leader} arm leads; the other follows through T_obj^-1 of the demonstration's")
    if swaps is not None:
        # Each swap is a goal event naming the new leader (its palm offset shifts the carry still to come);
        # the shifted goals are checked for reach as the others were.
        goal_events = swap_events(goal_events, swaps, skill, skill.leader_side)
        shifted = [g for _, g in goal_events if not any(np.array_equal(g.keyframes, h.keyframes) for h in goals)]
        moved = reachability_report(scenario, shifted, q_start=q0, solutions=slot_solutions) if shifted else []
        _refuse_unreachable(moved, physical, o.allow_unreachable)
        reach = reach + moved
        messages.append("roles swap: " + ", ".join(f"{side} leads from {t:g} s" for t, side, _ in swaps))
    # A stream, a swap or the browser: one carry (a long --duration only runs on).
    cycles = _cycles(o, goal_text, skill) if stream is None and swaps is None and not o.interactive else None
    late = []
    for cycle in (cycles if isinstance(cycles, list) else [None]):
        # Each cycle's changes against its own earlier goals (a cycle's times are from its start).
        events = goal_events if cycle is None else goal_events_from_text(
            scenario, ",".join(f"{spec}@{t}" for t, spec in cycle.items))
        late += late_change_report(events, skill.via_names, skill.via_times)
    if late:
        raise DrakeLfdError(("--goal: " if stream is None else "--goal-stream: ") + "; ".join(late))
    messages += reach
    if stream is None:
        goal_events = _opened_releases(scenario, skill, goal_events, slot_solutions, messages)
    if stream is not None:
        messages += stream.messages()
    coupling_cls = None
    if o.uncoupled:
        coupling_cls = make_uncoupled_follower(o.follower_goal_yaw)
        messages.append(f"uncoupled follower (its own goal, turned {o.follower_goal_yaw:g} deg)")
    # Whether each mode runs governed by default, and why: models/scenarios/control.yaml (execution).
    mode = getattr(load_control_settings().execution, "physical" if physical else "kinematic")
    governed = (mode.governor or o.governor) and not o.no_governor
    if cycles is not None:
        duration = o.duration if o.soak is None else 60.0 * o.soak
    else:
        duration = o.duration if o.duration is not None else skill.t_end + 0.5
    return PickAndPlaceTask(o, scenario, skill, T_obj, goal_events, duration, q0, physical, governed,
                            carry_speed_limit, coupling_cls, messages, fit_report, cycles=cycles, goal_stream=stream)


def check_cycle_options(o: PickAndPlaceOptions) -> None:
    """Refuse ``--cycles`` and ``--soak`` settings that cannot run, before the fit (names the flag)."""
    if o.cycles is not None and not (isinstance(o.cycles, int) and not isinstance(o.cycles, bool) and o.cycles >= 1):
        raise DrakeLfdError(f"--cycles: expected a whole number of cycles >= 1, got {o.cycles!r}")
    if o.soak is not None:
        if not (isinstance(o.soak, (int, float)) and math.isfinite(o.soak) and o.soak > 0):
            raise DrakeLfdError(f"--soak: expected simulated minutes > 0, got {o.soak!r}")
        for flag, given in (("--goal", o.goal is not None), ("--cycles", o.cycles is not None),
                            ("--duration", o.duration is not None)):
            if given:
                raise DrakeLfdError(f"--soak: draws its own goals for its own length; leave out {flag}")
        if not (isinstance(o.soak_seed, int) and o.soak_seed >= 0):
            raise DrakeLfdError(f"--soak-seed: expected a whole number >= 0, got {o.soak_seed!r}")
    if (o.cycles is not None or o.soak is not None) and o.no_governor:
        raise DrakeLfdError(f"{'--soak' if o.soak is not None else '--cycles'}: a run of many cycles needs the "
                            "speed governor (its phase restarts with each cycle); leave out --no-governor")


def _cycles(o: PickAndPlaceOptions, goal_text: str, skill):
    """The run's cycles (:mod:`drake_lfd.systems.cycles`), or None for a run of one cycle as before."""
    span = float(skill.t_end)
    if o.soak is not None:
        names = list(skill.via_names)
        t_front = float(skill.via_times[names.index("in_front")])
        # Changes early enough for any change of board (before late_change_report's window, where a change
        # of board's plan is morphed from the plan in effect; and the mode's own lead), with a tick to spare.
        lead = max(load_control_settings().late_change.board_window,
                   SOAK_CHANGE_LEAD["physical" if not o.kinematic else "kinematic"])
        latest = t_front - lead - 2.0 / TICK_HZ
        specs = [spec for spec, _ in parse_goals(goal_text)]
        return soak_cycles(specs, np.random.default_rng(o.soak_seed), latest)
    cycles = split_cycles(parse_goals(goal_text), span)
    # One cycle in a run not much longer than it: the run as it always was.  A longer run is a run of
    # cycles (of one), so its records are summarized and dropped as it goes, not kept to the end.
    if o.cycles is None and len(cycles) == 1 and (o.duration is None or o.duration <= span + CYCLE_OVERRUN):
        return None
    if o.no_governor:
        raise DrakeLfdError(f"--goal: a goal after the skill's span ({span:.2f} s) starts another cycle, and a run "
                            "of many cycles needs the speed governor; leave out --no-governor")
    return repeat_cycles(cycles, o.cycles or 1)


@dataclass
class PickAndPlace:
    """The systems :func:`add_pick_and_place` added, and what the summary reads after the run."""

    stages: LfdStages
    ik: object
    governor: object | None
    station: object
    telemetry: Telemetry
    measured_log: object | None = None
    watchdog: object | None = None
    #: the leader's :class:`~drake_lfd.systems.clearance.ClearanceRepair` (None: not checked)
    clearance: object | None = None
    #: the browser's goal controls (an interactive run), else None
    controls: object | None = None
    _root: object = field(default=None, repr=False)  # the simulator's root context, once initialized

    def initialize(self, task: PickAndPlaceTask, diagram):
        """A function of the root context that sets the IK's and the plant's initial state (for make_simulator)."""
        def init(root_context):
            self._root = root_context
            if hasattr(self.ik, "initialize"):
                self.ik.initialize(root_context, diagram)
            if task.physical:
                initialize_physical_station(self.station, root_context, diagram, task.q0)
        return init

    def unfinished(self, planned: float):
        """True at clock time t while the governor's phase has not reached ``planned`` (the run goes on)."""
        if self.governor is None and self.watchdog is None and self.controls is None:
            return None

        run_on = load_control_settings().watchdog.run_on_after_stop

        def unfinished(t):
            if self.controls is not None and self._root is not None and self.controls.log(
                    self.controls.GetMyContextFromRoot(self._root)).stopped_at is not None:
                return False  # stopped in the browser
            if self.watchdog is not None and self._root is not None:
                stop = self.watchdog.state(self._root)
                if stop.stopped:
                    # Safely stopped: run on a second, to show the box stays held, then end.
                    return t < stop.stop_time + run_on
            return self.governor is not None and self.telemetry.phase_at(t) < planned - 1e-6
        return unfinished


def add_pick_and_place(builder, task: PickAndPlaceTask, meshcat=None) -> PickAndPlace:
    """LfD stages -> dual-arm IK -> (speed governor) -> station, and the loggers the summary reads.

    ``meshcat``: an interactive run's Meshcat, whose page gets the goal controls.
    """
    skill, physical = task.skill, task.physical
    control_plant, _ = load_adam_plant()  # one ADAM-only plant for the IK, the governor and the controllers
    X0 = DualArmDiffIK(task.q0, plant=control_plant).tcp_poses(task.q0)
    lead = skill.leader_side  # the arm whose adapter takes the task's via-points (--leader)
    starts = rigid_transform_to_pose7(X0[lead]), rigid_transform_to_pose7(X0[skill.follower_side])
    # A run of many cycles has no fixed length (None): its grid is the skill's span.
    duration = task.duration or skill.t_end
    # Each adaptation of the leader is checked against the scene and repaired; a goal with no free
    # path is refused here, before the run.
    clearance, notes = prepare_clearance(task, *starts, lfd_time_grid(skill, duration))
    task.messages.extend(notes)
    # A run of many cycles: its goal source takes each cycle's goals as it starts (CycleRunner); a stream's
    # source serves its changed ticks; an interactive run's is the browser's controls.
    source = CycleGoals(task.goal_events[:1]) if task.cycles is not None else None
    if task.goal_stream is not None:
        source = GoalStreamSource(task.goal_events)
    controls = None
    if task.options.interactive:
        if meshcat is None:
            raise DrakeLfdError("--interactive: needs the live Meshcat (not with --no-meshcat)")
        source = controls = MeshcatGoalControls(meshcat, task.scenario, task.goal_events[0][1], skill.hold_interval,
                                                lead, task.q0, phase_input=task.governed)
    if task.options.swap is not None or task.options.interactive:
        # The roles follow the goals (a swap hands the lead to the other arm); no clearance repair there.
        stages = add_role_lfd_stages(builder, skill, task.goal_events, *starts, duration, T_obj=task.T_obj,
                                     phased=task.governed, goal_source=source, prior=task.options.leader_prior)
    else:
        stages = add_lfd_stages(builder, skill, task.goal_events, *starts, duration, T_obj=task.T_obj,
                                coupling_cls=task.coupling_cls, phased=task.governed, leader_repair=clearance,
                                goal_source=source, leader_prior=task.options.leader_prior)
    # The IK's cap and the governor's fraction of the joints' velocity limits: control.yaml (execution).
    mode = getattr(load_control_settings().execution, "physical" if physical else "kinematic")
    ik = add_dual_arm_diff_ik(builder, stages, task.q0, lead, cpp=not task.options.python_ik,
                              velocity_scale=mode.ik_velocity_scale, plant=control_plant)
    governor = (add_speed_governor(builder, stages, ik, lead, mode.speed_fraction,
                                   held_speed_limit=task.carry_speed_limit)
                if task.governed else None)
    if controls is not None and task.governed:
        builder.Connect(governor.GetOutputPort("phase"), controls.GetInputPort("phase"))
    names = list(skill.via_names)
    grip_times = (skill.via_times[names.index("grasp")], skill.via_times[names.index("slot")], skill.hold_interval[1])
    watched = physical and not task.options.no_watchdog
    station = add_station(builder, task.scenario, "physical" if physical else "kinematic", grip_times, holder=lead,
                          phase_input=task.governed or watched, controller_plant=control_plant)
    watchdog = None
    if watched:
        # Physical: the command and the phase reach the station through the watchdog (a safe stop holds both).
        phase = (governor.GetOutputPort("phase") if governor is not None
                 else builder.AddNamedSystem("clock", Clock()).GetOutputPort("phase"))
        watchdog = add_watchdog(builder, station, ik.GetOutputPort("arm_positions"), phase, ik, skill.hold_interval,
                                lead, plant=control_plant)
    else:
        if governor is not None:
            builder.Connect(governor.GetOutputPort("phase"), station.GetInputPort("phase"))
        builder.Connect(ik.GetOutputPort("arm_positions"), station.arm_positions_input)
    measured_log = (LogVectorOutput(station.GetOutputPort("adam_position_measured"), builder, 1.0 / TICK_HZ)
                    if physical else None)
    telemetry = Telemetry(builder, ik.GetOutputPort("arm_positions"), station.box_pose_output, stages, governor)
    return PickAndPlace(stages, ik, governor, station, telemetry, measured_log, watchdog, clearance,
                        controls)


def add_trajectory_drawer(builder, stages: LfdStages, replay) -> TrajectoryDrawer:
    """The nominal and adapted paths, their via-points and uncertainty tubes, drawn into ``replay``'s Meshcat."""
    drawer = builder.AddNamedSystem("trajectory_drawer", TrajectoryDrawer(replay.meshcat, replay.visualizer))
    for port, out in (("leader_nominal", stages.primitive.GetOutputPort("leader_nominal")),
                      ("follower_nominal", stages.primitive.GetOutputPort("follower_nominal")),
                      ("leader_trajectory", stages.leader.GetOutputPort("trajectory")),
                      ("follower_trajectory", stages.coupling.GetOutputPort("follower_command")),
                      ("leader_via_poses", stages.task.GetOutputPort("leader_via_poses")),
                      ("follower_via_poses", stages.coupling.GetOutputPort("follower_via_poses"))):
        builder.Connect(out, drawer.GetInputPort(port))
    return drawer


def run_pick_and_place(task: PickAndPlaceTask, *, record: bool = False, host: str = "localhost"):
    """The steps of ``diagrams/pick_and_place.py`` in one call, for tests and benchmarks.

    Builds the diagram (with a recorded Meshcat replay if ``record``), runs it
    and returns ``(summary, series, replay)``: the summary dict, the per-tick
    series of a physical run (else None) and the
    :class:`~drake_lfd.systems.meshcat_replay.MeshcatReplay` (or None).
    """
    builder = DiagramBuilder()
    carry = add_pick_and_place(builder, task)
    replay = None
    if record:
        replay = add_meshcat_replay(builder, carry.station.GetOutputPort("query_object"), host=host, camera=CAMERA)
        add_trajectory_drawer(builder, carry.stages, replay)
    diagram = builder.Build()
    diagram.set_name("pick_and_place")
    simulator = make_simulator(diagram, [carry.initialize(task, diagram)])
    if task.cycles is not None:
        return run_cycles(task, carry, simulator, replay), None, replay
    result = simulate(simulator, task.duration, replay=replay, unfinished=carry.unfinished(task.duration))
    summary, series = summarize(task, carry, result)
    return summary, series, replay


def run_cycles(task: PickAndPlaceTask, carry: PickAndPlace, simulator, replay=None, log=None) -> dict:
    """Run a task of many cycles (``task.cycles``) on a built diagram; the summary of the whole run.

    A soak (``task.options.soak``) keeps only totals and prints a line every
    simulated minute; otherwise each cycle's summary is kept.
    """
    soak = task.options.soak is not None
    runner = CycleRunner(task, carry, simulator, keep_summaries=not soak, log=log)
    if replay is not None:
        replay.start()
    summary = runner.run(task.cycles, task.duration, report_every=60.0 if soak else None)
    if replay is not None:
        replay.finish()
    summary["recording"] = replay is not None
    summary["messages"] = (list(task.messages) + summary.pop("notes", []) + summary.get("return_notes", [])
                           + [f"target missed: {m}" for m in summary["targets_missed"]])
    summary["speed_governor"] = task.governed
    summary["box_width_m"] = task.scenario.box.width
    return summary
