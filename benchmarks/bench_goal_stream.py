#!/usr/bin/env python3
"""The LfD stages' cost per tick while the goal moves every tick, against the same run with a fixed goal.

    python benchmarks/bench_goal_stream.py              # kinematic, 3 repeats of each
    python benchmarks/bench_goal_stream.py --physical --repeats 2

Both runs are the pick-and-place diagram on a goal stream (``--goal-stream``):
``moving`` changes the goal on every tick from 3.5 to 7.5 s (a smooth wander of
a few cm and degrees about ``low_back``, sampled at 30 Hz, back where it
started), ``fixed`` is the same stream holding its first row.  Each tick's LfD
cost is the sum of the stages' own wall time (task via-points, both adapters,
the coupling, the samplers: :class:`~drake_lfd.systems.lfd.LatencyLog`), read
over the ticks of the moving window only.  The two are run alternately in one
process, so the ratio compares like with like on a shared machine.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from drake_lfd.goal_stream import format_goal_stream  # noqa: E402
from drake_lfd.systems import pick_and_place as pp  # noqa: E402
from drake_lfd.systems.pick_and_place_summary import summarize  # noqa: E402
from drake_lfd.systems.simulation import make_simulator, simulate  # noqa: E402

LOW_BACK = np.array([0.505, 0.13, 1.06])
WINDOW = (3.5, 7.5)


def moving_stream(rate: float = 30.0, end: float = 12.0):
    """``(times, poses)``: the goal moving on every tick of :data:`WINDOW`, smoothly, and back."""
    t = np.arange(0.0, end, 1.0 / rate)
    u = np.clip((t - WINDOW[0]) / (WINDOW[1] - WINDOW[0]), 0.0, 1.0)
    env = np.sin(np.pi * u) ** 2
    p = LOW_BACK + env[:, None] * np.stack([0.02 * np.sin(2 * np.pi * u), 0.015 * np.sin(4 * np.pi * u),
                                            0.005 * (1 - np.cos(2 * np.pi * u))], axis=1)
    yaw = np.deg2rad(6.0) * env * np.sin(2 * np.pi * u + 0.5)
    q = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    return t, np.hstack([p, q])


def run_once(path: Path, physical: bool) -> dict:
    task = pp.prepare_task(pp.PickAndPlaceOptions(goal_stream=path, kinematic=not physical,
                                                  cache_dir=pp.default_cache_dir()))
    builder = DiagramBuilder()
    carry = pp.add_pick_and_place(builder, task)
    diagram = builder.Build()
    result = simulate(make_simulator(diagram, [carry.initialize(task, diagram)]), task.duration,
                      unfinished=carry.unfinished(task.duration))
    summary, _ = summarize(task, carry, result)
    lat = carry.stages.latency
    lo, hi = (int(round(w * 30.0)) for w in WINDOW)
    per_stage = {k: {tick: v for tick, v in d.items() if lo <= tick <= hi} for k, d in lat.per_stage.items()}
    # The leader adapter's time includes the scene clearance check of each adaptation (drake_lfd.systems.
    # clearance), which each adaptation records: shown apart, so the LfD stages' own cost can be read too.
    check = {}
    for _, traj in carry.telemetry.history(result.context):
        sec = traj.meta.get("repair_seconds")
        if sec is not None:
            key = int(round(traj.meta.get("anchor_time", 0.0) * 30.0))
            check[key] = check.get(key, 0.0) + float(sec)
    ticks = sorted({k for d in per_stage.values() for k in d})
    total = np.array([sum(d.get(k, 0.0) for d in per_stage.values()) for k in ticks])
    own = total - np.array([check.get(k, 0.0) for k in ticks])
    ms, ms_own = 1e3 * total, 1e3 * own
    stages = {k: [1e3 * v for v in d.values()] for k, d in per_stage.items()}
    stages["scene_check (in leader_adapter)"] = [1e3 * v for k, v in check.items() if lo <= k <= hi]
    lead = per_stage.get("leader_adapter", {})
    stages["leader_adapter without it"] = [1e3 * (v - check.get(k, 0.0)) for k, v in lead.items()]
    return {"ms": ms, "ms_own": ms_own, "stages": stages, "changes": summary["goal_changes"], "readapt": summary["leader_readaptations"],
            "missed": summary["targets_missed"], "chain": summary["closed_chain_command_error_max_m"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--physical", action="store_true", help="the physical station (default: kinematic)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each, alternated (default 3)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        paths = {"moving": Path(tmp) / "moving.csv", "fixed": Path(tmp) / "fixed.csv"}
        t, poses = moving_stream()
        paths["moving"].write_text(format_goal_stream(t, poses))
        paths["fixed"].write_text(format_goal_stream(t[:1], poses[:1]))
        runs = {k: [] for k in paths}
        for i in range(args.repeats):
            for name, path in paths.items():
                runs[name].append(run_once(path, args.physical))
                print(f"  run {i + 1}/{args.repeats} {name}: {runs[name][-1]['changes']} goal changes", file=sys.stderr)
    rows = {}
    for name, rs in runs.items():
        for what, key in (("", "ms"), (" (without the scene check)", "ms_own")):
            ms = np.concatenate([r[key] for r in rs])
            rows[name + what] = (np.percentile(ms, 50), np.percentile(ms, 99), ms.size, rs)
    mode = "physical" if args.physical else "kinematic"
    print(f"LfD stages' cost per tick over {WINDOW[0]:g}-{WINDOW[1]:g} s, {mode}, {args.repeats} runs of each "
          "(alternated, one process)")
    print("| goal | changes per run | re-adaptations | ticks | p50 ms | p99 ms | commanded chain max m | targets missed |")
    print("|---|---|---|---|---|---|---|---|")
    for name, (p50, p99, n, rs) in rows.items():
        print(f"| {name} | {rs[0]['changes']} | {rs[0]['readapt']} | {n} | {p50:.3f} | {p99:.3f} | "
              f"{max(r['chain'] for r in rs):.1e} | {sum(len(r['missed']) for r in rs)} |")
    print("\nper stage, moving goal: median and p99 of its ms on the ticks it ran (window)")
    names = sorted({k for r in runs["moving"] for k in r["stages"]})
    for k in names:
        v = np.concatenate([r["stages"].get(k, []) for r in runs["moving"]])
        if v.size:
            print(f"  {k:20s} ticks {v.size:4d}  p50 {np.percentile(v, 50):8.3f}  p99 {np.percentile(v, 99):8.3f}")
    for what in ("", " (without the scene check)"):
        (m50, m99, *_), (f50, f99, *_) = rows["moving" + what], rows["fixed" + what]
        print(f"ratio moving / fixed{what}: p50 {m50 / f50:.1f}x, p99 {m99 / f99:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
