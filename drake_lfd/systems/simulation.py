"""Running a built diagram: the simulator, the recording, the wall and CPU time of the run alone."""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus


@dataclass
class SimulationResult:
    """What :func:`simulate` measured: simulated seconds, wall and CPU seconds of the loop (the process's),
    per-step wall and CPU times (the simulator thread's)."""

    simulator: Simulator
    duration: float
    planned: float
    wall: float
    cpu: float
    recorded: bool = False
    step_wall_ms: list = field(default_factory=list)
    step_cpu_ms: list = field(default_factory=list)

    @property
    def context(self):
        return self.simulator.get_context()


def make_simulator(diagram, initialize=(), realtime: bool = False) -> Simulator:
    """A Simulator of ``diagram``; each of ``initialize`` is called with the root context (set initial state)."""
    simulator = Simulator(diagram)
    for f in initialize:
        f(simulator.get_mutable_context())
    if realtime:
        simulator.set_target_realtime_rate(1.0)
    return simulator


def simulate(simulator: Simulator, duration: float, *, replay=None, unfinished=None, extend_step: float = 0.5,
             extend_max: float = 10.0, time_steps: bool = False, progress=None,
             progress_every: float = 0.25) -> SimulationResult:
    """Initialize and advance to ``duration``, recording into ``replay`` (a MeshcatReplay) if given.

    ``unfinished(t)``: while it is true at the end, run on by ``extend_step``
    (at most ``extend_max`` s more), e.g. where a speed governor slowed the
    motion.  ``time_steps``: also time every simulator step (wall and CPU ms).
    ``progress``: a text stream that gets a line ``simulated time <t> s`` every
    ``progress_every`` simulated seconds (a live run says how far it is; a
    machine too busy to keep to the wall clock falls behind it, and the line
    says by how much the simulation, not the wall, has advanced).
    """
    if progress is not None and not progress_every > 0:
        raise ValueError(f"progress_every: expected a period > 0 s, got {progress_every!r}")
    steps_wall, steps_cpu = [], []
    last = [time.perf_counter(), time.process_time()]
    next_report = [0.0]

    def monitor(context):
        # The simulator thread's CPU time, not the process's: reading the whole process's sums every
        # thread's, which takes the other CPUs' locks -- on a loaded VM a wait of tens of ms in the
        # very tick it measures.
        if time_steps:
            now, cpu = time.perf_counter(), time.thread_time()
            steps_wall.append((now - last[0]) * 1e3)
            steps_cpu.append((cpu - last[1]) * 1e3)
            last[0], last[1] = now, cpu
        if progress is not None:
            t = context.get_time()
            if t >= next_report[0]:
                print(f"simulated time {t:.3f} s", file=progress, flush=True)
                next_report[0] = (math.floor(t / progress_every + 1e-9) + 1) * progress_every
        return EventStatus.Succeeded()

    if replay is not None:
        replay.start()
    simulator.Initialize()
    if time_steps or progress is not None:
        simulator.set_monitor(monitor)
    # The set-up's objects are collected and frozen now: a collection in the loop then walks only
    # what the ticks allocate, not the whole heap (a pause of tens of ms in some tick).
    gc.collect()
    gc.freeze()
    w0, c0 = time.perf_counter(), time.process_time()
    last[0], last[1] = w0, time.thread_time()
    end = duration
    try:
        simulator.AdvanceTo(end)
        while unfinished is not None and unfinished(simulator.get_context().get_time()) and end < duration + extend_max:
            end = min(end + extend_step, duration + extend_max)
            simulator.AdvanceTo(end)
    finally:
        gc.unfreeze()
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if replay is not None:
        replay.finish()
    return SimulationResult(simulator, end, duration, wall, cpu, replay is not None, steps_wall, steps_cpu)
