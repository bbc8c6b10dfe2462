"""``drake-lfd compare-2d``: the 2-D task-generalization comparison (paper Table 1, Fig. 4).

Writes ``results.csv``, ``table.md``, ``fig_<case>.png`` and ``fig_cos_vs_k.png`` into ``--out``::

    drake-lfd compare-2d --envs 100 --seed 0 --out runs/compare --jobs 2
    drake-lfd compare-2d --envs 20 --out runs/quick --cases both-near --methods ours tp-gmm
    drake-lfd compare-2d --envs 100 --out runs/iso --methods ours tp-promp \
        --set tp-promp.weight_prior=isotropic --set ours.prior=additive

Exit status 0 on success, 2 on bad input (reported before any work starts), 5 when an output file could
not be written (the others were).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drake_lfd.checks import Number, OutputDir, Outputs, Seed, check_args
from drake_lfd.compare.demos import SHAPES
from drake_lfd.compare.environments import CASE_NAMES
from drake_lfd.compare.methods import ALL_NAMES
from drake_lfd.errors import DrakeLfdError

#: every numeric and path flag of ``compare-2d`` (names are checked by the config)
RULES = {"envs": Number(lo=1, hi=100000, integer=True), "seed": Seed(), "out": OutputDir(),
         "jobs": Number(lo=1, hi=256, integer=True), "syn_adapt_envs": Number(lo=0, hi=100000, integer=True)}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of the ``compare-2d`` subcommand."""
    parser.add_argument("--envs", type=int, default=100, help="environments per case and shape (default 100)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the environments and methods (default 0)")
    parser.add_argument("--out", type=Path, required=True, help="output directory (created if missing)")
    parser.add_argument("--cases", nargs="+", default=list(CASE_NAMES), metavar="CASE",
                        help=f"cases to run (default all: {' '.join(CASE_NAMES)})")
    parser.add_argument("--methods", nargs="+", default=list(ALL_NAMES), metavar="METHOD",
                        help=f"methods to compare (default all: {' '.join(ALL_NAMES)}; frame-blend and "
                             "syn-tp-gmm-adapt are reference rows)")
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES), metavar="SHAPE",
                        help=f"demonstrations: LASA pattern names or UPeg (default: {' '.join(SHAPES)})")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    parser.add_argument("--syn-adapt-envs", type=int, default=2, metavar="N",
                        help="environments per case and shape for syn-tp-gmm-adapt, whose every adaptation "
                             "is a whole augmentation (default 2)")
    parser.add_argument("--set", action="append", default=[], metavar="METHOD.PARAM=VALUE",
                        help="override a method's hyperparameter, e.g. tp-promp.weight_prior=isotropic "
                             "or ours.prior=additive (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="do not draw the progress bar")
    parser.add_argument("--no-figures", action="store_true", help="skip fig_<case>.png")


def parse_overrides(items) -> dict:
    """``["tp-promp.weight_prior=isotropic", ...]`` -> ``{"tp-promp": {"weight_prior": "isotropic"}}``.

    Values are read as Python literals when they parse as one (numbers, True),
    as strings otherwise.
    """
    import ast

    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        method, dot, param = key.partition(".")
        if not sep or not dot or not method or not param:
            raise DrakeLfdError(f"--set expects METHOD.PARAM=VALUE, got {item!r}")
        try:
            parsed = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            parsed = value
        out.setdefault(method, {})[param] = parsed
    return out


def run(args) -> int:
    """Run the comparison; return the process exit code."""
    from drake_lfd.compare.report import write_cos_figure, write_csv, write_figures, write_table
    from drake_lfd.compare.runner import BenchmarkConfig, run_benchmark

    try:
        check_args(args, RULES)
        overrides = parse_overrides(args.set)
        config = BenchmarkConfig(envs=args.envs, seed=args.seed, cases=tuple(args.cases),
                                 methods=tuple(args.methods), shapes=tuple(args.shapes), jobs=args.jobs,
                                 overrides=overrides, syn_adapt_envs=args.syn_adapt_envs)
        config.validate()
        result = run_benchmark(config, progress=not args.no_progress)
    except DrakeLfdError as exc:
        print(f"drake-lfd compare-2d: error: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    # Each output on its own: one that fails is reported, the others are still written.
    outputs = Outputs()
    outputs.write("--out", out / "results.csv", lambda p: write_csv(result, p))
    tables = []
    outputs.write("--out", out / "table.md", lambda p: tables.append(write_table(result, p)))
    if not args.no_figures:
        outputs.write("--out", out / "fig_<case>.png", lambda p: write_figures(result, out))
        outputs.write("--out", out / "fig_cos_vs_k.png", lambda p: write_cos_figure(result, out))
    if tables:
        print(tables[0].read_text())
    return outputs.status(0)
