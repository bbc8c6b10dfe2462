"""Where the transport tick's CPU goes: exclusive CPU time per stage, on approach and on carry ticks.

Runs the fused human-robot transport (video source, no Meshcat) on the
benchmark's 9 s synthetic carry (``bench_perception.py --loop``'s), with each
Python stage of the tick wrapped in a timer of the simulator thread's CPU
time that counts a stage's own time only (a stage's calls into another
wrapped stage are that stage's), and prints, separately for the ticks
before the grasp (the approach: both palms re-conditioned on the hands'
via-points with a run-time anchor) and after it (the carry window), each
stage's mean CPU per tick, its calls per tick and its share of the tick.
``rest`` is the tick's CPU minus the wrapped stages: Drake's C++ dual-arm
IK, the kinematic station's C++ parts, and the framework's dispatch.  The
wrappers cost about a microsecond per call, so the shares are close but not
equal to an unwrapped run's; ``bench_perception.py --loop`` times the tick
unwrapped.

Usage::

    python benchmarks/bench_transport_stages.py [--source video|keypoints] [--seed 0] [--repeat 2]
"""

from __future__ import annotations

import argparse
import collections
import functools
import tempfile
import time

import numpy as np

import drake_lfd.coupling as coupling
import drake_lfd.perception.aruco as aruco
import drake_lfd.perception.follower as follower
import drake_lfd.perception.fusion as fusion
import drake_lfd.perception.moving_grasp as moving_grasp
import drake_lfd.perception.safety as safety
import drake_lfd.systems.hands as hands
import drake_lfd.systems.station as station
from drake_lfd.perception.synth import SynthConfig, write_synthetic
from drake_lfd.systems.transport import TransportOptions, prepare_transport, run_transport

#: (owner, attribute, label) of every wrapped stage
STAGES = [
    (aruco.ArucoHandTracker, "track", "track (ArUco + PnP + world pose)"),
    (aruco.VideoHandSource, "_read_grey", "decode (MJPG)"),
    (hands.HandSourceSystem, "_calc_obs", "hand source (frame bookkeeping)"),
    (fusion.BoxPoseFusion, "step_at", "fusion (both hands -> box)"),
    (safety.ViaPointSafetyFilter, "step", "safety filter"),
    (hands.HandSafetyFilterSystem, "_update", "safety filter system"),
    (hands.HumanLedGraspTargets, "_poses", "grasp targets (eq. 9)"),
    (hands.HumanLedGraspTargets, "targets", "grasp targets + via-poses (older code)"),
    (hands.HumanLedGraspTargets, "_vias", "approach via-poses"),
    (hands.HumanLedGraspTargets, "grasp_velocities", "grasp velocities"),
    (hands.PhaseClock, "_update", "phase clock"),
    (moving_grasp.MovingGraspReplanner, "step_moving", "approach re-plan (eq. 10, anchored)"),
    (follower.ApproachReplanner, "step", "approach re-plan, per-hand (eq. 10)"),
    (follower.CarryWindow, "condition", "carry window (eq. 10)"),
    (follower.CarryWindow, "window", "carry window (eq. 10)"),
    (follower.CarryWindowPoses, "rows", "carry window: the tick's rows as poses"),
    (hands, "rate_limit_pose7", "command limiter"),
    (hands.PalmFollower, "plan", "palm follower: plan"),
    (hands.PalmFollower, "_plan", "palm follower: plan"),
    (hands.PalmFollower, "_calc_traj", "palm follower: output"),
    (hands.PalmFollower, "_calc_tick", "palm follower: the tick's adaptation"),
    (hands.PalmFollower, "_latch", "palm follower: latch"),
    (coupling.RoleChain, "follower_poses", "coupled target (eq. 9), older code"),
    (hands.CoupledTarget, "_calc_target", "coupled target (eq. 9)"),
    (hands.CarryCommand, "desired", "carry command"),
    (hands, "pose7_to_rigid_transform", "pose7 -> RigidTransform"),
    (hands.GraspTriggeredBox, "_update", "kinematic box (update)"),
    (station.KinematicBox, "_calc_positions", "kinematic box: positions"),
    (hands.GraspTriggeredBox, "_box", "kinematic box: pose when asked"),
]


class _Timers:
    """Exclusive thread-CPU per label, per tick (the tick is set by the safety filter's update)."""

    def __init__(self):
        self.tick = 0
        self.stack = []
        self.per_tick = collections.defaultdict(lambda: collections.defaultdict(float))
        self.calls = collections.defaultdict(lambda: collections.Counter())

    def wrap(self, owner, name, label):
        f = getattr(owner, name)

        @functools.wraps(f)
        def timed(*a, **k):
            t0 = time.thread_time()
            self.stack.append(0.0)
            try:
                return f(*a, **k)
            finally:
                dt = time.thread_time() - t0
                child = self.stack.pop()
                self.per_tick[self.tick][label] += dt - child
                self.calls[self.tick][label] += 1
                if self.stack:
                    self.stack[-1] += dt

        setattr(owner, name, timed)
        return f


class _Read:
    """A video capture whose ``read`` is a stage of its own (decoding)."""

    def __init__(self, cap, timers):
        self._cap, self._timers = cap, timers

    def __getattr__(self, name):
        return getattr(self._cap, name)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=("video", "keypoints"), default="video")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=2, help="runs; the table is their mean")
    args = ap.parse_args(argv)

    timers = _Timers()
    # A stage the code at hand does not have (an older revision, for a before / after) is left out.
    originals = [(o, n, timers.wrap(o, n, label)) for o, n, label in STAGES if hasattr(o, n)]
    _Read.read = lambda self: self._cap.read()
    originals.append((_Read, "read", timers.wrap(_Read, "read", "decode (MJPG)")))
    open_video = aruco.open_video
    aruco.open_video = lambda path: (lambda r: (_Read(r[0], timers),) + r[1:])(open_video(path))
    update = hands.HandSafetyFilterSystem._update

    def first_of_tick(self, context, state):
        timers.tick = int(round(context.get_time() * 30))
        return update(self, context, state)

    hands.HandSafetyFilterSystem._update = first_of_tick
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = write_synthetic(tmp, SynthConfig(duration=9.0, hold_start=4.0, long_occlusion=0.8, seed=args.seed),
                                  progress=None)
            inp = out.video if args.source == "video" else out.keypoints
            rows = {"approach": [], "carry": []}
            for _ in range(args.repeat):
                timers.per_tick.clear()
                timers.calls.clear()
                summary, stages, result, _ = run_transport(prepare_transport(TransportOptions(source=args.source,
                                                                                              input=inp)))
                cpu = result.step_cpu_ms[1:]
                log, t_grasp = stages.command.log, stages.command.t_grasp
                # Step k (1-based) of the monitor ends at tick k's time; that tick's events run in step k + 1.
                for k in range(1, len(cpu)):
                    if k not in log or k not in timers.per_tick:
                        continue
                    mode = "carry" if log[k][2] >= t_grasp - 1e-9 else "approach"
                    rows[mode].append((cpu[k], dict(timers.per_tick[k]), dict(timers.calls[k])))
    finally:
        for o, n, f in originals:
            setattr(o, n, f)
        aruco.open_video = open_video
        hands.HandSafetyFilterSystem._update = update
    print(f"transport tick, source {args.source}, fused, 9 s carry, {args.repeat} run(s): exclusive CPU per stage "
          f"(simulator thread), mean over the ticks of each mode")
    for mode, ticks in rows.items():
        if not ticks:
            continue
        n = len(ticks)
        tick_cpu = np.array([t[0] for t in ticks])
        stage = collections.defaultdict(float)
        calls = collections.defaultdict(float)
        for _, per, c in ticks:
            for k, v in per.items():
                stage[k] += 1e3 * v / n
            for k, v in c.items():
                calls[k] += v / n
        print(f"\n{mode}: {n} ticks, tick CPU mean {tick_cpu.mean():.3f} ms, p50 {np.median(tick_cpu):.3f} ms")
        print(f"| {'stage':<38} | ms / tick | calls / tick | share |")
        print(f"|{'-' * 40}|-----------|--------------|-------|")
        for k, v in sorted(stage.items(), key=lambda kv: -kv[1]):
            print(f"| {k:<38} | {v:9.3f} | {calls[k]:12.2f} | {100 * v / tick_cpu.mean():4.0f}% |")
        rest = tick_cpu.mean() - sum(stage.values())
        print(f"| {'rest: C++ IK, station, framework':<38} | {rest:9.3f} | {'':>12} | {100 * rest / tick_cpu.mean():4.0f}% |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
