#!/usr/bin/env python3
"""Each hot path against its floor -- the least work it must do -- measured in the same run.

Rows (best of alternated batches: every function is timed in turn, and on a
shared machine the least-disturbed batch of each side is the fairest pair to
divide):

* ``PoseAdapter.condition`` (6-D pose, 300 samples, 4 via-poses), the
  validating front door, and ``condition_six_trusted``, the control tick's
  path (via-points already in position + tangent rows);
* the anchored update (a via-point at a run-time instant, value and rate, as
  on a goal change) through both paths;
* movement_primitives' ProMP conditioned on a start and a goal plus its mean
  trajectory on the same 300 steps, beside ours (the ratio ProMP / ours).

The floors (:class:`Floors`). Everything that depends on the via *times* only
is precomputed by the adapter once (the gain ``G = K(t, T) K(T, T)^-1``,
``h(t)``, ``h(T)``, ``K(T, T)^-1``, the fixed rows' amplitudes); the floor
reads those same arrays and does, per call, only what a new target forces --
in plain numpy, the fewest calls found, preallocated output, no checks beyond
those the operation's contract names:

* condition, trusted (the math): the residual ``y - h(T)``, the gain product
  ``h(t) + G (y - h(T))`` (one ``einsum``), and the exp map back to unit
  quaternions *including* the product with the chart's reference rotation
  (norm, sin, cos, one guard against a zero angle, one 4x4 product; no
  renormalization). Last session's floor (``einsum`` + scipy's
  ``Rotation.from_rotvec(...).as_quat()``) left the reference product out --
  the output would be in the wrong frame -- and scipy's composition with it
  costs 10x more, so it is printed for reference only;
* condition, validating: the above plus what its contract adds -- the inputs
  are poses, so the log map of the V via quaternions (a 4x4 product with the
  conjugate reference, the short-way flip, atan2, one guard), and the least
  validation: one ``isfinite`` over the input and the quaternion norms
  against the unit tolerance. The table also gives the ratio against the
  math alone, so the cost of validating is in plain sight;
* the anchored update: the condition floor plus the anchor's own arithmetic
  -- the mean's and the amplitude's splines at the anchor time (one knot
  search, one Horner evaluation of both splines' coefficients side by side),
  one kernel row (value and derivative) of the anchor against the grid, the
  via rows and the training rows (one exp) with the amplitude products, the
  kernel sum of the mean there, ``B = K(T, T)^-1 K(T, A)``, the 2x2 Schur
  complement and its solve per dimension, and the correction folded into the
  gain product (``G (r - K(T, A) c) + K(t, A) c``: less work than forming
  ``K(t, A) - G K(T, A)``); validating, also the anchor's pose and rate in the
  one ``isfinite`` and the log map.

Not inflated: nothing in a floor is skipped by ours, and each floor is checked
to compute the operation's result (to 1e-12) on the timed inputs before the
timing. Not deflated: a floor leaves out only what a new target does not
change or what the contract does not ask (renormalizing unit quaternions,
warnings, error messages, the adapter's general gathering of masked rows).

With ``--ticks``: the pick-and-place's LfD stages per 30 Hz tick (kinematic
station, default schedule, no Meshcat) against the floor of each tick: the
same math-layer calls on the same inputs, made directly (no Drake ports or
events, no validation, no logging) -- on an ordinary tick the two trajectory
samples and their ``RigidTransform``, on a goal tick also the two anchored
adaptations and the coupling.

    python benchmarks/bench_floor.py [--repeat 300] [--ticks]
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import io
import os
import sys
import time
from pathlib import Path

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_condition import pose_demo  # noqa: E402
from pydrake.common.eigen_geometry import Quaternion  # noqa: E402
from pydrake.math import RigidTransform  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402

from drake_lfd.gp import Anchor, PosePrimitive  # noqa: E402
from drake_lfd.poses import PoseAnchor  # noqa: E402
from drake_lfd.se3 import compose_pose7  # noqa: E402
from drake_lfd.systems.lfd import TICK_HZ, ViaPoses  # noqa: E402
from drake_lfd.systems.pick_and_place import (  # noqa: E402
    PickAndPlaceOptions,
    add_pick_and_place,
    default_cache_dir,
    prepare_task,
)
from drake_lfd.systems.simulation import make_simulator, simulate  # noqa: E402

_SQRT5 = np.sqrt(5.0)


def alternate(fns: dict, repeat: int, number: int = 5, cpu: dict | None = None) -> dict:
    """Seconds per call of each function: the best of ``repeat`` batches of ``number`` calls, timed in turn.

    The best batch, not the median: on a shared machine the other processes only ever add time, and
    the least-disturbed batch of each side is the fairest pair to divide. ``cpu``, if given, receives
    the same for this thread's CPU time (immune to being preempted, which a loaded machine does to
    every batch longer than a time slice).
    """
    times = {k: [] for k in fns}
    cpus = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            c0 = time.thread_time()
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            times[k].append((time.perf_counter() - t0) / number)
            cpus[k].append((time.thread_time() - c0) / number)
    if cpu is not None:
        cpu.update({k: float(np.min(v)) for k, v in cpus.items()})
    return {k: float(np.min(v)) for k, v in times.items()}


def setup():
    t, poses = pose_demo()
    via_t = np.array([0.0, 1.0, 2.0, 3.0])
    via = poses[[0, 100, 200, 299]].copy()
    via[:, :3] += [[0.02, 0.0, 0.0], [0.0, 0.05, 0.03], [-0.03, 0.02, 0.0], [0.05, -0.05, 0.02]]
    via[2:, 3:] = (Rotation.from_quat(via[2:, 3:]) * Rotation.from_euler("z", 20, degrees=True)).as_quat()
    tq = np.linspace(0, 3, 300)
    pp = PosePrimitive.fit(t, poses, seed=0)
    return t, poses, pp, pp.adapter(tq, via_t), via, tq


class Floors:
    """The least work of each operation (see the module docstring), on the adapter's own arrays.

    Everything that depends on the times only is taken from the adapter (its gain ``G``, ``h(t)``,
    ``h(T)``, ``K(T, T)^-1``, the fixed rows' amplitudes: private fields, read so the floor uses the
    same numbers rather than reproducing them) or precomputed here; each call does only what a new
    target forces, in the fewest numpy calls found, with no checks beyond those the validating
    contract names. :meth:`check` asserts that every floor computes the operation's result.
    """

    def __init__(self, pp, pad):
        ad, mp = pad._ad, pp.gmp
        if mp.kernel != "matern52" or not ad.simple or ad._anchor_fixed is None:
            raise SystemExit("the floors are written for the plain Matern 5/2 primitive with every via row shared")
        self.pp, self.ad, self.mp = pp, ad, mp
        self.M, self.Q, self.r = ad._G.shape
        self.G, self.base_q, self.base_rows = ad._G, ad._base_q, ad._base_rows
        x, y, z, w = pp.q_ref
        # quat_multiply(q_ref, .) and quat_multiply(conj(q_ref), .) as 4x4 matrices (transposed for row @ L^T)
        Lref = np.array([[w, -z, y, x], [z, w, -x, y], [-y, x, w, z], [-x, -y, -z, w]])
        self.LrefT = Lref.T.copy()
        x, y, z = -x, -y, -z
        self.LconjT = np.array([[w, -z, y, x], [z, w, -x, y], [-y, x, w, z], [-x, -y, -z, w]]).T.copy()
        self.out, self.rel = np.empty((self.Q, 7)), np.empty((self.Q, 4))
        # the anchor: every fixed time its kernel row runs against, their amplitudes, the splines' coefficients
        t_fixed, a_ext, _, z2, n_obs = ad._anchor_fixed
        self.t_fixed, self.a_fixed, self.kb2_0, self.nT = t_fixed, a_ext[:, :t_fixed.size].copy(), z2, t_fixed.size - n_obs
        hp = mp.hyperparameters
        self.ell, self.sv, self.alpha = hp.length_scale[:, None], hp.signal_variance[:, None], mp._alpha_all
        self.knots = mp._mean_spline.x.tolist()
        self.coef = np.concatenate([mp._mean_spline.c, mp._amp_spline.c], axis=2)       # (4, n, 2M)
        self.amp_floor, self.Kinv = mp._amp_floor, ad._Kinv

    # -- pieces
    def exp_into(self, z6):
        """(Q, 6) position + tangent rows -> (Q, 7) poses: R_ref exp(v), the reference product included."""
        out, rel, v = self.out, self.rel, z6[:, 3:]
        th = np.sqrt(np.einsum("ij,ij->i", v, v))
        h = 0.5 * th
        np.multiply(v, (np.sin(h) / np.maximum(th, 1e-300))[:, None], out=rel[:, :3])
        np.cos(h, out=rel[:, 3])
        np.matmul(rel, self.LrefT, out=out[:, 3:])
        out[:, :3] = z6[:, :3]
        return out

    def tangent_rows(self, poses):
        """The validating contract's least: finite, quaternion norms within tolerance, then the log map."""
        q = poses[:, 3:]
        n = np.sqrt(np.einsum("ij,ij->i", q, q))
        if not np.isfinite(poses).all() or np.abs(n - 1.0).max() > 0.1:
            raise ValueError("refused")
        rel = q @ self.LconjT
        rel = np.where(rel[:, 3:] < 0.0, -rel, rel)                                 # the short way
        u = rel[:, :3]
        s = np.sqrt(np.einsum("ij,ij->i", u, u))
        out = np.empty((poses.shape[0], 6))
        out[:, :3] = poses[:, :3]
        np.multiply(u, (2.0 * np.arctan2(s, rel[:, 3]) / np.maximum(s, 1e-300))[:, None], out=out[:, 3:])
        return out

    def gain(self, resid):
        return self.base_q + np.einsum("mqr,mr->qm", self.G, resid)

    def anchor(self, ta, value, rate, resid):
        """The anchor's bordered update: (Q, M) correction, on top of the gain product of ``resid - K(T, A) c``."""
        xs = self.knots
        i = min(max(bisect.bisect_right(xs, ta) - 1, 0), len(xs) - 2)
        s = ta - xs[i]
        c = self.coef[:, i]
        val = ((c[0] * s + c[1]) * s + c[2]) * s + c[3]
        der = (3.0 * c[0] * s + 2.0 * c[1]) * s + c[2]
        M = self.M
        m0, m1, aA, dA = val[:M], der[:M], np.maximum(val[M:], self.amp_floor), der[M:]
        d = self.t_fixed - ta
        u = _SQRT5 * np.abs(d) / self.ell
        e = np.exp(-u)
        k0 = (1.0 + u + u * u / 3.0) * e
        k1 = (-5.0 / 3.0) * d / self.ell**2 * (1.0 + u) * e
        P = self.a_fixed * aA[:, None]
        Q, nT = self.Q, self.nT
        C = np.empty((2, M, d.size))
        np.multiply(self.sv, P * k0, out=C[0])                                      # cov(f(t), f(ta))
        np.multiply(self.sv, self.a_fixed * dA[:, None] * k0 - P * k1, out=C[1])    # cov(f(t), f'(ta))
        hA = np.einsum("kmn,mn->mk", C[:, :, nT:], self.alpha)                      # the mean's kernel sum ...
        hA[:, 0] += m0                                                               # ... and its spline
        hA[:, 1] += m1
        KTA = C[:, :, Q:nT].transpose(1, 2, 0)                                       # (M, r, 2)
        a2 = self.sv[:, 0] * aA * aA
        ad = self.sv[:, 0] * aA * dA
        KAA = np.stack([np.stack([a2, ad], 1), np.stack([ad, self.sv[:, 0] * (dA * dA - aA * aA * self.kb2_0)], 1)], 1)
        B = self.Kinv @ KTA
        S = KAA - np.swapaxes(KTA, 1, 2) @ B
        rhs = np.stack([value, rate], 1) - hA - np.einsum("mrk,mr->mk", B, resid)
        coef = np.linalg.solve(S, rhs[..., None])                                    # (M, 2, 1)
        return self.base_q + np.einsum("mqr,mr->qm", self.G, resid - (KTA @ coef)[..., 0]) + \
            np.einsum("kmq,mk->qm", C[:, :, :Q], coef[..., 0])

    # -- the four operations
    def six(self, via_six):
        return self.exp_into(self.gain(via_six.T - self.base_rows))

    def poses(self, via_poses):
        return self.six(self.tangent_rows(via_poses))

    def six_anchored(self, via_six, a_six, a_rate, ta):
        resid = via_six.T - self.base_rows
        return self.exp_into(self.anchor(ta, a_six, a_rate, resid))

    def poses_anchored(self, via_poses, a_pose, a_rate, ta):
        if not np.isfinite(a_rate).all():
            raise ValueError("refused")
        six = self.tangent_rows(np.concatenate([via_poses, a_pose[None]]))
        return self.six_anchored(six[:-1], six[-1], a_rate, ta)


def promp_condition_fn(t, poses, pp, via, tq):
    try:
        from movement_primitives.promp import ProMP
    except ImportError:
        return None
    six = pp.to_tangent(via)
    demo6 = pp.to_tangent(poses)
    promp = ProMP(n_dims=6, n_weights_per_dim=20)
    promp.imitate([t / t[-1]], [demo6])

    def fn():
        p1 = promp.condition_position(six[0], t=0.0, t_max=1.0)
        return p1.condition_position(six[-1], t=1.0, t_max=1.0).mean_trajectory(tq / tq[-1])
    return fn


#: quat_multiply(a, b) == L(a) @ b == R(b) @ a, as index and sign tables over a quaternion's (x, y, z, w)
_LEFT_IDX = np.array([[3, 2, 1, 0], [2, 3, 0, 1], [1, 0, 3, 2], [0, 1, 2, 3]])
_LEFT_SGN = np.array([[1, -1, 1, 1], [1, 1, -1, 1], [-1, 1, 1, 1], [-1, -1, -1, 1]], float)
_RIGHT_IDX = np.array([[3, 2, 1, 0], [2, 3, 0, 1], [1, 0, 3, 2], [0, 1, 2, 3]])
_RIGHT_SGN = np.array([[1, 1, -1, 1], [-1, 1, 1, 1], [1, -1, 1, 1], [-1, -1, -1, 1]], float)
#: R(q) = I + (q q^T) @ A, flattened: the rotation matrix of a unit quaternion as one product of its outer product
_QQ_TO_R = np.zeros((16, 9))
for (_i, _j), _terms in {(0, 0): ((1, 1, -2), (2, 2, -2)), (0, 1): ((0, 1, 2), (2, 3, -2)), (0, 2): ((0, 2, 2), (1, 3, 2)),
                         (1, 0): ((0, 1, 2), (2, 3, 2)), (1, 1): ((0, 0, -2), (2, 2, -2)), (1, 2): ((1, 2, 2), (0, 3, -2)),
                         (2, 0): ((0, 2, 2), (1, 3, -2)), (2, 1): ((1, 2, 2), (0, 3, 2)), (2, 2): ((0, 0, -2), (1, 1, -2))}.items():
    for _a, _b, _c in _terms:
        _QQ_TO_R[4 * _a + _b, 3 * _i + _j] = _c
_EYE9 = np.eye(3).reshape(9)


def _left(q):
    """L(q) (..., 4, 4) with quat_multiply(q, b) == L(q) @ b."""
    return q[..., _LEFT_IDX] * _LEFT_SGN


def _rot(q):
    """Rotation matrices (P, 3, 3) of unit quaternions (P, 4)."""
    qq = (q[:, :, None] * q[:, None, :]).reshape(-1, 16)
    return (qq @ _QQ_TO_R + _EYE9).reshape(-1, 3, 3)


class FramesFloor(Floors):
    """The least work of the frame-aware prior's adaptation (method step 5b; :class:`PoseAdapter` with
    ``prior="frames"``, time phase, every via-pose a frame), on the adapter's own arrays.

    On top of the additive floor on the pulled-back targets: the knots' rigid motions (one quaternion
    product per via-pose with the mean's conjugate, their matrices, the translations), the segments'
    rotation vectors (a log map of K - 1 relative rotations), the blend on the grid (an exp map of
    ``w(t) omega``, its product with the segment's knot, its matrix, ``b(t)``), the same at the anchor's
    three times and the pull-back of its pose and rate, and carrying the result (the exp map of the
    corrected tangent rows, ``R(t) z + b(t)``, one quaternion product per row). The carried pivots
    ``T_i h(t_i)`` are the via positions themselves (``T_i`` maps the mean's position there onto the
    via-pose's): the floor uses that identity rather than computing them.
    """

    def __init__(self, pp, pad):
        super().__init__(pp, pad)
        if pad.prior_mode != "frames" or pad._frame_path is not None or pad._ad.velocity_times.size or \
                not (pad._mask_pos.all() and pad._mask_rot.all()) or pad.via_times.size < 2:
            raise SystemExit("the frames floor is written for the time phase, every via-pose a full frame")
        o = pad._knot_order
        self.o, self.kt = o, pad._ad.via_times[o]
        mq = pad._mean_q[o]
        self.Rconj = np.concatenate([-mq[:, :3], mq[:, 3:]], 1)[:, _RIGHT_IDX] * _RIGHT_SGN  # q -> q * conj(mean)
        self.mean_p = pad._mean_p[o]
        bl = pad._blend
        self.seg, self.w, self.W, self.c = bl._seg, bl._w, bl._W, bl._c
        self.mean_six_via = pad._mean_six_via
        self.dt = 1e-4 * float(np.ptp(pad._ad.t_query))
        self.out_q = np.empty((self.Q, 4))

    def _exp(self, v, LT=None):
        """Unit quaternions (P, 4) of exp(v) (P, 3), times the reference if its L^T is given."""
        th = np.sqrt(np.einsum("ij,ij->i", v, v))
        h = 0.5 * th
        rel = np.empty((v.shape[0], 4))
        np.multiply(v, (np.sin(h) / np.maximum(th, 1e-300))[:, None], out=rel[:, :3])
        np.cos(h, out=rel[:, 3])
        return rel if LT is None else rel @ LT

    def _log(self, q, LT=None):
        rel = q if LT is None else q @ LT
        rel = np.where(rel[:, 3:] < 0.0, -rel, rel)
        u = rel[:, :3]
        s = np.sqrt(np.einsum("ij,ij->i", u, u))
        return u * (2.0 * np.arctan2(s, rel[:, 3]) / np.maximum(s, 1e-300))[:, None]

    def _blend_at(self, seg, w, Lk, omega):
        q = np.einsum("pij,pj->pi", Lk[seg], self._exp(w[:, None] * omega[seg]))
        return q, _rot(q)

    def frames(self, via_poses, anchor=None):
        """``anchor``: (ta, value (6,), rate (6,)) in the world's position + tangent coordinates, or None."""
        vp = via_poses[self.o]
        qT = np.einsum("vij,vj->vi", self.Rconj, vp[:, 3:])                       # T_i's rotations
        Lk = _left(qT)
        omega = self._log(np.einsum("vij,vj->vi", _left(qT[:-1] * [-1.0, -1.0, -1.0, 1.0]), qT[1:]))
        piv = vp[:, :3]                                                               # T_i h(t_i)
        q_t, R_t = self._blend_at(self.seg, self.w, Lk, omega)
        b_t = self.W @ piv - np.einsum("pij,pj->pi", R_t, self.c)
        resid = self.mean_six_via.T - self.base_rows
        if anchor is None:
            z = self.gain(resid)
        else:
            ta, value, rate = anchor
            times = np.array([ta, ta - self.dt, ta + self.dt])
            K = self.kt.size
            sa = np.clip(np.searchsorted(self.kt, times, side="right") - 1, 0, K - 2)
            s = np.clip((times - self.kt[sa]) / (self.kt[sa + 1] - self.kt[sa]), 0.0, 1.0)
            wa = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
            qa, Ra = self._blend_at(sa, wa, Lk, omega)
            ca = (1.0 - wa)[:, None] * self.mean_p[sa] + wa[:, None] * self.mean_p[sa + 1]
            ba = (1.0 - wa)[:, None] * piv[sa] + wa[:, None] * piv[sa + 1] - np.einsum("pij,pj->pi", Ra, ca)
            x = np.stack([value, value - self.dt * rate, value + self.dt * rate])
            xq = self._exp(x[:, 3:], self.LrefT)
            za = np.empty((3, 6))
            za[:, :3] = np.einsum("pji,pj->pi", Ra, x[:, :3] - ba)
            za[:, 3:] = self._log(np.einsum("pij,pj->pi", _left(qa * [-1.0, -1.0, -1.0, 1.0]), xq), self.LconjT)
            z = self.anchor(ta, za[0], (za[2] - za[1]) / (2.0 * self.dt), resid)
        out = self.out
        np.einsum("qij,qj->qi", R_t, z[:, :3], out=out[:, :3])
        out[:, :3] += b_t
        np.einsum("qij,qj->qi", _left(q_t), self._exp(z[:, 3:], self.LrefT), out=out[:, 3:])
        return out

    def frames_six(self, via_six, anchor=None):
        poses = np.empty((via_six.shape[0], 7))
        poses[:, :3] = via_six[:, :3]
        poses[:, 3:] = self._exp(via_six[:, 3:], self.LrefT)
        return self.frames(poses, anchor)

    def frames_poses(self, via_poses, anchor=None):
        """``anchor``: (ta, pose (7,), rate (6,)) or None; validated as the contract asks."""
        if anchor is None:
            q = via_poses[:, 3:]
            n = np.sqrt(np.einsum("ij,ij->i", q, q))
            if not np.isfinite(via_poses).all() or np.abs(n - 1.0).max() > 0.1:
                raise ValueError("refused")
            return self.frames(via_poses)
        ta, pose, rate = anchor
        if not np.isfinite(rate).all():
            raise ValueError("refused")
        six = self.tangent_rows(np.concatenate([via_poses, pose[None]]))         # checks both, one log map
        return self.frames(via_poses, (ta, six[-1], rate))


def old_floor_fn(pad):
    """Last session's floor of condition (einsum + scipy's rotvec -> quat, no reference product), for reference."""
    ad = pad._ad
    G, base = np.ascontiguousarray(ad._G), ad.prior_mean
    resid = np.random.default_rng(0).normal(size=ad._base_rows.shape)

    def fn():
        out = base + np.einsum("mqr,mr->qm", G, resid)
        return Rotation.from_rotvec(out[:, 3:]).as_quat()
    return fn


def math_table(repeat: int):
    t, poses, pp, pad, via, tq = setup()
    padF = pp.adapter(tq, pad.via_times, prior="frames")
    six = pp.to_tangent(via)
    out = np.empty((tq.size, 7))
    ta, rate = 1.3, np.full(6, 0.05)
    a_pose = PoseAnchor(ta, via[1], rate)
    a_six = Anchor(ta, pp.to_tangent(via[1:2])[0], rate)  # the anchor pose as condition maps it
    fl, ff = Floors(pp, pad), FramesFloor(pp, padF)
    # The two paths are one computation, and each floor computes the operation's result: check both on the
    # timed inputs before timing them. (The frame-aware anchor's rate is a central difference over 1e-4 of
    # the span, which turns rounding into ~1e-12.)
    assert np.array_equal(pad.condition(via), pad.condition_six_trusted(six))
    assert np.array_equal(pad.condition(via, anchor=a_pose), pad.condition_six_trusted(six, a_six))
    # (The frame-aware prior reads via-poses as poses, so its six path is bitwise condition on to_pose7(six).)
    assert np.array_equal(padF.condition(pp.to_pose7(six)), padF.condition_six_trusted(six))
    assert np.array_equal(padF.condition_six(six, a_six), padF.condition_six_trusted(six, a_six))
    for ours, floor, tol in (
            (pad.condition(via), lambda: fl.poses(via), 1e-12), (pad.condition(via), lambda: fl.six(six), 1e-12),
            (pad.condition(via, anchor=a_pose), lambda: fl.poses_anchored(via, via[1], rate, ta), 1e-12),
            (pad.condition(via, anchor=a_pose), lambda: fl.six_anchored(six, a_six.value, rate, ta), 1e-12),
            (padF.condition(via), lambda: ff.frames_poses(via), 1e-12),
            (padF.condition(via, anchor=a_pose), lambda: ff.frames_poses(via, (ta, via[1], rate)), 1e-11),
            (padF.condition_six(six, a_six), lambda: ff.frames_six(six, (ta, a_six.value, rate)), 1e-11)):
        np.testing.assert_allclose(floor(), ours, rtol=0.0, atol=tol)
    fns = {
        "condition": lambda: pad.condition(via),
        "trusted": lambda: pad.condition_six_trusted(six, None, out),
        "floor poses": lambda: fl.poses(via),
        "floor six": lambda: fl.six(six),
        "anchored": lambda: pad.condition(via, anchor=a_pose),
        "anchored trusted": lambda: pad.condition_six_trusted(six, a_six, out),
        "floor poses anchored": lambda: fl.poses_anchored(via, via[1], rate, ta),
        "floor six anchored": lambda: fl.six_anchored(six, a_six.value, rate, ta),
        "frames": lambda: padF.condition(via),
        "floor frames": lambda: ff.frames_poses(via),
        "frames anchored": lambda: padF.condition(via, anchor=a_pose),
        "floor frames anchored": lambda: ff.frames_poses(via, (ta, via[1], rate)),
        "frames anchored trusted": lambda: padF.condition_six_trusted(six, a_six, out),
        "floor frames six anchored": lambda: ff.frames_six(six, (ta, a_six.value, rate)),
        "old floor": old_floor_fn(pad),
    }
    promp = promp_condition_fn(t, poses, pp, via, tq)
    if promp is not None:
        fns["promp"] = promp
    load = os.getloadavg()[0]
    cpu = {}
    med = alternate(fns, repeat, cpu=cpu)
    pm = med.get("promp", float("nan"))
    rows = [
        ("PoseAdapter.condition (validating)", "condition", "floor poses", "floor six"),
        ("PoseAdapter.condition_six_trusted (the tick's path)", "trusted", "floor six", None),
        ("anchored update, PoseAdapter.condition (validating)", "anchored", "floor poses anchored", "floor six anchored"),
        ("anchored update, condition_six_trusted (the tick's path)", "anchored trusted", "floor six anchored", None),
        ("frame-aware prior: PoseAdapter.condition (validating)", "frames", "floor frames", None),
        ("frame-aware prior: anchored update, PoseAdapter.condition (validating)", "frames anchored",
         "floor frames anchored", None),
        ("frame-aware prior: anchored update, condition_six_trusted (the leader's tick path)",
         "frames anchored trusted", "floor frames six anchored", None),
    ]
    print(f"\n6-D pose primitive, {tq.size} samples, {via.shape[0]} via-poses; best of {repeat} alternated batches "
          f"(load average {load:.2f} before, {os.getloadavg()[0]:.2f} after)\n")
    print("| hot path | ours (us) | its floor (us) | ours / floor | ours / floor, CPU time | target | "
          "ours / floor of the math alone | ProMP (us) | ProMP / ours |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, key, fkey, mkey in rows:
        ours, floor = med[key], med[fkey]
        rc = cpu[key] / cpu[fkey]
        ok = "met" if max(ours / floor, rc) <= 2.0 else ("met on CPU time" if rc <= 2.0 else "NOT met")
        alone = f"{ours / med[mkey]:.2f}" if mkey else "(same)"
        print(f"| {name} | {ours * 1e6:.1f} | {floor * 1e6:.1f} | {ours / floor:.2f} | {rc:.2f} | <= 2x: {ok} | "
              f"{alone} | {pm * 1e6:.0f} | {pm / ours:.1f} |")
    print(f"\nfloors: the math of condition {med['floor six'] * 1e6:.1f} us, with the validating contract's least "
          f"checks and the via-poses' log map {med['floor poses'] * 1e6:.1f} us; the anchored update "
          f"{med['floor six anchored'] * 1e6:.1f} / {med['floor poses anchored'] * 1e6:.1f} us. Last session's "
          f"floor of condition (einsum + scipy rotvec -> quat, no reference product) {med['old floor'] * 1e6:.1f} us. "
          f"ProMP: start + goal conditioning and its mean, movement_primitives (target: ours >= 4x faster; the "
          f"anchored update's own floor is only {pm / med['floor six anchored']:.1f}x below ProMP).")
    return med["floor six anchored"]


def tick_table(runs: int, anchored_floor_s: float):
    """The pick-and-place's LfD stages per tick against the floor of each tick (module docstring)."""
    task = prepare_task(PickAndPlaceOptions(kinematic=True, cache_dir=default_cache_dir()))
    measured, floors_ms, rtfs, goal_ticks = [], [], [], []
    for _ in range(runs):
        builder = DiagramBuilder()
        carry = add_pick_and_place(builder, task)
        diagram = builder.Build()
        simulator = make_simulator(diagram, [carry.initialize(task, diagram)])
        result = simulate(simulator, task.duration, unfinished=carry.unfinished(task.duration))
        rtfs.append(result.duration / result.wall)
        stages, ctx = carry.stages, result.context
        leader = stages.leader.get_history(stages.leader.GetMyContextFromRoot(ctx))
        follower = stages.follower.get_history(stages.follower.GetMyContextFromRoot(ctx))
        traj = leader[-1][1]
        held = np.flatnonzero((traj.t >= task.skill.hold_interval[0]) & (traj.t <= task.skill.hold_interval[1]))
        k, s = int(held[0]), 0.37
        a, b = traj.poses[k], traj.poses[k + 1]

        def sample_floor():
            p = (1.0 - s) * a + s * b
            q = p[3:] / np.sqrt(p[3:] @ p[3:])
            return RigidTransform(Quaternion(wxyz=[q[3], q[0], q[1], q[2]]), p[:3])

        poses_held, T_obj = traj.poses[held], np.asarray(carry.stages.coupling.T_obj)
        rep = alternate({"sample": sample_floor, "couple": lambda: compose_pose7(poses_held, T_obj, validate=False)},
                        200)
        # Each stage's floor where it logged work: an adaptation where the history has one at that tick.
        adapted = {"leader_adapter": {int(round(e[1].meta["anchor_time"] * TICK_HZ)) for e in leader},
                   "follower_adapter": {int(round(e[1].meta["anchor_time"] * TICK_HZ)) for e in follower}}
        per_tick, floor_tick = {}, {}
        for stage, ticks in stages.latency.per_stage.items():
            for tick, sec in ticks.items():
                per_tick[tick] = per_tick.get(tick, 0.0) + sec
                if stage == "samplers":
                    f = 2 * rep["sample"]
                elif stage in adapted:
                    f = anchored_floor_s if tick in adapted[stage] else 0.0
                elif stage.startswith("coupling"):
                    f = rep["couple"]
                else:  # the task's via-points: the schedule is planned before the run, its tick looks it up
                    f = 0.0
                floor_tick[tick] = floor_tick.get(tick, 0.0) + f
        ticks = sorted(per_tick)
        measured.append(np.array([per_tick[t] for t in ticks]) * 1e3)
        floors_ms.append(np.array([floor_tick[t] for t in ticks]) * 1e3)
        if len(leader) > 1:
            goal_ticks.append(replay_goal_ticks(stages, leader, task.skill.leader.gmp.n_training))
    m, f = np.concatenate(measured), np.concatenate(floors_ms)
    print(f"\npick-and-place LfD stages per tick (kinematic, default schedule, no Meshcat), {runs} runs, "
          f"{m.size} ticks; RTF median {np.median(rtfs):.1f}\n")
    print("| per-tick LfD stages | measured (ms) | floor (ms) | measured / floor | target |")
    print("|---|---|---|---|---|")
    for q in (50, 99):
        mq, fq = np.percentile(m, q), np.percentile(f, q)
        target = f"<= 2x: {'met' if mq <= 2 * fq else 'NOT met'}" if q == 99 else ""
        print(f"| p{q} | {mq:.3f} | {fq:.3f} | {mq / fq:.2f} | {target} |")
    print(f"| max | {m.max():.3f} | {f.max():.3f} | {m.max() / f.max():.2f} | |")
    if goal_ticks:
        g = np.array(goal_ticks[-1])  # per goal change: adapt, its clearance repair, the rest, the anchored floor
        print("\nthe leader's adaptation on each goal change, replayed outside the simulation on the run's own "
              "inputs (best of 20; a wall time immune to the machine's load):\n")
        print("| goal change | adapt (ms) | its clearance repair (ms) | adapt without the repair (ms) | "
              "anchored floor (ms) | without the repair / floor |")
        print("|---|---|---|---|---|---|")
        for i, (tot, rep, rest, fl) in enumerate(g):
            print(f"| {i + 1} | {tot * 1e3:.3f} | {rep * 1e3:.3f} | {rest * 1e3:.3f} | {fl * 1e3:.3f} | "
                  f"{rest / fl:.2f} |")


def replay_goal_ticks(stages, leader_history, n_train: int, repeat: int = 20) -> list:
    """``(adapt s, clearance repair s, the rest s, floor s)`` (each the best of ``repeat``) per goal change: the leader adapter's ``adapt`` on the goal's
    via-poses, anchored where the run anchored it, to the trajectory then in effect; the floor on the
    skill adapter's own shapes."""
    pp, pad = stages.leader.primitive, stages.leader.adapter
    fl = Floors(pp, pad)
    six = pp.gmp.predict(pad.via_times)[0]
    ta = float(0.5 * (pad.t_query[0] + pad.t_query[-1]))
    a_six, a_rate = pp.gmp.predict([ta])[0][0], np.full(6, 0.01)
    anchored_floor_s = alternate({"floor": lambda: fl.six_anchored(six, a_six, a_rate, ta)}, repeat)["floor"]
    out = []
    for (_, before), (_, after) in zip(leader_history[:-1], leader_history[1:]):
        goal = next(g for _, g in stages.goals.events if g.revision == after.revision)
        plan = stages.task.plan(goal)
        via = ViaPoses(after.revision, plan.times, plan.leader)
        now = float(after.meta["anchor_time"])
        best, best_rest, best_rep = np.inf, np.inf, np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            traj = stages.leader.adapt(via, now, before)
            dt = time.perf_counter() - t0
            rep = float(traj.meta.get("repair_seconds", 0.0))
            best, best_rest, best_rep = min(best, dt), min(best_rest, dt - rep), min(best_rep, rep)
        out.append((best, best_rep, best_rest, anchored_floor_s))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=300, help="alternated batches per row")
    ap.add_argument("--ticks", action="store_true", help="also the pick-and-place LfD stages per tick")
    ap.add_argument("--runs", type=int, default=3, help="with --ticks: runs of the diagram")
    args = ap.parse_args(argv)
    with contextlib.redirect_stderr(io.StringIO()):
        anchored_floor_s = math_table(args.repeat)
        if args.ticks:
            tick_table(args.runs, anchored_floor_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
