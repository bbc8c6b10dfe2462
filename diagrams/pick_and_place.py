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

import os
import sys

# The controller's matrices are small: BLAS worker threads only add wake-up latency to
# every tick (and compete with the simulator for the cores). Set before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from drake_lfd.checks import Outputs, run_main  # noqa: E402
from drake_lfd.files import write_atomic  # noqa: E402
from drake_lfd.summary_json import dumps_strict  # noqa: E402
from drake_lfd.systems.cli_checks import check_pick_and_place_args  # noqa: E402
from drake_lfd.systems.cycles import CYCLE_KEYS  # noqa: E402
from drake_lfd.systems.interactive import wait_for_page  # noqa: E402
from drake_lfd.systems.meshcat_replay import add_meshcat_replay, make_meshcat  # noqa: E402
from drake_lfd.systems.pick_and_place import (  # noqa: E402
    CAMERA,
    PickAndPlaceOptions,
    add_pick_and_place,
    add_trajectory_drawer,
    prepare_task,
    run_cycles,
)
from drake_lfd.systems.pick_and_place_cli import build_parser, check_cycle_outputs, check_run_modes  # noqa: E402
from drake_lfd.systems.pick_and_place_summary import PRINTED_KEYS, exit_status, summarize, write_trace  # noqa: E402
from drake_lfd.systems.simulation import make_simulator, simulate  # noqa: E402


def run(args) -> tuple[dict, Outputs]:
    check_pick_and_place_args(args)  # every argument and file, before the fit
    check_cycle_outputs(args)
    check_run_modes(args)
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
    if args.interactive:
        wait_for_page(meshcat, start_button=args.wait_for_start)  # the goals come from the page
    if task.cycles is not None:
        print(f"simulating cycle after cycle{f' for {task.duration:.1f} s' if task.duration else ''} at 30 Hz ...",
              file=sys.stderr, flush=True)
        summary, series = run_cycles(task, carry, simulator, replay), None
    else:
        print(f"simulating {task.duration:.1f} s at 30 Hz ...", file=sys.stderr, flush=True)
        # A live run says how far the simulation is (a busy machine keeps it behind the wall clock).
        result = simulate(simulator, task.duration, replay=replay, unfinished=carry.unfinished(task.duration),
                          progress=sys.stderr if args.realtime else None)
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
    args = build_parser(__doc__.splitlines()[0]).parse_args(argv)
    return run_main(lambda: report(*run(args)), prog="pick_and_place.py")


if __name__ == "__main__":
    sys.exit(main())
