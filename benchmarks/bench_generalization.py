#!/usr/bin/env python3
"""Generalization of the pick-and-place: random goal schedules, and how every run ended.

    python benchmarks/bench_generalization.py --schedules 200 --seed 0 --jobs 2 --csv out/gen.csv
    python benchmarks/bench_generalization.py --schedules 200 --seed 0 --kinematic --jobs 2

Each schedule is drawn at random: a first slot (the goal from the start), a
second slot at the first change time, and at the second change time the
second slot turned about the vertical and shifted sideways (world y) and in
depth (world x); the box's width is drawn too, from 0.10-0.30 m: the pre-run
check accepts every width in that range at all four slots (0.32 m meets the
left upper arm in front of the lower boards).  The ranges are printed and
every one of them is an option.  Each run is ``diagrams/pick_and_place.py``
run through its command line (``--goal``, ``--box-width``, ``--summary``), a
process of its own, ``--jobs`` at a time; the fitted skill is cached, so only
the first run fits it and the fit is not what is measured.

Every run ends in one of:

* ``success``: exit 0 and every target met (box within 2 cm of the final
  goal, slip <= 10 mm and tilt <= 3 deg while held, executed closed chain
  <= 5 mm / 2 deg physical or <= 1 mm / 0.5 deg kinematic, no joint-limit
  violation, nothing but the palms touching the box while held);
* ``handled``: a non-zero exit that says why (refused before the run, or
  stopped safely during it), with no thrown box and no limit violation;
* ``failed``: a target missed, reported by a non-zero exit;
* ``silent``: a target missed (or a thrown box) with exit 0 -- the worst;
* ``crashed``: the run raised.

Prints the ranges, the success rate, a row per run that is not a success
with its causes (which metric, by how much, when) and the run's own
messages, and writes a CSV of all runs (``--csv``).  A progress bar goes to
stderr.  Exit status 0 when no run is silent or crashed.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from multiprocessing.pool import ThreadPool
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from drake_lfd.targets import missed_targets  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

#: a box this far (m) from the goal at the end was not placed but thrown or dropped off the rack
THROWN_M = 0.5


@dataclasses.dataclass
class Ranges:
    """What a schedule is drawn from (uniformly)."""

    slots: tuple
    change_times: tuple = (3.5, 7.5)
    min_gap: float = 0.3
    yaw_deg: float = 12.0
    dy: float = 0.03
    dx: float = 0.015
    #: the widths the pre-run check accepts at every slot (docs/generalization.md), not only the trained box's
    box_width: tuple = (0.10, 0.30)

    def describe(self) -> str:
        return (f"first and second slot from {', '.join(self.slots)}; change times in [{self.change_times[0]:g}, "
                f"{self.change_times[1]:g}] s, at least {self.min_gap:g} s apart; final slot = the second turned "
                f"by U(-{self.yaw_deg:g}, {self.yaw_deg:g}) deg, shifted by U(-{self.dy * 100:g}, "
                f"{self.dy * 100:g}) cm sideways (y) and U(-{self.dx * 100:g}, {self.dx * 100:g}) cm in depth (x); "
                f"box width U({self.box_width[0]:.3f}, {self.box_width[1]:.3f}) m")


def draw_schedules(n: int, seed: int, ranges: Ranges) -> list[dict]:
    """``n`` random schedules: dicts with ``goal`` (the ``--goal`` text) and ``box_width``."""
    rng = np.random.default_rng(seed)
    lo, hi = ranges.change_times
    out = []
    for i in range(n):
        first, second = (ranges.slots[k] for k in rng.integers(len(ranges.slots), size=2))
        while True:
            t1, t2 = np.sort(rng.uniform(lo, hi, size=2))
            if t2 - t1 >= ranges.min_gap:
                break
        yaw = rng.uniform(-ranges.yaw_deg, ranges.yaw_deg)
        dy = rng.uniform(-ranges.dy, ranges.dy)
        dx = rng.uniform(-ranges.dx, ranges.dx)
        width = rng.uniform(*ranges.box_width)
        goal = (f"{first}@0,{second}@{t1:.2f},"
                f"{second}+yaw{yaw:.1f}+dy{dy:.3f}+dx{dx:.3f}@{t2:.2f}")
        out.append({"index": i, "goal": goal, "box_width": round(float(width), 4)})
    return out


# -- one run ----------------------------------------------------------------------------------------------

#: the diagram's exit statuses (drake_lfd.systems.pick_and_place_summary); any other is a crash
KNOWN_EXITS = (0, 2, 3, 4, 5)


def run_schedule(job: dict) -> dict:
    """One run of ``diagrams/pick_and_place.py`` as a user runs it, in its own process: exit status, summary, output.

    Every run loads the fitted skill from the cache (the first one fits it), so the fit is not what is
    measured; a process of its own per run means no run sees another's state.
    """
    out_dir = Path(job["out_dir"])
    summary_path = out_dir / f"run{job['index']:04d}.json"
    log_path = out_dir / f"run{job['index']:04d}.log"
    cmd = [sys.executable, str(ROOT / "diagrams" / "pick_and_place.py"), "--goal", job["goal"],
           "--box-width", f"{job['box_width']}", "--summary", str(summary_path), "--no-meshcat", *job["extra"]]
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT).returncode
    wall = time.perf_counter() - t0
    text = log_path.read_text(errors="replace")
    error = None
    if "Traceback (most recent call last)" in text or rc not in KNOWN_EXITS:
        tail = [ln for ln in text.strip().splitlines() if ln.strip()][-1:] or [f"exit {rc}"]
        rc, error = None, f"exit {rc}: {tail[0].strip()}"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else None
    return dict(job, exit=rc, error=error, summary=summary, log=text, wall_s=wall)


# -- judging a run ------------------------------------------------------------------------------------------

def judge(result: dict, kinematic: bool) -> dict:
    """Outcome (success / handled / failed / silent / crashed) and the causes of a run."""
    s, rc = result["summary"], result["exit"]
    causes = []
    thrown = violations = False
    if s is not None:
        # The project's own table of targets (the diagram's exit status reads the same one).
        causes = missed_targets(s, "kinematic" if kinematic else "physical")
        violations = bool(int(s.get("joint_limit_violations", 0) or 0))
        err = s.get("box_final_position_error_m", 0.0)
        thrown = bool(s.get("box_dropped")) and not (isinstance(err, (int, float)) and err < THROWN_M)
        if thrown:
            causes = [c if c != "box dropped" else "box thrown" for c in causes]
        if s.get("stopped"):
            causes.append(f"safe stop at {s.get('stop_time_s') or float('nan'):.2f} s: {s.get('stop_reason', '?')}")
    if rc is None:
        outcome = "crashed"
        causes.append(result["error"] or "raised")
    elif rc == 0:
        outcome = "silent" if causes else "success"
        if s is None:
            outcome, causes = "silent", causes + ["exit 0 but no summary written"]
    else:
        reason = _refusal(result["log"])
        if s is None:
            outcome = "handled"
            causes.append(f"refused (exit {rc}): {reason}" if reason else f"exit {rc}, no summary")
        elif s.get("stopped") and not thrown and not violations:
            outcome = "handled"
        else:
            outcome = "failed"
            if not causes:
                causes.append(f"exit {rc}: {reason}" if reason else f"exit {rc} with every target met")
    return {"outcome": outcome, "causes": causes, "thrown": thrown, "violations": violations}


def _refusal(log: str) -> str:
    """The run's last ``error: ...`` line (``pick_and_place.py: error: ...`` as the script prints it), without the prefix."""
    found = [m.group(1) for m in (_ERROR.match(ln.strip()) for ln in log.splitlines()) if m]
    return found[-1].strip() if found else ""


_ERROR = re.compile(r"^(?:\S+: )?error: (.*)$")


# -- the batch ---------------------------------------------------------------------------------------------

def _progress(done, n, t0, counts):
    width = 30
    filled = int(width * done / max(n, 1))
    eta = (time.perf_counter() - t0) / max(done, 1) * (n - done)
    tally = " ".join(f"{k} {v}" for k, v in counts.items() if v)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{n}  ETA {eta:5.0f} s  {tally}   ")
    sys.stderr.flush()


CSV_FIELDS = ("index", "goal", "box_width", "outcome", "exit", "causes", "box_final_position_error_m",
              "box_slip_max_m", "box_tilt_max_rad", "closed_chain_position_error_max_m",
              "closed_chain_rotation_error_max_rad", "joint_limit_violations", "box_dropped",
              "box_touched_while_held", "speed_scale_min", "time_scaling_extra_s", "stopped", "stop_time_s",
              "stop_reason", "late_change_blends", "realtime_factor", "wall_s", "messages")


def csv_row(r: dict) -> dict:
    s = r["summary"] or {}
    row = {k: s.get(k, "") for k in CSV_FIELDS}
    row.update(index=r["index"], goal=r["goal"], box_width=r["box_width"], outcome=r["outcome"], exit=r["exit"],
               causes="; ".join(r["causes"]), wall_s=f"{r['wall_s']:.1f}",
               box_touched_while_held=" ".join(s.get("box_touched_while_held") or []),
               messages=" | ".join(s.get("messages", [])))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--schedules", type=int, default=20, help="how many random schedules (default 20)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the draw (default 0)")
    ap.add_argument("--kinematic", action="store_true", help="kinematic runs (default: physical)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--csv", type=Path, default=None, help="write every run's row to this CSV")
    ap.add_argument("--out-dir", type=Path, default=None,
                    help="keep each run's summary JSON and output here (default: a temporary directory)")
    ap.add_argument("--scenario", default=None, help="scenario YAML passed to every run (default: the diagram's)")
    ap.add_argument("--slots", default=None, help="comma-separated slots to draw from (default: all the scenario's)")
    ap.add_argument("--change-times", type=float, nargs=2, default=(3.5, 7.5), metavar=("LO", "HI"),
                    help="range of the two goal-change times, s (default 3.5 7.5)")
    ap.add_argument("--min-gap", type=float, default=0.3, help="least time between the two changes, s (default 0.3)")
    ap.add_argument("--yaw", type=float, default=12.0, help="final slot's turn range +-DEG (default 12)")
    ap.add_argument("--dy", type=float, default=0.03, help="final slot's sideways shift range +-M (default 0.03)")
    ap.add_argument("--dx", type=float, default=0.015, help="final slot's depth shift range +-M (default 0.015)")
    ap.add_argument("--box-width", type=float, nargs=2, default=(0.10, 0.30), metavar=("LO", "HI"),
                    help="range of the box width, m (default 0.10 0.30: what the pre-run check accepts at "
                         "every slot; the batches before used 0.18 0.24)")
    ap.add_argument("--only", type=int, nargs="*", default=None, help="run only these schedule indices")
    ap.add_argument("extra", nargs="*", help="after --: more arguments for every run (e.g. -- --no-governor)")
    args = ap.parse_args(argv)
    if args.schedules < 1 or args.jobs < 1:
        ap.error("--schedules and --jobs: expected at least 1")
    if not args.change_times[0] < args.change_times[1] or args.min_gap >= args.change_times[1] - args.change_times[0]:
        ap.error("--change-times: expected LO < HI, more than --min-gap apart")
    if not 0 < args.box_width[0] <= args.box_width[1]:
        ap.error("--box-width: expected 0 < LO <= HI")
    scen_path = Path(args.scenario) if args.scenario else ROOT / "models" / "scenarios" / "box_shelf.yaml"
    if not scen_path.is_file():
        scen_path = ROOT / "models" / "scenarios" / f"{args.scenario}.yaml"
    slots = (tuple(args.slots.split(",")) if args.slots else
             tuple(s["name"] for s in yaml.safe_load(scen_path.read_text())["slots"]))
    ranges = Ranges(slots, tuple(args.change_times), args.min_gap, args.yaw, args.dy, args.dx, tuple(args.box_width))
    mode = "kinematic" if args.kinematic else "physical"
    extra = (["--kinematic"] if args.kinematic else ["--physical"]) + list(args.extra)
    if args.scenario:
        extra += ["--scenario", args.scenario]
    schedules = draw_schedules(args.schedules, args.seed, ranges)
    if args.only is not None:
        schedules = [s for s in schedules if s["index"] in set(args.only)]
    if not schedules:
        ap.error("--only: no schedule of the draw has these indices")
    print(f"{len(schedules)} random schedules, seed {args.seed}, {mode}, {args.jobs} jobs")
    print(f"ranges: {ranges.describe()}")
    if args.extra:
        print(f"extra arguments: {' '.join(args.extra)}")
    tmp = None
    if args.out_dir is None:
        tmp = tempfile.TemporaryDirectory()
        out_dir = Path(tmp.name)
    else:
        out_dir = args.out_dir
        out_dir.mkdir(parents=True, exist_ok=True)
    jobs = [dict(s, out_dir=str(out_dir), extra=extra) for s in schedules]
    results = []
    counts = {k: 0 for k in ("success", "handled", "failed", "silent", "crashed")}
    t0 = time.perf_counter()
    _progress(0, len(jobs), t0, counts)

    def finished(r):
        r.update(judge(r, args.kinematic))
        counts[r["outcome"]] += 1
        results.append(r)
        _progress(len(results), len(jobs), t0, counts)

    # The first run alone (it fits and caches the skill if the cache has none), then the rest in parallel:
    # each run is a process of its own, so threads are enough to keep --jobs of them going.
    finished(run_schedule(jobs[0]))
    with ThreadPool(max(1, min(args.jobs, len(jobs) - 1))) as pool:
        for r in pool.imap_unordered(run_schedule, jobs[1:]):
            finished(r)
    sys.stderr.write("\n")
    results.sort(key=lambda r: r["index"])
    n = len(results)
    print(f"\n{mode}: {counts['success']}/{n} within every target ({100 * counts['success'] / n:.1f} %); "
          + ", ".join(f"{k} {v}" for k, v in counts.items() if k != "success")
          + f"; wall {time.perf_counter() - t0:.0f} s")
    thrown0 = sum(1 for r in results if r["exit"] == 0 and (r["thrown"] or r["violations"]))
    print(f"runs with a thrown box or a joint-limit violation that exited 0: {thrown0}")
    # Late changes whose plan joined the demonstration's path by the next keyframe (systems/late_change.py).
    blended = [r for r in results if int((r["summary"] or {}).get("late_change_blends", 0) or 0)]
    print(f"runs with a late change joined to the demonstration's path: {len(blended)} "
          f"({sum(r['outcome'] == 'success' for r in blended)} of them within every target)"
          + (f": #{', #'.join(str(r['index']) for r in blended)}" if blended else ""))
    others = [r for r in results if r["outcome"] != "success"]
    if others:
        print("\n| # | outcome | exit | goal | box width m | causes | the run's messages |")
        print("|---|---|---|---|---|---|---|")
        for r in others:
            msgs = [m for m in (r["summary"] or {}).get("messages", [])
                    if not m.startswith(("simulated demonstration", "box width"))]
            print(f"| {r['index']} | {r['outcome']} | {r['exit']} | `{r['goal']}` | {r['box_width']:.3f} | "
                  f"{'; '.join(r['causes'])} | {' / '.join(msgs)} |")
    if args.csv is not None:
        args.csv.parent.mkdir(parents=True, exist_ok=True)
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=CSV_FIELDS)
            w.writeheader()
            for r in results:
                w.writerow(csv_row(r))
        print(f"\nwrote {args.csv}")
    if tmp is not None:
        tmp.cleanup()
    return 1 if counts["silent"] or counts["crashed"] else 0


if __name__ == "__main__":
    sys.exit(main())
