#!/usr/bin/env python3
"""Dual-arm box pick-and-place on ADAM, learned from one demonstration, goals changed mid-run.

The Diagram: demo source -> GP primitive (both arms' pose primitives) -> goal
source -> task via-points -> leader pathwise adapter -> SE(3) coupling ->
follower pathwise adapter -> speed governor (the phase) -> pose samplers ->
dual-arm differential IK -> ADAM station -> Meshcat, all at 30 Hz.

    python diagrams/pick_and_place.py --html out/pick_and_place.html --summary out/summary.json

By default the station is physical: a discrete MultibodyPlant (hydroelastic
box, point-contact palm pads, SAP, 1/60 s), the arms PD-controlled through
the desired-state port with C++ gravity compensation plus the grasp's
squeeze / payload feed-forward, the box held by friction.  ``--kinematic``
runs the kinematic station instead (the IK's joint angles are the robot's).

The goal slot changes during the carry (``--goal``: ``SLOT@TIME`` items, a
slot may be turned about the vertical with ``+yawDEG``); ``--box-width``
carries a box of another size (T_obj from the size, no retraining).  Where
the adapted plan would ask the joints for more than 80 % of their speed, the
speed governor (physical mode; ``--governor`` in kinematic mode, at 85 %)
slows the phase of the whole closed-chain motion and the run lasts longer.
``--realtime`` paces the run to the wall clock and serves live Meshcat on localhost.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

# The controller's matrices are small: BLAS worker threads only add wake-up latency to
# every tick (and compete with the simulator for the cores). Set before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

DEFAULT_GOALS = "high_front@0,low_back@4.5,low_back+yaw12@6.0"
#: The physical default: the rotated slot turned the other way (+12 deg brings the box into the left upper arm).
PHYSICAL_DEFAULT_GOALS = "high_front@0,low_back@4.5,low_back+yaw-10@6.0"
#: the fraction of a joint's velocity limit the speed governor plans for, and the IK's own cap (physical)
KINEMATIC_SPEED_FRACTION, PHYSICAL_SPEED_FRACTION, PHYSICAL_IK_VELOCITY_SCALE = 0.85, 0.8, 0.92
PHYSICAL_KEYS = ("box_slip_max_m", "box_tilt_max_rad", "squeeze_force_n_mean", "squeeze_force_n_max", "box_dropped",
                 "commanded_joint_limit_violations", "joint_velocity_max_fraction_of_limit", "box_touched_while_held")


def parse_goals(text):
    events = []
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        spec, _, t = item.partition("@")
        events.append((spec, float(t) if t else 0.0))
    if not events:
        raise SystemExit("--goal: give at least one SLOT[@TIME]")
    return events


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goal", default=None,
                    help=f"goal schedule, comma-separated SLOT[+yawDEG]@TIME (default: {DEFAULT_GOALS}; "
                         f"physical: {PHYSICAL_DEFAULT_GOALS})")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--kinematic", action="store_true",
                      help="kinematic execution: the IK's joint angles are the robot's, the box rides with the palm")
    mode.add_argument("--physical", action="store_true",
                      help="physical execution (the default): discrete plant, PD + gravity compensation and the grasp's "
                           "feed-forward, the box held by contact and friction")
    ap.add_argument("--scenario", default=None, help="scenario YAML (default: models/scenarios/box_shelf.yaml)")
    ap.add_argument("--sim", default=None,
                    help="physical mode: plant settings YAML (default: models/scenarios/physical_simulation.yaml; "
                         "'scenario' keeps the scenario's own simulation block)")
    ap.add_argument("--box-width", type=float, default=None,
                    help="override the scenario box's width (m); T_obj and the grasp offsets follow from it")
    ap.add_argument("--press-depth", type=float, default=None,
                    help="override the scenario's grasp.press_depth (m): how far the palm targets lie inside the faces")
    ap.add_argument("--uncoupled", action="store_true",
                    help="for comparison: the follower adapted on its own to its own goal, without T_obj")
    ap.add_argument("--follower-goal-yaw", type=float, default=0.0,
                    help="with --uncoupled: the follower's own goal turned by this many degrees about the vertical")
    ap.add_argument("--demo", default="box_demo", help="recorded demonstration in models/demos (default: box_demo)")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the demo's length + 0.5)")
    ap.add_argument("--html", type=Path, default=None, help="write the Meshcat replay to this HTML file")
    ap.add_argument("--summary", type=Path, default=None, help="write the run's metrics to this JSON file")
    ap.add_argument("--trace", type=Path, default=None,
                    help="physical mode: write per-tick phase, closed-chain error, slip, tilt and box position (CSV)")
    ap.add_argument("--realtime", action="store_true", help="pace to the wall clock (live Meshcat)")
    ap.add_argument("--host", default="localhost", help="Meshcat host to bind (default: localhost)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the GP hyperparameter search")
    ap.add_argument("--no-meshcat", action="store_true", help="run without any visualization")
    gov = ap.add_mutually_exclusive_group()
    gov.add_argument("--governor", action="store_true",
                     help="the speed governor in kinematic mode too (physical mode always has it unless "
                          "--no-governor): it slows the phase where the adapted plan would ask a joint for more "
                          "than 85 %% of its speed (physical: 80 %%)")
    gov.add_argument("--no-governor", action="store_true",
                     help="for comparison: follow the adapted trajectories at the clock's rate, however fast they "
                          "ask the joints to move")
    ap.add_argument("--carry-speed-limit", type=float, default=None,
                    help="the speed governor also keeps the palms below this speed (m/s) while the box is held "
                         "(physical default: the scenario's grasp.carry_speed_limit)")
    ap.add_argument("--python-ik", action="store_true",
                    help="use the Python dual-arm IK (several passes per tick) instead of Drake's C++ integrators")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from drake_lfd.errors import DrakeLfdError

    try:
        summary = run(args)
    except DrakeLfdError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for key in ("mode", "goal_changes", "box_final_position_error_m", "closed_chain_command_error_max_m",
                "closed_chain_position_error_max_m", "closed_chain_rotation_error_max_rad", "via_point_error_max_m",
                "joint_limit_violations", "realtime_factor", "realtime_factor_cpu", "tick_latency_ms_p50", "tick_latency_ms_p99",
                *PHYSICAL_KEYS):
        if key in summary:
            print(f"  {key}: {summary[key]}")
    for msg in summary["messages"]:
        print(f"  note: {msg}")
    return 0


def run(args) -> dict:
    from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Role
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from drake_lfd.coupling import closed_chain_error
    from drake_lfd.demos import load_demo
    from drake_lfd.errors import DrakeLfdError
    from drake_lfd.skill import DualArmSkill
    from drake_lfd.systems.adam import models_dir
    from drake_lfd.systems.lfd import DemoSource, GoalCommand, rigid_transform_to_pose7
    from drake_lfd.systems.physical_station import make_uncoupled_follower, skill_for_box_width
    from drake_lfd.systems.replay import TrajectoryDrawer
    from drake_lfd.systems.scenario import load_scenario
    from drake_lfd.systems.adam import load_adam_plant
    from drake_lfd.systems.station import add_station
    from drake_lfd.systems.wiring import (Telemetry, add_dual_arm_diff_ik, add_lfd_stages, add_speed_governor,
                                          goal_keyframes, slot_pose)

    scenario = load_scenario(args.scenario)
    demo_dir = models_dir() / "demos"
    left_path, right_path = demo_dir / f"{args.demo}_left.csv", demo_dir / f"{args.demo}_right.csv"
    left, right = load_demo(left_path), load_demo(right_path)
    import yaml

    meta = yaml.safe_load((demo_dir / f"{args.demo}.yaml").read_text())
    demo_slot = meta["slot"]
    # The demonstration's keyframes are where *its* box went, in *its* scene.
    demo_scenario = load_scenario(models_dir() / meta["scenario"]) if meta.get("scenario") else scenario
    if args.box_width is not None or args.press_depth is not None:
        if args.box_width is not None:
            scenario.box.size[1] = float(args.box_width)
        if args.press_depth is not None:
            scenario.grasp.press_depth = float(args.press_depth)
        from drake_lfd.systems.scenario import validate_scenario

        validate_scenario(scenario)
    physical = not args.kinematic
    if physical:
        from drake_lfd.systems.physical_station import check_physical_scenario, load_simulation_spec

        if args.sim != "scenario":
            scenario.simulation = load_simulation_spec(args.sim)
        check_physical_scenario(scenario)  # refuse bad settings before the (slow) fit

    t0 = time.perf_counter()
    print(f"learning from {left_path.name} + {right_path.name} (simulated kinesthetic demonstration) ...",
          file=sys.stderr, flush=True)
    keys_demo = goal_keyframes(demo_scenario, slot_pose(demo_scenario, demo_slot))
    skill = DualArmSkill.fit(left, right, keys_demo, seed=args.seed)
    t_fit = time.perf_counter() - t0
    demo_width = float(meta.get("box_size", demo_scenario.box.size)[1])
    T_obj = None
    messages = [f"simulated demonstration '{args.demo}' (slot {demo_slot}); fit {t_fit:.1f} s"]
    demo_press = float(meta.get("press_depth", demo_scenario.grasp.press_depth))
    demo_clearance = float(meta.get("approach_clearance", demo_scenario.grasp.approach_clearance))
    if (abs(scenario.box.width - demo_width) > 1e-9 or abs(scenario.grasp.press_depth - demo_press) > 1e-9
            or abs(scenario.grasp.approach_clearance - demo_clearance) > 1e-9):
        # A box of another size: T_obj and the grasp offsets from its width, the GPs unchanged (no retraining).
        skill, T_obj = skill_for_box_width(skill, demo_width, scenario.box.width, scenario.grasp.press_depth,
                                           demo_press, scenario.grasp.approach_clearance, demo_clearance)
        messages.append(f"box width {scenario.box.width:.3f} m, press {scenario.grasp.press_depth * 1e3:.1f} mm "
                        f"(demo {demo_width:.3f} m, {demo_press * 1e3:.1f} mm): T_obj from the size")

    goal_events = []
    goal_text = args.goal if args.goal is not None else (PHYSICAL_DEFAULT_GOALS if physical else DEFAULT_GOALS)
    for i, (spec, t) in enumerate(parse_goals(goal_text)):
        try:
            X = slot_pose(scenario, spec)
        except DrakeLfdError as e:
            raise DrakeLfdError(f"--goal: {spec!r}: {e}") from e
        goal_events.append((t, GoalCommand(i, spec, goal_keyframes(scenario, X))))
    duration = args.duration if args.duration is not None else skill.t_end + 0.5
    reach = reachability_report(scenario, [g for _, g in goal_events], check_pick=physical)
    if physical and reach:
        from drake_lfd.systems.physical_station import PhysicalSetupError

        # A physical run with an unreachable hold would drop or crush the box: refuse it.
        raise PhysicalSetupError("physical run refused: " + "; ".join(reach))
    messages += reach

    joints = demo_dir / f"{args.demo}_joints.csv"
    same_scene = (np.allclose(scenario.pick.X_WO.xyz, demo_scenario.pick.X_WO.xyz)
                  and abs(scenario.box.width - demo_width) < 1e-9)
    if joints.exists() and same_scene:
        # Start where the demonstration started (its recorded joint angles).
        q0 = np.loadtxt(joints, delimiter=",", skiprows=1, max_rows=1)[1:13]
    else:
        q0 = scenario.initial_arm_q.q()
    builder = DiagramBuilder()
    demo_src = builder.AddNamedSystem("demo_source", DemoSource(left, right))
    from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK

    control_plant, _ = load_adam_plant()  # one ADAM-only plant for the IK, the governor and the controllers
    X0 = DualArmDiffIK(q0, plant=control_plant).tcp_poses(q0)
    leader_start, follower_start = rigid_transform_to_pose7(X0["left"]), rigid_transform_to_pose7(X0["right"])
    coupling_cls = None
    if args.uncoupled:
        coupling_cls = make_uncoupled_follower(args.follower_goal_yaw)
        messages.append(f"uncoupled follower (its own goal, turned {args.follower_goal_yaw:g} deg)")
    # Physical: the governor keeps the PD within the joints' speed limits and the chain closed on late
    # goal changes. Kinematic: the IK's own velocity clamp already keeps the joints within their limits
    # and the chain within 0.5 mm, and the governor's Python tick would cost ~15 % of the real-time factor.
    governed = (physical or args.governor) and not args.no_governor
    carry_speed_limit = args.carry_speed_limit
    if carry_speed_limit is None and physical and scenario.grasp.carry_speed_limit > 0:
        carry_speed_limit = scenario.grasp.carry_speed_limit
    if carry_speed_limit is not None and not carry_speed_limit > 0:
        raise DrakeLfdError(f"--carry-speed-limit: expected a speed > 0 m/s, got {carry_speed_limit}")
    stages = add_lfd_stages(builder, skill, goal_events, leader_start, follower_start, duration, T_obj=T_obj,
                            coupling_cls=coupling_cls, phased=governed)
    # Physical: the PD overshoots a commanded joint speed by up to ~6 %, so the IK commands at most
    # 92 % of a joint's limit, and the governor plans for at most 80 %.
    ik = add_dual_arm_diff_ik(builder, stages, q0, "left", cpp=not args.python_ik,
                              velocity_scale=PHYSICAL_IK_VELOCITY_SCALE if physical else 1.0, plant=control_plant)
    governor = (add_speed_governor(builder, stages, ik, "left",
                                   PHYSICAL_SPEED_FRACTION if physical else KINEMATIC_SPEED_FRACTION,
                                   held_speed_limit=carry_speed_limit)
                if governed else None)
    names = list(skill.via_names)
    grip_times = (skill.via_times[names.index("grasp")], skill.via_times[names.index("slot")], skill.hold_interval[1])
    station = add_station(builder, scenario, "physical" if physical else "kinematic", grip_times, holder="left",
                          phase_input=governed, controller_plant=control_plant)
    if governed:
        builder.Connect(governor.GetOutputPort("phase"), station.GetInputPort("phase"))
    if physical:
        from pydrake.systems.primitives import LogVectorOutput

        measured_log = LogVectorOutput(station.GetOutputPort("adam_position_measured"), builder, 1.0 / 30.0)
    builder.Connect(ik.GetOutputPort("arm_positions"), station.arm_positions_input)
    telemetry = Telemetry(builder, ik.GetOutputPort("arm_positions"), station.box_pose_output, stages, governor)

    meshcat = visualizer = None
    if not args.no_meshcat:
        params = MeshcatParams()
        params.host = args.host
        meshcat = Meshcat(params)
        vis_params = MeshcatVisualizerParams()
        vis_params.publish_period = 1.0 / 30.0
        vis_params.role = Role.kIllustration
        visualizer = MeshcatVisualizer.AddToBuilder(builder, station.GetOutputPort("query_object"), meshcat, vis_params)
        # Open the replay looking at the robot, the table and the shelf from the front right.
        meshcat.SetCameraPose(np.array([1.35, -0.95, 1.55]), np.array([0.38, -0.02, 1.0]))
        drawer = builder.AddNamedSystem("trajectory_drawer", TrajectoryDrawer(meshcat, visualizer))
        builder.Connect(stages.primitive.GetOutputPort("leader_nominal"), drawer.GetInputPort("leader_nominal"))
        builder.Connect(stages.primitive.GetOutputPort("follower_nominal"), drawer.GetInputPort("follower_nominal"))
        builder.Connect(stages.leader.GetOutputPort("trajectory"), drawer.GetInputPort("leader_trajectory"))
        builder.Connect(stages.coupling.GetOutputPort("follower_command"), drawer.GetInputPort("follower_trajectory"))
        builder.Connect(stages.task.GetOutputPort("leader_via_poses"), drawer.GetInputPort("leader_via_poses"))
        builder.Connect(stages.coupling.GetOutputPort("follower_via_poses"), drawer.GetInputPort("follower_via_poses"))
        if args.realtime:
            print(f"live Meshcat at {meshcat.web_url()}", file=sys.stderr)
    del demo_src  # a source for the learner and for replays; the learner was given its data above

    diagram = builder.Build()
    diagram.set_name("pick_and_place")
    simulator = Simulator(diagram)
    if hasattr(ik, "initialize"):
        ik.initialize(simulator.get_mutable_context(), diagram)
    if physical:
        from drake_lfd.systems.physical_station import initialize_physical_station

        initialize_physical_station(station, simulator.get_mutable_context(), diagram, q0)
    if args.realtime:
        simulator.set_target_realtime_rate(1.0)
    if visualizer is not None and not args.realtime:
        visualizer.StartRecording(False)
    simulator.Initialize()
    print(f"simulating {duration:.1f} s at 30 Hz ...", file=sys.stderr, flush=True)
    import gc

    # The set-up's objects are collected and frozen now: a collection in the loop then walks only
    # what the ticks allocate, not the whole heap (a pause of tens of ms in some tick).
    gc.collect()
    gc.freeze()
    w0, c0 = time.perf_counter(), time.process_time()
    planned = duration
    try:
        simulator.AdvanceTo(duration)
        if governor is not None:
            # Where the governor slowed the phase, run on until the motion is done (at most 10 s more).
            while telemetry.phase_at(simulator.get_context().get_time()) < planned - 1e-6 and duration < planned + 10:
                duration = min(duration + 0.5, planned + 10)
                simulator.AdvanceTo(duration)
    finally:
        gc.unfreeze()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if visualizer is not None and not args.realtime:
        visualizer.StopRecording()
        visualizer.PublishRecording()

    rows = telemetry.rows(simulator.get_context())
    leader_history = telemetry.history(simulator.get_context(), "leader")
    if physical:
        summary = compute_physical_summary(skill, stages, ik, rows, measured_log.FindLog(simulator.get_context()),
                                           leader_history,
                                           station, goal_events, scenario, duration, wall, messages)
    else:
        summary = compute_summary(skill, stages, ik, rows, goal_events, scenario, duration, wall, messages,
                                  leader_history)
    series = summary.pop("_series", None)
    if args.trace is not None and series is not None:
        args.trace.parent.mkdir(parents=True, exist_ok=True)
        cols = list(series)
        np.savetxt(args.trace, np.column_stack([series[c] for c in cols]), delimiter=",", header=",".join(cols),
                   comments="", fmt="%.6g")
        print(f"wrote {args.trace}", file=sys.stderr)
    summary["box_width_m"] = scenario.box.width
    summary["speed_governor"] = governed
    if governor is not None:
        glog = np.asarray(governor.log, float)
        summary["speed_scale_min"] = float(glog[:, 2].min())
        summary["time_scaling_extra_s"] = float(duration - planned)
        summary["ik_lag_max_m"] = float(glog[:, 4].max())
        if summary["speed_scale_min"] < 1.0:
            messages.append(f"the speed governor slowed the motion to {summary['speed_scale_min']:.2f} of its pace "
                            f"(the adapted plan asked up to {np.nanmax(glog[:, 3]):.2f} of a joint's velocity limit); "
                            f"the run took {duration - planned:.2f} s longer")
        waited = glog[glog[:, 4] > governor.lag_ok]
        if len(waited):
            messages.append(f"the IK fell up to {glog[:, 4].max() * 1e3:.0f} mm behind its target between skill times "
                            f"{waited[0, 1]:.2f} and {waited[-1, 1]:.2f} s (out of reach or at a joint limit): the "
                            "phase waited for it")
    summary["coupled"] = not args.uncoupled
    # CPU time as well: on a shared machine wall time also measures the neighbours.
    summary["realtime_factor_cpu"] = float(duration / cpu) if cpu > 0 else float("inf")
    summary["recording"] = visualizer is not None
    if args.html is not None and meshcat is not None:
        args.html.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.html.with_suffix(args.html.suffix + ".tmp")
        tmp.write_text(meshcat.StaticHtml())
        tmp.replace(args.html)
        print(f"wrote {args.html}", file=sys.stderr)
    if args.summary is not None:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.summary.with_suffix(args.summary.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=2))
        tmp.replace(args.summary)
        print(f"wrote {args.summary}", file=sys.stderr)
    _ = (closed_chain_error, rigid_transform_to_pose7)
    return summary


def reachability_report(scenario, goals, check_pick=False):
    """Check before the run that both arms can hold the box at every goal's slot (and at the pick pose)."""
    from drake_lfd.systems.dual_arm_ik import DualArmIK
    from drake_lfd.systems.lfd import pose7_to_rigid_transform

    msgs = []
    ik = DualArmIK(scenario)
    if check_pick:
        res = ik.solve_box(scenario.pick.X_WO.to_rigid_transform())
        if not res.success:
            msgs.append(f"the box ({scenario.box.width:.3f} m wide) cannot be held at the pick pose by both arms "
                        f"at once (IK: {getattr(res, 'message', 'no solution')}): too wide or too narrow for the palms")
    for g in goals:
        res = ik.solve_box(pose7_to_rigid_transform(g.goal_pose))
        if not res.success:
            msgs.append(f"goal {g.name!r} looks unreachable for both arms at once "
                        f"(IK: {getattr(res, 'message', 'no solution')}); the IK will saturate and the summary reports it")
    return msgs


def compute_summary(skill, stages, ik, rows, goal_events, scenario, duration, wall, messages, leader_history):
    from drake_lfd.coupling import closed_chain_error

    t = np.array([r["t"] for r in rows])
    ph = np.array([r.get("phase", r["t"]) for r in rows])  # the skill's time (the governor's phase)
    q = np.array([r["q"] for r in rows])
    t_a, t_b = skill.hold_interval
    transport = (ph >= t_a + 1.0 / 15) & (ph <= t_b - 1.0 / 30)
    T_obj = stages.coupling.T_obj
    # Commanded closed chain: the follower command vs X_W1 * T_obj (eq. 9).
    lc = np.array([r["leader_cmd"] for r in rows])
    fc = np.array([r["follower_cmd"] for r in rows])
    cp, cr = closed_chain_error(lc[transport], fc[transport], T_obj)
    # Executed closed chain: FK of the joint angles the IK produced.
    from drake_lfd.systems.lfd import rigid_transform_to_pose7

    ex = [ik.tcp_poses(qi) for qi in q]
    el = np.array([rigid_transform_to_pose7(e["left"]) for e in ex])
    er = np.array([rigid_transform_to_pose7(e["right"]) for e in ex])
    ep, erot = closed_chain_error(el[transport], er[transport], T_obj)
    # Via-points of every adaptation that lie ahead of it.
    via_err = 0.0
    for t_adapt, traj in leader_history:
        goal = [g for te, g in goal_events if g.revision == traj.revision][0]
        plan = stages.task.plan(goal)
        anchor = traj.meta.get("anchor_time", t_adapt)  # on the trajectory's own time axis
        for tv, pv in zip(plan.times, plan.leader):
            if tv >= anchor - 1e-9:
                via_err = max(via_err, float(np.linalg.norm(traj.at(tv)[:3] - pv[:3])))
    lo = np.concatenate([ik.limits["left"][0], ik.limits["right"][0]])
    hi = np.concatenate([ik.limits["left"][1], ik.limits["right"][1]])
    vmax = ik.joint_velocity_limits
    dq = np.abs(np.diff(q, axis=0)) / np.maximum(np.diff(t)[:, None], 1e-9)
    violations = int(np.sum(np.any((q < lo - 1e-9) | (q > hi + 1e-9), axis=1)) +
                     np.sum(np.any(dq > vmax * (1 + 1e-6) + 1e-9, axis=1)))
    box_final = rows[-1]["box"]
    goal_final = goal_events[-1][1].goal_pose
    box_err = float(np.linalg.norm(box_final[:3] - goal_final[:3]))
    # Tracking: executed tcp vs the command at the same tick (leader = left arm).
    trk_l = np.linalg.norm(el[:, :3] - lc[:, :3], axis=1)
    trk_r = np.linalg.norm(er[:, :3] - fc[:, :3], axis=1)
    track_l_hold = float(trk_l[transport].max()) if transport.any() else 0.0
    track_r_hold = float(trk_r[transport].max()) if transport.any() else 0.0
    track_l, track_r = float(trk_l[1:].max()), float(trk_r[1:].max())
    lat = stages.latency.percentiles_ms((50, 99))
    nonfinite = bool(not np.all(np.isfinite(q)))
    worst_track = max(track_l_hold, track_r_hold)
    if worst_track > 0.005:
        messages.append(f"the IK saturated (tracking error up to {worst_track * 1e3:.1f} mm while holding the box): "
                        "a goal or the motion to it is outside what the arms reach within their joint limits")
    if box_err > 0.02:
        messages.append(f"box ended {box_err * 100:.1f} cm from the goal slot {goal_events[-1][1].name!r}: goal not reached")
    return {
        "mode": "kinematic",
        "duration_s": duration,
        "goal_changes": len(goal_events) - 1,
        "goals": [{"time": te, "slot": g.name} for te, g in goal_events],
        "closed_chain_command_error_max_m": float(cp.max()) if cp.size else 0.0,
        "closed_chain_command_error_max_rad": float(cr.max()) if cr.size else 0.0,
        "closed_chain_position_error_max_m": float(ep.max()) if ep.size else 0.0,
        "closed_chain_rotation_error_max_rad": float(erot.max()) if erot.size else 0.0,
        "via_point_error_max_m": via_err,
        "box_final_position_error_m": box_err,
        "box_dropped": bool(box_err > 0.05),
        "joint_limit_violations": violations,
        "ik_tracking_error_max_m": float(max(track_l, track_r)),
        "nonfinite_joint_commands": nonfinite,
        "realtime_factor": float(duration / wall) if wall > 0 else float("inf"),
        "tick_latency_ms_p50": lat[50],
        "tick_latency_ms_p99": lat[99],
        "ticks": len(rows),
        "messages": messages,
    }


def compute_physical_summary(skill, stages, ik, rows, measured, leader_history, station, goal_events, scenario,
                             duration, wall, messages):
    """The kinematic summary, executed figures from the *measured* joints, and what only contact shows.

    Commanded figures (IK tracking, commanded closed chain, via-points) come
    from the IK's joint angles as in kinematic mode; the executed closed
    chain (``closed_chain_position_error_max_m`` / ``_rotation_error_max_rad``,
    during transport, vs the same ``T_obj``) and ``joint_limit_violations``
    from the plant's joint angles.  ``box_slip_max_m``: largest motion of the
    box's centre in the leader palm's measured frame while held, from where it
    sat at the grasp; ``box_tilt_max_rad``: largest angle of the box's z axis
    from the vertical while held and at the end; ``squeeze_force_n_*``: per
    tick the mean of the two palms' contact forces along the box's y axis,
    over the held ticks; ``box_dropped``: the box left the palms while held
    (> 3 cm from their midpoint) or did not end within 5 cm of the slot at its
    height.
    """
    from drake_lfd.coupling import closed_chain_error, grasp_transform_from_size
    from drake_lfd.se3 import pose7_to_matrix
    from drake_lfd.systems.lfd import rigid_transform_to_pose7

    t_meas, q_meas = measured.sample_times(), measured.data().T
    n = min(len(rows), len(t_meas))
    rows = rows[:n]
    summary = compute_summary(skill, stages, ik, rows, goal_events, scenario, duration, wall, messages, leader_history)
    executed = compute_summary(skill, stages, ik, [dict(r, q=q_meas[k]) for k, r in enumerate(rows)],
                               goal_events, scenario, duration, wall, [], leader_history)
    summary["mode"] = "physical"
    summary["commanded_joint_limit_violations"] = summary["joint_limit_violations"]
    summary["joint_limit_violations"] = executed["joint_limit_violations"]
    summary["palm_tracking_error_max_m"] = executed["ik_tracking_error_max_m"]
    # Which limit: positions, or velocities (30 Hz differences of the measured angles) and by how much.
    lo = np.concatenate([ik.limits["left"][0], ik.limits["right"][0]])
    hi = np.concatenate([ik.limits["left"][1], ik.limits["right"][1]])
    vmax = ik.joint_velocity_limits
    qm = q_meas[:n]
    dt = np.maximum(np.diff(t_meas[:n]), 1e-9)[:, None]
    summary["joint_position_limit_violations"] = int(np.sum(np.any((qm < lo - 1e-9) | (qm > hi + 1e-9), axis=1)))
    vfrac = (np.abs(np.diff(qm, axis=0)) / dt / vmax).max(axis=1)
    summary["joint_velocity_max_fraction_of_limit"] = float(vfrac.max())
    summary["joint_velocity_max_at_s"] = float(t_meas[1:n][np.argmax(vfrac)])
    q_cmd = np.array([r["q"] for r in rows])
    summary["commanded_joint_velocity_max_fraction_of_limit"] = float(
        (np.abs(np.diff(q_cmd, axis=0)) / dt / vmax).max())
    t = np.array([r["t"] for r in rows])
    ph = np.array([r.get("phase", r["t"]) for r in rows])
    box = np.array([r["box"] for r in rows])
    box[:, 3:] /= np.linalg.norm(box[:, 3:], axis=1, keepdims=True)  # the plant's quaternion drifts ~1e-6
    t_a, t_b = skill.hold_interval
    held = (ph >= t_a) & (ph <= t_b - 1.0 / 30)
    transport = (ph >= t_a + 1.0 / 15) & (ph <= t_b - 1.0 / 30)
    ex = [ik.tcp_poses(qi) for qi in q_meas[:n]]
    el = np.array([rigid_transform_to_pose7(e["left"]) for e in ex])
    er = np.array([rigid_transform_to_pose7(e["right"]) for e in ex])
    # Box in the leader palm's measured frame, and its distance from the palms' midpoint.
    X_1O_all = np.array([np.linalg.solve(pose7_to_matrix(el[k]), pose7_to_matrix(box[k]))
                         for k in np.flatnonzero(held)]).reshape(-1, 4, 4)
    X_1O = X_1O_all[:, :3, 3]
    # How far the box turned in the leader palm's frame since the grasp (pivoting in the grip).
    turn = (np.array([np.arccos(np.clip((np.trace(X_1O_all[0, :3, :3].T @ X[:3, :3]) - 1) / 2, -1, 1))
                      for X in X_1O_all]) if len(X_1O_all) else np.zeros(0))
    mid_gap = np.linalg.norm(box[held, :3] - 0.5 * (el[held, :3] + er[held, :3]), axis=1)
    slip_t = np.linalg.norm(X_1O - X_1O[0], axis=1) if len(X_1O) else np.zeros(0)

    def tilt(p):
        return float(np.arccos(np.clip(1 - 2 * (p[3] ** 2 + p[4] ** 2), -1, 1)))

    tilts = [tilt(b) for b in box[held]] + [tilt(box[-1])]
    ep, erot = closed_chain_error(el[transport], er[transport], stages.coupling.T_obj)
    # The palms stop at the faces where the box resists the squeeze: the chain closed through the faces.
    T_faces = grasp_transform_from_size(scenario.box.width, skill.leader_side, 0.0,
                                        np.deg2rad(scenario.grasp.palm_roll_deg))
    ep_faces, _ = closed_chain_error(el[transport], er[transport], T_faces)
    # Per-tick series over the hold, for --trace (plots and diagnosis).
    ep_all, er_all = closed_chain_error(el, er, stages.coupling.T_obj)
    series = {"t": t, "phase": ph, "held": held.astype(float), "transport": transport.astype(float),
              "closed_chain_m": ep_all, "closed_chain_rad": er_all,
              "slip_m": np.where(held, 0.0, np.nan), "tilt_rad": np.array([tilt(b) for b in box]),
              "box_x": box[:, 0], "box_y": box[:, 1], "box_z": box[:, 2]}
    series["slip_m"][held] = slip_t
    series["joint_speed_fraction"] = np.r_[0.0, vfrac][:len(t)]
    series["commanded_joint_speed_fraction"] = np.r_[0.0, (np.abs(np.diff(q_cmd, axis=0)) / dt / vmax).max(axis=1)][:len(t)]
    series["turn_in_palm_rad"] = np.where(held, 0.0, np.nan)
    series["turn_in_palm_rad"][held] = turn
    for i, axis in enumerate("xyz"):  # the slip's components in the leader palm's frame
        series[f"slip_{axis}_m"] = np.full(len(t), np.nan)
        if len(X_1O):
            series[f"slip_{axis}_m"][held] = X_1O[:, i] - X_1O[0, i]
    log = station.systems["squeeze_monitor"].log
    ts, sq, _ = log.arrays()
    ph_s = np.interp(ts, t, ph)
    in_hold = (ph_s >= t_a) & (ph_s <= t_b - 1.0 / 30)
    per_tick = sq[in_hold].mean(axis=1) if in_hold.any() else np.zeros(1)
    touched = sorted({name for k in np.flatnonzero(in_hold) for name in log.touching[k]
                      if name not in [m.name for m in scenario.fixed_models]})
    goal_final = goal_events[-1][1].goal_pose
    box_err = float(np.linalg.norm(box[-1, :3] - goal_final[:3]))
    left_palms = bool(mid_gap.size and mid_gap.max() > 0.03)
    dropped = bool(box[-1, 2] < goal_final[2] - 0.02 or box_err > 0.05 or left_palms)
    tt = t[transport]
    summary.update({
        "box_final_position_error_m": box_err,
        "box_slip_max_m": float(slip_t.max()) if slip_t.size else float("nan"),
        "box_slip_max_at_s": float(t[held][np.argmax(slip_t)]) if slip_t.size else float("nan"),
        "box_tilt_max_rad": float(max(tilts)),
        "box_turn_in_palms_max_rad": float(turn.max()) if turn.size else float("nan"),
        "box_palm_midpoint_offset_max_m": float(mid_gap.max()) if mid_gap.size else float("nan"),
        "box_touched_while_held": touched,
        "squeeze_force_n_mean": float(per_tick.mean()),
        "squeeze_force_n_max": float(per_tick.max()),
        "squeeze_force_n_min": float(per_tick.min()),
        "box_dropped": dropped,
        "closed_chain_position_error_max_m": float(ep.max()) if ep.size else 0.0,
        "closed_chain_rotation_error_max_rad": float(erot.max()) if erot.size else 0.0,
        "closed_chain_error_max_at_s": float(tt[np.argmax(ep)]) if ep.size else 0.0,
        "closed_chain_position_error_vs_faces_max_m": float(ep_faces.max()) if ep.size else 0.0,
        "contact_model": scenario.simulation.contact_model,
        "discrete_contact_approximation": scenario.simulation.discrete_contact_approximation,
        "time_step_s": scenario.simulation.time_step,
    })
    summary["_series"] = series
    if touched:
        messages.append(f"while held the box touched {', '.join(touched)}: the arms' path to the goal runs "
                        "into the box")
    if dropped:
        messages.append("the box was dropped: it left the palms or did not end at the slot")
    return summary


if __name__ == "__main__":
    sys.exit(main())
