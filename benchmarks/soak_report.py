#!/usr/bin/env python3
"""Tables of a soak's summary JSON (``diagrams/pick_and_place.py --soak MINUTES --summary s.json``), in Markdown.

    python benchmarks/soak_report.py out/soak_kinematic.json [out/soak_physical.json ...]

Prints, per summary, the totals (cycles, outcomes, memory) and the per-target
rates, then one row per simulated minute (memory, tick latency, outcomes).
"""

from __future__ import annotations

import argparse
import json
import sys


def _f(v, fmt="{:.2f}"):
    return "n/a" if v is None else fmt.format(v)


def report(summary: dict) -> str:
    mode = summary.get("mode", "?")
    minutes = summary.get("minutes", [])
    lines = [f"### {mode} soak, {summary['duration_s'] / 60:.0f} simulated minutes", ""]
    lines += ["| figure | value |", "|---|---|"]
    rate = summary.get("success_rate")
    rows = [
        ("cycles completed", summary["cycles_completed"]),
        ("within every target", f"{summary['cycles_met_every_target']} ({_f(None if rate is None else 100 * rate, '{:.1f}')} %)"),
        ("missed / safe stops / overran", f"{summary['cycles_missed']} / {summary['cycles_stopped']} / "
                                         f"{summary.get('cycles_overran', 0)}"),
        ("returns to the start posture (failed)", f"{summary.get('returns_to_start', 0)} "
                                                  f"({summary.get('returns_to_start_failed', 0)})"),
        ("cycles with a non-finite joint command", summary["cycles_with_nonfinite_joint_commands"]),
        ("joint-limit violations", summary["joint_limit_violations"]),
        ("real-time factor (wall / CPU)", f"{_f(summary.get('realtime_factor'), '{:.1f}')} / "
                                          f"{_f(summary.get('realtime_factor_cpu'), '{:.1f}')}"),
    ]
    lines += [f"| {k} | {v} |" for k, v in rows]
    # Start: the set-up done (diagram, fit, Initialize, the clearance check's warm-up), before the first
    # tick; end: after the last tick and the last cycle's summary.
    lines += ["", "| memory, MB | start (before the first tick) | after the first minute | end | growth |",
              "|---|---|---|---|---|"]
    for key, name in (("rss", "RSS"), ("rss_anon", "anonymous (RssAnon)"), ("rss_file", "file-backed (RssFile)"),
                      ("heap_in_use", "C heap in use (mallinfo2)")):
        a, b = summary.get(f"{key}_mb_start"), summary.get(f"{key}_mb_end")
        m1 = minutes[0].get(f"{key}_mb") if minutes else None
        growth = None if a is None or b is None else b - a
        lines.append(f"| {name} | {_f(a, '{:.1f}')} | {_f(m1, '{:.1f}')} | {_f(b, '{:.1f}')} | "
                     f"{_f(growth, '{:+.2f}')} |")
    lines += ["", "| target | met | of | rate | worst |", "|---|---|---|---|---|"]
    for key, t in summary.get("per_target", {}).items():
        lines.append(f"| {key} | {t['met']} | {t['of']} | {100 * t['rate']:.1f} % | {_f(t.get('worst'), '{:.4g}')} |")
    lines += ["", "| minute | RSS (anon / file) MB | tick p50 / p99 ms | LfD stages p50 / p99 ms | x real time | "
              "cycles done | within every target | missed | stopped |", "|---|---|---|---|---|---|---|---|---|"]
    for m in minutes:
        mem = f"{m['rss_mb']:.1f} ({_f(m.get('rss_anon_mb'), '{:.1f}')} / {_f(m.get('rss_file_mb'), '{:.1f}')})"
        lines.append(f"| {m['minute_end_s'] / 60:.1f} | {mem} | {_f(m['tick_ms_p50'])} / {_f(m['tick_ms_p99'])} | "
                     f"{_f(m['lfd_ms_p50'], '{:.3f}')} / {_f(m['lfd_ms_p99'])} | {_f(m['realtime_factor'], '{:.1f}')} | "
                     f"{m['cycles_completed']} | {m['cycles_met']} | {m['cycles_missed']} | {m['cycles_stopped']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("summaries", nargs="+", help="soak summary JSON files")
    args = ap.parse_args(argv)
    for path in args.summaries:
        try:
            with open(path) as f:
                summary = json.load(f)
        except (OSError, ValueError) as e:
            print(f"error: {path}: {e}", file=sys.stderr)
            return 2
        if not summary.get("cycles") or "minutes" not in summary:
            print(f"error: {path}: not the summary of a soak (no per-minute rows)", file=sys.stderr)
            return 2
        print(report(summary))
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
