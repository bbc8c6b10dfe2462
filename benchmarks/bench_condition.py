"""How long zero-shot adaptation takes, next to what it replaces.

In one run, on the same 6-D pose trajectory and the same via-points:

* ``adapter.condition``   -- pathwise update (eq. 7-8), 300-sample grid, 4 via-poses;
* ``adapter build``       -- the once-per-via-times precomputation;
* ``recompute posterior`` -- refitting the GP from scratch with the via-points
  added as exact rows (eq. 5-6) and predicting the 300 samples: what a
  retrain costs even with the hyperparameters kept;
* ``ProMP condition``     -- movement_primitives' ProMP conditioned on a start
  and a goal, then its mean trajectory on the same 300 steps;
* ``fit``                 -- learning the primitive (ABC-SMC search included).

Then the fit itself, the library's fit next to the reference fit (the same
search with the BLAS library's default threads, as every fit ran before the
search was made single-threaded), alternated in the same run, on the shipped
box demonstration (left arm) and on the synthetic pose trajectory: wall time,
held-out RMSE (fitted on four samples in five, predicting the fifth, in the
position + tangent coordinates) and the negative log marginal likelihood of
the fit on all samples, with the ratios.

Prints medians and ratios.  Run: ``python benchmarks/bench_condition.py``
(``--fit-only`` for the fit table).  Needs the ``bench`` extra (movement-primitives).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.abc_smc import ABCSettings
from drake_lfd.demos import load_demo
from drake_lfd.gp import GaussianMovementPrimitive, PosePrimitive

BOX_DEMO = Path(__file__).resolve().parent.parent / "models" / "demos" / "box_demo_left.csv"
#: the two fits compared: the library's, and the reference (the same search on default BLAS threads)
FITS = {"library": ABCSettings(), "reference": ABCSettings(blas_threads=None)}


def pose_demo(n=300, duration=3.0):
    t = np.linspace(0.0, duration, n)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    pos = np.stack([0.4 + 0.2 * np.sin(np.pi * s), -0.2 + 0.4 * s, 0.8 + 0.1 * np.sin(2 * np.pi * s)], axis=1)
    rot = Rotation.from_euler("x", 150, degrees=True) * Rotation.from_rotvec(np.outer(s * np.deg2rad(90), [0, 0, 1]))
    return t, np.concatenate([pos, rot.as_quat()], axis=1)


def median_time(fn, repeat, number=1):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - t0) / number)
    return float(np.median(times))


def fit_scores(t, poses, settings):
    """(wall time of one fit on all samples, held-out RMSE, NLML of that fit)."""
    t0 = time.perf_counter()
    pp = PosePrimitive.fit(t, poses, seed=0, abc=settings)
    wall = time.perf_counter() - t0
    held = np.arange(t.size) % 5 == 2
    part = PosePrimitive.fit(t[~held], poses[~held], seed=0, abc=settings)
    err = part.gmp.predict(t[held])[0] - part.to_tangent(poses[held])
    return wall, float(np.sqrt(np.mean(err**2))), float(pp.gmp.negative_log_marginal_likelihood().sum())


def fit_table(repeat: int):
    box = load_demo(BOX_DEMO)
    demos = [(f"box demo, left arm ({box.t.size} samples)", box.t, box.values),
             ("synthetic pose arc (300 samples)", *pose_demo())]
    print(f"\n| {'demonstration (6-D pose)':<36} | {'fit':<9} | {'wall (median)':>13} | {'held-out RMSE':>13} | "
          f"{'NLML (all samples)':>18} |")
    print(f"|{'-' * 38}|{'-' * 11}|{'-' * 15}|{'-' * 15}|{'-' * 20}|")
    for name, t, poses in demos:
        res = {k: [] for k in FITS}
        for _ in range(repeat):  # alternated, so both fits see the same machine load
            for k, st in FITS.items():
                res[k].append(fit_scores(t, poses, st))
        med = {k: (float(np.median([r[0] for r in v])), v[0][1], v[0][2]) for k, v in res.items()}
        for k in FITS:
            w, e, n = med[k]
            print(f"| {name:<36} | {k:<9} | {w:>11.2f} s | {e:>13.4e} | {n:>18.2f} |")
        (wl, el, nl), (wr, er, nr) = med["library"], med["reference"]
        print(f"| {'':<36} | {'ratio':<9} | {wl / wr:>12.2f}x | {el / er - 1:>+12.3%} | "
              f"{(nl - nr) / abs(nr):>+17.3%} |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200)
    ap.add_argument("--fit-repeat", type=int, default=3, help="fits of each kind per demonstration")
    ap.add_argument("--fit-only", action="store_true", help="print the fit table only")
    args = ap.parse_args(argv)
    if args.fit_only:
        fit_table(args.fit_repeat)
        return

    t, poses = pose_demo()
    via_t = np.array([0.0, 1.0, 2.0, 3.0])
    idx = [0, 100, 200, 299]
    via = poses[idx].copy()
    via[:, :3] += [[0.02, 0.0, 0.0], [0.0, 0.05, 0.03], [-0.03, 0.02, 0.0], [0.05, -0.05, 0.02]]
    via[2:, 3:] = (Rotation.from_quat(via[2:, 3:]) * Rotation.from_euler("z", 20, degrees=True)).as_quat()
    tq = np.linspace(0, 3, 300)

    t_fit = median_time(lambda: PosePrimitive.fit(t, poses, seed=0), max(3, args.repeat // 50))
    pp = PosePrimitive.fit(t, poses, seed=0)
    t_build = median_time(lambda: pp.adapter(tq, via_t), max(5, args.repeat // 10))
    ad = pp.adapter(tq, via_t)
    t_cond = median_time(lambda: ad.condition(via), args.repeat, number=10)

    six = pp.to_tangent(via)
    hp = pp.gmp.hyperparameters
    six_demo = np.concatenate([poses[:, :3], pp.to_tangent(poses)[:, 3:]], axis=1)

    def recompute():
        gmp = GaussianMovementPrimitive.fit(t, six_demo, hyperparameters=hp)
        out = gmp.condition(via_t, six).predict(tq)[0]
        return pp.to_pose7(out)

    t_re = median_time(recompute, max(5, args.repeat // 10))

    try:
        from movement_primitives.promp import ProMP
    except ImportError:
        t_promp = float("nan")
        print("movement-primitives is not installed (pip install -e .[bench]); ProMP row skipped")
    else:
        promp = ProMP(n_dims=6, n_weights_per_dim=20)
        promp.imitate([t / t[-1]], [six_demo])

        def promp_condition():
            p1 = promp.condition_position(six[0], t=0.0, t_max=1.0)
            p2 = p1.condition_position(six[-1], t=1.0, t_max=1.0)
            return p2.mean_trajectory(tq / tq[-1])

        t_promp = median_time(promp_condition, args.repeat)

    # Sanity: the thing timed does what it claims.
    out = ad.condition(via)
    err = np.abs(pp.adapter(via_t, via_t).condition(via)[:, :3] - via[:, :3]).max()
    rows = [
        ("adapter.condition (6-D, 300 samples, 4 via-poses)", t_cond),
        ("adapter build (once per via times)", t_build),
        ("recompute posterior with via-points (retrain)", t_re),
        ("ProMP condition start+goal + mean (movement_primitives)", t_promp),
        ("fit (ABC-SMC, 6-D, 300 samples)", t_fit),
    ]
    print(f"\nvia-point position error of the timed adapter: {err:.1e} m; output {out.shape}\n")
    print(f"| {'operation':<58} | {'median':>12} | {'x condition':>11} |")
    print(f"|{'-' * 60}|{'-' * 14}|{'-' * 13}|")
    for name, v in rows:
        print(f"| {name:<58} | {v * 1e3:>9.3f} ms | {v / t_cond:>10.1f}x |")
    print(f"\nrecompute / condition = {t_re / t_cond:.0f}x (goal >= 100x); "
          f"ProMP / condition = {t_promp / t_cond:.2f}x (goal >= 1x)")
    fit_table(args.fit_repeat)


if __name__ == "__main__":
    main()
