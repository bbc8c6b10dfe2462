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

Usage::

    python benchmarks/bench_perception.py [--duration 6] [--repeat 3] [--cores 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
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
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--loop-repeat", type=int, default=3, help="runs of the whole loop per source")
    ap.add_argument("--loop", action="store_true",
                    help="also time the whole transport diagram (vision + LfD + IK), source video and keypoints")
    args = ap.parse_args(argv)

    if hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))[: args.cores]
        os.sched_setaffinity(0, cpus)
    cv2.setNumThreads(args.cores)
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
        _loop(args, float(np.percentile(vision_floor, 50)), float(np.percentile(vision_floor, 99)))
    return 0


def _subpix_params():
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX  # the tracker's own setting
    return params


def _ik_alone_ms(task, n_ticks: int) -> np.ndarray:
    """Per-tick wall ms of the transport's C++ dual-arm differential IK alone, held on fixed targets."""
    from pydrake.common.value import AbstractValue
    from pydrake.math import RigidTransform
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource

    from drake_lfd.systems.adam import load_adam_plant
    from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators
    from drake_lfd.systems.simulation import make_simulator, simulate

    plant, _ = load_adam_plant()
    X0 = DualArmDiffIK(task.q0, plant=plant).tcp_poses(task.q0)
    builder = DiagramBuilder()
    ik = builder.AddSystem(DualArmDiffIKIntegrators(task.q0, plant=plant))
    for side in ("left", "right"):
        target = RigidTransform(X0[side].rotation(), X0[side].translation() + [0.0, 0.0, 0.05])
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(target)))
        builder.Connect(source.get_output_port(), ik.GetInputPort(f"{side}_pose_desired"))
    diagram = builder.Build()
    result = simulate(make_simulator(diagram, [lambda ctx: ik.initialize(ctx, diagram)]), n_ticks / 30.0,
                      time_steps=True)
    return np.asarray(result.step_wall_ms[1:])


def _loop(args, floor_p50: float, floor_p99: float):
    """Per-stage wall and CPU time of the whole diagram, per source, against the 33.3 ms budget of a 30 Hz tick:
    the fused pipeline (both hands -> one box pose) and, in the same run, alternating with it, the previous
    per-hand one (the safety filter on each hand, the box from their mean)."""
    # The transport diagram loads pydrake: only for --loop.
    from drake_lfd.systems.transport import TransportOptions, prepare_transport, run_transport

    budget = 1000.0 / 30.0
    names = {"decode": "decode (MJPG 640x480)", "track": "track (ArUco + PnP)", "keypoint_row": "keypoint row",
             "fusion": "fusion (both hands -> box)", "filter": "safety filter",
             "leader_adapter": "leader adapter (eq. 10)",
             "follower_adapter": "follower adapter (eq. 10)", "ik_station_rest": "IK + station + framework",
             "tick": "whole tick (wall)", "tick_cpu": "whole tick (CPU, simulator thread)"}
    pipelines = ("fused", "per-hand")
    with tempfile.TemporaryDirectory() as tmp:
        cfg = SynthConfig(duration=9.0, hold_start=4.0, long_occlusion=0.8, seed=args.seed)
        out = write_synthetic(tmp, cfg, progress=None)
        for source, inp in (("video", out.video), ("keypoints", out.keypoints)):
            runs = {p: [] for p in pipelines}
            for _ in range(args.loop_repeat):
                for p in pipelines:  # round robin: the machine's load falls on both alike
                    c0 = time.process_time()
                    summary = run_transport(prepare_transport(TransportOptions(source=source, input=inp,
                                                                               per_hand=p == "per-hand")))[0]
                    runs[p].append((summary, time.process_time() - c0))
            print()
            print(f"loop, source {source}: 9 s carry, 20 % frames lost + 0.8 s occlusion, no Meshcat, "
                  f"{args.loop_repeat} runs per pipeline, alternating (per stage over all their ticks: median of "
                  f"the runs' p50 / p99)")
            print(f"| {'stage':<30} | fused p50 | fused p99 | per-hand p50 | per-hand p99 | fused p99 / 33.3 ms |")
            print(f"|{'-' * 32}|-----------|-----------|--------------|--------------|---------------------|")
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
                print(f"| {label:<30} | {f} | {h} | {share} |")
            if source == "video":
                ik = _ik_alone_ms(prepare_transport(TransportOptions(source=source, input=inp)), 270)
                tick = [r[0]["stage_ms"]["tick"] for r in runs["fused"]]
                for q, fl, key in ((50, floor_p50, "p50"), (99, floor_p99, "p99")):
                    bound = 1.5 * (fl + float(np.percentile(ik, q)))
                    t = float(np.median([v[key] for v in tick]))
                    print(f"  whole tick {key} {t:.2f} ms vs 1.5 x (vision floor {fl:.2f} + IK alone "
                          f"{np.percentile(ik, q):.2f}) = {bound:.2f} ms: {t / bound:.2f} of the bound"
                          + (f"; budget 33.3 ms: {'within' if t <= budget else 'over'}" if q == 99 else ""))
            for p in pipelines:
                for s, cpu in runs[p]:
                    ticks = int(round(s["duration_s"] * 30))
                    wall = s["duration_s"] / s["realtime_factor"]
                    chain = s["closed_chain_position_error_max_m"]
                    print(f"  {p} run: {ticks} ticks in {wall:.2f} s wall = {ticks / wall:.0f} ticks/s (need 30); "
                          f"CPU {cpu:.2f} s incl. fit and set-up; follower max "
                          f"{1e3 * (s['follower_error_max_m'] or 0):.2f} mm; closed chain max "
                          f"{'-' if chain is None else f'{1e3 * chain:.2f} mm'}")


if __name__ == "__main__":
    raise SystemExit(main())
