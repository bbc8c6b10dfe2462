"""The ``drake-lfd`` command line: one subcommand per job.

Each subcommand lives in its own module exposing ``add_arguments(parser)`` and
``run(args) -> int``; modules are imported only when their subcommand runs, so
``drake-lfd --help`` stays fast and the math-only commands never load pydrake.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# name -> (module, one-line help)
SUBCOMMANDS = {
    "demo": ("drake_lfd.demo_cli", "learn a primitive from a demonstration and plot it adapted to new via-points"),
    "compare-2d": ("drake_lfd.compare.cli", "2-D task-generalization comparison against task-parameterized baselines"),
    "synth-hands": ("drake_lfd.perception.synth_cli", "generate synthetic human-hand input (video + keypoints)"),
}


def _available():
    out = {}
    for name, (module, help_) in SUBCOMMANDS.items():
        try:
            found = importlib.util.find_spec(module) is not None
        except ModuleNotFoundError:  # parent package not there (yet)
            found = False
        if found:
            out[name] = (module, help_)
    return out


def main(argv=None) -> int:

    parser = argparse.ArgumentParser(prog="drake-lfd", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = {}
    argv = sys.argv[1:] if argv is None else list(argv)
    for name, (module, help_) in _available().items():
        p = sub.add_parser(name, help=help_)
        # Only the chosen subcommand's module is imported (it may need pydrake).
        if argv and argv[0] == name:
            mod = importlib.import_module(module)
            mod.add_arguments(p)
            modules[name] = mod
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    return int(modules[args.command].run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
