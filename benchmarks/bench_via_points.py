"""Every via-point is met or refused: random via-point sets and via-pose sets, counted by outcome.

For each random set the adapter is built on the via times themselves and
conditioned on random values; the outcome is one of

* ``met``      -- accepted, and every position via-point met to 1e-9 relative
  (``|x(t_i) - y_i| <= 1e-9 * max(1, |y|, |y - h(T)|)`` per dimension,
  :class:`drake_lfd.pathwise.PathwiseAdapter`, Notes); a velocity row takes
  part in the conditioning but is not measured here (the adapter returns
  values, not derivatives);
* ``refused``  -- :class:`drake_lfd.pathwise.UnmetViaPoints` (the kernel cannot
  separate them) or another DrakeLfdError (two values at one time);
* ``MISSED``   -- accepted but a row missed: a *silent miss*;
* ``NaN``      -- accepted and the output is not finite.

Times are drawn uniformly in the span, and in a fifth of the sets two of them
are put a log-uniform 1e-10..1e-1 of the span apart (the cases the kernel
cannot separate, and the ill-conditioned ones just beyond).  A third of the
point sets add a velocity via-point.  Via-poses: random positions within
0.3 m of the mean and orientations within 120 deg of it; the orientation miss
is the rotation angle (rad) against 1e-9.  Then the same with ``merge=True``:
accepted sets whose merged groups are left out of the check.

    python benchmarks/bench_via_points.py                 # 10^5 point sets, 10^4 pose sets
    python benchmarks/bench_via_points.py --sets 2000 --pose-sets 200
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.gp import GaussianMovementPrimitive, PosePrimitive
from drake_lfd.pathwise import VIA_TOLERANCE, UnmetViaPoints
from drake_lfd.se3 import rotation_angle_between

SPAN = (0.0, 2.0)


def fitted_point_primitive(seed=0):
    t = np.linspace(*SPAN, 120)
    y = np.stack([np.sin(2 * t) + 0.3 * t, np.cos(1.5 * t) * t], axis=1)
    return GaussianMovementPrimitive.fit(t, y, seed=seed)


def fitted_pose_primitive(seed=0):
    t = np.linspace(*SPAN, 100)
    pos = np.stack([0.4 + 0.2 * t, 0.1 * np.sin(2 * t), 0.8 + 0.05 * t ** 2], axis=1)
    quat = Rotation.from_rotvec(np.stack([0.2 * t, 0.1 * np.sin(t), 0.4 * t], axis=1)).as_quat()
    return PosePrimitive.fit(t, np.concatenate([pos, quat], axis=1), seed=seed)


def random_times(rng, n):
    t = rng.uniform(*SPAN, n)
    if n >= 2 and rng.random() < 0.2:
        gap = 10 ** rng.uniform(-10, -1) * (SPAN[1] - SPAN[0])
        t[1] = min(SPAN[1], t[0] + gap)
    return t


def _rel_miss(x, y, h):
    scale = np.maximum(1.0, np.maximum(np.abs(y).max(axis=0), np.abs(y - h).max(axis=0)))
    return float((np.abs(x - y).max(axis=0) / scale).max())


def point_trial(mp, rng, merge):
    n = int(rng.integers(1, 7))
    vt = random_times(rng, n)
    noise = rng.normal(0, 0.5, (n, 2))
    wt = np.array([rng.uniform(*SPAN)]) if rng.random() < 1 / 3 else np.zeros(0)
    wv = rng.normal(0, 1.0, (wt.size, 2)) if wt.size else None
    tq = np.concatenate([vt, wt])
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ad = mp.adapter(tq, vt, velocity_times=wt, merge=merge)
        h = ad.prior_mean[:n]  # the primitive's mean at the via times (what the update starts from)
        vals = h + noise
        x = ad.condition(vals, wv)
    except UnmetViaPoints:
        return "refused", 0.0
    except DrakeLfdError:
        return "refused", 0.0
    if not np.all(np.isfinite(x)):
        return "NaN", np.inf
    keep = np.ones(n, bool)
    for group in ad.merged if merge else []:
        keep &= ~np.isin(vt, group)
    miss = _rel_miss(x[:n][keep], vals[keep], h[keep]) if keep.any() else 0.0
    return ("met" if miss <= VIA_TOLERANCE else "MISSED"), miss


def pose_trial(pp, rng, merge):
    n = int(rng.integers(1, 5))
    vt = random_times(rng, n)
    dp = rng.uniform(-0.3, 0.3, (n, 3))
    turn = Rotation.from_rotvec(rng.normal(size=(n, 3)) * (np.deg2rad(120) / np.sqrt(3) / 2))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ad = pp.adapter(vt, vt, merge=merge)
        mean = pp.to_pose7(ad._ad.prior_mean)  # the primitive's mean pose at the via times
        pos = mean[:, :3] + dp
        quat = (turn * Rotation.from_quat(mean[:, 3:])).as_quat()
        x = ad.condition(np.concatenate([pos, quat], axis=1))
    except DrakeLfdError:
        return "refused", 0.0
    if not np.all(np.isfinite(x)):
        return "NaN", np.inf
    keep = np.ones(n, bool)
    for group in ad._ad.merged if merge else []:
        keep &= ~np.isin(vt, group)
    if not keep.any():
        return "met", 0.0
    miss_p = _rel_miss(x[keep, :3], pos[keep], mean[keep, :3])
    miss_r = float(rotation_angle_between(x[keep, 3:], quat[keep]).max())
    miss = max(miss_p, miss_r)
    return ("met" if miss <= VIA_TOLERANCE else "MISSED"), miss


def run(kind, trial, prim, n, seed, merge):
    rng = np.random.default_rng(seed)
    counts = {"met": 0, "refused": 0, "MISSED": 0, "NaN": 0}
    worst = 0.0
    t0 = time.perf_counter()
    for _ in range(n):
        outcome, miss = trial(prim, rng, merge)
        counts[outcome] += 1
        if outcome != "refused":
            worst = max(worst, miss)
    return {"kind": kind, "merge": merge, "sets": n, **counts, "worst": worst, "seconds": time.perf_counter() - t0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=100_000, help="random via-point sets (default: %(default)s)")
    ap.add_argument("--pose-sets", type=int, default=10_000, help="random via-pose sets (default: %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    mp, pp = fitted_point_primitive(), fitted_pose_primitive()
    rows = []
    for merge in (False, True):
        frac = 1 if not merge else 10  # the merge policy on a tenth as many sets
        rows.append(run("via-points", point_trial, mp, args.sets // frac, args.seed, merge))
        rows.append(run("via-poses", pose_trial, pp, args.pose_sets // frac, args.seed + 1, merge))
    print("| sets | merge | n | met | refused | silent misses | NaN | worst relative miss (accepted) | s |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['kind']} | {r['merge']} | {r['sets']} | {r['met']} | {r['refused']} | {r['MISSED']} | "
              f"{r['NaN']} | {r['worst']:.2e} | {r['seconds']:.0f} |")
    bad = sum(r["MISSED"] + r["NaN"] for r in rows)
    print(f"\ntolerance {VIA_TOLERANCE:g} relative; {bad} silent misses or NaN in all")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
