#!/usr/bin/env python3
"""Cost of the clearance check and repair per adaptation, next to the adaptation itself.

    python benchmarks/bench_clearance.py [--scenario box_shelf_beam_obstacle] [--n 40]

For each of ``--n`` anchored re-adaptations of the leader (a goal change from
the scenario's first goal to its second, anchored at times spread over the
approach and the carry) it times, in the same run: the pathwise adaptation
(``PoseAdapter.condition`` with the anchor), the clearance check alone (the
sweep of the plan's future on the scene's grid: what a plan that needs no
repair costs), the adapter's hook (:class:`~drake_lfd.systems.clearance.ClearanceRepair`:
the check, the repair where needed), and, for
comparison, one plan's sweep with SceneGraph queries per sample instead of the
grid (the box and palm probes' points as ``ComputeSignedDistanceToPoint``
calls).  Prints p50 / p99 (ms, wall and CPU: on a shared machine the CPU time
is the steadier) and the ratios; the grid's build time once.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.poses import PoseAnchor
from drake_lfd.repair import sweep
from drake_lfd.systems.clearance import leader_adapter, make_clearance_repair, static_scene_query
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK
from drake_lfd.systems.lfd import rigid_transform_to_pose7
from drake_lfd.systems.pick_and_place import PickAndPlaceOptions, default_cache_dir, prepare_task
from drake_lfd.systems.wiring import lfd_time_grid


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="box_shelf_beam_obstacle")
    ap.add_argument("--n", type=int, default=40)
    args = ap.parse_args(argv)
    task = prepare_task(PickAndPlaceOptions(scenario=args.scenario, cache_dir=default_cache_dir()))
    skill = task.skill
    X0 = DualArmDiffIK(task.q0).tcp_poses(task.q0)
    starts = rigid_transform_to_pose7(X0["left"]), rigid_transform_to_pose7(X0["right"])
    t0 = time.perf_counter()
    rep = make_clearance_repair(task, *starts)
    build = time.perf_counter() - t0
    tg = lfd_time_grid(skill, task.duration)
    ad = leader_adapter(task, tg)  # the run's leader prior
    goals = [g for _, g in task.goal_events]
    first = rep.check(ad, ad.condition(skill.plan(goals[0].keyframes, *starts).leader)).poses
    target = skill.plan(goals[-1].keyframes, *starts).leader
    stages = ("adapt", "check", "check + repair")
    times = {name: ([], []) for name in stages}
    repairs, failed = [], []
    _, _, query = static_scene_query(task.scenario)
    qo = query()

    def timed(name, f):
        w, c = time.perf_counter(), time.process_time()
        out = f()
        times[name][0].append(time.perf_counter() - w)
        times[name][1].append(time.process_time() - c)
        return out

    for ta in np.linspace(3.2, 5.5, args.n):
        k = int(np.argmin(np.abs(tg - ta)))
        six = skill.leader.to_tangent(first[k - 1:k + 2])
        anchor = PoseAnchor(tg[k], first[k], (six[2] - six[0]) / (tg[k + 1] - tg[k - 1]))
        plan = timed("adapt", lambda: ad.condition(target, anchor=anchor))
        # The check alone: the sweep of the plan's future (what a plan that needs no repair costs) ...
        timed("check", lambda: sweep(rep.grid, tg, plan, rep.probes, rep.settings.exact_below, tg[k]))
        # ... and what the adapter's hook does: the check, the repair where needed, the summary of it.
        _, meta = timed("check + repair", lambda: rep(ad, plan, tg[k], True, first))
        repairs.append(len(meta["repair_times"]) + len(meta["repair_keep_times"]))
        if not meta["repair_ok"]:
            failed.append(f"anchor {tg[k]:.2f} s: {meta['repair_reason']}")
    sg = []
    # One plan swept by SceneGraph point queries (the alternative to the grid), a few times.
    s = sweep(rep.grid, tg, first, rep.probes)
    for _ in range(3):
        a = time.perf_counter()
        R = Rotation.from_quat(first[:, 3:]).as_matrix()
        for probe in rep.probes:
            idx = np.flatnonzero((tg >= probe.window[0]) & (tg <= probe.window[1]))
            for q in idx:
                for p in (R[q] @ probe.points.T).T + first[q, :3]:
                    qo.ComputeSignedDistanceToPoint(p, 0.3)
        sg.append(time.perf_counter() - a)
    print(f"scenario {args.scenario}: grid {rep.grid.values.shape} at {rep.grid.spacing * 1e3:.0f} mm built in "
          f"{build:.2f} s; probes {[(p.name, len(p.points)) for p in rep.probes]}; plan min clearance "
          f"{s.minimum * 1e3:.1f} mm")
    print(f"{args.n} anchored adaptations: repairs per adaptation {np.percentile(repairs, 50):.0f} (p50) "
          f"{max(repairs)} (max); not repaired: {len(failed)}")
    for f in failed:
        print(f"  {f}")
    print(f"{'stage, ms':<18}{'wall p50':>10}{'wall p99':>10}{'cpu p50':>10}{'cpu p99':>10}")
    for name in stages:
        w, c = (1e3 * np.asarray(v) for v in times[name])
        print(f"{name:<18}{np.percentile(w, 50):>10.2f}{np.percentile(w, 99):>10.2f}{np.percentile(c, 50):>10.2f}"
              f"{np.percentile(c, 99):>10.2f}")
    print(f"{'scenegraph sweep':<18}{1e3 * np.median(sg):>10.1f}   (one plan, every probe point a SceneGraph query)")
    ad50 = np.percentile(times["adapt"][1], 50)
    print("cpu p50 / adaptation's: " + ", ".join(f"{n} {np.percentile(times[n][1], 50) / ad50:.1f}x"
                                                for n in stages[1:]))

if __name__ == "__main__":
    main()
