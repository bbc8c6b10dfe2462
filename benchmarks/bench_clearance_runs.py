#!/usr/bin/env python3
"""Physical runs of the clearance check and repair: the obstacle scenes with and without it, and the test matrix.

    python benchmarks/bench_clearance_runs.py --obstacles        # every models/scenarios/*obstacle*.yaml, repair on / off
    python benchmarks/bench_clearance_runs.py --matrix [--scenario box_shelf]   # bench_physical's matrix, repair on

Each row is one physical run of the pick-and-place diagram (the skill fitted
once and reused), the scene's own goal schedule for the obstacle scenes and
``bench_physical.py``'s schedules for the matrix.  Columns: the run's
clearance (``clearance_min_m``: SceneGraph's signed distances of the box and
both arms to the fixed models and of arm to arm over the carry, from the
logged joints and box; negative is penetration) and where it was, the plans'
clearance as adapted and as executed, the repair via-points added, the box's
distance from its slot, slip, executed closed chain and joint-limit
violations, and whether the run stopped (and why).  ``--json`` also writes the
rows.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_physical import MATRIX_SCENARIOS, MATRIX_SLOTS, MATRIX_TIMES, OneFit, run_one, schedule  # noqa: E402

from drake_lfd.files import write_atomic  # noqa: E402
from drake_lfd.systems.adam import models_dir  # noqa: E402

COLUMNS = [("run_mm", "clearance_min_m", 1e3), ("plan_mm", "clearance_min_unrepaired_m", 1e3),
           ("exec_mm", "clearance_min_planned_m", 1e3), ("req_mm", None, None), ("repairs", "repairs", 1),
           ("placed_mm", "box_final_position_error_m", 1e3), ("slip_mm", "box_slip_max_m", 1e3),
           ("cc_mm", "closed_chain_position_error_max_m", 1e3), ("cc_deg", "closed_chain_rotation_error_max_rad",
                                                                 57.29578), ("jl", "joint_limit_violations", 1)]


def _cell(s, key, f):
    if key is None:  # what the plans are held to
        return f"{(s['clearance_margin_m'] + s['clearance_allowance_m']) * 1e3:9.1f}"
    v = s.get(key)
    return f"{'-':>9s}" if v is None else f"{v * f:9.1f}"


def print_table(rows):
    head = f"{'run':48s} " + " ".join(f"{c:>9s}" for c, _, _ in COLUMNS) + "  outcome"
    print(head)
    print("-" * len(head))
    for name, s in rows:
        if "refused" in s:
            print(f"{name:48s} refused: {s['refused']}")
            continue
        outcome = ("dropped; " if s.get("box_dropped") else "") + (
            f"stopped at {s['stop_time_s']:.2f} s: {s['stop_reason']}" if s.get("stopped") else "ran to the end")
        touched = s.get("box_touched_while_held") or []
        if touched:
            outcome += f"; box touched {', '.join(touched)}"
        print(f"{name:48s} " + " ".join(_cell(s, k, f) for _, k, f in COLUMNS) + f"  {outcome}")
        where = s.get("clearance_where") or {}
        if where:
            print(f"{'':48s}   nearest: " + "; ".join(f"{k} {v}" for k, v in sorted(where.items())))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--obstacles", action="store_true", help="each obstacle scene, with and without the repair")
    ap.add_argument("--matrix", action="store_true", help="bench_physical.py's matrix, with the repair")
    ap.add_argument("--scenario", action="append", default=None,
                    help=f"with --matrix: only this scene (repeatable; default {', '.join(MATRIX_SCENARIOS)})")
    ap.add_argument("--no-repair", action="store_true", help="with --matrix: the runs without the repair")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows to this file")
    args = ap.parse_args(argv)
    if not (args.obstacles or args.matrix):
        ap.error("give --obstacles and/or --matrix")
    fit = OneFit()
    rows = []
    if args.obstacles:
        for path in sorted((models_dir() / "scenarios").glob("*obstacle*.yaml")):
            for no_repair in (True, False):
                name = f"{path.stem} {'without' if no_repair else 'with'} the repair"
                rows.append((name, run_one(fit, {"scenario": path.stem, "no_repair": no_repair}, False)))
                print(f"done: {name}", file=sys.stderr, flush=True)
    if args.matrix:
        for scen in args.scenario or MATRIX_SCENARIOS:
            for slot in MATRIX_SLOTS:
                for times in MATRIX_TIMES:
                    name = f"{scen} {slot} @{times[0]},{times[1]}" + (" no repair" if args.no_repair else "")
                    rows.append((name, run_one(fit, {"scenario": scen, "goal": schedule(slot, times),
                                                     "no_repair": args.no_repair}, False)))
                    print(f"done: {name}", file=sys.stderr, flush=True)
    print_table(rows)
    if args.json is not None:
        write_atomic(args.json, json.dumps({n: s for n, s in rows}, indent=1, default=str).encode())
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
