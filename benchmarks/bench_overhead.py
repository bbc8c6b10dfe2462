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

The diagram runs Drake's C++ differential IK every tick, which the replay
does not: its CPU time on the run's own targets (the two desired poses the
diagram fed it at every tick, recorded in a run of their own and stepped
through the same ``DualArmDiffIKIntegrators``, which must reproduce the run's
joint angles bit for bit) bounds the ratio any LfD stages could reach: at
most replay / (replay + IK), the "cap" column.

    python benchmarks/bench_overhead.py [--repeat 3]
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
from pydrake.common.value import AbstractValue  # noqa: E402
from pydrake.math import RigidTransform  # noqa: E402
from pydrake.systems.framework import DiagramBuilder, LeafSystem  # noqa: E402
from pydrake.systems.primitives import TrajectorySource  # noqa: E402
from pydrake.trajectories import PiecewisePolynomial  # noqa: E402

from drake_lfd.systems.adam import load_adam_plant  # noqa: E402
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIKIntegrators  # noqa: E402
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
from drake_lfd.systems.settings import load_control_settings  # noqa: E402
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


class _TargetRecorder(LeafSystem):
    """Records both desired tcp poses at every tick as the IK reads them (a discrete update at the tick,
    like the IK's own, so it sees the same values); a bench-only probe, never part of a timed run."""

    def __init__(self):
        super().__init__()
        self.rows = []  # (t, {side: RigidTransform}); a probe's list, read after the run
        self._ports = {s: self.DeclareAbstractInputPort(f"{s}_pose_desired", AbstractValue.Make(RigidTransform()))
                       for s in ("left", "right")}
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / TICK_HZ, 0.0, self._record)

    def _record(self, context, discrete_state):
        self.rows.append((context.get_time(), {s: RigidTransform(p.Eval(context)) for s, p in self._ports.items()}))


def record_ik_targets(task):
    """The diagram run once more with a probe on the IK's inputs: its per-tick targets and commanded angles."""
    builder = DiagramBuilder()
    carry = add_pick_and_place(builder, task)
    probe = builder.AddSystem(_TargetRecorder())
    lead = task.skill.leader_side
    follow = "right" if lead == "left" else "left"
    builder.Connect(carry.stages.leader_sampler.GetOutputPort("pose"), probe.GetInputPort(f"{lead}_pose_desired"))
    builder.Connect(carry.stages.follower_sampler.GetOutputPort("pose"), probe.GetInputPort(f"{follow}_pose_desired"))
    diagram = builder.Build()
    simulator = make_simulator(diagram, [carry.initialize(task, diagram)])
    result = simulate(simulator, task.duration, unfinished=carry.unfinished(task.duration))
    _, q = carry.telemetry.arm_positions(result.context)
    return probe.rows, q


def run_ik_on_targets(task, rows, q_run, repeat=3):
    """CPU seconds of the diagram's C++ dual-arm IK stepped through the run's own targets (best of ``repeat``),
    less the loop's own Python; and whether it reproduced the run's joint angles exactly."""
    control_plant, _ = load_adam_plant()
    mode = getattr(load_control_settings().execution, "physical" if task.physical else "kinematic")
    ik = DualArmDiffIKIntegrators(task.q0, velocity_scale=mode.ik_velocity_scale, plant=control_plant)
    out = ik.GetOutputPort("arm_positions")
    ports = {s: ik.GetInputPort(f"{s}_pose_desired") for s in ("left", "right")}

    def loop(step):
        ctx = ik.CreateDefaultContext()
        ik.initialize(ctx)
        held = ctx.get_discrete_state().Clone()
        q = []
        c0 = time.thread_time()
        for _, X in rows:
            for s, port in ports.items():
                port.FixValue(ctx, X[s])
            if step:
                ctx.get_mutable_discrete_state().SetFrom(ik.EvalUniquePeriodicDiscreteUpdate(ctx))
            else:
                ctx.get_mutable_discrete_state().SetFrom(held)
            q.append(out.Eval(ctx).copy())
        return time.thread_time() - c0, np.array(q)

    best, null = float("inf"), float("inf")
    for _ in range(repeat):
        gc.collect()
        cpu, q = loop(True)
        best = min(best, cpu)
        null = min(null, loop(False)[0])
    # The logger samples the IK's output after each tick's update: row k of the run is q after k + 1 steps.
    n = min(len(q), len(q_run) - 1)
    same = bool(np.array_equal(q[:n], q_run[1:n + 1]))
    return max(best - null, 0.0), len(rows), same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs of each pair (the median ratio is shown)")
    args = ap.parse_args(argv)
    with contextlib.redirect_stderr(io.StringIO()):
        tasks = {mode: prepare_task(PickAndPlaceOptions(kinematic=mode == "kinematic", cache_dir=default_cache_dir()))
                 for mode in ("kinematic", "physical")}
    # The IK's work on each mode's own targets (recording does not change them).
    ik = {}
    for mode, task in tasks.items():
        gc.collect()
        targets, q_run = record_ik_targets(task)
        ik[mode] = run_ik_on_targets(task, targets, q_run)
    configs = [(mode, record) for mode in ("kinematic", "physical") for record in (False, True)]
    rows = {c: [] for c in configs}
    for i in range(args.repeat):
        # Round robin, and the diagram and its replay back to back: a busy spell of a shared machine
        # then slows a pair alike rather than one side of it.
        for mode, record in configs:
            task = tasks[mode]
            gc.collect()
            rtf_d, t, q, phase, box_d = run_diagram(task, record)
            gc.collect()
            rtf_r, box_r = run_replay(task, record, t, q, phase, float(t[-1]) + 1e-9)
            rows[(mode, record)].append((*rtf_d, *rtf_r, float(np.linalg.norm(box_d[:3] - box_r[:3])), len(t)))
        print(f"  round {i + 1}/{args.repeat}", file=sys.stderr, flush=True)
    print(f"\n{args.repeat} pairs per row, default goal schedule of each mode; medians over the pairs\n")
    print("| station | recording | RTF diagram | RTF replay (Drake alone) | ratio | ratios of the pairs | "
          "same on CPU time: diagram, replay, ratio | cap (CPU) | box diff mm | target |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    per_tick = {}
    for mode, record in configs:
        r = np.array(rows[(mode, record)])  # wall diagram, CPU diagram, wall replay, CPU replay, box diff, ticks
        ratios, cpu_ratios = r[:, 0] / r[:, 2], r[:, 1] / r[:, 3]
        ik_cpu, n_ik, _ = ik[mode]
        # CPU seconds per simulated second: 1 / RTF.  The cap: the replay plus the IK and nothing else.
        replay_cpu, diagram_cpu, ik_rate = 1.0 / np.median(r[:, 3]), 1.0 / np.median(r[:, 1]), ik_cpu / (n_ik / TICK_HZ)
        cap = replay_cpu / (replay_cpu + ik_rate)
        per_tick[(mode, record)] = (diagram_cpu - replay_cpu - ik_rate) / TICK_HZ
        target = TARGETS.get((mode, record))
        verdict = "" if target is None else f">= {target}: {'met' if np.median(ratios) >= target else 'NOT met'}"
        print(f"| {mode} | {'on' if record else 'off'} | {np.median(r[:, 0]):.1f} | {np.median(r[:, 2]):.1f} | "
              f"{np.median(ratios):.2f} | {', '.join(f'{x:.2f}' for x in ratios)} | {np.median(r[:, 1]):.1f}, "
              f"{np.median(r[:, 3]):.1f}, {np.median(cpu_ratios):.2f} | {cap:.2f} | {r[:, 4].max() * 1e3:.2f} | "
              f"{verdict} |")
    print("\nCPU time (the process's, all threads) is what the runs did; on a shared machine the wall time adds "
          "the waits for a core, so the CPU-time ratio is the steadier one.")
    for mode in ("kinematic", "physical"):
        ik_cpu, n_ik, same = ik[mode]
        print(f"\n{mode}: Drake's C++ dual-arm differential IK alone, stepped through the run's own {n_ik} ticks of "
              f"targets, takes {ik_cpu * 1e3:.0f} ms of CPU ({ik_cpu / n_ik * 1e6:.0f} us a tick, two LPs); it "
              f"{'reproduced' if same else 'did NOT reproduce'} the run's joint angles bit for bit.  The cap is the "
              "ratio with the replay plus this IK and LfD stages that cost nothing.")
        for record in (False, True):
            r = np.array(rows[(mode, record)])
            replay_cpu, ik_rate = 1.0 / np.median(r[:, 3]), ik_cpu / (n_ik / TICK_HZ)
            line = (f"  recording {'on' if record else 'off'}: the rest of the diagram (LfD stages, governor, "
                    f"watchdog, loggers, the framework's events) {per_tick[(mode, record)] * 1e6:.0f} us of CPU a tick")
            target = TARGETS.get((mode, record))
            if target is not None:
                room = (replay_cpu / target - replay_cpu - ik_rate) / TICK_HZ
                line += (f"; the target {target} leaves it {room * 1e6:.0f} us" if room > 0 else
                         f"; the target {target} is out of reach even at zero cost (the IK alone exceeds it)")
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
