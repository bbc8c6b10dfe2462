#!/usr/bin/env python3
"""Human-robot box transport on ADAM: the person's tracked hands lead, the robot follows on the closed chain.

The Diagram: hand source (ArUco markers in a video, or COCO-17 wrist keypoints
with depth) -> via-point safety filter -> box pose and palm targets from the
hands (eq. 9) -> one PalmFollower per palm: on every tick the approach GP
primitive (learned from the demonstration's approach, in the world frame on
the nominal box) is conditioned on the hand-given pre-grasp and grasp
via-points and a value anchor at the last command (eq. 10), on a clock that
runs at the filter's speed scale; from the grasp on the coupled via-point is
conditioned into a receding window and commanded -> dual-arm differential IK
-> ADAM station (kinematic) -> Meshcat.  See docs/human_robot_transport.md.

    drake-lfd synth-hands --out synth --duration 8 --hold-start 4 --long-occlusion 0.8
    python diagrams/human_robot_transport.py --source video --input synth/hands.avi \\
        --html out/transport.html --summary out/transport.json

The box size and the hands' grasps on it are read from ``synth.json`` beside
the input when it is there (the generator's defaults otherwise); the true hand
poses from ``truth_left.csv`` / ``truth_right.csv`` beside it, when present,
give ``hand_tracking_error_m``.

Summary keys (SI units): ``hand_tracking_error_m`` (mean, also ``_p95``/``_max``,
position of valid tracked hands vs truth), ``via_point_vs_truth_error_*`` (the
filtered via-points vs truth, including the holds), ``follower_error_max_m``
(palms, by forward kinematics of the joint angles, vs the coupled target they
were commanded towards, on ticks after the grasp with valid tracking; ``_any``
over every tick), ``closed_chain_position_error_max_m`` (follower palm vs
leader palm * T_obj after the grasp), ``frames_lost`` (frames with a hand
invalid), ``holds`` / ``stops`` / ``resumes`` (entries into those filter
modes), ``via_point_speed_max_m_s`` and the limit, ``realtime_factor``,
``tick_latency_ms_p50/p99`` (wall time per 30 Hz step of the whole diagram),
``vision_ms_p99``, ``lfd_latency_ms_p99``, ``stopped`` (no hand ever seen);
per follower ``*_adaptations_approach/_carry`` (adaptations, one a tick),
``*_adapter_via_error_max_m/_rad`` (each adaptation's trajectory at its via
times vs the via-points it was conditioned on), ``*_rate_limited_ticks``;
``command_speed_max_m_s`` / ``command_angular_speed_max_rad_s`` (palm
commands, tick to tick) and their limits, ``command_step_while_stopped_max_m``,
``follower_to_coupled_via_point_max_m`` (palms vs the coupled via-point of the
carry adaptation), ``stage_ms`` (p50/p99 per stage of the tick, wall; and
``tick_cpu``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

#: palm grasp: how far in from the box's near end the palms press its sides, m
PALM_INSET = 0.07


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=("video", "keypoints"), required=True, help="kind of hand input")
    ap.add_argument("--input", type=Path, required=True, help="video file (video) or keypoint CSV (keypoints)")
    ap.add_argument("--camera", default=None, help="camera YAML (default: models/cameras/adam_head_d435i.yaml)")
    ap.add_argument("--html", type=Path, default=None, help="write the Meshcat replay to this HTML file")
    ap.add_argument("--summary", type=Path, default=None, help="write the run's metrics to this JSON file")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the recording's)")
    ap.add_argument("--max-speed", type=float, default=0.5, help="via-point speed limit, m/s (default: %(default)s)")
    ap.add_argument("--max-angular-speed", type=float, default=0.8,
                    help="via-point angular speed limit, rad/s; at 1.5 the follower's IK lagged up to 19 mm in "
                         "catch-ups after occlusions (default: %(default)s)")
    ap.add_argument("--max-orientation-change", type=float, default=45.0,
                    help="largest via-point rotation from the start orientation, deg (default: %(default)s)")
    ap.add_argument("--hold-timeout", type=float, default=0.3,
                    help="seconds of lost tracking before the smooth stop (default: %(default)s)")
    ap.add_argument("--demo", default="box_demo", help="demonstration in models/demos (default: box_demo)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the GP hyperparameter search")
    ap.add_argument("--plot", type=Path, default=None,
                    help="write a figure of the run (follower error, speeds vs limits, filter mode) to this PNG")
    ap.add_argument("--no-meshcat", action="store_true", help="run without any visualization")
    ap.add_argument("--host", default="localhost", help="Meshcat host to bind (default: localhost)")
    ap.add_argument("--cv-threads", type=int, default=1,
                    help="OpenCV worker threads (default: %(default)s; on 2 cores its worker threads made the tick "
                         "wait: p99 21 ms with OpenCV's default against 10 ms with one)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from drake_lfd.errors import DrakeLfdError

    try:
        summary = run(args)
    except DrakeLfdError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for key in ("hand_tracking_error_m", "follower_error_max_m", "closed_chain_position_error_max_m", "frames_lost",
                "holds", "stops", "resumes", "via_point_speed_max_m_s", "realtime_factor", "tick_latency_ms_p99",
                "stopped"):
        if key in summary:
            print(f"  {key}: {summary[key]}")
    for msg in summary["messages"]:
        print(f"  note: {msg}")
    return 0


def _input_meta(path: Path):
    """Box size, box centre and hand grasps from synth.json beside the input, else the generator's defaults."""
    from drake_lfd.perception.synth import SynthConfig, hand_grasps

    meta_path = path.parent / "synth.json"
    if meta_path.exists():
        meta = json.loads(meta_path.read_text())
        c = meta["config"]
        cfg = SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in c.items()})
        return cfg, np.array([meta["X_box_left"], meta["X_box_right"]]), f"grasps from {meta_path.name}"
    cfg = SynthConfig()
    return cfg, np.array(hand_grasps(cfg)), "no synth.json beside the input: the generator's default box and grasps"


def _truth(path: Path):
    from drake_lfd.demos import load_demo

    tl, tr = path.parent / "truth_left.csv", path.parent / "truth_right.csv"
    if tl.exists() and tr.exists():
        a, b = load_demo(tl), load_demo(tr)
        return a.t, np.stack([a.values, b.values], axis=1)
    return None, None


def run(args) -> dict:
    import cv2

    if args.cv_threads < 0:
        raise SystemExit(f"--cv-threads: expected a count >= 0, got {args.cv_threads}")
    cv2.setNumThreads(args.cv_threads)
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, EventStatus
    from pydrake.systems.primitives import ConstantValueSource, LogVectorOutput

    from drake_lfd.coupling import palm_grasp_in_object
    from drake_lfd.demos import load_demo
    from drake_lfd.gp import PosePrimitive
    from drake_lfd.perception.camera import load_camera
    from drake_lfd.perception.safety import ViaPointSafetyFilter
    from drake_lfd.se3 import compose_pose7, relative_pose7
    from drake_lfd.systems.adam import models_dir
    from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators
    from drake_lfd.perception.follower import ApproachReplanner, CarryWindow, palm_speed_limits
    from drake_lfd.systems.hands import (CarryCommand, HandMarkers, HandSafetyFilterSystem, HandSourceSystem,
                                         HumanLedGraspTargets, LatchEvery, PalmFollower, PhaseClock,
                                         add_transport_station)
    from drake_lfd.systems.lfd import (TICK_HZ, LatencyLog, ViaPoses, pose7_to_rigid_transform,
                                       rigid_transform_to_pose7)
    from drake_lfd.systems.scenario import load_scenario
    from drake_lfd.trajectory import PoseTrajectory

    messages = []
    camera = load_camera(args.camera)
    cfg, X_B_hands, note = _input_meta(args.input)
    messages.append(note)
    if args.source == "video":
        from drake_lfd.perception.aruco import ArucoHandTracker, VideoHandSource

        source = VideoHandSource(args.input, ArucoHandTracker(camera, cfg.marker_length, cfg.marker_ids,
                                                              cfg.dictionary))
        length = source.frame_count / source.fps
    else:
        from drake_lfd.perception.keypoints import KeypointHandSource

        box0 = np.r_[cfg.box_center, 0, 0, 0, 1.0]
        q_nominal = np.array([compose_pose7(box0, X_B_hands[k])[3:] for k in range(2)])
        source = KeypointHandSource(args.input, camera, nominal_orientation=q_nominal)
        length = float(source.data["time"][-1]) + 1.0 / TICK_HZ
    duration = args.duration if args.duration is not None else length

    # The scene: ADAM and the box, nothing else (the person stands where the furniture was).
    scenario = load_scenario(None)
    scenario.fixed_models = []
    scenario.box.size = [float(v) for v in cfg.box_size]
    X_WB0 = np.r_[cfg.box_center, 0, 0, 0, 1.0]
    press = scenario.grasp.press_depth
    inset = np.r_[-(0.5 * cfg.box_size[0] - PALM_INSET), 0, 0, 0, 0, 0, 1.0]
    X_B_palm = {s: compose_pose7(inset, palm_grasp_in_object(s, cfg.box_size[1], press)) for s in ("left", "right")}
    T_obj = relative_pose7(X_B_palm["left"], X_B_palm["right"])

    # The approach primitive of each palm: its demonstrated approach (up to the lift) relative to its
    # grasp, placed on the nominal grasp target (the box where the person is expected to present it),
    # in the world frame.  The hands' via-points condition it there, every tick (eq. 10).
    demo_dir = models_dir() / "demos"
    left, right = load_demo(demo_dir / f"{args.demo}_left.csv"), load_demo(demo_dir / f"{args.demo}_right.csv")
    t_pre, t_grasp = left.phase_span("approach")[1], left.phase_span("lift")[0]
    m = left.t <= t_grasp + 1e-9
    g = int(np.flatnonzero(m)[-1])
    rel = {"leader": relative_pose7(left.values[g], left.values[m]),
           "follower": relative_pose7(right.values[g], right.values[m])}
    target0 = {"leader": compose_pose7(X_WB0, X_B_palm["left"]), "follower": compose_pose7(X_WB0, X_B_palm["right"])}
    t0 = time.perf_counter()
    prims = {r: PosePrimitive.fit(left.t[m], compose_pose7(np.broadcast_to(target0[r], rel[r].shape), rel[r]),
                                  seed=args.seed) for r in ("leader", "follower")}
    messages.append(f"approach primitives from '{args.demo}' (0..{t_grasp:.2f} s, world frame on the nominal box), "
                    f"fit {time.perf_counter() - t0:.1f} s")
    via_times = np.array([0.0, t_pre, t_grasp])
    t_grid = np.unique(np.r_[np.arange(0.0, t_grasp, 1.0 / TICK_HZ), via_times])
    i_pre = int(np.argmin(np.abs(left.t[m] - t_pre)))
    # Later via-poses in the grasp frame: the demonstrated pre-grasp, and the grasp itself (identity).
    via_rel = np.array([[rel[r][i_pre], [0, 0, 0, 0, 0, 0, 1.0]] for r in ("leader", "follower")])

    nominal_hands = np.array([compose_pose7(X_WB0, X_B_hands[k]) for k in range(2)])
    # Start where the demonstration started relative to its grasp, for the nominal box.
    want = {"left": compose_pose7(target0["leader"], rel["leader"][0]),
            "right": compose_pose7(target0["follower"], rel["follower"][0])}
    helper = DualArmDiffIK(scenario.initial_arm_q.q())
    q0 = scenario.initial_arm_q.q()
    desired = {s_: pose7_to_rigid_transform(want[s_]) for s_ in ("left", "right")}
    for _ in range(400):
        q0, _st = helper.step(q0, desired)
    X0 = helper.tcp_poses(q0)
    starts = np.array([rigid_transform_to_pose7(X0["left"]), rigid_transform_to_pose7(X0["right"])])
    miss = max(np.linalg.norm(starts[0, :3] - want["left"][:3]), np.linalg.norm(starts[1, :3] - want["right"][:3]))
    messages.append(f"start posture: the demonstrated start relative to the grasp, reached to {miss * 1e3:.1f} mm")
    filt = ViaPointSafetyFilter(nominal_hands, max_speed=args.max_speed, max_angular_speed=args.max_angular_speed,
                                max_orientation_change=np.deg2rad(args.max_orientation_change),
                                hold_timeout=args.hold_timeout)

    # The palms' coupled via-points move at most this fast when the hands obey the filter's limits;
    # the followers' commands are held to the same limits.
    limits = palm_speed_limits(filt.max_speed, filt.max_angular_speed, X_B_hands, [X_B_palm["left"], X_B_palm["right"]])
    builder = DiagramBuilder()
    latency = LatencyLog()
    src = builder.AddNamedSystem("hand_source", HandSourceSystem(source))
    safety = builder.AddNamedSystem("safety_filter", HandSafetyFilterSystem(filt))
    targets = builder.AddNamedSystem("grasp_targets", HumanLedGraspTargets(X_B_hands, X_B_palm["left"], T_obj,
                                                                          via_times, starts, via_rel))
    clock = builder.AddNamedSystem("phase_clock", PhaseClock())
    followers = {}
    for k, r in enumerate(("leader", "follower")):
        replanner = ApproachReplanner(prims[r], via_times, t_grid)
        carry = CarryWindow(prims[r].gmp.kernel, prims[r].gmp.hyperparameters, 1.0 / TICK_HZ)
        followers[r] = builder.AddNamedSystem(f"{r}_follower", PalmFollower(
            replanner, carry, starts[k], r, latency, max_speed=limits[0], max_angular_speed=limits[1]))
    command = builder.AddNamedSystem("carry_command", CarryCommand(t_grasp))
    ik = builder.AddSystem(DualArmDiffIKIntegrators(q0, plant=helper.plant))
    station = add_transport_station(builder, scenario, X_WB0, holder="left")
    builder.Connect(src.GetOutputPort("observation"), safety.GetInputPort("observation"))
    builder.Connect(safety.GetOutputPort("status"), targets.GetInputPort("status"))
    builder.Connect(safety.GetOutputPort("speed_scale"), clock.GetInputPort("speed_scale"))
    for r in ("leader", "follower"):
        builder.Connect(targets.GetOutputPort(f"{r}_via_poses"), followers[r].GetInputPort("via_poses"))
        builder.Connect(targets.GetOutputPort(f"{r}_target"), followers[r].GetInputPort("target"))
        builder.Connect(clock.GetOutputPort("phase"), followers[r].GetInputPort("phase"))
        builder.Connect(followers[r].GetOutputPort("command"), command.GetInputPort(f"{r}_command"))
    builder.Connect(clock.GetOutputPort("phase"), command.GetInputPort("phase"))
    builder.Connect(command.GetOutputPort("left_pose_desired"), ik.GetInputPort("left_pose_desired"))
    builder.Connect(command.GetOutputPort("right_pose_desired"), ik.GetInputPort("right_pose_desired"))
    builder.Connect(ik.GetOutputPort("arm_positions"), station.arm_positions_input)
    builder.Connect(command.GetOutputPort("grasped"), station.GetInputPort("grasped"))
    q_log = LogVectorOutput(ik.GetOutputPort("arm_positions"), builder, 1.0 / TICK_HZ)

    meshcat = visualizer = None
    if not args.no_meshcat:
        from pydrake.geometry import Meshcat, MeshcatParams, MeshcatVisualizer, MeshcatVisualizerParams, Role

        from drake_lfd.systems.replay import TrajectoryDrawer

        params = MeshcatParams()
        params.host = args.host
        meshcat = Meshcat(params)
        vis_params = MeshcatVisualizerParams()
        vis_params.publish_period = 1.0 / TICK_HZ
        vis_params.role = Role.kIllustration
        visualizer = MeshcatVisualizer.AddToBuilder(builder, station.GetOutputPort("query_object"), meshcat, vis_params)
        meshcat.SetCameraPose(np.array([1.4, -1.1, 1.5]), np.array([0.5, 0.0, 0.8]))
        markers = builder.AddNamedSystem("hand_markers", HandMarkers(meshcat, visualizer))
        builder.Connect(src.GetOutputPort("observation"), markers.GetInputPort("observation"))
        for r in ("leader", "follower"):
            builder.Connect(targets.GetOutputPort(f"{r}_target"), markers.GetInputPort(f"{r}_target"))
        drawer = builder.AddNamedSystem("trajectory_drawer", TrajectoryDrawer(meshcat, visualizer))
        for r in ("leader", "follower"):
            # Re-adapted every tick; the replay shows them at 5 Hz (a new mesh per tick would bloat it).
            nominal = builder.AddNamedSystem(f"{r}_nominal", ConstantValueSource(AbstractValue.Make(
                PoseTrajectory(t_grid, followers[r].replanner.prior, 0, label=f"{r} nominal"))))
            traj_latch = builder.AddNamedSystem(f"{r}_trajectory_latch", LatchEvery(
                PoseTrajectory(t_grid, followers[r].replanner.prior, -1)))
            via_latch = builder.AddNamedSystem(f"{r}_via_latch", LatchEvery(
                ViaPoses(-1, np.zeros(0), np.zeros((0, 7)))))
            builder.Connect(followers[r].GetOutputPort("trajectory"), traj_latch.GetInputPort("u"))
            builder.Connect(targets.GetOutputPort(f"{r}_via_poses"), via_latch.GetInputPort("u"))
            builder.Connect(nominal.get_output_port(), drawer.GetInputPort(f"{r}_nominal"))
            builder.Connect(traj_latch.GetOutputPort("y"), drawer.GetInputPort(f"{r}_trajectory"))
            builder.Connect(via_latch.GetOutputPort("y"), drawer.GetInputPort(f"{r}_via_poses"))

    diagram = builder.Build()
    diagram.set_name("human_robot_transport")
    simulator = Simulator(diagram)
    ik.initialize(simulator.get_mutable_context(), diagram)
    step_wall, step_cpu = [], []
    last = [time.perf_counter(), time.process_time()]

    def monitor(context):
        now, cpu = time.perf_counter(), time.process_time()
        step_wall.append((now - last[0]) * 1e3)
        step_cpu.append((cpu - last[1]) * 1e3)  # all threads of the process (OpenCV's too)
        last[0], last[1] = now, cpu
        return EventStatus.Succeeded()

    if visualizer is not None:
        visualizer.StartRecording(False)
    simulator.Initialize()
    simulator.set_monitor(monitor)
    print(f"simulating {duration:.2f} s at 30 Hz ...", file=sys.stderr, flush=True)
    import gc

    # The set-up's objects (plants, the fitted primitives, OpenCV) are collected and frozen
    # now: a collection in the loop then traverses only what the ticks allocate, instead of
    # pausing a tick for tens of ms to walk the whole heap.
    gc.collect()
    gc.freeze()
    w0 = time.perf_counter()
    last[0], last[1] = w0, time.process_time()
    try:
        simulator.AdvanceTo(duration)
    finally:
        gc.unfreeze()
    wall = time.perf_counter() - w0
    if visualizer is not None:
        visualizer.StopRecording()
        visualizer.PublishRecording()

    summary = compute_summary(args, src, safety, command, ik, q_log.FindLog(simulator.get_context()), T_obj,
                              duration, wall, step_wall, latency, messages, filt, followers, limits)
    summary["stage_ms"] = stage_times(source, src, safety, latency, step_wall)
    sc = np.array(step_cpu[1:] or [0.0])
    summary["stage_ms"]["tick_cpu"] = {"p50": float(np.percentile(sc, 50)), "p99": float(np.percentile(sc, 99)),
                                       "n": int(sc.size)}
    if args.html is not None and meshcat is not None:
        args.html.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.html.with_suffix(args.html.suffix + ".tmp")
        tmp.write_text(meshcat.StaticHtml())
        tmp.replace(args.html)
        print(f"wrote {args.html}", file=sys.stderr)
    if args.plot is not None:
        plot_run(args.plot, safety, command, ik, q_log.FindLog(simulator.get_context()), limits, summary)
        print(f"wrote {args.plot}", file=sys.stderr)
    if args.summary is not None:
        args.summary.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.summary.with_suffix(args.summary.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=2))
        tmp.replace(args.summary)
        print(f"wrote {args.summary}", file=sys.stderr)
    return summary


def plot_run(path: Path, safety, command, ik, q_log, limits, summary):
    """Three panels over time: palm error vs the commanded coupled via-point, via-point and command
    speeds vs their limits, the filter's mode and speed scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drake_lfd.systems.lfd import TICK_HZ, rigid_transform_to_pose7

    t_q, q = q_log.sample_times(), q_log.data().T
    ticks = np.round(t_q * TICK_HZ).astype(int)
    fk = [ik.tcp_poses(qi) for qi in q]
    palms = np.array([[rigid_transform_to_pose7(f["left"]), rigid_transform_to_pose7(f["right"])] for f in fk])
    err_t, err = [], []
    for j in range(1, len(ticks)):
        cmd = command.log.get(int(ticks[j - 1]))
        if cmd is not None:
            err_t.append(t_q[j])
            err.append([np.linalg.norm(palms[j, 0, :3] - cmd[0][:3]), np.linalg.norm(palms[j, 1, :3] - cmd[1][:3])])
    err = np.array(err) * 1e3
    hist = safety.history
    ft = np.array([h.time for h in hist])
    fp = np.array([h.poses for h in hist])
    vs = np.linalg.norm(np.diff(fp[..., :3], axis=0), axis=2).max(axis=1) * TICK_HZ
    ct = sorted(command.log)
    cp = np.array([[command.log[k][0][:3], command.log[k][1][:3]] for k in ct])
    cs = np.linalg.norm(np.diff(cp, axis=0), axis=2).max(axis=1) * TICK_HZ
    fig, ax = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    grasp = summary.get("grasp_time_s")
    ax[0].plot(err_t, err[:, 0], label="left palm (leader)")
    ax[0].plot(err_t, err[:, 1], label="right palm (follower)")
    ax[0].axhline(10.0, color="r", ls="--", lw=1, label="1 cm")
    ax[0].set_ylabel("palm vs command, mm")
    ax[0].legend(loc="upper right", fontsize=8)
    ax[1].plot(ft[1:], vs, label="hand via-points (filter)")
    ax[1].plot(np.array(ct[1:]) / TICK_HZ, cs, label="palm commands")
    ax[1].axhline(safety.filter.max_speed, color="C0", ls="--", lw=1, label="hand limit")
    ax[1].axhline(limits[0], color="C1", ls="--", lw=1, label="palm limit")
    ax[1].set_ylabel("speed, m/s")
    ax[1].legend(loc="upper right", fontsize=8)
    modes = ["waiting", "tracking", "holding", "stopping", "stopped"]
    ax[2].step(ft, [modes.index(h.mode) for h in hist], where="post", label="filter mode")
    ax2 = ax[2].twinx()
    ax2.plot(ft, [h.speed_scale for h in hist], color="C2", label="speed scale")
    ax2.set_ylabel("speed scale")
    ax[2].set_yticks(range(len(modes)), modes)
    ax[2].set_xlabel("time, s")
    for a in ax:
        if grasp is not None:
            a.axvline(grasp, color="k", lw=0.8, ls=":")
    ax[0].set_title(f"human-robot transport, {summary['source']}: {summary['frames_lost']} of {summary['frames']} "
                    f"frames lost; grasp at {grasp} s (dotted)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def stage_times(source, src, safety, latency, step_wall) -> dict:
    """p50 / p99 wall time (ms) per stage of the tick; ``ik_station_rest`` is the tick minus the Python stages
    (the C++ differential IK, the kinematic station, the framework's own work)."""
    per = {}
    if hasattr(source, "decode_ms"):
        per["decode"] = np.array(source.decode_ms[:len(source.track_ms)])
        per["track"] = np.array(source.track_ms)
    else:
        per["keypoint_row"] = np.array(src.frame_ms[1:])
    per["filter"] = np.array(safety.step_ms)
    for stage in ("leader_adapter", "follower_adapter"):
        per[stage] = np.array(list(latency.per_stage.get(stage, {}).values())) * 1e3
    per["tick"] = np.array(step_wall[1:])
    n = min(v.size for v in per.values())
    if n:
        per["ik_station_rest"] = per["tick"][:n] - sum(v[:n] for k, v in per.items() if k != "tick")
    return {k: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "n": int(v.size)}
            for k, v in per.items() if v.size}


def _transitions(modes, into):
    return int(sum(1 for a, b in zip(modes[:-1], modes[1:]) if b == into and a != into))


def adapter_metrics(followers, command, hist, limits) -> dict:
    """How exactly each tick's adaptation met its via-points, and how far the command moved per tick."""
    from drake_lfd.se3 import rotation_angle_between
    from drake_lfd.systems.lfd import TICK_HZ

    out = {}
    for r, f in followers.items():
        ep, ea, n = 0.0, 0.0, {"approach": 0, "carry": 0}
        for a in f.history:
            idx = [int(np.argmin(np.abs(a.times - t))) for t in a.via_times]
            P = a.trajectory[idx]
            ep = max(ep, float(np.abs(P[:, :3] - a.via_poses[:, :3]).max(initial=0.0)))
            ea = max(ea, float(rotation_angle_between(P[:, 3:], a.via_poses[:, 3:]).max(initial=0.0)))
            n[a.mode] += 1
        out[f"{r}_adaptations_approach"] = n["approach"]
        out[f"{r}_adaptations_carry"] = n["carry"]
        out[f"{r}_rate_limited_ticks"] = int(sum(a.limited for a in f.history))
        out[f"{r}_adapter_via_error_max_m"] = ep
        out[f"{r}_adapter_via_error_max_rad"] = ea
    out["adaptations_per_tick"] = float(np.mean([len(f.history) for f in followers.values()]) /
                                        max(len(command.log), 1))
    ticks = sorted(command.log)
    cmd = np.array([[command.log[k][0], command.log[k][1]] for k in ticks]) if ticks else np.zeros((0, 2, 7))
    if len(ticks) > 1:
        dt = np.diff(np.array(ticks)) / TICK_HZ
        sp = np.linalg.norm(np.diff(cmd[..., :3], axis=0), axis=2) / dt[:, None]
        an = rotation_angle_between(cmd[1:, :, 3:], cmd[:-1, :, 3:]) / dt[:, None]
        out["command_speed_max_m_s"] = float(sp.max())
        out["command_angular_speed_max_rad_s"] = float(an.max())
        modes = {int(round(h.time * TICK_HZ)): h.mode for h in hist}
        # A command held while stopped: the step into each tick whose previous tick was already stopped.
        held = [float(np.abs(cmd[j + 1, :, :3] - cmd[j, :, :3]).max()) for j in range(len(ticks) - 1)
                if modes.get(ticks[j] - 1) == "stopped" and modes.get(ticks[j]) == "stopped"]
        out["command_step_while_stopped_max_m"] = max(held) if held else None
    out["command_speed_limit_m_s"], out["command_angular_speed_limit_rad_s"] = limits
    return out


def compute_summary(args, src, safety, command, ik, q_log, T_obj, duration, wall, step_wall, latency, messages,
                    filt, followers=None, limits=(np.inf, np.inf)) -> dict:
    from drake_lfd.coupling import closed_chain_error
    from drake_lfd.se3 import rotation_angle_between
    from drake_lfd.systems.lfd import TICK_HZ, rigid_transform_to_pose7

    obs = src.observations
    t_truth, truth = _truth(args.input)
    out = {"source": args.source, "duration_s": duration, "frames": len(obs)}
    valid = np.array([o.valid for o in obs]) if obs else np.zeros((0, 2), bool)
    out["frames_lost"] = int((~valid.all(axis=1)).sum()) if obs else 0
    out["frames_valid_both"] = int(valid.all(axis=1).sum()) if obs else 0
    out["stopped"] = bool(len(obs) == 0 or not valid.any())
    if out["stopped"]:
        messages.append(f"no hand was ever detected in {len(obs)} frames: the robot stayed where it started "
                        "(a reported stop)")
    hist = safety.history
    fpos = np.array([h.poses for h in hist])
    ft = np.array([h.time for h in hist])
    fvalid = np.array([h.valid for h in hist])
    if truth is not None and obs:
        frame_t = np.array([o.time for o in obs])
        idx = np.clip(np.searchsorted(t_truth, frame_t - 1e-9), 0, len(t_truth) - 1)
        P = np.array([o.poses for o in obs])
        e = np.linalg.norm(P[..., :3] - truth[idx, :, :3], axis=2)[valid]
        out["hand_tracking_error_m"] = float(e.mean()) if e.size else float("nan")
        out["hand_tracking_error_p95_m"] = float(np.percentile(e, 95)) if e.size else float("nan")
        out["hand_tracking_error_max_m"] = float(e.max()) if e.size else float("nan")
        if args.source == "video" and e.size:
            a = rotation_angle_between(P[..., 3:], truth[idx, :, 3:])[valid]
            out["hand_tracking_rotation_error_mean_rad"] = float(a.mean())
            out["hand_tracking_rotation_error_max_rad"] = float(a.max())
        ti = np.clip(np.searchsorted(t_truth, ft - 1e-9), 0, len(t_truth) - 1)
        ev = np.linalg.norm(fpos[..., :3] - truth[ti, :, :3], axis=2).max(axis=1)
        out["via_point_vs_truth_error_mean_m"] = float(ev[fvalid].mean()) if fvalid.any() else float("nan")
        out["via_point_vs_truth_error_max_m"] = float(ev[fvalid].max()) if fvalid.any() else float("nan")
    else:
        out["hand_tracking_error_m"] = None
        messages.append("no truth files beside the input: hand_tracking_error_m not computed")
    modes = [h.mode for h in hist]
    out["holds"] = _transitions(modes, "holding")
    out["stops"] = _transitions(modes, "stopping")
    out["resumes"] = int(sum(1 for a, b in zip(modes[:-1], modes[1:]) if a in ("stopping", "stopped")
                             and b == "tracking"))
    dt = np.maximum(np.diff(ft), 1e-9)
    sp = np.linalg.norm(np.diff(fpos[..., :3], axis=0), axis=2).max(axis=1) / dt if len(ft) > 1 else np.zeros(1)
    ang = rotation_angle_between(fpos[1:, :, 3:], fpos[:-1, :, 3:]).max(axis=1) / dt if len(ft) > 1 else np.zeros(1)
    out["via_point_speed_max_m_s"] = float(sp.max())
    out["via_point_speed_limit_m_s"] = filt.max_speed
    out["via_point_angular_speed_max_rad_s"] = float(ang.max())
    out["via_point_angular_speed_limit_rad_s"] = filt.max_angular_speed
    out["speed_scale_min_after_start"] = float(min([h.speed_scale for h in hist if h.time > 1.0] or [1.0]))

    t_q = q_log.sample_times()
    q = q_log.data().T
    out["nonfinite_joint_commands"] = bool(not np.all(np.isfinite(q)))
    lo = np.concatenate([ik.limits["left"][0], ik.limits["right"][0]])
    hi = np.concatenate([ik.limits["left"][1], ik.limits["right"][1]])
    out["joint_limit_violations"] = int(np.sum(np.any((q < lo - 1e-9) | (q > hi + 1e-9), axis=1)))
    fk = [ik.tcp_poses(qi) for qi in q]
    el = np.array([rigid_transform_to_pose7(f["left"]) for f in fk])
    er = np.array([rigid_transform_to_pose7(f["right"]) for f in fk])
    ticks = np.round(t_q * TICK_HZ).astype(int)
    valid_at = {int(round(h.time * TICK_HZ)): h.valid for h in hist}
    # The joint angles logged at tick k are the IK's answer to the command of tick k-1.
    err_valid, err_all, grasped_rows, err_cv = [], [], [], []
    carry_via = {}
    if followers is not None:
        # The coupled via-point each follower's carry adaptation was conditioned on, per tick.
        for a, b in zip(followers["leader"].history, followers["follower"].history):
            if a.mode == "carry" and a.tick == b.tick:
                carry_via[a.tick] = (a.via_poses[-1], b.via_poses[-1])
    for j in range(1, len(ticks)):
        cmd = command.log.get(int(ticks[j - 1]))
        if cmd is None:
            continue
        e = max(np.linalg.norm(el[j, :3] - cmd[0][:3]), np.linalg.norm(er[j, :3] - cmd[1][:3]))
        grasped = cmd[2] >= command.t_grasp - 1e-9
        err_all.append(e)
        if grasped:
            grasped_rows.append(j)
            if valid_at.get(int(ticks[j - 1]), False):
                err_valid.append(e)
                cv = carry_via.get(int(ticks[j - 1]))
                if cv is not None:
                    err_cv.append(max(np.linalg.norm(el[j, :3] - cv[0][:3]), np.linalg.norm(er[j, :3] - cv[1][:3])))
    out["follower_error_max_m"] = float(max(err_valid)) if err_valid else None
    out["follower_error_p99_m"] = float(np.percentile(err_valid, 99)) if err_valid else None
    out["follower_error_max_any_m"] = float(max(err_all)) if err_all else None
    out["follower_to_coupled_via_point_max_m"] = float(max(err_cv)) if err_cv else None
    g = np.array(grasped_rows, int)
    cp, cr = closed_chain_error(el[g], er[g], T_obj) if g.size else (np.zeros(0), np.zeros(0))
    out["closed_chain_position_error_max_m"] = float(cp.max()) if cp.size else None
    out["closed_chain_rotation_error_max_rad"] = float(cr.max()) if cr.size else None
    out["grasp_time_s"] = float(t_q[g[0]]) if g.size else None
    out["grasped_ticks"] = int(g.size)
    if followers is not None:
        out.update(adapter_metrics(followers, command, hist, limits))
    out["realtime_factor"] = float(duration / wall) if wall > 0 else float("inf")
    sw = np.array(step_wall[1:] or [0.0])
    out["tick_latency_ms_p50"] = float(np.percentile(sw, 50))
    out["tick_latency_ms_p99"] = float(np.percentile(sw, 99))
    fm = np.array(src.frame_ms or [0.0])
    out["vision_ms_p50"] = float(np.percentile(fm, 50))
    out["vision_ms_p99"] = float(np.percentile(fm, 99))
    lat = latency.percentiles_ms((50, 99))
    out["lfd_latency_ms_p99"] = lat[99]
    if out["follower_error_max_m"] is not None and out["follower_error_max_m"] > 0.01:
        messages.append(f"the follower was {out['follower_error_max_m'] * 1e3:.1f} mm from its coupled target at "
                        "worst while tracking (the IK saturated: reach or joint speed)")
    out["messages"] = messages
    return out


if __name__ == "__main__":
    sys.exit(main())
