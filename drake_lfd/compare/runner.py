"""Run the 2-D comparison: every method x shape x case x environment.

The work is cut into one *unit* per (method, shape): fit once (timed), then adapt
to every environment of every case, timing each ``adapt`` call alone. Units run
in this process or in a pool of worker processes (``jobs > 1``); each worker
limits its BLAS/OpenMP threads to one so timings are comparable and processes do
not compete for cores. Everything that can be wrong with the input (names,
demonstrations, environments) is checked before any unit starts. A method that
fails numerically on one environment records the failure in its row and the run
goes on.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from drake_lfd.compare.demos import SHAPES, check_shape_names, load_shape
from drake_lfd.compare.environments import CASE_NAMES, check_case_names, make_environment
from drake_lfd.compare.frames import demo_frames
from drake_lfd.compare.methods import ALL_NAMES, check_method_names, make_method
from drake_lfd.compare.metrics import CHORD_LAGS, adaptation_metrics
from drake_lfd.compare.progress import Progress
from drake_lfd.errors import DrakeLfdError

#: Columns of results.csv, in order.
#: ``cos_s``/``cos_g`` are eq. 11's (k = 5, against the frames' headings); ``cos_s_<k>`` /
#: ``cos_g_<k>`` against the demonstration's chord over k samples turned by the frame's turn.
METRIC_COLUMNS = ("cos_s", "cos_g") + tuple(f"cos_{e}_{k}" for k in CHORD_LAGS for e in "sg") \
    + ("D", "shape_err")
COLUMNS = ("method", "shape", "case", "env", "status") + METRIC_COLUMNS + (
    "adapt_time_s", "fit_time_s", "start_x", "start_y", "start_theta",
    "goal_x", "goal_y", "goal_theta", "message")

#: Methods whose adaptation is run on the first ``syn_adapt_envs`` environments only:
#: each of their ``adapt`` calls is a whole augmentation (seconds).
SLOW_ADAPT = ("syn-tp-gmm-adapt",)

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")


@dataclass
class BenchmarkConfig:
    """What to run.

    Parameters
    ----------
    envs : int
        Environments per case and shape.
    seed : int
        Seeds the environments and every method's randomness.
    cases, methods, shapes : tuple of str
        Subsets of the known names (all by default).
    jobs : int
        Worker processes (1: run in this process).
    figure_env : int
        Environment drawn in the figures.
    syn_adapt_envs : int
        Environments per case and shape for the methods of :data:`SLOW_ADAPT`.
    overrides : dict
        method -> {hyperparameter: value} passed to the method's constructor.
    """

    envs: int = 100
    seed: int = 0
    cases: tuple = CASE_NAMES
    methods: tuple = ALL_NAMES
    shapes: tuple = SHAPES
    jobs: int = 1
    figure_env: int = 0
    syn_adapt_envs: int = 2
    overrides: dict = field(default_factory=dict)

    def validate(self) -> "BenchmarkConfig":
        """Check every field; raise DrakeLfdError naming the bad one."""
        if int(self.envs) < 1:
            raise DrakeLfdError(f"envs must be >= 1, got {self.envs}")
        if int(self.jobs) < 1:
            raise DrakeLfdError(f"jobs must be >= 1, got {self.jobs}")
        if int(self.syn_adapt_envs) < 1:
            raise DrakeLfdError(f"syn_adapt_envs must be >= 1, got {self.syn_adapt_envs}")
        self.cases = check_case_names(self.cases)
        self.methods = check_method_names(self.methods)
        self.shapes = check_shape_names(self.shapes)
        self.figure_env = min(int(self.figure_env), int(self.envs) - 1)
        if self.overrides:
            check_method_names(self.overrides)
        for name, params in self.overrides.items():
            try:  # a misspelt hyperparameter must fail now, not in a worker
                make_method(name, seed=self.seed, **params)
            except TypeError as exc:
                raise DrakeLfdError(f"bad hyperparameter for {name}: {exc}") from None
        return self


@dataclass
class BenchmarkResult:
    """Rows of results.csv plus what the table and figures need."""

    config: BenchmarkConfig
    rows: list
    demos: dict  # shape -> (t, demo)
    environments: dict  # (shape, case) -> list of Environment
    figures: dict = field(default_factory=dict)  # (method, shape, case) -> (mean, cov) or None
    hyperparameters: dict = field(default_factory=dict)  # (method, shape) -> dict
    wall_time_s: float = 0.0


def prepare(config: BenchmarkConfig):
    """Validate the configuration, load the demos and build every environment.

    Returns
    -------
    demos : dict
        shape -> ``(t, demo)``.
    environments : dict
        ``(shape, case)`` -> list of :class:`~drake_lfd.compare.environments.Environment`.
    """
    config.validate()
    demos = {name: load_shape(name) for name in config.shapes}
    environments = {}
    for name, (_, demo) in demos.items():
        start, goal = demo_frames(demo)
        for case in config.cases:
            environments[name, case] = [make_environment(case, i, start, goal, config.seed)
                                        for i in range(config.envs)]
    return demos, environments


def _row(method, shape, env, status, metrics=None, adapt_time=math.nan, fit_time=math.nan, message=""):
    metrics = metrics or {}
    row = {"method": method, "shape": shape, "case": env.case, "env": env.index, "status": status}
    row.update({k: metrics.get(k, math.nan) for k in METRIC_COLUMNS})
    return row | {
        "adapt_time_s": adapt_time, "fit_time_s": fit_time,
        "start_x": env.start.x, "start_y": env.start.y, "start_theta": env.start.theta,
        "goal_x": env.goal.x, "goal_y": env.goal.y, "goal_theta": env.goal.theta,
        "message": message,
    }


def _short(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".replace("\n", " ")[:200]


def run_unit(method_name, shape, t, demo, envs_by_case, seed, figure_env, params=None, tick=None,
             max_envs=None):
    """Fit one method on one shape and adapt it to every environment.

    Parameters
    ----------
    method_name, shape : str
    t, demo : ndarray
        The demonstration, shapes (N,) and (N, 2).
    envs_by_case : dict
        case -> list of Environment.
    seed : int
    figure_env : int
        Index of the environment whose trajectory and covariance are kept.
    params : dict, optional
        Hyperparameters for the method's constructor.
    tick : callable, optional
        Called with a step count and a label as work progresses.
    max_envs : int, optional
        Adapt to the first ``max_envs`` environments of each case only.

    Returns
    -------
    rows : list of dict
    figures : dict
        case -> ``(mean, cov)`` for ``figure_env`` (None if it failed).
    hyperparameters : dict
    """
    tick = tick or (lambda n, label: None)
    rows, figures = [], {}
    method = make_method(method_name, seed=seed, **(params or {}))
    t0 = time.perf_counter()
    try:
        method.fit(t, demo)
        fit_error = None
    except Exception as exc:  # a numerical failure of one method must not stop the run
        fit_error = _short(exc)
    fit_time = time.perf_counter() - t0
    tick(1, f"fit {method_name}/{shape}")
    if fit_error is None:
        try:  # first call pays one-off costs (imports, caches); keep it out of the timings
            env0 = next(iter(envs_by_case.values()))[0]
            method.adapt(env0.start, env0.goal)
        except Exception:
            pass
    frames = demo_frames(demo)
    for case, all_envs in envs_by_case.items():
        envs = all_envs if max_envs is None else all_envs[:max_envs]
        for env in envs:
            if fit_error is not None:
                rows.append(_row(method_name, shape, env, "failed", fit_time=fit_time,
                                 message="fit: " + fit_error))
                continue
            t1 = time.perf_counter()
            try:
                xi = method.adapt(env.start, env.goal)
                elapsed = time.perf_counter() - t1
                xi = np.asarray(xi, dtype=float)
                if xi.shape != demo.shape or not np.all(np.isfinite(xi)):
                    raise FloatingPointError(f"adapt returned shape {xi.shape} or non-finite values")
                metrics = adaptation_metrics(xi, env.start, env.goal, demo=demo, demo_frames=frames)
                if not all(math.isfinite(v) for v in metrics.values()):
                    raise FloatingPointError("a metric is undefined (zero-length end segment)")
                rows.append(_row(method_name, shape, env, "ok", metrics, elapsed, fit_time))
            except Exception as exc:
                rows.append(_row(method_name, shape, env, "failed", adapt_time=time.perf_counter() - t1,
                                 fit_time=fit_time, message="adapt: " + _short(exc)))
            if env.index == figure_env:
                try:
                    figures[case] = method.adapt_with_cov(env.start, env.goal)
                except Exception:
                    figures[case] = None
        tick(len(all_envs), f"{method_name}/{shape}/{case}")
    hyper = {}
    if fit_error is None:
        try:
            hyper = method.hyperparameters()
        except Exception:
            hyper = {}
    return rows, figures, hyper


def _worker_init(queue):
    global _QUEUE
    _QUEUE = queue


def _worker(args):
    method_name, shape = args[0], args[1]
    try:
        return run_unit(*args[:8], tick=lambda n, label: _QUEUE.put((n, label)), max_envs=args[9])
    except Exception:  # pragma: no cover - reported to the parent, never swallowed
        raise RuntimeError(f"unit {method_name}/{shape} crashed:\n{traceback.format_exc()}")


def run_benchmark(config: BenchmarkConfig, progress: bool = True) -> BenchmarkResult:
    """Run the whole comparison.

    Parameters
    ----------
    config : BenchmarkConfig
    progress : bool
        Draw a progress bar on stderr.

    Returns
    -------
    BenchmarkResult

    Raises
    ------
    DrakeLfdError
        On bad input, before any method is fitted.
    """
    demos, environments = prepare(config)
    wall = time.perf_counter()
    units = []
    for shape in config.shapes:
        t, demo = demos[shape]
        envs_by_case = {case: environments[shape, case] for case in config.cases}
        for method_name in config.methods:
            units.append((method_name, shape, t, demo, envs_by_case, config.seed, config.figure_env,
                          config.overrides.get(method_name, {}), None,
                          config.syn_adapt_envs if method_name in SLOW_ADAPT else None))
    steps_per_unit = 1 + len(config.cases) * config.envs
    bar = Progress(len(units) * steps_per_unit, enabled=progress)
    outputs = []
    if config.jobs == 1:
        for unit in units:
            outputs.append(run_unit(*unit[:8], tick=lambda n, label: bar.update(n, label), max_envs=unit[9]))
    else:
        # Children inherit the environment at spawn: one BLAS thread each.
        saved = {k: os.environ.get(k) for k in _THREAD_VARS}
        os.environ.update({k: "1" for k in _THREAD_VARS})
        try:
            ctx = mp.get_context("spawn")
            queue = ctx.Manager().Queue()
            with ctx.Pool(config.jobs, initializer=_worker_init, initargs=(queue,)) as pool:
                # Slow units first so the pool's tail is short.
                order = sorted(range(len(units)), key=lambda i: not units[i][0].startswith("syn-tp-gmm"))
                pending = pool.map_async(_worker, [units[i] for i in order], chunksize=1)
                while True:
                    _drain(queue, bar)
                    if pending.ready():
                        break
                    pending.wait(0.2)
                _drain(queue, bar)
                results = pending.get()
            outputs = [None] * len(units)
            for i, out in zip(order, results):
                outputs[i] = out
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    bar.close()
    result = BenchmarkResult(config, [], demos, environments)
    for unit, (rows, figures, hyper) in zip(units, outputs):
        method_name, shape = unit[0], unit[1]
        result.rows.extend(rows)
        result.hyperparameters[method_name, shape] = hyper
        for case, fig in figures.items():
            result.figures[method_name, shape, case] = fig
    result.wall_time_s = time.perf_counter() - wall
    return result


def _drain(queue, bar):
    while True:
        try:
            n, label = queue.get_nowait()
        except Exception:
            return
        bar.update(n, label)
