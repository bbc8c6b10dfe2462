"""The command line of ``diagrams/pick_and_place.py``: its flags, and the checks between flags.

Each flag is a field of :class:`~drake_lfd.systems.pick_and_place.PickAndPlaceOptions` of the same
name; the checks of each value and file are in :mod:`drake_lfd.systems.cli_checks`.  Here so that the
script is the diagram's steps alone, and so that tools that build the same command line (the
generalization benchmark, the bad-input table) read one definition.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.cli_checks import add_host_arguments
from drake_lfd.systems.pick_and_place import DEFAULT_GOALS, PHYSICAL_DEFAULT_GOALS, default_cache_dir


def build_parser(description: str | None = None) -> argparse.ArgumentParser:
    """The pick-and-place's argument parser."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--goal", default=None,
                    help=f"goal schedule, comma-separated SLOT[+yawDEG]@TIME (default: {DEFAULT_GOALS}; "
                         f"physical: {PHYSICAL_DEFAULT_GOALS})")
    ap.add_argument("--goal-stream", type=Path, default=None,
                    help="the box's goal as a stream instead of --goal: a CSV time,x,y,z,qx,qy,qz,qw (or time,slot), "
                         "any rate; every tick whose goal changed re-adapts the leader (models/goal_streams/)")
    ap.add_argument("--leader", default="left", metavar="{left,right}",
                    help="the arm that leads (takes the task's via-points); the other follows through the box "
                         "(default: left)")
    ap.add_argument("--swap", default=None,
                    help="hand the lead to the other arm while the box is held: SIDE[+dxM][+dyM][+dzM]@TIME items "
                         "(the offset constrains that palm: the rest of its carry shifted), e.g. right+dz0.02@5.5")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--kinematic", action="store_true",
                      help="kinematic execution: the IK's joint angles are the robot's, the box rides with the palm")
    mode.add_argument("--physical", action="store_true",
                      help="physical execution (the default): PD + gravity compensation, the box held by friction")
    ap.add_argument("--scenario", default=None, help="scenario YAML (default: models/scenarios/box_shelf.yaml)")
    ap.add_argument("--sim", default=None,
                    help="physical mode: plant settings YAML (default: models/scenarios/physical_simulation.yaml; "
                         "'scenario' keeps the scenario's own simulation block)")
    ap.add_argument("--box-width", type=float, default=None,
                    help="override the scenario box's width (m); T_obj and the grasp offsets follow from it")
    ap.add_argument("--press-depth", type=float, default=None,
                    help="override the scenario's grasp.press_depth (m): how far the palm targets lie inside the faces")
    ap.add_argument("--wait-for-start", action="store_true",
                    help="with --interactive: the run starts when the page's 'start' button is pressed (default: "
                         "when the page is opened)")
    ap.add_argument("--allow-unreachable", action="store_true",
                    help="kinematic mode: run a schedule the pre-run check finds out of reach instead of refusing it "
                         "(the IK saturates and the closed chain opens; to study that)")
    ap.add_argument("--uncoupled", action="store_true",
                    help="for comparison: the follower adapted on its own to its own goal, without T_obj")
    ap.add_argument("--leader-prior", choices=("frames", "additive"), default="frames",
                    help="the leader's adaptation: the frame-aware prior (default: a turned slot turns the approach "
                         "and insertion with it) or, for comparison, eq. 7-8 on the unmoved mean")
    ap.add_argument("--follower-goal-yaw", type=float, default=0.0,
                    help="with --uncoupled: the follower's own goal turned by this many degrees about the vertical")
    ap.add_argument("--demo", default="box_demo", help="recorded demonstration in models/demos (default: box_demo)")
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the demo's length + 0.5)")
    ap.add_argument("--html", type=Path, default=None, help="write the Meshcat replay to this HTML file")
    ap.add_argument("--summary", type=Path, default=None, help="write the run's metrics to this JSON file")
    ap.add_argument("--trace", type=Path, default=None,
                    help="physical mode: write per-tick phase, closed-chain error, slip, tilt and box position (CSV)")
    ap.add_argument("--realtime", action="store_true", help="pace to the wall clock (live Meshcat)")
    ap.add_argument("--interactive", action="store_true",
                    help="with --realtime: move the goal live from the Meshcat page's controls (sliders for the "
                         "goal's x, y, z and yaw, a button per slot, 'swap leader', 'stop'); the replay is still "
                         "recorded")
    add_host_arguments(ap)
    ap.add_argument("--seed", type=int, default=0, help="seed of the GP hyperparameter search")
    ap.add_argument("--cache-dir", type=Path, default=default_cache_dir(),
                    help="fitted skills by demonstration files and fit settings (default: %(default)s)")
    ap.add_argument("--refit", action="store_true", help="fit the skill even if it is cached (and cache the new fit)")
    ap.add_argument("--no-meshcat", action="store_true", help="run without any visualization")
    gov = ap.add_mutually_exclusive_group()
    gov.add_argument("--governor", action="store_true",
                     help="the speed governor (the default; kept for older command lines): it slows the phase where "
                          "the plan would ask a joint for more than 80 %% of its speed (kinematic: 70 %%)")
    gov.add_argument("--no-governor", action="store_true",
                     help="for comparison: follow the adapted trajectories at the clock's rate, however fast they "
                          "ask the joints to move")
    ap.add_argument("--carry-speed-limit", type=float, default=None,
                    help="the speed governor also keeps the palms below this speed (m/s) while the box is held "
                         "(physical default: the scenario's grasp.carry_speed_limit)")
    ap.add_argument("--python-ik", action="store_true",
                    help="use the Python dual-arm IK (several passes per tick) instead of Drake's C++ integrators")
    ap.add_argument("--cycles", type=int, default=None,
                    help="run the goal schedule this many times over, a new box on the table each cycle (a goal "
                         "after the skill's span also starts a new cycle); the summary reports every cycle")
    ap.add_argument("--soak", type=float, default=None, metavar="MINUTES",
                    help="simulate this many minutes of cycles with random goals (seeded by --soak-seed), without "
                         "recording; print memory, tick latency and task outcomes every simulated minute")
    ap.add_argument("--soak-seed", type=int, default=0, help="seed of the soak's goal generator (default: 0)")
    ap.add_argument("--no-watchdog", action="store_true",
                    help="physical mode, for comparison: no watchdog (by default the box slipping out, an arm that "
                         "cannot follow, a joint past its limit or a diverging simulation stops the run safely)")
    ap.add_argument("--no-repair", action="store_true",
                    help="for comparison: check each adapted plan's clearance against the scene but do not repair "
                         "it (the plans run as adapted, into whatever they meet between keyframes; the notes say "
                         "how close they come)")
    return ap


def check_cycle_outputs(args, task=None) -> None:
    """A trace a run of many cycles does not write is refused, not silently skipped (before the run)."""
    many = args.soak is not None or args.cycles is not None or (task is not None and task.cycles is not None)
    if many and args.trace is not None:
        raise DrakeLfdError("--trace: the per-tick trace is written for a run of one cycle; a run of many cycles "
                            "summarizes each cycle instead (leave out --trace)")


def check_run_modes(args) -> None:
    """The flags that only make sense together (before the fit)."""
    if args.interactive and not args.realtime:
        raise DrakeLfdError("--interactive: needs --realtime (the goal is moved by hand while the robot moves)")
    if args.interactive and args.no_meshcat:
        raise DrakeLfdError("--interactive: the controls are on the Meshcat page; not with --no-meshcat")
    if args.wait_for_start and not args.interactive:
        raise DrakeLfdError("--wait-for-start: the start button is on an --interactive run's page; add --interactive")
    if args.allow_unreachable and not args.kinematic:
        raise DrakeLfdError("--allow-unreachable: kinematic mode only (a physical run with an unreachable hold "
                            "would drop or crush the box); add --kinematic")
