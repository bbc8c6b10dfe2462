#!/usr/bin/env python3
"""Dual-arm box pick-and-place on ADAM, learned from one demonstration, goals changed mid-run.

    python diagrams/pick_and_place.py --html out/pick_and_place.html --summary out/summary.json

The Diagram (30 Hz): GP primitive -> goal source -> task via-points -> leader pathwise adapter ->
SE(3) coupling -> follower pathwise adapter -> speed governor (the phase) -> pose samplers ->
dual-arm differential IK -> ADAM station (physical by default, ``--kinematic``) -> Meshcat.
``--goal`` changes the slot during the carry (``SLOT[+yawDEG]@TIME`` items); ``--box-width``
carries another box (T_obj from its size, no retraining); the fitted skill is cached
(``--cache-dir``; ``--refit`` fits anew).  The parts are in :mod:`drake_lfd.systems.pick_and_place`,
the summary in :mod:`drake_lfd.systems.pick_and_place_summary`.  Exit status: 0 every target
met, 2 refused before the run (a bad argument or file: the message names it), 3 a target missed,
4 the physical run's watchdog stopped it safely (the summary's ``targets_missed`` and messages say
which and why), 5 an output file could not be written (the others were).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# The controller's matrices are small: BLAS worker threads only add wake-up latency to
# every tick (and compete with the simulator for the cores). Set before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from drake_lfd.checks import Outputs, run_main  # noqa: E402
from drake_lfd.errors import DrakeLfdError  # noqa: E402
from drake_lfd.files import write_atomic  # noqa: E402
from drake_lfd.summary_json import dumps_strict  # noqa: E402
from drake_lfd.systems.cli_checks import add_host_arguments, check_pick_and_place_args  # noqa: E402
from drake_lfd.systems.cycles import CYCLE_KEYS  # noqa: E402
from drake_lfd.systems.meshcat_replay import add_meshcat_replay, make_meshcat  # noqa: E402
from drake_lfd.systems.pick_and_place import (  # noqa: E402
    CAMERA,
    DEFAULT_GOALS,
    PHYSICAL_DEFAULT_GOALS,
    PickAndPlaceOptions,
    add_pick_and_place,
    add_trajectory_drawer,
    default_cache_dir,
    prepare_task,
    run_cycles,
)
from drake_lfd.systems.pick_and_place_summary import PRINTED_KEYS, exit_status, summarize, write_trace  # noqa: E402
from drake_lfd.systems.simulation import make_simulator, simulate  # noqa: E402


def build_parser():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goal", default=None,
                    help=f"goal schedule, comma-separated SLOT[+yawDEG]@TIME (default: {DEFAULT_GOALS}; "
                         f"physical: {PHYSICAL_DEFAULT_GOALS})")
    ap.add_argument("--goal-stream", type=Path, default=None,
                    help="the box's goal as a stream instead of --goal: a CSV time,x,y,z,qx,qy,qz,qw (or time,slot), "
                         "any rate; every tick whose goal changed re-adapts the leader (models/goal_streams/)")
    ap.add_argument("--leader", default="left", metavar="{left,right}",
                    help="the arm that leads (takes the task's via-points); the other follows through the box "
                         "(default: left)")
    ap.add_argument("--swap", default=None,
                    help="hand the lead to the other arm while the box is held: SIDE[+dxM][+dyM][+dzM]@TIME items "
                         "(the offset constrains that palm: the rest of its carry shifted), e.g. right+dz0.02@5.5")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--kinematic", action="store_true",
                      help="kinematic execution: the IK's joint angles are the robot's, the box rides with the palm")
    mode.add_argument("--physical", action="store_true",
                      help="physical execution (the default): PD + gravity compensation, the box held by friction")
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
    ap.add_argument("--leader-prior", choices=("frames", "additive"), default="frames",
                    help="the leader's adaptation: the frame-aware prior (default: a turned slot turns the approach "
                         "and insertion with it) or, for comparison, eq. 7-8 on the unmoved mean")
    ap.add_argument("--follower-goal-yaw", type=float, default=0.0,
                    help="with --uncoupled: the follower's own goal turned by this many degrees about the vertical")
    ap.add_argument("--demo", default="box_demo", help="recorded demonstration in models/demos (default: box_demo)")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the demo's length + 0.5)")
    ap.add_argument("--html", type=Path, default=None, help="write the Meshcat replay to this HTML file")
    ap.add_argument("--summary", type=Path, default=None, help="write the run's metrics to this JSON file")
    ap.add_argument("--trace", type=Path, default=None,
                    help="physical mode: write per-tick phase, closed-chain error, slip, tilt and box position (CSV)")
    ap.add_argument("--realtime", action="store_true", help="pace to the wall clock (live Meshcat)")
    ap.add_argument("--interactive", action="store_true",
                    help="with --realtime: move the goal live from the Meshcat page's controls (sliders for the "
                         "goal's x, y, z and yaw, a button per slot, 'swap leader', 'stop'); the replay is still "
                         "recorded")
    add_host_arguments(ap)
    ap.add_argument("--seed", type=int, default=0, help="seed of the GP hyperparameter search")
    ap.add_argument("--cache-dir", type=Path, default=default_cache_dir(),
                    help="fitted skills by demonstration files and fit settings (default: %(default)s)")
    ap.add_argument("--refit", action="store_true", help="fit the skill even if it is cached (and cache the new fit)")
    ap.add_argument("--no-meshcat", action="store_true", help="run without any visualization")
    gov = ap.add_mutually_exclusive_group()
    gov.add_argument("--governor", action="store_true",
                     help="the speed governor (the default; kept for older command lines): it slows the phase where "
                          "the plan would ask a joint for more than 80 %% of its speed (kinematic: 70 %%)")
    gov.add_argument("--no-governor", action="store_true",
                     help="for comparison: follow the adapted trajectories at the clock's rate, however fast they "
                          "ask the joints to move")
    ap.add_argument("--carry-speed-limit", type=float, default=None,
                    help="the speed governor also keeps the palms below this speed (m/s) while the box is held "
                         "(physical default: the scenario's grasp.carry_speed_limit)")
    ap.add_argument("--python-ik", action="store_true",
                    help="use the Python dual-arm IK (several passes per tick) instead of Drake's C++ integrators")
    ap.add_argument("--cycles", type=int, default=None,
                    help="run the goal schedule this many times over, a new box on the table each cycle (a goal "
                         "after the skill's span also starts a new cycle); the summary reports every cycle")
    ap.add_argument("--soak", type=float, default=None, metavar="MINUTES",
                    help="simulate this many minutes of cycles with random goals (seeded by --soak-seed), without "
                         "recording; print memory, tick latency and task outcomes every simulated minute")
    ap.add_argument("--soak-seed", type=int, default=0, help="seed of the soak's goal generator (default: 0)")
    ap.add_argument("--no-watchdog", action="store_true",
                    help="physical mode, for comparison: no watchdog (by default the box slipping out, an arm that "
                         "cannot follow, a joint past its limit or a diverging simulation stops the run safely)")
    ap.add_argument("--no-repair", action="store_true",
                    help="for comparison: check each adapted plan's clearance against the scene but do not repair "
                         "it (the plans run as adapted, into whatever they meet between keyframes; the notes say "
                         "how close they come)")
    return ap


def check_cycle_outputs(args, task=None) -> None:
    """A trace a run of many cycles does not write is refused, not silently skipped (before the run)."""
    many = args.soak is not None or args.cycles is not None or (task is not None and task.cycles is not None)
    if many and args.trace is not None:
        raise DrakeLfdError("--trace: the per-tick trace is written for a run of one cycle; a run of many cycles "
                            "summarizes each cycle instead (leave out --trace)")


def run(args) -> tuple[dict, Outputs]:
    check_pick_and_place_args(args)  # every argument and file, before the fit
    check_cycle_outputs(args)
    if args.interactive and not args.realtime:
        raise DrakeLfdError("--interactive: needs --realtime (the goal is moved by hand while the robot moves)")
    if args.interactive and args.no_meshcat:
        raise DrakeLfdError("--interactive: the controls are on the Meshcat page; not with --no-meshcat")
    task = prepare_task(PickAndPlaceOptions.from_namespace(args))
    check_cycle_outputs(args, task)
    print(task.fit_report, flush=True)
    builder = DiagramBuilder()
    meshcat = make_meshcat(args.host) if args.interactive else None
    carry = add_pick_and_place(builder, task, meshcat=meshcat)
    replay = None
    if not args.no_meshcat and args.soak is None:  # a soak never records (its memory must stay flat)
        # A live run is recorded too when it is interactive: the replay shows what the goals did.
        replay = add_meshcat_replay(builder, carry.station.GetOutputPort("query_object"), host=args.host,
                                    record=not args.realtime or args.interactive, camera=CAMERA, meshcat=meshcat)
        add_trajectory_drawer(builder, carry.stages, replay)
        if args.realtime:
            print(f"live Meshcat at {replay.meshcat.web_url()}", file=sys.stderr, flush=True)
    diagram = builder.Build()
    diagram.set_name("pick_and_place")
    simulator = make_simulator(diagram, [carry.initialize(task, diagram)], realtime=args.realtime)
    if task.cycles is not None:
        print(f"simulating cycle after cycle{f' for {task.duration:.1f} s' if task.duration else ''} at 30 Hz ...",
              file=sys.stderr, flush=True)
        summary, series = run_cycles(task, carry, simulator, replay), None
    else:
        print(f"simulating {task.duration:.1f} s at 30 Hz ...", file=sys.stderr, flush=True)
        result = simulate(simulator, task.duration, replay=replay, unfinished=carry.unfinished(task.duration))
        summary, series = summarize(task, carry, result)

    # Each output on its own: one that fails is reported, the others are still written.
    outputs = Outputs()
    if series is not None:
        outputs.write("--trace", args.trace, lambda p: write_trace(p, series))
    if replay is not None:
        outputs.write("--html", args.html, replay.write_html)
    if outputs.failed:
        summary["outputs_failed"] = list(outputs.failed)
    outputs.write("--summary", args.summary, lambda p: write_atomic(p, dumps_strict(summary)))
    return summary, outputs


def report(summary: dict, outputs: Outputs) -> int:
    for key in (CYCLE_KEYS if summary.get("cycles") else PRINTED_KEYS):
        if key in summary:
            print(f"  {key}: {summary[key]}")
    for msg in summary["messages"]:
        print(f"  note: {msg}")
    # A run that missed a target says so in its exit status too (a safe stop is one of those), a lost output too.
    return outputs.status(exit_status(summary))


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return run_main(lambda: report(*run(args)), prog="pick_and_place.py")


if __name__ == "__main__":
    sys.exit(main())
