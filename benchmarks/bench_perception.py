"""Benchmark of the perception layer: ArUco hand tracking + safety filter on 640x480 frames.

Generates a synthetic carry (``drake-lfd synth-hands`` defaults: 6 s, 30 fps,
10 % dropped frames, 10 % short occlusions, plus a long occlusion), then
measures per frame, on at most 2 cores (CPU affinity and OpenCV threads):

* decode: reading a frame from the MJPG video,
* track: ``cv2.aruco`` detection of both markers + IPPE ``solvePnP`` + world pose,
* filter: one step of the via-point safety filter,
* keypoints: one keypoint-file row to two world wrist positions,

and the tracking error against the true hand poses.  With ``--loop`` it also
runs the whole human-robot transport diagram (vision + filter + LfD + IK +
kinematic station, no Meshcat) on a 9 s synthetic carry, ``--loop-repeat``
times per source, and prints per-stage p50 / p99 wall times next to the
33.3 ms budget of a 30 Hz tick, and ticks/s: the 30 Hz target of the issue is
for that loop.  The loop runs the fused pipeline (both hands -> one box pose)
and, alternating with it in the same run, the previous per-hand one, so the
two are timed under the same load.

For the video source it then states the issue's bound and its verdict, on
wall time and on CPU time (the simulator thread's): the whole tick's p50
against 1.5 x (the vision floor + the IK's own cost) and its p99 against the
33.3 ms budget.  The vision floor is OpenCV's own decode + ``detectMarkers``
+ ``solvePnP`` on the loop's own video, frame by frame, alone; the IK's own
cost is Drake's C++ dual-arm differential IK alone on fixed targets; both are
measured in every round, between the transport runs, under the same load.
The tick's video source decodes MJPG frames straight to grey; beside the
issue's floor (a colour decode converted to grey) the table prints the floor
with that decode and the tick's ratio to the bound on it.
It also prints the load average, the CPU the process's other threads
(OpenBLAS, OpenCV, FFmpeg workers) spent during the runs, and how often the
tick's thread was preempted: on a shared machine wall time minus CPU time is
the time the tick waited for a core.

Usage::

    python benchmarks/bench_perception.py [--duration 6] [--repeat 3] [--cores 2] [--loop [--loop-repeat 3]]
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import threading
import time

import cv2
import numpy as np

from drake_lfd.demos import load_demo
from drake_lfd.perception.aruco import ArucoHandTracker, aruco_dictionary, open_video
from drake_lfd.perception.camera import load_camera
from drake_lfd.perception.keypoints import KeypointHandSource
from drake_lfd.perception.safety import ViaPointSafetyFilter
from drake_lfd.perception.synth import SynthConfig, write_synthetic
from drake_lfd.se3 import rotation_angle_between


def _row(name, ms):
    ms = np.asarray(ms)
    return f"| {name:<28} | {ms.mean():7.3f} | {np.percentile(ms, 50):7.3f} | {np.percentile(ms, 99):7.3f} | " \
           f"{1000.0 / ms.mean():9.1f} |"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--repeat", type=int, default=3, help="passes over the frames for the timings")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--cv-threads", type=int, default=1,
                    help="OpenCV threads, for the frames and the loop (default: the transport's own default)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--loop-repeat", type=int, default=3, help="runs of the whole loop per source")
    ap.add_argument("--loop", action="store_true",
                    help="also time the whole transport diagram (vision + LfD + IK), source video and keypoints")
    args = ap.parse_args(argv)

    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, cpus)
    cv2.setNumThreads(args.cv_threads)
    camera = load_camera()
    config = SynthConfig(duration=args.duration, seed=args.seed, drop_fraction=0.1, occlusion_fraction=0.1,
                         long_occlusion=0.8)
    with tempfile.TemporaryDirectory() as tmp:
        out = write_synthetic(tmp, config, camera, progress=None)
        truth = np.stack([load_demo(out.truth_left).values, load_demo(out.truth_right).values], axis=1)
        cap, fps, _ = open_video(out.video)
        frames, t_decode = [], []
        while True:
            t0 = time.perf_counter()
            ok, img = cap.read()
            t1 = time.perf_counter()
            if not ok:
                break
            frames.append(img)
            t_decode.append((t1 - t0) * 1e3)
        cap.release()
        kp_source = KeypointHandSource(out.keypoints, camera, nominal_orientation=truth[0, :, 3:])
        t_kp, kp_obs = [], []
        for i in range(len(kp_source)):
            t0 = time.perf_counter()
            kp_obs.append(kp_source.observation(i))
            t_kp.append((time.perf_counter() - t0) * 1e3)

    tracker = ArucoHandTracker(camera, config.marker_length, config.marker_ids, config.dictionary)
    # The vision floor: OpenCV's own detection and PnP on the same frames, alone (no validation, no
    # disambiguation, no world pose), frame by frame alternating with the tracker (the same load on both).
    floor_detector = cv2.aruco.ArucoDetector(aruco_dictionary(config.dictionary), _subpix_params())
    h = 0.5 * config.marker_length
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
    t_track, t_filter, t_total, t_floor = [], [], [], []
    for _ in range(args.repeat):
        tracker.reset()
        filt = ViaPointSafetyFilter(truth[0])
        obs = []
        for i, frame in enumerate(frames):
            # A fresh copy for each side (untimed): a frame held since decoding may have been paged out
            # by the VM, and whichever side touched it first would pay for bringing it back.
            img = frame.copy()
            t0 = time.perf_counter()
            o = tracker.track(img, i / fps, i)
            t1 = time.perf_counter()
            filt.step(o.time, o.poses, o.valid)
            t2 = time.perf_counter()
            obs.append(o)
            t_track.append((t1 - t0) * 1e3)
            t_filter.append((t2 - t1) * 1e3)
            t_total.append(t_decode[i] + (t2 - t0) * 1e3)
            img = frame.copy()
            t0 = time.perf_counter()
            corners, ids, _ = floor_detector.detectMarkers(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
            for c in corners:
                cv2.solvePnP(obj, c.reshape(4, 1, 2).astype(np.float64), camera.K, camera.distortion,
                             flags=cv2.SOLVEPNP_IPPE_SQUARE)
            t_floor.append((time.perf_counter() - t0) * 1e3)

    n = len(frames)
    lost = np.stack([out.events["occluded_left"], out.events["occluded_right"]], 1) | out.events["dropped"][:, None]
    print(f"perception benchmark: {n} frames of {camera.width}x{camera.height} at {fps:g} fps, "
          f"{int(lost.any(axis=1).sum())} frames with a hand lost ({100 * lost.any(axis=1).mean():.0f} %), "
          f"{len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else '?'} core(s), "
          f"OpenCV {cv2.__version__} threads {cv2.getNumThreads()}, {args.repeat} passes")
    print()
    print("| stage                        | mean ms |  p50 ms |  p99 ms | frames/s  |")
    print("|------------------------------|---------|---------|---------|-----------|")
    print(_row("decode (MJPG)", t_decode))
    print(_row("track (ArUco + PnP, 2 hands)", t_track))
    both = np.tile(~lost.any(axis=1), args.repeat)
    print(_row("track, both markers visible", np.asarray(t_track)[both]))
    print(_row("filter (2 hands)", t_filter))
    print(_row("decode + track + filter", t_total))
    print(_row("floor: OpenCV detect + PnP", t_floor))
    vision_floor = np.asarray(t_decode * args.repeat) + np.asarray(t_floor)
    print(_row("floor: decode + detect + PnP", vision_floor))
    print(f"\ntrack / its floor: {np.median(t_track) / np.median(t_floor):.2f} (p50), "
          f"{np.percentile(t_track, 99) / np.percentile(t_floor, 99):.2f} (p99)")
    print(_row("keypoint row -> 2 wrists", t_kp))
    print()
    print("| source   | hand  | valid / clean frames | pos mean mm | pos p95 mm | pos max mm | ang mean deg | ang max deg |")
    print("|----------|-------|----------------------|-------------|------------|------------|--------------|-------------|")
    for name, ob in (("aruco", obs[-n:]), ("keypoint", kp_obs)):
        for k, hand in enumerate(("left", "right")):
            v = np.array([o.valid[k] for o in ob])
            P = np.array([o.poses[k] for o in ob])
            e = np.linalg.norm(P[v, :3] - truth[v, k, :3], axis=1) * 1e3
            a = np.degrees(rotation_angle_between(P[v, 3:], truth[v, k, 3:]))
            ang = f"{a.mean():12.2f} | {a.max():11.2f}" if name == "aruco" else f"{'(inferred)':>12} | {'':>11}"
            print(f"| {name:<8} | {hand:<5} | {int(v.sum()):>9} / {int((~lost[:, k]).sum()):<9} | {e.mean():11.2f} | "
                  f"{np.percentile(e, 95):10.2f} | {e.max():10.2f} | {ang} |")
    if args.loop:
        _loop(args)
    return 0


def _subpix_params():
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # the tracker's own setting
    return params


def _ik_alone_ms(task, n_ticks: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-tick wall and CPU ms of the transport's C++ dual-arm differential IK alone, held on fixed targets."""
    from pydrake.common.value import AbstractValue
    from pydrake.math import RigidTransform
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource

    from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators
    from drake_lfd.systems.simulation import make_simulator, simulate

    X0 = DualArmDiffIK(task.q0, plant=task.control_plant).tcp_poses(task.q0)
    builder = DiagramBuilder()
    ik = builder.AddSystem(DualArmDiffIKIntegrators(task.q0, plant=task.control_plant))
    for side in ("left", "right"):
        target = RigidTransform(X0[side].rotation(), X0[side].translation() + [0.0, 0.0, 0.05])
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(target)))
        builder.Connect(source.get_output_port(), ik.GetInputPort(f"{side}_pose_desired"))
    diagram = builder.Build()
    result = simulate(make_simulator(diagram, [lambda ctx: ik.initialize(ctx, diagram)]), n_ticks / 30.0,
                      time_steps=True)
    return np.asarray(result.step_wall_ms[1:]), np.asarray(result.step_cpu_ms[1:])


def _vision_floor_ms(video, camera, cfg, grey: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame wall and CPU ms of OpenCV's own decode + ``detectMarkers`` + ``solvePnP`` on ``video``, alone:
    no validation, no disambiguation, no world pose (the least work the tracking must do).

    The issue's floor decodes in colour (``VideoCapture.read``) and converts to grey; with ``grey`` the frames
    are decoded straight to grey instead (FFmpeg's raw packets, ``imdecode`` ``IMREAD_GRAYSCALE``), as the
    tick's video source does: the floor of the tick's own decode, printed beside the issue's."""
    detector = cv2.aruco.ArucoDetector(aruco_dictionary(cfg.dictionary), _subpix_params())
    h = 0.5 * cfg.marker_length
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
    cap, _, _ = open_video(video)
    if grey and not cap.set(cv2.CAP_PROP_FORMAT, -1):
        raise RuntimeError("this OpenCV build gives no raw video packets: no grey-decode floor")
    wall, cpu = [], []
    try:
        while True:
            w0, c0 = time.perf_counter(), time.thread_time()
            ok, img = cap.read()
            if not ok:
                break
            img = cv2.imdecode(img, cv2.IMREAD_GRAYSCALE) if grey else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            corners, ids, _ = detector.detectMarkers(img)
            for c in corners:
                cv2.solvePnP(obj, c.reshape(4, 1, 2).astype(np.float64), camera.K, camera.distortion,
                             flags=cv2.SOLVEPNP_IPPE_SQUARE)
            wall.append((time.perf_counter() - w0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
    finally:
        cap.release()
    return np.asarray(wall), np.asarray(cpu)


def _other_threads_cpu_s() -> float:
    """CPU seconds so far of this process's threads other than the calling one (Linux; 0 elsewhere)."""
    me, total = threading.get_native_id(), 0.0
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return 0.0
    for tid in tids:
        if int(tid) == me:
            continue
        try:
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return total


def _preemptions() -> int:
    """Involuntary context switches of the calling thread so far (Linux; 0 elsewhere)."""
    who = getattr(resource, "RUSAGE_THREAD", None)
    return resource.getrusage(who).ru_nivcsw if who is not None else 0


def _load() -> str:
    return "/".join(f"{v:.2f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "?"


def _median_pct(runs, q) -> float:
    return float(np.median([np.percentile(r, q) for r in runs]))


def _verdict_table(floor, ik, tick, budget: float, grey_floor=None):
    """The issue's bound for the transport tick and its verdict, on wall and on CPU time.

    ``floor``, ``ik``, ``tick``: {"wall": [per-run ms arrays], "cpu": [...]} (per frame / per tick); each cell
    is the median over the runs of that run's percentile.  ``grey_floor``: the floor with the frames decoded
    straight to grey (the tick's own decode), printed beside: the bound on it and the tick's ratio to that.
    """
    parts = [("floor", floor), ("ik", ik), ("tick", tick)] + ([("grey", grey_floor)] if grey_floor else [])
    cell = {(k, kind, q): _median_pct(d[kind], q) for k, d in parts for kind in ("wall", "cpu") for q in (50, 99)}
    cols = [("wall", 50), ("wall", 99), ("cpu", 50), ("cpu", 99)]
    bound = {c: 1.5 * (cell[("floor",) + c] + cell[("ik",) + c]) for c in cols}
    print("\ntransport tick against the issue's bound (video, fused; median over the runs of each run's p50 / p99)")
    print(f"| {'':<50} | wall p50 | wall p99 |  CPU p50 |  CPU p99 |")
    print(f"|{'-' * 52}|----------|----------|----------|----------|")
    for label, key in (("vision floor: decode + detectMarkers + solvePnP", "floor"),
                       ("IK alone (Drake's C++ dual-arm differential IK)", "ik"), ("whole tick", "tick")):
        print(f"| {label:<50} | " + " | ".join(f"{cell[(key,) + c]:8.2f}" for c in cols) + " |")
    print(f"| {'bound: 1.5 x (floor + IK)':<50} | " + " | ".join(f"{bound[c]:8.2f}" for c in cols) + " |")
    print(f"| {'tick / bound':<50} | " + " | ".join(f"{cell[('tick',) + c] / bound[c]:8.2f}" for c in cols) + " |")
    p50 = {k: "met" if cell[("tick", k, 50)] <= bound[(k, 50)] else "MISSED" for k in ("wall", "cpu")}
    p99 = {k: "met" if cell[("tick", k, 99)] <= budget else "MISSED" for k in ("wall", "cpu")}
    print(f"| {'verdict p50 <= 1.5 x (floor + IK)':<50} | {p50['wall']:>8} | {'':>8} | {p50['cpu']:>8} | {'':>8} |")
    print(f"| {f'verdict p99 <= {budget:.1f} ms budget':<50} | {'':>8} | {p99['wall']:>8} | {'':>8} | "
          f"{p99['cpu']:>8} |")
    if grey_floor:
        g = {c: 1.5 * (cell[("grey",) + c] + cell[("ik",) + c]) for c in cols}
        print(f"| {'beside: the floor decoded straight to grey':<50} | "
              + " | ".join(f"{cell[('grey',) + c]:8.2f}" for c in cols) + " |")
        print(f"| {'bound on it: 1.5 x (grey floor + IK)':<50} | " + " | ".join(f"{g[c]:8.2f}" for c in cols) + " |")
        print(f"| {'tick / that bound':<50} | " + " | ".join(f"{cell[('tick',) + c] / g[c]:8.2f}" for c in cols)
              + " |")


def _loop(args):
    """Per-stage wall and CPU time of the whole diagram, per source, against the 33.3 ms budget of a 30 Hz tick:
    the fused pipeline (both hands -> one box pose) and, in the same run, alternating with it, the previous
    per-hand one (the safety filter on each hand, the box from their mean); for the video source, in every
    round also the vision floor and the IK alone, and the issue's bound and verdict."""
    # The transport diagram loads pydrake: only for --loop.
    from drake_lfd.systems.transport import TransportOptions, prepare_transport, run_transport

    budget = 1000.0 / 30.0
    names = {"decode": "decode (MJPG 640x480)", "track": "track (ArUco + PnP)", "keypoint_row": "keypoint row",
             "fusion": "fusion (both hands -> box)", "filter": "safety filter",
             "leader_adapter": "leader adapter (eq. 10)",
             "follower_adapter": "follower adapter (eq. 10)", "ik_station_rest": "IK + station + framework",
             "tick": "whole tick (wall)", "tick_cpu": "whole tick (CPU, simulator thread)"}
    pipelines = ("fused", "per-hand")
    print(f"\nloop: load average (1/5/15 min) at the start {_load()}")
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SynthConfig(duration=9.0, hold_start=4.0, long_occlusion=0.8, seed=args.seed)
        out = write_synthetic(tmp, cfg, progress=None)
        camera = load_camera()
        for source, inp in (("video", out.video), ("keypoints", out.keypoints)):
            runs = {p: [] for p in pipelines}
            floor = {"wall": [], "cpu": []}
            grey_floor = {"wall": [], "cpu": []}
            ik = {"wall": [], "cpu": []}
            for _ in range(args.loop_repeat):
                if source == "video":  # the floor and the IK alone, in every round, under the same load
                    cv2.setNumThreads(args.cv_threads)
                    for grey, into in ((False, floor), (True, grey_floor)):
                        w, c = _vision_floor_ms(inp, camera, cfg, grey=grey)
                        into["wall"].append(w)
                        into["cpu"].append(c)
                    w, c = _ik_alone_ms(prepare_transport(TransportOptions(source=source, input=inp)), 270)
                    ik["wall"].append(w)
                    ik["cpu"].append(c)
                for p in pipelines:  # round robin: the machine's load falls on both alike
                    task = prepare_transport(TransportOptions(source=source, input=inp, per_hand=p == "per-hand",
                                                              cv_threads=args.cv_threads))
                    c0, o0, n0 = time.process_time(), _other_threads_cpu_s(), _preemptions()
                    summary, _, result, _ = run_transport(task)
                    runs[p].append((summary, time.process_time() - c0, _other_threads_cpu_s() - o0,
                                    _preemptions() - n0, result))
            print()
            print(f"loop, source {source}: 9 s carry, 20 % frames lost + 0.8 s occlusion, no Meshcat, "
                  f"{args.loop_repeat} runs per pipeline, alternating (per stage over all their ticks: median of "
                  f"the runs' p50 / p99); load average now {_load()}")
            print(f"| {'stage':<34} | fused p50 | fused p99 | per-hand p50 | per-hand p99 | fused p99 / 33.3 ms |")
            print(f"|{'-' * 36}|-----------|-----------|--------------|--------------|---------------------|")
            for key, label in names.items():
                cells = []
                for p in pipelines:
                    vals = [r[0]["stage_ms"][key] for r in runs[p] if key in r[0]["stage_ms"]]
                    cells.append((float(np.median([v["p50"] for v in vals])),
                                  float(np.median([v["p99"] for v in vals]))) if vals else None)
                if cells[0] is None and cells[1] is None:
                    continue
                f = ("%9.2f | %9.2f" % cells[0]) if cells[0] else f"{'-':>9} | {'-':>9}"
                h = ("%12.2f | %12.2f" % cells[1]) if cells[1] else f"{'-':>12} | {'-':>12}"
                share = f"{100 * cells[0][1] / budget:18.1f}%" if cells[0] else f"{'-':>19}"
                print(f"| {label:<34} | {f} | {h} | {share} |")
            if source == "video":
                fused = runs["fused"]
                tick = {"wall": [np.asarray(r[4].step_wall_ms[1:]) for r in fused],
                        "cpu": [np.asarray(r[4].step_cpu_ms[1:]) for r in fused]}
                _verdict_table(floor, ik, tick, budget, grey_floor)
            else:
                tick = [r[0]["stage_ms"] for r in runs["fused"]]
                for kind, key in (("wall", "tick"), ("CPU", "tick_cpu")):
                    t99 = float(np.median([v[key]["p99"] for v in tick]))
                    print(f"  fused tick p99 on {kind} {t99:.2f} ms: "
                          f"{'within' if t99 <= budget else 'over'} the 33.3 ms budget")
            for p in pipelines:
                for s, cpu, other, preempt, result in runs[p]:
                    ticks = len(result.step_wall_ms) - 1
                    chain = s["closed_chain_position_error_max_m"]
                    print(f"  {p} run: {ticks} ticks in {result.wall:.2f} s wall = {ticks / result.wall:.0f} ticks/s "
                          f"(need 30); CPU {cpu:.2f} s incl. fit and set-up, other threads {1e3 * other:.0f} ms; "
                          f"tick thread preempted {preempt / max(ticks, 1):.1f} times a tick; follower max "
                          f"{1e3 * (s['follower_error_max_m'] or 0):.2f} mm; closed chain max "
                          f"{'-' if chain is None else f'{1e3 * chain:.2f} mm'}")
    print(f"loop: load average at the end {_load()}")


if __name__ == "__main__":
    raise SystemExit(main())
