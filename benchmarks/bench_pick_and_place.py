"""Real-time factor and LfD tick latency of the pick-and-place diagram.

Runs the diagram (``--kinematic``, default goal schedule) several times in each
configuration, in one process, after one shared fit:

* with Meshcat recording (what ``--html`` costs) and without any visualization;
* with the speed governor (the default) and without (``--no-governor``), to
  read off what the governor costs (the ratio of the two in the same round);
* with Drake's C++ differential-IK integrators (the default) and with the
  Python dual-arm IK (three linearize-and-solve passes per tick).

Prints, per configuration, the median real-time factor (simulated time / wall
time of ``Simulator.AdvanceTo``), the median of the runs' LfD tick latency p50
and p99, and the closed-chain error, so the targets (real-time factor >= 50
with recording; LfD p99 <= 2 ms) are read off next to what they are compared
with.  The speed governor's cost is printed as the governed run's real-time
factor over the ungoverned one's of the same round (wall and CPU time; target
>= 0.9), beside the governor's own CPU time per run (its tick update, timed in
the run) and the load average.  ``--clock-floor`` adds the governor's floor: the same diagram
with a phase clock in the governor's place (its ports and log row, the phase at full speed, no
profile and no lag check), what any Python phase source costs by itself.  Run:
``python benchmarks/bench_pick_and_place.py [--runs 5] [--governor-only] [--clock-floor] [--python-tick]
[--governor-parts]`` (``--python-tick``: also the governor with its Python tick and pydrake's kinematics,
``native=False``, what the compiled tick replaced; ``--governor-parts``: that Python tick's CPU split into its
profile renewals, profile extensions, lag checks and the rest of its tick).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import io
import os
import sys

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import time  # noqa: E402

import numpy as np  # noqa: E402

from drake_lfd.systems import wiring  # noqa: E402
from drake_lfd.systems.governor import SpeedGovernor  # noqa: E402
from drake_lfd.systems.lfd import TICK_HZ  # noqa: E402
from drake_lfd.systems.pick_and_place import PickAndPlaceOptions, fit_skill, prepare_task, run_pick_and_place  # noqa: E402


def time_governor_updates(cpu: list, cls=SpeedGovernor):
    """Add the CPU time of every tick update of ``cls`` to ``cpu[0]`` (seconds, this thread's)."""
    update = cls._update

    def timed(self, context, discrete_state):
        t0 = time.thread_time()
        try:
            return update(self, context, discrete_state)
        finally:
            cpu[0] += time.thread_time() - t0

    cls._update = timed


#: the governor's parts timed by ``--governor-parts``: method, what it is
GOVERNOR_PARTS = (("_renew_profile", "profile renewals (twists of the window ahead)"),
                  ("_extend_profile", "profile extensions (Jacobian blocks)"),
                  ("_lag", "tracking-lag checks (forward kinematics)"))


def time_governor_parts(parts: dict) -> None:
    """Add the CPU time and the number of calls of each of :data:`GOVERNOR_PARTS` to ``parts[name]``
    (``[seconds, calls]``; called inside the tick update, so they are part of its time)."""
    for name, _ in GOVERNOR_PARTS:
        method = getattr(SpeedGovernor, name)

        def timed(self, *args, _method=method, _acc=parts.setdefault(name, [0.0, 0])):
            t0 = time.thread_time()
            try:
                return _method(self, *args)
            finally:
                _acc[0] += time.thread_time() - t0
                _acc[1] += 1

        setattr(SpeedGovernor, name, timed)


class PythonTickGovernor(SpeedGovernor):
    """The governor with its Python tick and pydrake's kinematics (``native=False``): what the compiled tick
    replaced, for comparison in the same run (the same decisions, ``tests/systems/test_governor_native.py``)."""

    def __init__(self, *args, **kwargs):
        kwargs["native"] = False
        super().__init__(*args, **kwargs)


class PhaseClockOnly(SpeedGovernor):
    """The governor's floor: its ports, state and log row, but a tick that only advances the phase at full
    speed (no profile, no lag check).  What a Python phase source costs the diagram by itself."""

    def _update(self, context, discrete_state):
        x = discrete_state.get_mutable_value(self._state_i)
        phase_now = float(x[0])
        phase = phase_now + self.period
        x[0] = phase
        self.log.append((context.get_time(), phase_now, 1.0, float("nan"), 0.0))
        out_phase, out_ahead, _ = self._out_i
        discrete_state.get_mutable_value(out_phase)[0] = phase
        discrete_state.get_mutable_value(out_ahead)[0] = phase + self.period


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--governor-only", action="store_true",
                    help="only the C++ IK configurations with and without the speed governor (what it costs)")
    ap.add_argument("--clock-floor", action="store_true",
                    help="also run the governor's floor: a phase clock in its place (no visualization)")
    ap.add_argument("--governor-parts", action="store_true",
                    help="also time the Python tick's profile renewals, extensions and lag checks (CPU per run)")
    ap.add_argument("--python-tick", action="store_true",
                    help="also run the governor with its Python tick (native=False), what the compiled one replaced")
    args = ap.parse_args(argv)
    # Fit once, then reuse it in every run: this benchmark is about the tick, not the learner.
    fitted = {}

    def fit_once(*a):
        if "skill" not in fitted:
            fitted["skill"] = fit_skill(*a)
        return fitted["skill"]

    configs = [
        ("recording, C++ IK (speed governor, the default)", True, {}),
        ("recording, C++ IK, --no-governor", True, {"no_governor": True}),
        ("no visualization, C++ IK", False, {}),
        ("no visualization, C++ IK, --no-governor", False, {"no_governor": True}),
    ]
    if args.clock_floor:
        configs.append(("no visualization, C++ IK, a phase clock in the governor's place", False, {"clock": True}))
    if args.python_tick or args.governor_parts:
        configs.append(("no visualization, C++ IK, the governor's Python tick (native=False)", False,
                        {"python_tick": True}))
    if not args.governor_only:
        configs += [("recording, Python IK", True, {"python_ik": True}),
                    ("no visualization, Python IK", False, {"python_ik": True})]
    runs = {name: [] for name, _, _ in configs}
    governor_cpu = [0.0]
    parts = {}
    if args.governor_parts:
        time_governor_parts(parts)
    time_governor_updates(governor_cpu)
    time_governor_updates(governor_cpu, PhaseClockOnly)  # (PythonTickGovernor inherits the timed update)
    loads = [os.getloadavg()[0]]
    # Round robin over the configurations, so that a busy spell of a shared machine
    # slows them all alike rather than one of them.
    for i in range(args.runs):
        for name, record, options in configs:
            gc.collect()  # the last run's garbage, collected outside this run's timing
            options = dict(options)
            clock, python_tick = options.pop("clock", False), options.pop("python_tick", False)
            wiring.SpeedGovernor = PhaseClockOnly if clock else PythonTickGovernor if python_tick else SpeedGovernor
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                task = prepare_task(PickAndPlaceOptions(kinematic=True, **options), fit=fit_once)
                governor_cpu[0] = 0.0
                for acc in parts.values():
                    acc[:] = [0.0, 0]
                summary = run_pick_and_place(task, record=record)[0]
            wiring.SpeedGovernor = SpeedGovernor
            summary["governor_cpu_ms"] = governor_cpu[0] * 1e3
            summary["governor_parts"] = {name: tuple(acc) for name, acc in parts.items()}
            runs[name].append(summary)
        loads.append(os.getloadavg()[0])
        print(f"  round {i + 1}/{args.runs}", file=sys.stderr, flush=True)
    rows = []
    for name, _, _ in configs:
        med = lambda k: float(np.median([r[k] for r in runs[name]]))  # noqa: E731
        rows.append((name, med("realtime_factor"), med("realtime_factor_cpu"), med("tick_latency_ms_p50"),
                     med("tick_latency_ms_p99"), max(r["closed_chain_position_error_max_m"] for r in runs[name]),
                     runs[name][0]["ticks"], med("governor_cpu_ms")))
    print(f"\n{args.runs} runs per configuration, default goal schedule, kinematic mode; medians over runs; "
          f"load average {min(loads):.1f}-{max(loads):.1f}\n")
    print("| configuration | real-time factor | RTF (CPU time) | LfD p50 ms | LfD p99 ms | executed chain max mm | ticks "
          "| governor CPU ms per run |")
    print("|---|---|---|---|---|---|---|---|")
    for name, rtf, rtf_cpu, p50, p99, chain, ticks, gov_ms in rows:
        print(f"| {name} | {rtf:.1f} | {rtf_cpu:.1f} | {p50:.3f} | {p99:.3f} | {chain * 1e3:.3f} | {ticks} "
              f"| {gov_ms:.1f} |")
    # What the governor costs: per round, the governed run's real-time factor over the ungoverned one's
    # of the same round (a busy spell of the machine slows both), then the median over rounds.
    # Beside it, the governor's own CPU time per run over the ungoverned run's CPU time per simulated
    # second times the governed run's simulated time: what the governor alone would take off the ratio.
    print("\n| speed governor's cost | RTF governed / ungoverned, median of rounds (range) | same, CPU time "
          "| governor's own CPU / the run's |")
    print("|---|---|---|---|")
    for label, gov, free in (("recording", configs[0][0], configs[1][0]),
                             ("no visualization", configs[2][0], configs[3][0])):
        r = [a["realtime_factor"] / b["realtime_factor"] for a, b in zip(runs[gov], runs[free])]
        c = [a["realtime_factor_cpu"] / b["realtime_factor_cpu"] for a, b in zip(runs[gov], runs[free])]
        own = [a["governor_cpu_ms"] * 1e-3 / (a["ticks"] / TICK_HZ / b["realtime_factor_cpu"])
               for a, b in zip(runs[gov], runs[free])]
        print(f"| {label} | {np.median(r):.2f} ({min(r):.2f}-{max(r):.2f}) | {np.median(c):.2f} "
              f"({min(c):.2f}-{max(c):.2f}) | {100 * np.median(own):.1f} % |")
    if args.clock_floor:
        clock, free = configs[4][0], configs[3][0]
        r = [a["realtime_factor"] / b["realtime_factor"] for a, b in zip(runs[clock], runs[free])]
        c = [a["realtime_factor_cpu"] / b["realtime_factor_cpu"] for a, b in zip(runs[clock], runs[free])]
        print(f"| no visualization, a phase clock alone (the floor of any Python phase source) | {np.median(r):.2f} "
              f"({min(r):.2f}-{max(r):.2f}) | {np.median(c):.2f} ({min(c):.2f}-{max(c):.2f}) | "
              f"{np.median([a['governor_cpu_ms'] for a in runs[clock]]):.1f} ms per run |")
    py_rows = [c[0] for c in configs if c[2].get("python_tick")]
    if py_rows:
        py, free = py_rows[0], configs[3][0]
        r = [a["realtime_factor"] / b["realtime_factor"] for a, b in zip(runs[py], runs[free])]
        c = [a["realtime_factor_cpu"] / b["realtime_factor_cpu"] for a, b in zip(runs[py], runs[free])]
        print(f"| no visualization, the governor's Python tick (native=False) | {np.median(r):.2f} "
              f"({min(r):.2f}-{max(r):.2f}) | {np.median(c):.2f} ({min(c):.2f}-{max(c):.2f}) | "
              f"{np.median([a['governor_cpu_ms'] for a in runs[py]]):.1f} ms per run |")
    if args.governor_parts:
        print("\n| the Python tick's part (native=False; CPU per run, median) | no visualization | calls per run |")
        print("|---|---|---|")
        for name, what in GOVERNOR_PARTS + (("", "the rest of the tick update"),):
            cells = []
            for gov in (py_rows[0],):
                if name:
                    cells.append(np.median([r["governor_parts"][name][0] * 1e3 for r in runs[gov]]))
                else:
                    cells.append(np.median([r["governor_cpu_ms"] - sum(v[0] * 1e3 for v in r["governor_parts"].values())
                                            for r in runs[gov]]))
            calls = runs[py_rows[0]][0]["governor_parts"][name][1] if name else runs[py_rows[0]][0]["ticks"]
            print(f"| {what} | {cells[0]:.1f} ms | {calls} |")


if __name__ == "__main__":
    main()
