#!/usr/bin/env python3
"""What the LfD stages cost on top of Drake itself: the pick-and-place diagram against a bare replay.

For each station (kinematic, physical), with and without Meshcat recording,
this runs, in one process and alternating:

* **diagram** -- the whole pick-and-place diagram (GP primitive, goal source,
  task via-points, two pathwise adapters, SE(3) coupling, speed governor where
  the mode has one, samplers, the C++ dual-arm IK, the station, the loggers,
  and with recording the MeshcatVisualizer and the trajectory drawer);
* **replay** -- the same station and the same visualizer driven by the joint
  angles that run commanded (and the phase it ran on), replayed from a
  zero-order-hold ``PiecewisePolynomial`` through ``TrajectorySource``: no LfD
  stage, no IK, no Python on the tick except what the station has itself.

The real-time factor of each is simulated time over the wall time of
``Simulator.AdvanceTo`` (set-up excluded), and beside it over the process's
CPU time in the same span (steadier on a shared machine, where the wall time
adds the waits for a core); the ratio diagram / replay is the
fraction of Drake's own speed the LfD stages leave (1 = free).  The replay's
box must end where the diagram's did (the column "box diff"), so that it is
the same motion.  Targets: physical >= 0.8, kinematic with recording >= 0.5.

    python benchmarks/bench_overhead.py [--repeat 3]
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

import numpy as np  # noqa: E402
from pydrake.common.value import AbstractValue  # noqa: E402
from pydrake.math import RigidTransform  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import ConstantValueSource, TrajectorySource  # noqa: E402
from pydrake.trajectories import PiecewisePolynomial  # noqa: E402

from drake_lfd.systems.adam import load_adam_plant  # noqa: E402
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators  # noqa: E402
from drake_lfd.systems.lfd import TICK_HZ  # noqa: E402
from drake_lfd.systems.meshcat_replay import add_meshcat_replay  # noqa: E402
from drake_lfd.systems.physical_station import initialize_physical_station  # noqa: E402
from drake_lfd.systems.pick_and_place import (  # noqa: E402
    CAMERA,
    PickAndPlaceOptions,
    add_pick_and_place,
    add_trajectory_drawer,
    default_cache_dir,
    prepare_task,
)
from drake_lfd.systems.simulation import make_simulator, simulate  # noqa: E402
from drake_lfd.systems.wiring import add_station  # noqa: E402

TARGETS = {("physical", False): 0.8, ("physical", True): 0.8, ("kinematic", True): 0.5}


def run_diagram(task, record):
    """The whole diagram: its real-time factor, the joint angles and phase it commanded, the box's final pose."""
    builder = DiagramBuilder()
    carry = add_pick_and_place(builder, task)
    replay = None
    if record:
        replay = add_meshcat_replay(builder, carry.station.GetOutputPort("query_object"), camera=CAMERA)
        add_trajectory_drawer(builder, carry.stages, replay)
    diagram = builder.Build()
    simulator = make_simulator(diagram, [carry.initialize(task, diagram)])
    result = simulate(simulator, task.duration, replay=replay, unfinished=carry.unfinished(task.duration))
    t, q = carry.telemetry.arm_positions(result.context)
    _, box = carry.telemetry.box_poses(result.context)
    return (result.duration / result.wall, result.duration / result.cpu), t, q, carry.telemetry.phase_at(t), box[-1]


def run_replay(task, record, t, q, phase, duration):
    """The same station and visualizer, its command and phase replayed from the diagram's run."""
    skill = task.skill
    names = list(skill.via_names)
    grip_times = (skill.via_times[names.index("grasp")], skill.via_times[names.index("slot")], skill.hold_interval[1])
    builder = DiagramBuilder()
    control_plant, _ = load_adam_plant()
    station = add_station(builder, task.scenario, "physical" if task.physical else "kinematic", grip_times,
                          holder="left", phase_input=True, controller_plant=control_plant)
    # The IK's output is a 30 Hz discrete signal, held between ticks as the station saw it; the breakpoints
    # half a tick early, so that a tick's event (at k / 30 in floating point) reads that tick's value.
    t_hold = t - 0.5 / TICK_HZ
    command = builder.AddNamedSystem("command", TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t_hold, q.T)))
    clock = builder.AddNamedSystem("phase", TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t_hold,
                                                                                                phase[None, :])))
    builder.Connect(command.get_output_port(), station.arm_positions_input)
    builder.Connect(clock.get_output_port(), station.GetInputPort("phase"))
    replay = add_meshcat_replay(builder, station.GetOutputPort("query_object"), camera=CAMERA) if record else None
    diagram = builder.Build()
    init = []
    if task.physical:
        init.append(lambda ctx: initialize_physical_station(station, ctx, diagram, q[0]))
    simulator = make_simulator(diagram, init)
    result = simulate(simulator, duration, replay=replay)
    box = station.box_pose_output.Eval(station.diagram.GetMyContextFromRoot(result.context))
    return (result.duration / result.wall, result.duration / result.cpu), np.asarray(box)


def run_ik_alone(task, duration):
    """The C++ dual-arm differential IK on its own, held on fixed targets 5 cm above the start: its RTF (wall, CPU)."""
    control_plant, _ = load_adam_plant()
    X0 = DualArmDiffIK(task.q0, plant=control_plant).tcp_poses(task.q0)
    builder = DiagramBuilder()
    ik = builder.AddSystem(DualArmDiffIKIntegrators(task.q0, plant=control_plant))
    for side in ("left", "right"):
        target = RigidTransform(X0[side].rotation(), X0[side].translation() + [0.0, 0.0, 0.05])
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(target)))
        builder.Connect(source.get_output_port(), ik.GetInputPort(f"{side}_pose_desired"))
    diagram = builder.Build()
    result = simulate(make_simulator(diagram, [lambda ctx: ik.initialize(ctx, diagram)]), duration)
    return result.duration / result.wall, result.duration / result.cpu


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of each pair (the median ratio is shown)")
    args = ap.parse_args(argv)
    with contextlib.redirect_stderr(io.StringIO()):
        tasks = {mode: prepare_task(PickAndPlaceOptions(kinematic=mode == "kinematic", cache_dir=default_cache_dir()))
                 for mode in ("kinematic", "physical")}
    configs = [(mode, record) for mode in ("kinematic", "physical") for record in (False, True)]
    rows = {c: [] for c in configs}
    ik_alone = []
    for i in range(args.repeat):
        # Round robin, and the diagram and its replay back to back: a busy spell of a shared machine
        # then slows a pair alike rather than one side of it.
        for mode, record in configs:
            task = tasks[mode]
            gc.collect()
            rtf_d, t, q, phase, box_d = run_diagram(task, record)
            gc.collect()
            rtf_r, box_r = run_replay(task, record, t, q, phase, float(t[-1]) + 1e-9)
            rows[(mode, record)].append((*rtf_d, *rtf_r, float(np.linalg.norm(box_d[:3] - box_r[:3]))))
        gc.collect()
        ik_alone.append(run_ik_alone(tasks["kinematic"], tasks["kinematic"].duration))
        print(f"  round {i + 1}/{args.repeat}", file=sys.stderr, flush=True)
    print(f"\n{args.repeat} pairs per row, default goal schedule of each mode; medians over the pairs\n")
    print("| station | recording | RTF diagram | RTF replay (Drake alone) | ratio | ratios of the pairs | "
          "same on CPU time: diagram, replay, ratio | box diff mm | target |")
    print("|---|---|---|---|---|---|---|---|---|")
    for mode, record in configs:
        r = np.array(rows[(mode, record)])  # wall diagram, CPU diagram, wall replay, CPU replay, box diff
        ratios, cpu_ratios = r[:, 0] / r[:, 2], r[:, 1] / r[:, 3]
        target = TARGETS.get((mode, record))
        verdict = "" if target is None else f">= {target}: {'met' if np.median(ratios) >= target else 'NOT met'}"
        print(f"| {mode} | {'on' if record else 'off'} | {np.median(r[:, 0]):.1f} | {np.median(r[:, 2]):.1f} | "
              f"{np.median(ratios):.2f} | {', '.join(f'{x:.2f}' for x in ratios)} | {np.median(r[:, 1]):.1f}, "
              f"{np.median(r[:, 3]):.1f}, {np.median(cpu_ratios):.2f} | {r[:, 4].max() * 1e3:.2f} | {verdict} |")
    print("\nCPU time (the process's, all threads) is what the runs did; on a shared machine the wall time adds "
          "the waits for a core, so the CPU-time ratio is the steadier one.")
    ik = np.array(ik_alone)  # wall, CPU
    print(f"\nFor scale, in the same run: the C++ dual-arm differential IK alone (two QPs a tick, fixed targets) "
          f"runs at RTF {np.median(ik[:, 0]):.0f} (CPU time: {np.median(ik[:, 1]):.0f}; median of {len(ik)}); the "
          f"diagram runs it every tick.")
    # The diagram does at least the replay's work plus the IK's, so its ratio cannot pass
    # 1 / (1 + RTF_replay / RTF_IK) even if every LfD stage cost nothing.
    for record in (False, True):
        r = np.array(rows[("kinematic", record)])
        cap_wall = 1.0 / (1.0 + np.median(r[:, 2]) / np.median(ik[:, 0]))
        cap_cpu = 1.0 / (1.0 + np.median(r[:, 3]) / np.median(ik[:, 1]))
        print(f"Kinematic, recording {'on' if record else 'off'}: with the IK alone in the loop and zero-cost LfD "
              f"stages the ratio could reach at most {cap_wall:.2f} (CPU time: {cap_cpu:.2f}).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
