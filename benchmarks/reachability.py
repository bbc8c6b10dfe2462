"""Dual-arm reachability of the shipped scenes: a table per scenario.

For every place of the box (the pick pose and each shelf slot) both palms
are solved at once (joint limits, 1 cm margin to the world and the box);
the table gives each arm's smallest tcp-Jacobian singular value. The carry
path from the pick pose to each slot is then followed with continuous IK.
``--grid`` adds a scan of box-centre positions in front of the robot (y = 0)
for the scenario's box width, in the scene (the rack's boards, beside
y = 0, block the arms at their heights).

Run: ``python benchmarks/reachability.py [--grid] [scenario ...]``.
"""

import argparse
import sys
import time

import numpy as np
from pydrake.math import RigidTransform

from drake_lfd.systems.dual_arm_ik import DualArmIK, carry_path_reachability, scenario_reachability


def place_table(ik):
    """Rows: place, reachable, sigma_min left/right, closest approach."""
    print(f"{'place':<12}{'reachable':>10}{'s_min L':>9}{'s_min R':>9}")
    for report in scenario_reachability(ik=ik):
        sv = report.result.singular_values
        print(f"{report.name:<12}{str(report.reachable):>10}"
              f"{sv['left']:>9.3f}{sv['right']:>9.3f}")


def path_table(ik):
    """Rows: slot, carry path followed, smallest singular value on it."""
    print(f"{'carry to':<12}{'followed':>10}{'s_min':>9}")
    for slot in ik.scenario.slots:
        ok, smallest, failure = carry_path_reachability(ik, slot.name)
        print(f"{slot.name:<12}{str(ok):>10}{smallest:>9.3f}  {failure}")


def grid_table(ik, xs, zs):
    """Smallest singular value over a box-centre grid (blank: unreachable)."""
    print("z \\ x " + "".join(f"{x:>7.2f}" for x in xs))
    far = RigidTransform([3.0, 0.0, 0.5])
    for z in zs:
        cells = []
        for x in xs:
            result = ik.solve_box(RigidTransform([x, 0.0, z]),
                                  check_collisions=False)
            clear = result.solver_success and not ik.collisions(
                result.q, far) and result.position_error < 1e-4
            cells.append(f"{result.min_singular_value:>7.3f}" if clear
                         else f"{'-':>7}")
        print(f"{z:>5.2f} " + "".join(cells))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*",
                        default=["box_shelf", "box_shelf_wide"])
    parser.add_argument("--grid", action="store_true")
    args = parser.parse_args(argv)
    for name in args.scenarios:
        start = time.perf_counter()
        ik = DualArmIK(name)
        box = ik.scenario.box
        print(f"\n== {name}: box {box.size} m, {box.mass} kg, squeezed "
              f"across {box.width} m ==")
        place_table(ik)
        path_table(ik)
        if args.grid:
            print("\nbox held at y = 0 in this scene (arms kept 1 cm from "
                  "table and rack; '-': unreachable or too close):")
            grid_table(ik, np.arange(0.25, 0.61, 0.05),
                       np.arange(0.70, 1.36, 0.05))
        print(f"({time.perf_counter() - start:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
