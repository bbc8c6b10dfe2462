#!/usr/bin/env python3
"""Human-robot box transport on ADAM: the person's tracked hands lead, the robot follows on the closed chain.

The Diagram: hand source (ArUco markers in a video, or COCO-17 wrist keypoints
with depth) -> both hands fused into one box pose (gated weighted SE(3) mean,
constant-velocity prediction; settings in models/perception/hand_fusion.yaml)
-> safety filter on that box -> both palm targets from the one box pose (eq. 9)
-> one PalmFollower per palm: on every tick the approach GP primitive (learned
from the demonstration's approach, in the world frame on the nominal box) is
conditioned on the box-given pre-grasp and grasp via-points, the grasp's
velocity on the moving box, and a value anchor at the last command (eq. 10),
on a clock that runs at the filter's speed scale; from the grasp on the
coupled via-point (the follower's: the leader's command times T_obj) is
conditioned into a receding window and commanded -> dual-arm differential IK
-> ADAM station (kinematic) -> Meshcat.  ``--per-hand`` runs the previous
pipeline (the filter on each hand).  See docs/human_robot_transport.md.

    drake-lfd synth-hands --out synth --duration 8 --hold-start 4 --long-occlusion 0.8
    python diagrams/human_robot_transport.py --source video --input synth/hands.avi \\
        --html out/transport.html --summary out/transport.json

The box size and the hands' grasps on it are read from ``synth.json`` beside
the input when it is there (the generator's defaults otherwise); the true hand
poses from ``truth_left.csv`` / ``truth_right.csv`` beside it, when present,
give ``hand_tracking_error_m``.

The summary's keys (SI units) are listed in :mod:`drake_lfd.systems.transport_summary`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from drake_lfd.checks import Outputs, run_main  # noqa: E402
from drake_lfd.files import write_atomic  # noqa: E402
from drake_lfd.summary_json import dumps_strict  # noqa: E402
from drake_lfd.systems.cli_checks import add_host_arguments, check_transport_args  # noqa: E402
from drake_lfd.systems.meshcat_replay import add_meshcat_replay  # noqa: E402
from drake_lfd.systems.simulation import make_simulator, simulate  # noqa: E402
from drake_lfd.systems.transport import (  # noqa: E402
    CAMERA,
    TransportOptions,
    add_transport_drawings,
    add_transport_stages,
    prepare_transport,
)
from drake_lfd.systems.transport_summary import plot_run, summarize  # noqa: E402

PRINTED_KEYS = ("hand_tracking_error_m", "follower_error_max_m", "closed_chain_position_error_max_m", "frames_lost",
                "holds", "stops", "resumes", "via_point_speed_max_m_s", "realtime_factor", "tick_latency_ms_p99",
                "stopped")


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
    add_host_arguments(ap)
    ap.add_argument("--per-hand", action="store_true",
                    help="the previous pipeline: the safety filter on each hand, the box from their mean, the "
                         "approach without the box's velocity (default: both hands fused into one box pose)")
    ap.add_argument("--perception", default=None,
                    help="fusion settings YAML (default: models/perception/hand_fusion.yaml)")
    ap.add_argument("--cv-threads", type=int, default=1,
                    help="OpenCV worker threads (default: %(default)s: the tracking runs on the tick's own thread, "
                         "so a tick's CPU time is all its work and no worker competes with the tick for the "
                         "second core; docs/human_robot_transport.md has the measurement)")
    return ap


def run(args) -> tuple[dict, Outputs]:
    check_transport_args(args)  # every argument and file, before the fit
    task = prepare_transport(TransportOptions.from_namespace(args))
    builder = DiagramBuilder()
    stages = add_transport_stages(builder, task)
    replay = None
    if not args.no_meshcat:
        replay = add_meshcat_replay(builder, stages.station.GetOutputPort("query_object"), host=args.host,
                                    camera=CAMERA)
        add_transport_drawings(builder, stages, task, replay)
    diagram = builder.Build()
    diagram.set_name("human_robot_transport")
    simulator = make_simulator(diagram, [stages.initialize(diagram)])
    print(f"simulating {task.duration:.2f} s at 30 Hz ...", file=sys.stderr, flush=True)
    result = simulate(simulator, task.duration, replay=replay, time_steps=True)
    summary = summarize(task, stages, result)

    # Each output on its own: one that fails is reported, the others are still written.
    outputs = Outputs()
    if replay is not None:
        outputs.write("--html", args.html, replay.write_html)
    outputs.write("--plot", args.plot, lambda p: plot_run(p, stages.safety, stages.command, stages.ik,
                                                          stages.q_log.FindLog(result.context), task.limits, summary))
    if outputs.failed:
        summary["outputs_failed"] = list(outputs.failed)
    outputs.write("--summary", args.summary, lambda p: write_atomic(p, dumps_strict(summary)))
    return summary, outputs


def report(summary: dict, outputs: Outputs) -> int:
    for key in PRINTED_KEYS:
        if key in summary:
            print(f"  {key}: {summary[key]}")
    for msg in summary["messages"]:
        print(f"  note: {msg}")
    return outputs.status(0)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return run_main(lambda: report(*run(args)), prog="human_robot_transport.py")


if __name__ == "__main__":
    sys.exit(main())
