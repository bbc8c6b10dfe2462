#!/usr/bin/env python3
"""Cost of the clearance check and repair per adaptation, next to the adaptation itself.

    python benchmarks/bench_clearance.py [--scenario box_shelf_beam_obstacle] [--n 40]

For each of ``--n`` anchored re-adaptations of the leader (a goal change from
the scenario's first goal to its second, anchored at times spread over the
approach and the carry) it times, in the same run: the pathwise adaptation
(``PoseAdapter.condition`` with the anchor), the clearance check and repair of
its plan (:func:`drake_lfd.repair.repair` on the scene's grid), and, for
comparison, one plan's sweep with SceneGraph queries per sample instead of the
grid (the box and palm probes' points as ``ComputeSignedDistanceToPoint``
calls).  Prints p50 / p99 (ms) and the ratios; the grid's build time once.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.poses import PoseAnchor
from drake_lfd.repair import repair, sweep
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
    times = {"adapt": [], "repair": [], "scenegraph sweep": []}
    repairs, failed = [], []
    _, _, query = static_scene_query(task.scenario)
    qo = query()
    for ta in np.linspace(3.2, 5.5, args.n):
        k = int(np.argmin(np.abs(tg - ta)))
        six = skill.leader.to_tangent(first[k - 1:k + 2])
        anchor = PoseAnchor(tg[k], first[k], (six[2] - six[0]) / (tg[k + 1] - tg[k - 1]))
        a = time.perf_counter()
        plan = ad.condition(target, anchor=anchor)
        b = time.perf_counter()
        res = repair(rep.grid, ad, plan, rep.probes, rep.settings, tg[k], True)
        c = time.perf_counter()
        times["adapt"].append(b - a)
        times["repair"].append(c - b)
        repairs.append(res.repairs)
        if not res.ok:
            failed.append(f"anchor {tg[k]:.2f} s: {res.reason}")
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
        times["scenegraph sweep"].append(time.perf_counter() - a)
    print(f"scenario {args.scenario}: grid {rep.grid.values.shape} at {rep.grid.spacing * 1e3:.0f} mm built in "
          f"{build:.2f} s; probes {[(p.name, len(p.points)) for p in rep.probes]}; plan min clearance "
          f"{s.minimum * 1e3:.1f} mm")
    print(f"{args.n} anchored adaptations: repairs per adaptation {np.percentile(repairs, 50):.0f} (p50) "
          f"{max(repairs)} (max); not repaired: {len(failed)}")
    for f in failed:
        print(f"  {f}")
    print(f"{'stage':<20}{'p50 ms':>10}{'p99 ms':>10}")
    for name, v in times.items():
        v = 1e3 * np.asarray(v)
        print(f"{name:<20}{np.percentile(v, 50):>10.2f}{np.percentile(v, 99):>10.2f}")
    ad50, rp50 = np.percentile(times["adapt"], 50), np.percentile(times["repair"], 50)
    print(f"repair / adaptation (p50): {rp50 / ad50:.1f}x")


if __name__ == "__main__":
    main()
