#!/usr/bin/env python3
"""Each hot path against its floor -- the least work it must do -- measured in the same run.

Rows (best of alternated batches: every pair is timed in turn, and on a shared
machine the least-disturbed batch of each side is the fairest pair to divide):

* ``PoseAdapter.condition`` (6-D pose, 300 samples, 4 via-poses), the
  validating front door, and ``condition_six_trusted``, the control tick's
  path. Floor: the gain product ``einsum`` on the same shapes plus scipy's
  ``Rotation.from_rotvec(...).as_quat()`` on the 300 tangent rows (the
  arithmetic an adaptation cannot skip; it reads no input and checks nothing).
* the anchored update (a via-point at a run-time instant, value and rate, as
  on a goal change) through both paths. Floor: the one above plus the anchor's
  own unavoidable arithmetic in minimal numpy -- one kernel row (value and
  derivative) against the grid, the via rows and the training rows, the
  kernel sum of the mean there, the 2x2 Schur solve per dimension and the
  second gain product.
* movement_primitives' ProMP conditioned on a start and a goal plus its mean
  trajectory on the same 300 steps, beside ours (the ratio ProMP / ours).
* with ``--ticks``: the pick-and-place's LfD stages per 30 Hz tick
  (kinematic station, default schedule, no Meshcat) against the floor of
  each tick: the same math-layer calls on the same inputs, made directly
  (no Drake ports or events, no validation, no logging) -- on an ordinary
  tick the two trajectory samples and their ``RigidTransform``, on a goal
  tick also the plan, the two anchored adaptations and the coupling.

    python benchmarks/bench_floor.py [--repeat 300] [--ticks]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_condition import pose_demo  # noqa: E402
from pydrake.common.eigen_geometry import Quaternion  # noqa: E402
from pydrake.math import RigidTransform  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from drake_lfd.gp import Anchor, PosePrimitive  # noqa: E402
from drake_lfd.poses import PoseAnchor  # noqa: E402
from drake_lfd.se3 import compose_pose7  # noqa: E402
from drake_lfd.systems.lfd import TICK_HZ, ViaPoses  # noqa: E402
from drake_lfd.systems.pick_and_place import (  # noqa: E402
    PickAndPlaceOptions,
    add_pick_and_place,
    default_cache_dir,
    prepare_task,
)
from drake_lfd.systems.simulation import make_simulator, simulate  # noqa: E402

_SQRT5 = np.sqrt(5.0)


def alternate(fns: dict, repeat: int, number: int = 5) -> dict:
    """Seconds per call of each function: the best of ``repeat`` batches of ``number`` calls, timed in turn.

    The best batch, not the median: on a shared machine the other processes only ever add time, and
    the least-disturbed batch of each side is the fairest pair to divide.
    """
    times = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            times[k].append((time.perf_counter() - t0) / number)
    return {k: float(np.min(v)) for k, v in times.items()}


def setup():
    t, poses = pose_demo()
    via_t = np.array([0.0, 1.0, 2.0, 3.0])
    via = poses[[0, 100, 200, 299]].copy()
    via[:, :3] += [[0.02, 0.0, 0.0], [0.0, 0.05, 0.03], [-0.03, 0.02, 0.0], [0.05, -0.05, 0.02]]
    via[2:, 3:] = (Rotation.from_quat(via[2:, 3:]) * Rotation.from_euler("z", 20, degrees=True)).as_quat()
    tq = np.linspace(0, 3, 300)
    pp = PosePrimitive.fit(t, poses, seed=0)
    return t, poses, pp, pp.adapter(tq, via_t), via, tq


def floors(pp, pad, n_train: int):
    """The floor functions (see the module docstring), on the adapter's own shapes.

    They read the adapter's gain ``G``, ``K(T, T)^-1`` and row times (private: the floor must use the
    same arrays, not reproduce them) and time nothing but arithmetic on them.
    """
    ad = pad._ad
    M, (Q, r) = pp.gmp.n_dims, ad._G.shape[1:]
    tq = ad.t_query
    G = np.ascontiguousarray(ad._G)
    resid = np.random.default_rng(0).normal(size=(M, r))
    base = ad.prior_mean
    t0, t1 = pp.t_span
    X = np.linspace(t0, t1, n_train)           # the training rows' times
    alpha = np.random.default_rng(1).normal(size=(M, X.size))
    hp = pp.gmp.hyperparameters
    ell, sv = hp.length_scale[:, None], hp.signal_variance[:, None]
    Kinv = ad._Kinv
    T = ad._rows[0][0]
    fixed = np.concatenate([tq, T, X])
    yA = np.zeros((M, 2))

    def condition_floor():
        out = base + np.einsum("mqr,mr->qm", G, resid)
        return Rotation.from_rotvec(out[:, 3:]).as_quat()

    def anchored_floor():
        ta = 1.3
        d = fixed - ta
        u = _SQRT5 * np.abs(d) / ell
        e = np.exp(-u)
        k0 = sv * (1.0 + u + u * u / 3.0) * e
        k1 = sv * (-5.0 / 3.0) * d / ell**2 * (1.0 + u) * e
        K = np.stack([k0, -k1], axis=2)                          # (M, Q + r + N, 2)
        KqA, KTA, KXA = K[:, :Q], K[:, Q:Q + r], K[:, Q + r:]
        hA = np.einsum("mnk,mn->mk", KXA, alpha)
        B = Kinv @ KTA
        S = np.stack([np.stack([k0[:, 0], k1[:, 0]], 1), np.stack([k1[:, 0], k0[:, 0]], 1)], 1) \
            - np.swapaxes(KTA, 1, 2) @ B
        coef = np.linalg.solve(S, (yA - hA)[..., None])[..., 0]
        out = base + np.einsum("mqr,mr->qm", G, resid) + np.einsum("mqk,mk->qm", KqA - G @ KTA, coef)
        return Rotation.from_rotvec(out[:, 3:]).as_quat()

    return condition_floor, anchored_floor


def promp_condition_fn(t, poses, pp, via, tq):
    try:
        from movement_primitives.promp import ProMP
    except ImportError:
        return None
    six = pp.to_tangent(via)
    demo6 = pp.to_tangent(poses)
    promp = ProMP(n_dims=6, n_weights_per_dim=20)
    promp.imitate([t / t[-1]], [demo6])

    def fn():
        p1 = promp.condition_position(six[0], t=0.0, t_max=1.0)
        return p1.condition_position(six[-1], t=1.0, t_max=1.0).mean_trajectory(tq / tq[-1])
    return fn


def math_table(repeat: int):
    t, poses, pp, pad, via, tq = setup()
    six = pp.to_tangent(via)
    out = np.empty((tq.size, 7))
    rate = np.full(6, 0.05)
    a_six = Anchor(1.3, six[1], rate)
    a_pose = PoseAnchor(1.3, via[1], rate)
    a_six = Anchor(1.3, pp.to_tangent(via[1:2])[0], rate)  # the anchor pose as condition maps it
    # The two paths are one computation: check it on the timed inputs before timing them.
    assert np.array_equal(pad.condition(via), pad.condition_six_trusted(six))
    assert np.array_equal(pad.condition(via, anchor=a_pose), pad.condition_six_trusted(six, a_six))
    condition_floor, anchored_floor = floors(pp, pad, t.size)
    fns = {
        "condition": lambda: pad.condition(via),
        "trusted": lambda: pad.condition_six_trusted(six, None, out),
        "floor": condition_floor,
        "anchored": lambda: pad.condition(via, anchor=a_pose),
        "anchored trusted": lambda: pad.condition_six_trusted(six, a_six, out),
        "anchored floor": anchored_floor,
    }
    promp = promp_condition_fn(t, poses, pp, via, tq)
    if promp is not None:
        fns["promp"] = promp
    med = alternate(fns, repeat)
    f, fa = med["floor"], med["anchored floor"]
    pm = med.get("promp", float("nan"))
    rows = [
        ("PoseAdapter.condition (validating)", med["condition"], f, "<= 2x"),
        ("PoseAdapter.condition_six_trusted (the tick's path)", med["trusted"], f, "<= 2x"),
        ("anchored update, PoseAdapter.condition (validating)", med["anchored"], fa, "<= 2x"),
        ("anchored update, condition_six_trusted (the tick's path)", med["anchored trusted"], fa, "<= 2x"),
    ]
    print("\n6-D pose primitive, 300 samples, 4 via-poses; best of alternated batches\n")
    print("| hot path | ours (us) | floor (us) | ours / floor | target | ProMP (us) | ProMP / ours |")
    print("|---|---|---|---|---|---|---|")
    for name, ours, floor, target in rows:
        ok = "met" if ours / floor <= 2.0 else "NOT met"
        print(f"| {name} | {ours * 1e6:.1f} | {floor * 1e6:.1f} | {ours / floor:.2f} | {target}: {ok} | "
              f"{pm * 1e6:.0f} | {pm / ours:.1f} |")
    print(f"\nfloor of condition: einsum + scipy rotvec->quat = {f * 1e6:.1f} us; floor of the anchored update: "
          f"{fa * 1e6:.1f} us. ProMP: start + goal conditioning and its mean, movement_primitives "
          f"(target: ours >= 4x faster).")
    return fa


def tick_table(runs: int, anchored_floor_s: float):
    """The pick-and-place's LfD stages per tick against the floor of each tick (module docstring)."""
    task = prepare_task(PickAndPlaceOptions(kinematic=True, cache_dir=default_cache_dir()))
    measured, floors_ms, rtfs, goal_ticks = [], [], [], []
    for _ in range(runs):
        builder = DiagramBuilder()
        carry = add_pick_and_place(builder, task)
        diagram = builder.Build()
        simulator = make_simulator(diagram, [carry.initialize(task, diagram)])
        result = simulate(simulator, task.duration, unfinished=carry.unfinished(task.duration))
        rtfs.append(result.duration / result.wall)
        stages, ctx = carry.stages, result.context
        leader = stages.leader.get_history(stages.leader.GetMyContextFromRoot(ctx))
        follower = stages.follower.get_history(stages.follower.GetMyContextFromRoot(ctx))
        traj = leader[-1][1]
        held = np.flatnonzero((traj.t >= task.skill.hold_interval[0]) & (traj.t <= task.skill.hold_interval[1]))
        k, s = int(held[0]), 0.37
        a, b = traj.poses[k], traj.poses[k + 1]

        def sample_floor():
            p = (1.0 - s) * a + s * b
            q = p[3:] / np.sqrt(p[3:] @ p[3:])
            return RigidTransform(Quaternion(wxyz=[q[3], q[0], q[1], q[2]]), p[:3])

        poses_held, T_obj = traj.poses[held], np.asarray(carry.stages.coupling.T_obj)
        rep = alternate({"sample": sample_floor, "couple": lambda: compose_pose7(poses_held, T_obj, validate=False)},
                        200)
        # Each stage's floor where it logged work: an adaptation where the history has one at that tick.
        adapted = {"leader_adapter": {int(round(e[1].meta["anchor_time"] * TICK_HZ)) for e in leader},
                   "follower_adapter": {int(round(e[1].meta["anchor_time"] * TICK_HZ)) for e in follower}}
        per_tick, floor_tick = {}, {}
        for stage, ticks in stages.latency.per_stage.items():
            for tick, sec in ticks.items():
                per_tick[tick] = per_tick.get(tick, 0.0) + sec
                if stage == "samplers":
                    f = 2 * rep["sample"]
                elif stage in adapted:
                    f = anchored_floor_s if tick in adapted[stage] else 0.0
                elif stage.startswith("coupling"):
                    f = rep["couple"]
                else:  # the task's via-points: the schedule is planned before the run, its tick looks it up
                    f = 0.0
                floor_tick[tick] = floor_tick.get(tick, 0.0) + f
        ticks = sorted(per_tick)
        measured.append(np.array([per_tick[t] for t in ticks]) * 1e3)
        floors_ms.append(np.array([floor_tick[t] for t in ticks]) * 1e3)
        if len(leader) > 1:
            goal_ticks.append(replay_goal_ticks(stages, leader, task.skill.leader.gmp.n_training))
    m, f = np.concatenate(measured), np.concatenate(floors_ms)
    print(f"\npick-and-place LfD stages per tick (kinematic, default schedule, no Meshcat), {runs} runs, "
          f"{m.size} ticks; RTF median {np.median(rtfs):.1f}\n")
    print("| per-tick LfD stages | measured (ms) | floor (ms) | measured / floor | target |")
    print("|---|---|---|---|---|")
    for q in (50, 99):
        mq, fq = np.percentile(m, q), np.percentile(f, q)
        target = f"<= 2x: {'met' if mq <= 2 * fq else 'NOT met'}" if q == 99 else ""
        print(f"| p{q} | {mq:.3f} | {fq:.3f} | {mq / fq:.2f} | {target} |")
    print(f"| max | {m.max():.3f} | {f.max():.3f} | {m.max() / f.max():.2f} | |")
    if goal_ticks:
        g = np.array(goal_ticks[-1])  # per goal change: adapt, its clearance repair, the rest, the anchored floor
        print("\nthe leader's adaptation on each goal change, replayed outside the simulation on the run's own "
              "inputs (best of 20; a wall time immune to the machine's load):\n")
        print("| goal change | adapt (ms) | its clearance repair (ms) | adapt without the repair (ms) | "
              "anchored floor (ms) | without the repair / floor |")
        print("|---|---|---|---|---|---|")
        for i, (tot, rep, rest, fl) in enumerate(g):
            print(f"| {i + 1} | {tot * 1e3:.3f} | {rep * 1e3:.3f} | {rest * 1e3:.3f} | {fl * 1e3:.3f} | "
                  f"{rest / fl:.2f} |")


def replay_goal_ticks(stages, leader_history, n_train: int, repeat: int = 20) -> list:
    """``(adapt s, clearance repair s, the rest s, floor s)`` (each the best of ``repeat``) per goal change: the leader adapter's ``adapt`` on the goal's
    via-poses, anchored where the run anchored it, to the trajectory then in effect; the floor on the
    skill adapter's own shapes."""
    _, anchored_floor = floors(stages.leader.primitive, stages.leader.adapter, n_train)
    anchored_floor_s = alternate({"floor": anchored_floor}, repeat)["floor"]
    out = []
    for (_, before), (_, after) in zip(leader_history[:-1], leader_history[1:]):
        goal = next(g for _, g in stages.goals.events if g.revision == after.revision)
        plan = stages.task.plan(goal)
        via = ViaPoses(after.revision, plan.times, plan.leader)
        now = float(after.meta["anchor_time"])
        best, best_rest, best_rep = np.inf, np.inf, np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            traj = stages.leader.adapt(via, now, before)
            dt = time.perf_counter() - t0
            rep = float(traj.meta.get("repair_seconds", 0.0))
            best, best_rest, best_rep = min(best, dt), min(best_rest, dt - rep), min(best_rep, rep)
        out.append((best, best_rep, best_rest, anchored_floor_s))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=300, help="alternated batches per row")
    ap.add_argument("--ticks", action="store_true", help="also the pick-and-place LfD stages per tick")
    ap.add_argument("--runs", type=int, default=3, help="with --ticks: runs of the diagram")
    args = ap.parse_args(argv)
    with contextlib.redirect_stderr(io.StringIO()):
        anchored_floor_s = math_table(args.repeat)
        if args.ticks:
            tick_table(args.runs, anchored_floor_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
