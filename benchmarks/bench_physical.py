#!/usr/bin/env python3
"""Physical pick-and-place: real-time factor with and without recording, and the test matrix.

    python benchmarks/bench_physical.py                 # RTF at the chosen settings, recording off / on
    python benchmarks/bench_physical.py --matrix        # 3 slots x 2 box sizes x 2 goal-change times
    python benchmarks/bench_physical.py --sim FILE      # other plant settings (a MultibodyPlantConfig YAML, see models/scenarios/physical_simulation.yaml)

Each row is one physical run of the pick-and-place diagram
(:func:`drake_lfd.systems.pick_and_place.run_pick_and_place`, what
``diagrams/pick_and_place.py`` runs) in this process (the skill is fitted once
and reused: fitting is not part of the real-time factor).  Prints a table; ``--json`` also writes the rows.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import io
import json
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from drake_lfd.errors import DrakeLfdError  # noqa: E402
from drake_lfd.files import write_atomic  # noqa: E402
from drake_lfd.systems.pick_and_place import PickAndPlaceOptions, fit_skill, prepare_task, run_pick_and_place  # noqa: E402

#: final slots of the matrix (one rotated), and the two goal-change schedules (times of the two changes)
MATRIX_SLOTS = ("low_back+yaw-10", "high_back", "low_front+yaw-8")
MATRIX_TIMES = ((4.5, 6.0), (5.0, 6.5))
MATRIX_SCENARIOS = ("box_shelf", "box_shelf_wide")
#: the issue's targets
TARGETS = {"box_final_position_error_m": 0.02, "box_slip_max_m": 0.010, "box_tilt_max_rad": 0.0523599,
           "closed_chain_position_error_max_m": 0.005, "closed_chain_rotation_error_max_rad": 0.0349066}


class OneFit:
    """Fit the skill on the first call only (fitting is the same for every run and not what is measured)."""

    def __init__(self):
        self.fitted = None

    def __call__(self, *args):
        if self.fitted is None:
            self.fitted = fit_skill(*args)
        return self.fitted


def schedule(slot, times):
    """The default's first two goals, then ``slot``: two changes at ``times``."""
    return f"high_front@0,low_back@{times[0]},{slot}@{times[1]}"


def run_one(fit, options, recording, series=False):
    """One physical run: its summary (``{"refused": message}`` if refused), and its per-tick series if asked."""
    gc.collect()  # the last run's garbage, collected outside this run's timing
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            summary, trace, _ = run_pick_and_place(prepare_task(PickAndPlaceOptions(**options), fit=fit),
                                                   record=recording)
    except DrakeLfdError as e:
        summary, trace = {"refused": str(e)}, None
    return (summary, trace) if series else summary


def passes(s):
    return (not s.get("box_dropped", True) and s.get("joint_limit_violations", 1) == 0
            and all(s[k] <= v for k, v in TARGETS.items()))


COLUMNS = [("placed_mm", "box_final_position_error_m", 1e3), ("slip_mm", "box_slip_max_m", 1e3),
           ("tilt_deg", "box_tilt_max_rad", 57.29578), ("cc_mm", "closed_chain_position_error_max_m", 1e3),
           ("cc_deg", "closed_chain_rotation_error_max_rad", 57.29578), ("sq_mean_N", "squeeze_force_n_mean", 1),
           ("sq_max_N", "squeeze_force_n_max", 1), ("jl", "joint_limit_violations", 1),
           ("rtf", "realtime_factor", 1), ("rtf_cpu", "realtime_factor_cpu", 1)]


def print_table(rows):
    head = f"{'run':44s} " + " ".join(f"{c:>9s}" for c, _, _ in COLUMNS) + "  drop  ok"
    print(head)
    print("-" * len(head))
    for name, s in rows:
        if "refused" in s:
            print(f"{name:44s} refused: {s['refused']}")
            continue
        vals = " ".join(f"{s[k] * f:9.2f}" for _, k, f in COLUMNS)
        print(f"{name:44s} {vals}  {str(s['box_dropped'])[0]:>4s}  {'yes' if passes(s) else 'NO'}")


def plot_governor(fit, extra, png):
    """The 5.0 s / 6.5 s change to high_back, governed and not: joint speed, closed chain, slip over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    goal = schedule("high_back", MATRIX_TIMES[1])
    traces, summaries = {}, {}
    for name, no_governor in (("speed governor", False), ("no governor", True)):
        summaries[name], traces[name] = run_one(fit, {**extra, "goal": goal, "no_governor": no_governor}, False,
                                                series=True)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    colors = {"speed governor": "tab:blue", "no governor": "tab:red"}
    for name, d in traces.items():
        c = colors[name]
        axes[0].plot(d["t"], d["joint_speed_fraction"], color=c, label=f"{name}: measured")
        axes[0].plot(d["t"], d["commanded_joint_speed_fraction"], color=c, ls=":", lw=1, label=f"{name}: commanded")
        axes[1].plot(d["t"], 1e3 * d["closed_chain_m"] * d["transport"] / np.where(d["transport"] > 0, 1, np.nan),
                     color=c, label=name)
        axes[2].plot(d["t"], 1e3 * d["slip_m"], color=c, label=name)
    axes[0].axhline(1.0, color="k", lw=0.8)
    axes[0].set_ylabel("fastest joint /\nits speed limit")
    axes[0].set_ylim(0, 1.4)
    axes[1].axhline(5.0, color="k", lw=0.8)
    axes[1].set_ylabel("closed-chain error\nwhile held, mm")
    axes[1].set_ylim(0, 30)
    axes[2].axhline(10.0, color="k", lw=0.8)
    axes[2].set_ylabel("box slip in the\npalms, mm")
    axes[2].set_ylim(0, 30)
    axes[2].set_xlabel("time, s (goal changes at 5.0 s and 6.5 s; black lines: the targets)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, ncol=2, loc="upper left")
    g, f = summaries["speed governor"], summaries["no governor"]
    lost = "box lost" if f["box_dropped"] else f"slip {f['box_slip_max_m'] * 1e3:.1f} mm"
    fig.suptitle(f"Physical carry, late goal change: governed {g['joint_limit_violations']} limit violations, "
                 f"slip {g['box_slip_max_m'] * 1e3:.1f} mm; ungoverned {f['joint_limit_violations']}, {lost}",
                 fontsize=9)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_atomic(png, buf.getvalue())
    print(f"wrote {png}")
    return 0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--matrix", action="store_true", help="run the 3 x 2 x 2 test matrix (recording off)")
    ap.add_argument("--sim", default=None, help="plant settings YAML (default: the physical run's own)")
    ap.add_argument("--leader-prior", choices=("frames", "additive"), default="frames",
                    help="the leader adapter's prior (default: the frame-aware prior, the run's default)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per RTF row (the median is shown)")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows to this file")
    ap.add_argument("--plot", type=Path, default=None,
                    help="write a figure of a late goal change with and without the speed governor (PNG) and exit")
    args = ap.parse_args(argv)
    fit = OneFit()
    extra = {"sim": args.sim} if args.sim else {}
    extra["leader_prior"] = args.leader_prior
    if args.plot is not None:
        return plot_governor(fit, extra, args.plot)
    rows = []
    n_runs = 0
    t0 = time.perf_counter()
    if args.matrix:
        for scen in MATRIX_SCENARIOS:
            for slot in MATRIX_SLOTS:
                for times in MATRIX_TIMES:
                    s = run_one(fit, {**extra, "scenario": scen, "goal": schedule(slot, times)}, False)
                    n_runs += 1
                    rows.append((f"{scen} {slot} @{times[0]}/{times[1]}", s))
    else:
        for recording in (False, True):
            runs = []
            for _ in range(args.repeat):
                runs.append(run_one(fit, extra, recording))
                n_runs += 1
            # The median run (a shared machine's neighbours only ever slow a run down).
            ordered = sorted(runs, key=lambda r: r.get("realtime_factor", 0))
            median = ordered[len(ordered) // 2]
            median["realtime_factor_all"] = [r.get("realtime_factor", 0) for r in ordered]
            rows.append((f"default, recording {'on' if recording else 'off'} (median of {len(runs)})", median))
    print_table(rows)
    for name, s in rows:
        if "realtime_factor_all" in s:
            print(f"{name}: real-time factor of every run {[round(x, 2) for x in s['realtime_factor_all']]}")
    print(f"\n{n_runs} runs in {time.perf_counter() - t0:.0f} s on {os.cpu_count()} cores; targets: placed <= 20 mm, "
          "slip <= 10 mm, tilt <= 3 deg, closed chain <= 5 mm / 2 deg, no joint-limit violation, not dropped")
    if args.json:
        write_atomic(args.json, json.dumps([{"run": n, **s} for n, s in rows], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
