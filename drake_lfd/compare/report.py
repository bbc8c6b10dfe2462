"""Writers of the comparison's outputs: results.csv, table.md and fig_<case>.png."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from drake_lfd.compare.environments import CASES
from drake_lfd.compare.frames import demo_frames
from drake_lfd.compare.methods import METHOD_NAMES
from drake_lfd.compare.metrics import CHORD_LAGS
from drake_lfd.compare.runner import COLUMNS, METRIC_COLUMNS, SLOW_ADAPT, BenchmarkResult
from drake_lfd.files import write_atomic

#: The paper's Table 1, case "both near": cos_s, cos_g, D, adaptation time [s].
PAPER_BOTH_NEAR = {
    "ours": (0.9999, 0.9998, 0.0002, 0.025),
    "tp-gpr": (-0.9971, 0.7015, 0.3987, 0.51),
    "tp-gmm": (0.8015, 0.5, 0.6997, 0.040),
    "tp-promp": (0.1742, 0.9012, 0.4069, 0.040),
    "syn-tp-gmm": (0.9498, 0.9557, 0.0006, 2.69),
}

LABELS = {"ours": "Ours (GP + pathwise)", "tp-gpr": "TP-GPR", "tp-gmm": "TP-GMM",
          "tp-promp": "TP-ProMP", "syn-tp-gmm": "Syn. TP-GMM", "frame-blend": "Frame blend (reference)",
          "syn-tp-gmm-adapt": "Syn. TP-GMM, synth. at adaptation"}
COLORS = {"ours": "tab:red", "tp-gpr": "tab:green", "tp-gmm": "tab:blue",
          "tp-promp": "tab:purple", "syn-tp-gmm": "tab:orange", "frame-blend": "0.25",
          "syn-tp-gmm-adapt": "tab:brown"}


def write_csv(result: BenchmarkResult, path) -> Path:
    """One row per method x case x environment x shape, columns :data:`COLUMNS`."""
    fh = io.StringIO(newline="")
    writer = csv.DictWriter(fh, fieldnames=COLUMNS)
    writer.writeheader()
    for row in result.rows:
        writer.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in row.items()})
    return write_atomic(path, fh.getvalue())


def summarize(rows, method: str, case: str, shape: str | None = None) -> dict:
    """Mean and std of each metric over the successful rows of one method and case (and shape)."""
    sel = [r for r in rows if r["method"] == method and r["case"] == case and (shape is None or r["shape"] == shape)]
    ok = [r for r in sel if r["status"] == "ok"]
    out = {"n": len(sel), "failed": len(sel) - len(ok)}
    for key in METRIC_COLUMNS + ("adapt_time_s",):
        vals = np.array([r[key] for r in ok], dtype=float)
        out[key] = (float(vals.mean()), float(vals.std())) if len(vals) else (math.nan, math.nan)
        if key == "adapt_time_s":
            out["adapt_time_median_s"] = float(np.median(vals)) if len(vals) else math.nan
    fits = {r["shape"]: r["fit_time_s"] for r in sel}
    out["fit_time_s"] = float(np.mean(list(fits.values()))) if fits else math.nan
    return out


def _pm(stat, fmt) -> str:
    mean, std = stat
    if not math.isfinite(mean):
        return "n/a"
    return f"{mean:{fmt}} ± {std:{fmt}}"


def _d_fmt(stat) -> str:
    return _pm(stat, ".2e" if abs(stat[0]) < 1e-2 else ".4f")


def _ratio(a, b) -> str:
    return f"{a / b:.3g}" if (math.isfinite(a) and math.isfinite(b) and b > 0) else "n/a"


#: Targets of ours (issue 10): cosines at every k, D, shape error against frame-blend's.
TARGET_COS = {"near": 0.999, "far": 0.99}
TARGET_D = 1e-4
TARGET_SHAPE_MARGIN = 1.10
#: Ours' adaptation time against the fastest baseline's, at most.
TARGET_TIME_RATIO = 0.2


def _baselines(cfg):
    return [m for m in cfg.methods if m in METHOD_NAMES and m != "ours"]


def write_table(result: BenchmarkResult, path) -> Path:
    """table.md: mean ± std per method and case, paper figures, time ratios, targets."""
    cfg = result.config
    lines = ["# 2-D task generalization: one demonstration, new start and goal frames", ""]
    lines += [f"Environments: {cfg.envs} per case and shape, seed {cfg.seed}; shapes: "
              f"{', '.join(cfg.shapes)} (LASA handwriting, first demonstration of each; "
              "UPeg is a *synthetic* U-shaped peg demonstration); one row of results.csv per "
              "method x case x environment x shape. Each demo: 200 samples, larger "
              "bounding-box side 1 (all distances in these units).", ""]
    lines += ["Cases (relative to the demo's extent = 1):", ""]
    lines += [f"- {CASES[c].describe()}" for c in cfg.cases] + [""]
    if cfg.overrides:
        lines += [f"Hyperparameter overrides: {cfg.overrides}", ""]
    slow = [m for m in cfg.methods if m in SLOW_ADAPT]
    lines += ["Metrics: cos_s, cos_g at k = 5 are the paper's eq. 11 (against the frames' headings); "
              "at k = 10 and 20 the reference is the demonstration's own chord over k samples turned by "
              "the frame's turn (at k = 5 the two coincide). 1 is best. D = |xi_0 - P_s| + |xi_N - P_e| "
              "(0 is best). Shape error: RMS distance to the demonstration after the best similarity "
              "(Procrustes) alignment, demo units. Adaptation time = wall time of one `adapt` call "
              "(fitting excluded); *time / ours* and *median / ours* are ratios of mean and median "
              "adaptation times measured in this run. Mean ± std over successful environments; *failed* "
              "counts numerical failures (results.csv, column message). *Frame blend* is a reference "
              "with no learning: the demonstration carried rigidly by the frames (quintic in time)."
              + (f" {', '.join(LABELS[m] for m in slow)}: first {cfg.syn_adapt_envs} environments of "
                 "each case and shape only (each adaptation is a whole augmentation)." if slow else ""), ""]
    ours_time, ours_median = {}, {}
    for case in cfg.cases:
        if "ours" in cfg.methods:
            s = summarize(result.rows, "ours", case)
            ours_time[case], ours_median[case] = s["adapt_time_s"][0], s["adapt_time_median_s"]
    for case in cfg.cases:
        with_paper = case == "both-near"
        lines += [f"## {case}", ""]
        head = ("| Method | cos_s | cos_g | cos_s k=10 | cos_g k=10 | cos_s k=20 | cos_g k=20 | D | shape err "
                "| time [s] | time / ours | median time [s] | median / ours | failed |")
        rule = "|---" * 15 + "|"
        if with_paper:
            head += " paper cos_s | paper cos_g | paper D | paper time [s] |"
            rule += "---|---|---|---|"
        lines += [head, rule]
        for method in cfg.methods:
            s = summarize(result.rows, method, case)
            cells = [LABELS[method], _pm(s["cos_s"], ".4f"), _pm(s["cos_g"], ".4f"),
                     _pm(s["cos_s_10"], ".4f"), _pm(s["cos_g_10"], ".4f"),
                     _pm(s["cos_s_20"], ".4f"), _pm(s["cos_g_20"], ".4f"), _d_fmt(s["D"]),
                     _pm(s["shape_err"], ".4f"), _pm(s["adapt_time_s"], ".2e"),
                     _ratio(s["adapt_time_s"][0], ours_time.get(case, math.nan)),
                     f"{s['adapt_time_median_s']:.2e}",
                     _ratio(s["adapt_time_median_s"], ours_median.get(case, math.nan)),
                     f"{s['failed']}/{s['n']}"]
            if with_paper:
                p = PAPER_BOTH_NEAR.get(method)
                cells += ([f"{p[0]:.4f}", f"{p[1]:.4f}", f"{p[2]:.4f}", f"{p[3]:.3f}"] if p else ["", "", "", ""])
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines += _time_lines(result, ours_time, ours_median)
    lines += _target_lines(result)
    lines += ["## Per shape (all cases pooled): D / cos_s / cos_g at k = 5 / shape error, means over "
              "successful environments", "",
              "| Method | " + " | ".join(cfg.shapes) + " |", "|---|" + "---|" * len(cfg.shapes)]
    for method in cfg.methods:
        cells = []
        for shape in cfg.shapes:
            ok = [r for r in result.rows
                  if r["method"] == method and r["shape"] == shape and r["status"] == "ok"]
            if not ok:
                cells.append("n/a")
                continue
            mean = {k: float(np.mean([r[k] for r in ok])) for k in ("D", "cos_s", "cos_g", "shape_err")}
            d = f"{mean['D']:.1e}" if mean["D"] < 1e-2 else f"{mean['D']:.3f}"
            cells.append(f"{d} / {mean['cos_s']:.3f} / {mean['cos_g']:.3f} / {mean['shape_err']:.3f}")
        lines.append(f"| {LABELS[method]} | " + " | ".join(cells) + " |")
    lines.append("")
    lines += ["## Fitting time (once per method and shape, not part of the adaptation time)", "",
              "| Method | " + " | ".join(cfg.shapes) + " |", "|---|" + "---|" * len(cfg.shapes)]
    for method in cfg.methods:
        cells = []
        for shape in cfg.shapes:
            times = [r["fit_time_s"] for r in result.rows if r["method"] == method and r["shape"] == shape]
            cells.append(f"{times[0]:.2f} s" if times else "n/a")
        lines.append(f"| {LABELS[method]} | " + " | ".join(cells) + " |")
    lines += ["", "## Hyperparameters", ""]
    for method in cfg.methods:
        hyper = result.hyperparameters.get((method, cfg.shapes[0]), {})
        shown = {k: v for k, v in hyper.items() if not k.endswith("_")}
        lines.append(f"- {LABELS[method]}: " + ", ".join(f"{k}={v}" for k, v in shown.items()))
        if method == "syn-tp-gmm":
            acc = [result.hyperparameters.get((method, s), {}).get("accepted_") for s in cfg.shapes]
            lines.append("  - synthetic demonstrations kept per shape: "
                         + ", ".join(f"{s} {a}" for s, a in zip(cfg.shapes, acc)))
    lines += ["", f"Wall time of the run: {result.wall_time_s:.1f} s with {cfg.jobs} process(es).", ""]
    return write_atomic(path, "\n".join(lines))


def _time_lines(result, ours_time, ours_median) -> list:
    """Ours against the fastest baseline, and Syn. TP-GMM's two timings."""
    cfg = result.config
    lines = []
    base = _baselines(cfg)
    if "ours" in cfg.methods and base:
        lines += ["## Adaptation time: ours against the fastest baseline (same run)", "",
                  "| Case | ours mean [s] | fastest baseline (mean) | its mean [s] | ours / it | ours median [s] "
                  "| fastest baseline (median) | its median [s] | ours / it |", "|---" * 9 + "|"]
        for case in cfg.cases:
            stats = {m: summarize(result.rows, m, case) for m in base}
            fm = min(base, key=lambda m: stats[m]["adapt_time_s"][0])
            fmed = min(base, key=lambda m: stats[m]["adapt_time_median_s"])
            lines.append(f"| {case} | {ours_time[case]:.2e} | {LABELS[fm]} | {stats[fm]['adapt_time_s'][0]:.2e} | "
                         f"{_ratio(ours_time[case], stats[fm]['adapt_time_s'][0])} | {ours_median[case]:.2e} | "
                         f"{LABELS[fmed]} | {stats[fmed]['adapt_time_median_s']:.2e} | "
                         f"{_ratio(ours_median[case], stats[fmed]['adapt_time_median_s'])} |")
        lines += ["", f"Target: ours / fastest baseline <= {TARGET_TIME_RATIO:g}.", ""]
    if "syn-tp-gmm" in cfg.methods and "syn-tp-gmm-adapt" in cfg.methods:
        lines += ["## Syn. TP-GMM's adaptation time, both ways", "",
                  "| Case | synthetic demos made at fit: adapt [s] | fit [s] | made at adaptation, for the new "
                  "frames: adapt [s] | environments | paper [s] |", "|---|---|---|---|---|---|"]
        for case in cfg.cases:
            a = summarize(result.rows, "syn-tp-gmm", case)
            b = summarize(result.rows, "syn-tp-gmm-adapt", case)
            n_ok = b["n"] - b["failed"]
            lines.append(f"| {case} | {_pm(a['adapt_time_s'], '.2e')} | {a['fit_time_s']:.2f} | "
                         f"{_pm(b['adapt_time_s'], '.2f')} | {n_ok} | {'2.69' if case == 'both-near' else ''} |")
        lines += ["", "The paper's 2.69 s is of the order of the second column (a whole augmentation per "
                  "new task), not of the first (a TP-GMM reproduction).", ""]
    return lines


def _target_lines(result) -> list:
    """Ours per case and shape against the targets (min over k of the mean cosines)."""
    cfg = result.config
    if "ours" not in cfg.methods:
        return []
    ref = "frame-blend" in cfg.methods
    lines = ["## Ours against the targets, per case and shape (means over environments)", "",
             f"Targets: cos_s and cos_g >= {TARGET_COS['near']} (near) / {TARGET_COS['far']} (far) at every k; "
             f"D <= {TARGET_D:g}; shape error <= {TARGET_SHAPE_MARGIN:.2f} x frame blend's. "
             "*min cos* is the smallest of the six mean cosines (k = 5, 10, 20; start and goal).", "",
             "| Case | Shape | min cos (which) | D | shape err | frame-blend shape err | ratio | met |",
             "|---|---|---|---|---|---|---|---|"]
    keys = [f"cos_{e}" for e in "sg"] + [f"cos_{e}_{k}" for k in CHORD_LAGS[1:] for e in "sg"]
    for case in cfg.cases:
        target = TARGET_COS["far" if case.endswith("far") else "near"]
        for shape in cfg.shapes:
            s = summarize(result.rows, "ours", case, shape)
            cos = {k: s[k][0] for k in keys}
            worst = min(cos, key=cos.get)
            fb = summarize(result.rows, "frame-blend", case, shape)["shape_err"][0] if ref else math.nan
            ratio = s["shape_err"][0] / fb if ref and fb > 0 else math.nan
            ok = cos[worst] >= target and s["D"][0] <= TARGET_D and (not ref or ratio <= TARGET_SHAPE_MARGIN)
            lines.append(f"| {case} | {shape} | {cos[worst]:.4f} ({worst}) | {s['D'][0]:.1e} | "
                         f"{s['shape_err'][0]:.4f} | {fb:.4f} | {ratio:.3f} | {'yes' if ok else 'NO'} |")
    lines.append("")
    return lines


def _arrow(ax, frame, color, length, style="-"):
    h = frame.heading * length
    ax.annotate("", xy=(frame.x + h[0], frame.y + h[1]), xytext=(frame.x, frame.y),
                arrowprops=dict(arrowstyle="-|>", color=color, lw=1.4, linestyle=style,
                                shrinkA=0, shrinkB=0))


def _ellipses(ax, mean, cov, color, every=10, nsig=2.0):
    from matplotlib.patches import Ellipse

    for i in range(0, len(mean), every):
        vals, vecs = np.linalg.eigh(0.5 * (cov[i] + cov[i].T))
        vals = np.clip(vals, 0.0, None)
        angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        ax.add_patch(Ellipse(mean[i], 2 * nsig * math.sqrt(vals[1]), 2 * nsig * math.sqrt(vals[0]),
                             angle=angle, facecolor=color, edgecolor=color, alpha=0.18, lw=0.5))


def write_figures(result: BenchmarkResult, out_dir) -> list:
    """fig_<case>.png: per shape (rows) and method (columns), environment ``figure_env``.

    Each panel shows the demonstration (grey) with its own frames (grey arrows),
    the new start (black) and goal (red) frames, the method's adapted
    trajectory and its 2-sigma covariance ellipses every 10 samples.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result.config
    paths = []
    methods = [m for m in cfg.methods if m not in SLOW_ADAPT]
    for case in cfg.cases:
        nrows, ncols = len(cfg.shapes), len(methods)
        fig, axes = plt.subplots(nrows, ncols, figsize=(2.6 * ncols, 2.6 * nrows), squeeze=False)
        for r, shape in enumerate(cfg.shapes):
            t, demo = result.demos[shape]
            old_start, old_goal = demo_frames(demo)
            env = result.environments[shape, case][cfg.figure_env]
            for c, method in enumerate(methods):
                ax = axes[r, c]
                ax.plot(demo[:, 0], demo[:, 1], color="0.6", lw=1.2)
                _arrow(ax, old_start, "0.6", 0.15)
                _arrow(ax, old_goal, "0.6", 0.15)
                fig_data = result.figures.get((method, shape, case))
                shown = [demo, env.start.origin[None], env.goal.origin[None]]
                if fig_data is not None:
                    mean, cov = fig_data
                    _ellipses(ax, mean, cov, COLORS[method])
                    ax.plot(mean[:, 0], mean[:, 1], color=COLORS[method], lw=1.6)
                    shown.append(mean)
                else:
                    ax.text(0.5, 0.5, "failed", transform=ax.transAxes, ha="center", color="k")
                _arrow(ax, env.start, "k", 0.2)
                _arrow(ax, env.goal, "tab:red", 0.2)
                # Frame the trajectories, not the ellipses: a method whose
                # variance is large away from its constraints would shrink the rest.
                pts = np.vstack(shown)
                lo, hi = pts.min(axis=0), pts.max(axis=0)
                centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) + 0.15
                ax.set_xlim(centre[0] - half, centre[0] + half)
                ax.set_ylim(centre[1] - half, centre[1] + half)
                ax.set_aspect("equal")
                ax.tick_params(labelsize=6)
                if r == 0:
                    ax.set_title(LABELS[method], fontsize=9)
                if c == 0:
                    ax.set_ylabel(shape, fontsize=9)
        fig.suptitle(f"{case}: demonstration (grey) adapted to new start (black) and goal (red) "
                     f"frames, environment {cfg.figure_env}; ellipses 2 sigma", fontsize=10)
        fig.tight_layout(rect=(0, 0, 1, 0.98))
        path = _save_png(fig, Path(out_dir) / f"fig_{case}.png")
        paths.append(path)
    return paths


def write_cos_figure(result: BenchmarkResult, out_dir) -> Path:
    """fig_cos_vs_k.png: ``1 - mean cos`` against the chord length k, per method and case.

    Top row the start (cos_s), bottom row the goal (cos_g), one column per case;
    means over every shape and environment, on a log axis (floored at 1e-8) so
    that a method at 0.9999 and one at 0.9 are both readable.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result.config
    fig, axes = plt.subplots(2, len(cfg.cases), figsize=(3.2 * len(cfg.cases), 5.6), squeeze=False, sharey=True)
    for c, case in enumerate(cfg.cases):
        for r, end in enumerate("sg"):
            ax = axes[r, c]
            for method in cfg.methods:
                s = summarize(result.rows, method, case)
                keys = [f"cos_{end}"] + [f"cos_{end}_{k}" for k in CHORD_LAGS[1:]]
                y = np.array([1.0 - s[k][0] for k in keys])
                if not np.all(np.isfinite(y)):
                    continue
                ax.plot(CHORD_LAGS, np.maximum(y, 1e-8), marker="o", color=COLORS[method], label=LABELS[method],
                        lw=1.4, ms=4, linestyle="--" if method in SLOW_ADAPT else "-")
            ax.set_yscale("log")
            ax.set_xticks(CHORD_LAGS)
            ax.grid(True, which="both", alpha=0.3)
            ax.tick_params(labelsize=7)
            if r == 0:
                ax.set_title(case, fontsize=9)
            if r == 1:
                ax.set_xlabel("chord length k [samples]", fontsize=8)
            if c == 0:
                ax.set_ylabel(f"1 - mean cos_{end}", fontsize=8)
    axes[0, -1].legend(fontsize=6, loc="best")
    fig.suptitle("Departure (top) and approach (bottom) against the turned demonstration's chord over k samples",
                 fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    return _save_png(fig, Path(out_dir) / "fig_cos_vs_k.png")


def _save_png(fig, path: Path) -> Path:
    """A figure as PNG, written atomically (never a half-written file under the name); the figure is closed."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return write_atomic(path, buf.getvalue())
