#!/usr/bin/env python3
"""Drake's differential IK options for the dual-arm step, on the pick-and-place run's own targets.

The diagram's IK (:class:`~drake_lfd.systems.dual_arm_diff_ik.DualArmDiffIKIntegrators`,
one ``DifferentialInverseKinematicsIntegrator`` per arm) is recorded once on
each mode's default run: its two desired poses at every tick and the joint
angles it commanded.  Each option then steps through those targets from the
same start, in one process, and the table gives its CPU time a tick (best of
``--repeat``, the loop's own Python subtracted where it is not part of the
option) and how far its joint angles end up from the run's (0 = the same
motion, so the same chain and placement figures).

* **integrators** -- the diagram's: C++ on the tick (FK, Jacobian, one LP per
  arm through ``DoDifferentialInverseKinematics``, solved by CLP);
* **python, 1 pass** -- :class:`~drake_lfd.systems.dual_arm_diff_ik.DualArmDiffIK`
  with ``iterations=1``: the same LP per arm, called from Python with the FK and
  Jacobian from the bindings.

    python benchmarks/bench_diff_ik.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import io
import os
import sys
import time

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_overhead import record_ik_targets, run_ik_on_targets  # noqa: E402

from drake_lfd.systems.adam import load_adam_plant  # noqa: E402
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK  # noqa: E402
from drake_lfd.systems.pick_and_place import PickAndPlaceOptions, default_cache_dir, prepare_task  # noqa: E402
from drake_lfd.systems.settings import load_control_settings  # noqa: E402


def run_python_ik(task, rows, q_run, repeat):
    """The Python DualArmDiffIK, one pass a tick, stepped through the recorded targets: (CPU s, max |dq| rad)."""
    control_plant, _ = load_adam_plant()
    mode = getattr(load_control_settings().execution, "physical" if task.physical else "kinematic")
    ik = DualArmDiffIK(task.q0, velocity_scale=mode.ik_velocity_scale, iterations=1, plant=control_plant)
    best, q_out = float("inf"), None
    for _ in range(repeat):
        gc.collect()
        q, out = np.array(task.q0, float), []
        c0 = time.thread_time()
        for _, X in rows:
            q, _status = ik.step(q, X)
            out.append(q)
        best = min(best, time.thread_time() - c0)
        q_out = np.array(out)
    n = min(len(q_out), len(q_run) - 1)
    return best, float(np.abs(q_out[:n] - q_run[1:n + 1]).max())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of each option (the best is shown)")
    args = ap.parse_args(argv)
    print("| mode | option | CPU a tick (us) | max joint difference from the run (rad) |")
    print("|---|---|---|---|")
    for mode in ("kinematic", "physical"):
        with contextlib.redirect_stderr(io.StringIO()):
            task = prepare_task(PickAndPlaceOptions(kinematic=mode == "kinematic", cache_dir=default_cache_dir()))
        rows, q_run = record_ik_targets(task)
        cpu, n, same = run_ik_on_targets(task, rows, q_run, args.repeat)
        print(f"| {mode} | integrators (the diagram's) | {cpu / n * 1e6:.0f} | {'0 (bit for bit)' if same else 'differs'} |")
        cpu_py, dq = run_python_ik(task, rows, q_run, args.repeat)
        print(f"| {mode} | python, 1 pass | {cpu_py / len(rows) * 1e6:.0f} | {dq:.2e} |")
    print("\nBoth build and solve the same MathematicalProgram per arm each tick (DoDifferentialInverseKinematics): "
          "with a full-rank 6 x 6 Jacobian it has no nullspace cost, so it is an LP and Drake solves it with CLP "
          "whatever DifferentialInverseKinematicsParameters say (their solver options only tune CLP).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
