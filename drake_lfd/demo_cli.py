"""``drake-lfd demo``: learn a primitive from demonstrations and adapt it to new via-points.

Writes two figures -- the learned primitive with its uncertainty band, and the
same primitive adapted zero-shot to a new start, middle and goal (with a goal
heading) -- and prints what was met and how long it took.
"""

from __future__ import annotations

import io
import sys
import time
from pathlib import Path

import numpy as np

from drake_lfd.checks import InputFile, OutputDir, Seed, check_args, run_main
from drake_lfd.demos import load_demo
from drake_lfd.errors import DrakeLfdError
from drake_lfd.files import write_atomic
from drake_lfd.gp import GaussianMovementPrimitive


def add_arguments(p):
    p.add_argument("--demo", nargs="*", type=Path, default=None,
                   help="demonstration files (.csv or .npz); the first two columns are plotted. "
                        "Default: five synthetic 2-D reaching strokes around an obstacle")
    p.add_argument("--out", type=Path, default=Path("out"), help="output directory (default: out)")
    p.add_argument("--seed", type=int, default=0)


def synthetic_demos(n_demos=5, n=200, seed=0):
    """Five 2-D strokes that go around an obstacle: they agree at the ends and spread in the middle."""
    rng = np.random.default_rng(seed)
    demos, ts = [], []
    for _ in range(n_demos):
        duration = 2.0 * (1 + 0.1 * rng.standard_normal())
        t = np.linspace(0, duration, n)
        s = t / duration
        phase = s + 0.04 * rng.standard_normal() * np.sin(np.pi * s)  # uneven timing
        bulge = 0.35 + 0.05 * rng.standard_normal()
        x = phase
        y = bulge * np.sin(np.pi * phase) + 0.1 * np.sin(2 * np.pi * phase)
        demos.append(np.stack([x, y], 1) + 0.003 * rng.standard_normal((n, 2)))
        ts.append(t)
    return ts, demos


def save_figure(fig, path: Path) -> Path:
    """A matplotlib figure as PNG, written atomically; the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return write_atomic(path, buf.getvalue())


#: every value flag of ``drake-lfd demo``
RULES = {"out": OutputDir(), "seed": Seed()}


def check_demo_args(args) -> None:
    """All of ``drake-lfd demo``'s arguments and files, before the fit (DrakeLfdError naming the flag)."""
    check_args(args, RULES)
    for p in args.demo or ():
        rule = InputFile(text=Path(p).suffix.lower() == ".csv", suffixes=(".csv", ".npz"), what="demonstration file")
        rule("--demo", p)


def run(args) -> int:
    return run_main(lambda: _run(args), prog="drake-lfd demo")


def _run(args) -> int:
    check_demo_args(args)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if args.demo:
        loaded = [load_demo(p) for p in args.demo]
        ts = [d.t for d in loaded]
        demos = [d.values[:, :2] for d in loaded]
        source = ", ".join(p.name for p in args.demo)
    else:
        ts, demos = synthetic_demos(seed=args.seed)
        source = "five synthetic 2-D strokes"
    print(f"learning from {source} ...", file=sys.stderr)
    t0 = time.perf_counter()
    mp = GaussianMovementPrimitive.fit(ts if len(ts) > 1 else ts[0], demos if len(demos) > 1 else demos[0],
                                       seed=args.seed, progress=True)
    t_fit = time.perf_counter() - t0
    a, b = mp.t_span
    tq = np.linspace(a, b, 300)
    mean, var = mp.predict(tq)
    sd = np.sqrt(var)

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for ti, d in zip(ts, demos):
        axes[0].plot(d[:, 0], d[:, 1], color="0.6", lw=1)
    axes[0].plot(mean[:, 0], mean[:, 1], "C0", lw=2, label="learned mean")
    axes[0].set_title("demonstrations (grey) and the learned primitive")
    axes[0].set_aspect("equal")
    axes[0].legend()
    for k in range(2):
        ax = axes[k + 1]
        for ti, d in zip(ts, demos):
            # Demos on the reference clock, for the picture only.
            ax.plot(np.linspace(a, b, len(d)), d[:, k], color="0.6", lw=1)
        ax.fill_between(tq, mean[:, k] - 2 * sd[:, k], mean[:, k] + 2 * sd[:, k], color="C0", alpha=0.3,
                        label="+-2 sd (heteroscedastic)")
        ax.plot(tq, mean[:, k], "C0", lw=2)
        ax.set_xlabel("t [s]")
        ax.set_title(f"dimension {k}: mean and band")
        ax.legend(loc="best")
    fig.tight_layout()
    f1 = save_figure(fig, args.out / "primitive.png")

    # Zero-shot adaptation: new start, a middle via-point, a new goal entered along a heading.
    via_t = np.array([a, 0.5 * (a + b), b])
    base = mp.predict(via_t)[0]
    targets = base + np.array([[0.0, -0.15], [0.05, 0.25], [0.2, 0.2]])
    heading = np.deg2rad(-60.0)
    speed = float(np.linalg.norm(mp.predict_derivative([b])[0]))
    vel = speed * np.array([[np.cos(heading), np.sin(heading)]])
    t0 = time.perf_counter()
    ad = mp.adapter(tq, via_t, velocity_times=[b])
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    n_rep = 200
    for _ in range(n_rep):
        traj = ad.condition(targets, vel)
    t_cond = (time.perf_counter() - t0) / n_rep
    band = np.sqrt(ad.band_variance)
    at_via = mp.adapter(via_t, via_t, velocity_times=[b]).condition(targets, vel)
    err = float(np.abs(at_via - targets).max())

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    ax = axes[0]
    ax.plot(mean[:, 0], mean[:, 1], "C0--", lw=1.5, label="learned primitive")
    ax.plot(traj[:, 0], traj[:, 1], "C3", lw=2.2, label="adapted (pathwise)")
    ax.plot(targets[:, 0], targets[:, 1], "ko", label="new via-points")
    ax.annotate("", xy=targets[-1], xytext=targets[-1] - 0.12 * vel[0] / speed,
                arrowprops=dict(arrowstyle="->", color="k", lw=1.5))
    ax.set_aspect("equal")
    ax.set_title("zero-shot adaptation: start, middle, goal + goal heading")
    ax.legend(loc="best")
    ax = axes[1]
    for k, c in ((0, "C2"), (1, "C4")):
        ax.fill_between(tq, traj[:, k] - 2 * band[:, k], traj[:, k] + 2 * band[:, k], color=c, alpha=0.3)
        ax.plot(tq, traj[:, k], c, lw=2, label=f"dimension {k}, adapted")
        ax.plot(tq, mean[:, k], c, ls="--", lw=1)
    ax.plot(via_t, targets[:, 0], "ko")
    ax.plot(via_t, targets[:, 1], "ko")
    ax.set_xlabel("t [s]")
    ax.set_title("per dimension: adapted (solid) and learned (dashed)")
    ax.legend(loc="best")
    fig.tight_layout()
    f2 = save_figure(fig, args.out / "adapted.png")

    if not np.all(np.isfinite(traj)):
        raise DrakeLfdError("adaptation produced non-finite values")
    print(f"fit: {t_fit:.2f} s; adapter build: {t_build * 1e3:.1f} ms; condition: {t_cond * 1e6:.0f} us "
          f"({tq.size} samples); via-point error {err:.1e}")
    print(f"wrote {f1} and {f2}")
    return 0
