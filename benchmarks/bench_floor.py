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
  via rows and the training rows (one exp); every covariance with the anchor
  is ``s a(t) [aA k0, dA k0 - aA k1]``, so with ``s a(t)`` at the fixed times
  and the training weights times it made once, the mean's kernel sum there is
  two dot products, ``K(T, A)`` a 2x2 mixing of the via rows' kernel row and
  ``K(A, A)`` closed form; ``B = K(T, T)^-1 K(T, A)``, the 2x2 Schur
  complement and its solve per dimension, and the correction folded into the
  gain product (``G (r - K(T, A) c) + K(t, A) c``: less work than forming
  ``K(t, A) - G K(T, A)``); validating, also the anchor's pose and rate in the
  one ``isfinite`` and the log map.

Not inflated: nothing in a floor is skipped by ours, and each floor is checked
to compute the operation's result (to 1e-12; the anchored ones to 1e-11, their own conditioning) on the timed inputs before the
timing. Not deflated: a floor leaves out only what a new target does not
change or what the contract does not ask (renormalizing unit quaternions,
warnings, error messages, the adapter's general gathering of masked rows).

With ``--ticks`` (``--ticks-only``): the pick-and-place's LfD stages per 30 Hz
tick -- everything but the plant and the visualizer: the task's via-poses, both
adapters (the leader's with its scene check), the coupling, the two samplers --
on the kinematic station, default schedule, no Meshcat, against the floor of
each tick (:class:`TickFloors`):

* an ordinary tick: the two samplers' trajectory lookups and ``RigidTransform``
  (the port's type) -- in the hold, the follower's pose composed with
  ``T_obj`` (its command is the leader's pose at the read time on the chain);
  the adapters and the coupling only compare revisions;
* the first tick and each goal change's ticks: also the floors of the work
  that tick must do -- on the leader's tick its anchored frame-aware
  adaptation (targets made as the tick must: passed via-poses from the plan in
  effect, the anchor's pose and rate looked up on it), the scene check of the
  new plan once on the samples after the anchor (the lesser of a read of the
  distance field per probe group and sample with exact reads where that
  bound comes within the check's cutoff, and one pass of the library's own
  broad-phase sweep), the follower command (the new plan's held samples
  composed with ``T_obj`` into the follower plan's rows, and the release's
  step spread out) and the new plan's part of the follower's via-poses (the
  plan at the held via times, composed); on the follower's tick (one later:
  it sees the new leader plan then) the rest of the coupling's via-poses
  (the goal's), the follower's anchored adaptation and the command again
  (the follower's rows and the release's step: the leader's part was made on
  its own tick).

Each run is made twice, the stages' latency log once on the wall clock and
once on this thread's CPU time (a loaded machine preempts a tick's Python
for milliseconds; CPU time is what the stages cost). Beside the table, our
adaptations on each goal tick's own inputs, replayed outside the simulation,
against their floors.

A second definition, printed beside the first and not instead of it: the same
floors timed *cold* (:func:`cold_best`: each call after a pass over a buffer
larger than the last-level cache). A goal tick's stages run once per goal
change, seconds of other work after the last time their code and data were
used, so in the loop they run cold; the floors above are timed in alternated
batches, warm. The replay table puts ours on both sides of the loop: replayed
warm it costs less than in the loop, replayed cold more (the eviction is
harsher than the loop's own), so the loop's conditions lie between the two and
the two definitions bracket the ratio.

A third definition, the in-situ floor (:class:`InSituFloors`, in runs of its
own so the measurement runs above stay undisturbed): the adaptations' and the
follower command's floors timed inside the running diagram, on every goal
tick, on that call's own inputs, next to the real stage -- so in the cache
state the stage itself runs in, neither warmed by batches nor evicted by a
64 MB pass. Whichever
of the two runs first brings the shared code and data back into the caches
for the other, so the order alternates between runs (run 1 the floor first,
run 2 the stage first), and both orders are pooled. The rest of a goal
tick's floors (the scene check, the leader plan's part of the follower's
via-poses, the samplers) are the warm ones. The target is stated against this definition: of the three it is
the only one timed in the conditions the stages are measured in; the warm and
the cold one are printed beside it.

    python benchmarks/bench_floor.py [--repeat 300] [--ticks | --ticks-only] [--runs 3]
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import io
import math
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
from drake_lfd.skill import CARRY_KEYS  # noqa: E402
from drake_lfd.systems.lfd import TICK_HZ, Se3Coupling, ViaPoses  # noqa: E402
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
        if mp.kernel != "matern52" or not ad.simple or not mp._mean_is_kernel_sum() or ad._velocity_rows:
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
        hp = mp.hyperparameters
        x_obs, rows_t = mp._obs[0].t, ad._rows[0][0]
        self.t_fixed = np.concatenate([ad.t_query, rows_t, x_obs])
        self.a_fixed = mp._amp(self.t_fixed)[0].T.copy()
        self.kb2_0 = -5.0 / (3.0 * hp.length_scale**2)                                # kb''(0) of Matern 5/2
        self.nT = ad.t_query.size + rows_t.size
        self.ell, self.sv, self.alpha = hp.length_scale[:, None], hp.signal_variance[:, None], mp._alpha_all
        self.knots = mp._mean_spline.x.tolist()
        self.coef = np.concatenate([mp._mean_spline.c, mp._amp_spline.c], axis=2)       # (4, n, 2M)
        self.amp_floor, self.Kinv = mp._amp_floor, ad._Kinv
        # s a(t) at the fixed times (the grid, the via rows), the training weights times it, the kernel's constants
        sa = self.sv * self.a_fixed
        self.sa_q, self.sa_T = sa[:, :self.Q].copy(), sa[:, None, self.Q:self.nT].copy()
        self.beta = self.alpha * sa[:, self.nT:]
        self.cu, self.c1 = _SQRT5 / self.ell, -5.0 / (3.0 * self.ell**2)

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
        # (a batched matrix-vector product: half the time of the einsum ours keeps for its rounding)
        return self.base_q + (self.G @ resid[:, :, None])[:, :, 0].T

    def anchor(self, ta, value, rate, resid):
        """The anchor's bordered update: (Q, M), the gain product of ``resid - K(T, A) c`` plus ``K(t, A) c``.

        Every covariance with the anchor is ``s a(t) [aA k0, dA k0 - aA k1]`` (``k0``, ``k1``: the kernel and its
        derivative at ``t - ta``; ``aA``, ``dA``: the amplitude and its rate at ``ta``), so with ``s a`` at the fixed
        times and the training weights times it made once, the mean's kernel part is two dot products, ``K(T, A)``
        a mixing of the via rows' ``k0``, ``k1``, ``K(A, A)`` closed form."""
        xs = self.knots
        i = min(max(bisect.bisect_right(xs, ta) - 1, 0), len(xs) - 2)
        s = ta - xs[i]
        c = self.coef[:, i]
        val = ((c[0] * s + c[1]) * s + c[2]) * s + c[3]
        der = (3.0 * c[0] * s + 2.0 * c[1]) * s + c[2]
        M, Q, nT = self.M, self.Q, self.nT
        m0, m1, aA, dA = val[:M], der[:M], np.maximum(val[M:], self.amp_floor), der[M:]
        d = self.t_fixed - ta
        u = np.abs(d) * self.cu
        e = np.exp(-u)
        K = np.empty((M, 2, d.size))
        np.multiply((1.0 + u + u * u / 3.0), e, out=K[:, 0])
        np.multiply(self.c1 * d, (1.0 + u) * e, out=K[:, 1])
        hb = np.einsum("mkn,mn->mk", K[:, :, nT:], self.beta)                      # the mean's kernel sum ...
        hA = np.stack([m0 + aA * hb[:, 0], m1 + dA * hb[:, 0] - aA * hb[:, 1]], 1)  # ... and its spline
        Cm = np.zeros((M, 2, 2))
        Cm[:, 0, 0], Cm[:, 1, 0], Cm[:, 1, 1] = aA, dA, -aA
        KT = (Cm @ K[:, :, Q:nT]) * self.sa_T                                        # K(A, T) (M, 2, r)
        sv = self.sv[:, 0]
        KAA = np.stack([np.stack([sv * aA * aA, sv * aA * dA], 1),
                        np.stack([sv * aA * dA, sv * (dA * dA - aA * aA * self.kb2_0)], 1)], 1)
        KTA = KT.transpose(0, 2, 1)
        B = self.Kinv @ KTA
        S = KAA - KT @ B
        rhs = np.stack([value, rate], 1) - hA - np.einsum("mrk,mr->mk", B, resid)
        coef = np.linalg.solve(S, rhs[..., None])                                    # (M, 2, 1)
        out = self.gain(resid - (KTA @ coef)[..., 0])
        out += (((coef.transpose(0, 2, 1) @ Cm) @ K[:, :, :Q])[:, 0] * self.sa_q).T  # K(t, A) c
        return out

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
        # Without an anchor the pulled-back targets are the mean's own: that residual trajectory is precomputed.
        self.plain_z = self.gain(self.mean_six_via.T - self.base_rows)
        self.plain_zq = self._exp(self.plain_z[:, 3:], self.LrefT)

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
            z = self.plain_z                                                          # target-independent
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
        zq = self.plain_zq if anchor is None else self._exp(z[:, 3:], self.LrefT)
        np.einsum("qij,qj->qi", _left(q_t), zq, out=out[:, 3:])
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
    # timed inputs before timing them. (The anchored update is conditioned worse than the plain one: on these
    # inputs it moves by 3-4e-12 when the anchor time moves by one ulp, so its floors are checked to 1e-11;
    # the frame-aware anchor's rate is also a central difference over 1e-4 of the span.)
    assert np.array_equal(pad.condition(via), pad.condition_six_trusted(six))
    assert np.array_equal(pad.condition(via, anchor=a_pose), pad.condition_six_trusted(six, a_six))
    # (The frame-aware prior reads via-poses as poses, so its six path is bitwise condition on to_pose7(six).)
    assert np.array_equal(padF.condition(pp.to_pose7(six)), padF.condition_six_trusted(six))
    assert np.array_equal(padF.condition_six(six, a_six), padF.condition_six_trusted(six, a_six))
    for ours, floor, tol in (
            (pad.condition(via), lambda: fl.poses(via), 1e-12), (pad.condition(via), lambda: fl.six(six), 1e-12),
            (pad.condition(via, anchor=a_pose), lambda: fl.poses_anchored(via, via[1], rate, ta), 1e-11),
            (pad.condition(via, anchor=a_pose), lambda: fl.six_anchored(six, a_six.value, rate, ta), 1e-11),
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
    # One call per batch: a batch longer than the scheduler's slice is preempted on a loaded machine.
    med = alternate(fns, 5 * repeat, number=1, cpu=cpu)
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
    print(f"\n6-D pose primitive, {tq.size} samples, {via.shape[0]} via-poses; best of {5 * repeat} alternated calls "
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


def _lerp_rows(t, poses, times):
    """The least trajectory lookup: bracket, lerp, the short way round for the quaternion, normalize."""
    k = np.clip(np.searchsorted(t, times, side="right") - 1, 0, t.size - 2)
    s = ((times - t[k]) / (t[k + 1] - t[k]))[:, None]
    a, b = poses[k], poses[k + 1]
    sign = np.where(np.einsum("ij,ij->i", a[:, 3:], b[:, 3:]) < 0.0, -1.0, 1.0)[:, None]
    out = (1.0 - s) * a + s * b
    out[:, 3:] = (1.0 - s) * a[:, 3:] + (s * sign) * b[:, 3:]
    out[:, 3:] /= np.sqrt(np.einsum("ij,ij->i", out[:, 3:], out[:, 3:]))[:, None]
    return out


_P1, _P2 = np.array([1, 2, 0]), np.array([2, 0, 1])  # a x b = a[_P1] b[_P2] - a[_P2] b[_P1]


class TickFloors:
    """The least work of the pick-and-place's LfD stages on one tick (module docstring), on one run's arrays.

    * every tick, the two samplers: a trajectory lookup each and its ``RigidTransform`` (the port's type); in
      the hold, the follower's ``RigidTransform`` times ``T_obj``'s (the command composes the leader's pose at the
      read time, so the chain holds between samples too);
    * a goal tick (an adaptation in the leader's history), on top:
      - the leader's anchored frame-aware adaptation (:class:`FramesFloor`), its targets made as the tick
        must: the via-poses already passed replaced by the plan in effect there, and the anchor's pose and
        rate (a chord over a tick either side) looked up on it and mapped to the tangent space;
      - the scene check of the new plan, when the run has one, done once on the samples after the
        anchor: the lesser of (a) for every probe, every group of its points at every such sample in its
        window transformed by the sample's pose and read once from the signed-distance grid (the
        field's Lipschitz bound certifies far groups), the member points of groups whose bound comes
        within the check's cutoff read exactly (a probe of 16 points or fewer read directly), and (b) one
        pass of the library's own broad-phase sweep (:func:`~drake_lfd.repair.sweep`) on those samples;
      - the follower command (:meth:`command_fn`: the held samples composed with ``T_obj`` into the follower
        plan's rows, and the release's step spread out) and the new plan's part of the follower's via-poses
        (:meth:`held_via_fn`: the plan looked up at the held via times, composed with ``T_obj``) -- both on the
        leader plan's tick, where the implementation makes them;
      - on the follower's tick, the follower's via-poses (the goal's rows with the plan's part in them), its
        anchored additive adaptation (:class:`Floors`: the via-poses' log map, its own anchor looked up the
        same way), and the command again without the leader's part (made the tick before);
    * the task's via-poses: the schedule is planned before the run, so its tick is a lookup (0).

    Every floor is timed on the run's own inputs (best of alternated batches, CPU time beside wall).
    """

    def __init__(self, task, stages):
        self.stages, self.skill = stages, task.skill
        self.lead = FramesFloor(stages.leader.primitive, stages.leader.adapter)
        self.foll = Floors(stages.follower.primitive, stages.follower.adapter)
        self.vt = stages.leader.adapter.via_times
        self.held = np.asarray(self.skill.held_mask if hasattr(self.skill, "held_mask") else
                               [n in ("grasp",) + CARRY_KEYS for n in self.skill.via_names])
        T_obj = np.asarray(stages.coupling.T_obj, float)
        self.RT = T_obj[3:][_RIGHT_IDX] * _RIGHT_SGN                                # q -> q * q_obj
        self.p_obj = T_obj[:3]
        self.step = 1.0 / TICK_HZ
        self.repair = getattr(stages.leader, "_repair", None)

    def compose(self, poses):
        """pose7 rows ``X @ T_obj``: the offset rotated by each quaternion (``v + 2 w (u x v) + 2 u x (u x v)``,
        the cross products with the fixed offset written out), one product with T_obj's quaternion."""
        q, v = poses[:, 3:], self.p_obj
        u, w = q[:, :3], q[:, 3:]
        u1, u2 = u[:, _P1], u[:, _P2]
        c = u1 * v[_P2] - u2 * v[_P1]
        out = np.empty_like(poses)
        out[:, :3] = poses[:, :3] + v + 2.0 * (w * c + (u1 * c[:, _P2] - u2 * c[:, _P1]))
        out[:, 3:] = q @ self.RT.T
        return out

    def anchor_six(self, fl, traj, now):
        t = traj.t
        lo, hi = max(now - self.step, t[0]), min(now + self.step, t[-1])
        rows = _lerp_rows(t, traj.poses, np.array([now, lo, hi]))
        six = np.empty((3, 6))
        six[:, :3] = rows[:, :3]
        six[:, 3:] = fl._log(rows[:, 3:], fl.LconjT) if isinstance(fl, FramesFloor) else \
            FramesFloor._log(fl, rows[:, 3:], fl.LconjT)
        return six[0], (six[2] - six[1]) / (hi - lo)

    def leader_fn(self, via, before, now):
        if before is None:                                                              # the run's first plan
            return lambda: self.lead.frames(via)

        def fn():
            poses = via
            past = self.vt < now - 1e-9
            if past.any():
                poses = via.copy()
                poses[past] = _lerp_rows(before.t, before.poses, self.vt[past])
            value, rate = self.anchor_six(self.lead, before, now)
            return self.lead.frames(poses, (now, value, rate))
        return fn

    def clearance_fn(self, poses, now):
        rep = self.repair
        grid, cutoff = rep.grid, rep.settings.required + 0.02
        t = self.stages.leader.adapter.t_query
        swept = np.flatnonzero(t >= now)
        jobs = []
        for probe in rep.probes:
            idx = np.flatnonzero((t[swept] >= probe.window[0] - 1e-9) & (t[swept] <= probe.window[1] + 1e-9))
            if not idx.size:
                continue
            if probe.points.shape[0] <= 16:
                # A handful of points: reading them all once is less than a bound and then the points.
                jobs.append((idx, None, None, probe.points, probe.radii))
                continue
            cl = probe.clusters
            members = [m for m, _, _ in cl]
            pmax = max(len(m) for m in members)
            # every group's members padded with its first (a repeated point changes no minimum)
            pad = np.array([np.r_[m, np.full(pmax - len(m), m[0])] for m in members])
            jobs.append((idx, np.array([c for _, c, _ in cl]), np.array([r for _, _, r in cl]),
                         probe.points[pad], probe.radii[pad]))

        def fn():
            R = _rot(poses[swept, 3:])                                                 # once for every probe
            Rt, x = np.swapaxes(R, 1, 2), poses[swept, :3]
            best = np.inf
            for idx, centres, reach, pts, radii in jobs:
                if centres is None:
                    w = np.matmul(pts[None], Rt[idx]) + x[idx][:, None]
                    best = min(best, float((grid.distance(w.reshape(-1, 3)).reshape(idx.size, -1) - radii).min()))
                    continue
                bound = grid.distance((np.matmul(centres[None], Rt[idx]) + x[idx][:, None]).reshape(-1, 3)).reshape(
                    idx.size, -1) - reach
                near = bound < cutoff
                best = min(best, float(np.where(near, np.inf, bound).min()))            # far groups: their bound
                qs, gs = np.nonzero(near)
                if qs.size:
                    # the near groups' points, all samples at once: one more read of the field
                    w = np.matmul(pts[gs], Rt[idx[qs]]) + x[idx[qs]][:, None]
                    best = min(best, float((grid.distance(w.reshape(-1, 3)).reshape(qs.size, -1) - radii[gs]).min()))
            return best
        return fn

    def sweep_fn(self, poses, now):
        """The check once by the library's own broad-phase sweep (:func:`~drake_lfd.repair.sweep`), on the
        samples after the anchor only."""
        from drake_lfd.repair import sweep

        rep = self.repair
        t = self.stages.leader.adapter.t_query
        swept = t >= now
        ts, ps = t[swept], np.ascontiguousarray(poses[swept])
        return lambda: sweep(rep.grid, ts, ps, rep.probes, rep.settings.required + 0.02).minimum

    def held_via_fn(self, leader_after):
        """The leader plan's part of the follower's via-poses: the plan at the held via times, composed."""
        vt_h = self.vt[self.held]
        return lambda: self.compose(_lerp_rows(leader_after.t, leader_after.poses, vt_h))

    def follower_fn(self, leader_after, before_f, now, plan, held_rows=None):
        """The follower's via-poses (``held_rows``: their leader part made on the leader plan's tick; None: made
        here) and its anchored adaptation."""
        held_fn = self.held_via_fn(leader_after)

        def fn():
            poses = plan.follower.copy()                                               # coupling_via
            poses[self.held] = held_fn() if held_rows is None else held_rows
            six = np.empty((poses.shape[0], 6))                                        # the follower's adaptation
            six[:, :3] = poses[:, :3]
            six[:, 3:] = FramesFloor._log(self.foll, poses[:, 3:], self.foll.LconjT)
            resid = six.T - self.foll.base_rows
            if before_f is None:
                return self.foll.exp_into(self.foll.gain(resid))
            value, rate = self.anchor_six(self.foll, before_f, now)
            return self.foll.exp_into(self.foll.anchor(now, value, rate, resid))
        return fn

    def command_fn(self, leader, follower, leader_done: bool = False):
        """The follower command: the follower plan's rows with the held ones ``leader * T_obj``, and the
        release's step spread out (the offset at the release, ``X_leader(t_b) T_obj`` against the follower's
        own pose there, decaying by a fixed smoothstep over the samples between the release and the released
        via-pose: the offset's position part scaled, its rotation's log once and the exp of each fraction,
        one quaternion product per such sample).  What depends on the grid only (which samples are held,
        the smoothstep's weights, the bracket of ``t_b``) is precomputed; the leader's pose at ``t_b`` is
        composed in the same call as its held samples.  ``leader_done``: the leader's part (its held samples
        and its pose at the release composed with ``T_obj``) was made on the leader plan's own tick, and a
        follower's re-adaptation a tick later does not make it again."""
        t_a, t_b = self.skill.hold_interval
        t_r = float(self.skill.t_released)
        t = leader.t
        held = np.flatnonzero((t >= t_a - 1e-9) & (t <= t_b + 1e-9))
        held = slice(int(held[0]), int(held[-1]) + 1)
        after = np.flatnonzero((t > t_b + 1e-9) & (t < t_r - 1e-9))
        after = slice(int(after[0]), int(after[-1]) + 1)
        u = (t[after] - t_b) / (t_r - t_b)
        keep = (1.0 - u * u * (3.0 - 2.0 * u))[:, None]
        kb = min(max(int(np.searchsorted(t, t_b, side="right")) - 1, 0), t.size - 2)
        sb = (t_b - t[kb]) / (t[kb + 1] - t[kb])
        conj = np.array([-1.0, -1.0, -1.0, 1.0])

        def at_b(P):
            a, b = P[kb], P[kb + 1]
            p = (1.0 - sb) * a + sb * b
            if a[3:] @ b[3:] < 0.0:                                               # the short way round
                p[3:] -= (2.0 * sb) * b[3:]
            p[3:] /= np.sqrt(p[3:] @ p[3:])
            return p

        def leader_part():
            rows = np.empty((held.stop - held.start + 1, 7))
            rows[:-1] = leader.poses[held]
            rows[-1] = at_b(leader.poses)
            X = self.compose(rows)
            return X[:-1], X[-1]

        done = leader_part() if leader_done else None

        def fn():
            poses = follower.poses.copy()
            rows, lead_b = done if leader_done else leader_part()
            poses[held] = rows
            own_b = at_b(follower.poses)
            poses[after, :3] += keep * (lead_b[:3] - own_b[:3])
            q = _left(lead_b[3:]) @ (own_b[3:] * conj)
            if q[3] < 0.0:
                q = -q
            s = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])
            h = keep[:, 0] * math.atan2(s, q[3])                   # half the angle of each fraction of the turn
            part = np.empty((h.size, 4))
            np.multiply(np.sin(h)[:, None], q[:3] / max(s, 1e-300), out=part[:, :3])
            np.cos(h, out=part[:, 3])
            poses[after, 3:] = np.einsum("fij,fj->fi", _left(part), poses[after, 3:])
            return poses
        return fn

    def sample_fn(self, traj, T_obj=None):
        """Both samplers' lookups: a lerp of the trajectory and its ``RigidTransform`` each; with ``T_obj`` (a
        tick in the hold), the follower's command is the leader's pose at the read time composed with it (the
        chain exact between samples too), one ``RigidTransform`` product more."""
        k, s = traj.t.size // 2, 0.37
        a, b = traj.poses[k], traj.poses[k + 1]
        X_T = None if T_obj is None else RigidTransform(Quaternion(wxyz=np.r_[T_obj[6], T_obj[3:6]]), T_obj[:3])

        def fn():
            p = (1.0 - s) * a + s * b
            q = p[3:] / np.sqrt(p[3:] @ p[3:])
            return RigidTransform(Quaternion(wxyz=[q[3], q[0], q[1], q[2]]), p[:3])
        if X_T is None:
            return lambda: (fn(), fn())
        return lambda: (fn(), fn().multiply(X_T))


class _CpuClock:
    """``time`` with ``perf_counter`` reading this thread's CPU time: the stages' latency log then holds the
    CPU each stage used, which a loaded machine's preemption does not inflate."""

    perf_counter = staticmethod(time.thread_time)

    def __getattr__(self, name):
        return getattr(time, name)


def _run(task, cpu_clock: bool, floor_first: bool | None = None):
    """One run of the diagram, its stages' latency log on the wall clock or on this thread's CPU time; with
    ``floor_first`` (True / False) the adaptations' floors are also timed in situ (:class:`InSituFloors`), before
    or after each real adaptation. Returns (carry, result, the in-situ hook or None)."""
    import drake_lfd.systems.lfd as lfd_module

    saved = lfd_module._time
    clock = None
    if floor_first is not None:
        clock = _OffsetClock(time.thread_time if cpu_clock else time.perf_counter)
    elif cpu_clock:
        clock = _CpuClock()
    if clock is not None:
        lfd_module._time = clock
    hook = None
    try:
        builder = DiagramBuilder()
        carry = add_pick_and_place(builder, task)
        diagram = builder.Build()
        if floor_first is not None:
            hook = InSituFloors(task, carry.stages, clock, floor_first)
        simulator = make_simulator(diagram, [carry.initialize(task, diagram)])
        result = simulate(simulator, task.duration, unfinished=carry.unfinished(task.duration))
    finally:
        lfd_module._time = saved
        if hook is not None:
            hook.restore()
    return carry, result, hook


class _OffsetClock:
    """``time`` whose ``perf_counter`` reads ``base`` (wall or this thread's CPU time) minus the time set aside: the
    in-situ floors (:class:`InSituFloors`) run inside a stage's timed span, and their own time is not the stage's."""

    def __init__(self, base):
        self.base, self.excluded = base, 0.0

    def perf_counter(self):
        return self.base() - self.excluded

    def __getattr__(self, name):
        return getattr(time, name)


class InSituFloors:
    """The adaptations' floors timed *in situ*: inside the running diagram, on each goal tick, next to the real
    adaptation, on that call's own inputs -- so in the cache state the adaptation itself runs in.

    Each adapter's ``adapt`` is wrapped for the run: on every call (a goal tick's adaptation, the first tick's
    too) the floor of that adaptation (:class:`TickFloors`: the leader's anchored frame-aware adaptation; the
    follower's via-poses and its anchored adaptation) is built from the call's own arguments (the via-poses,
    the trajectory in effect, the anchor time; for the follower, the leader plan it follows and the goal's
    plan), and timed once, either just before the real adaptation (``floor_first``) or just after it; the
    coupling's ``command`` likewise, with the follower command's floor (:meth:`TickFloors.command_fn`; on the
    follower's tick without the leader's part, which the leader's tick made). Whichever
    runs first pays for bringing the shared code and data (numpy's, the adapter's arrays) back into the caches
    and leaves them warm for the other, so the bench alternates the order between runs. The floor's time (and
    its making) is taken off the stage's own timer (:class:`_OffsetClock`), so the stages' latency log holds
    the real stages only. ``times``: {tick: {floor name: seconds}}.
    """

    NAMES = {"leader": "leader adaptation", "follower": "coupling_via + follower adaptation"}

    def __init__(self, task, stages, clock: _OffsetClock, floor_first: bool):
        self.tf = TickFloors(task, stages)
        self.stages, self.clock, self.floor_first = stages, clock, floor_first
        self.goal_of = {g.revision: g for _, g in stages.goals.events}
        self.times: dict = {}
        self.leader_after = self.leader_tick = self.tick = self._cmd_leader = None
        self.t0 = float(stages.leader.t_grid[0])
        for role in ("leader", "follower"):
            system = getattr(stages, role)
            system.adapt = self._wrap(role, system.adapt)
        self.coupling = stages.coupling if type(stages.coupling).command is Se3Coupling.command else None
        if self.coupling is not None:
            self.coupling.command = self._wrap_command(self.coupling.command)

    def restore(self):
        for role in ("leader", "follower"):
            vars(getattr(self.stages, role)).pop("adapt", None)
        if self.coupling is not None:
            vars(self.coupling).pop("command", None)

    def _timed(self, fn, run):
        """``run()``'s result, with ``fn`` timed once before or after it (the order of the run); the floor's time and
        its making taken off the stages' clock."""
        clock, base = self.clock, self.clock.base
        if self.floor_first:
            c0 = base()
            fn()
            dt = base() - c0
            clock.excluded += dt
            return run(), dt
        out = run()
        c0 = base()
        fn()
        dt = base() - c0
        clock.excluded += dt
        return out, dt

    def _wrap_command(self, command):
        """The follower command's floor (:meth:`TickFloors.command_fn`) beside each real one, on the tick of the
        adaptation that made it new; on the follower's tick without the leader's part (made on the leader's)."""
        clock, base = self.clock, self.clock.base

        def wrapped(leader, follower):
            if leader.revision < 0 or follower.revision < 0 or self.tick is None:
                return command(leader, follower)
            done = leader is self._cmd_leader
            e0 = base()
            fn = self.tf.command_fn(leader, follower, leader_done=done)
            clock.excluded += base() - e0
            out, dt = self._timed(fn, lambda: command(leader, follower))
            self._cmd_leader = leader
            name = "coupling_command (follower)" if done else "coupling_command"
            here = self.times.setdefault(self.tick, {})
            here[name] = here.get(name, 0.0) + dt
            return out
        return wrapped

    def _floor(self, role, via, now, current, tick):
        anchored = current is not None and current.revision >= 0 and now > self.t0
        before = current if anchored else None
        if role == "leader":
            return self.tf.leader_fn(via.poses, before, now)
        after = self.leader_after
        if after is None or after.revision != via.revision:
            raise AssertionError("the follower adapts to a leader plan the in-situ hook did not see")
        plan = self.stages.task.plan(self.goal_of[via.revision])
        later = self.leader_tick != tick
        return self.tf.follower_fn(after, before, now, plan, self.tf.held_via_fn(after)() if later else None)

    def _wrap(self, role, adapt):
        clock, base = self.clock, self.clock.base

        def wrapped(via, now, current, since=None):
            # (one cycle in the bench's run: the clock since the cycle's first adaptation is the clock)
            tick = self.tick = int(round((0.0 if since is None else since) * TICK_HZ))
            e0 = base()
            fn = self._floor(role, via, now, current, tick)
            clock.excluded += base() - e0
            out, dt = self._timed(fn, lambda: adapt(via, now, current, since))
            self.times.setdefault(tick, {})[self.NAMES[role]] = dt
            if role == "leader":
                self.leader_after, self.leader_tick = out, tick
            return out
        return wrapped


class _Evict:
    """Pushes this process's code and data out of the caches, as the ~4 s of other work (the IK, the plant, the
    other systems, the other processes on the cores) between two goal changes does to a goal tick's stages: one
    pass reading and one writing every cache line of a buffer larger than the last-level cache."""

    def __init__(self, mb: int = 64):
        self.buf = np.ones(mb * (1 << 20) // 8)

    def __call__(self):
        self.buf.sum()
        self.buf[::8] += 1.0


_evict = None


def cold_best(fns: dict, repeat: int) -> dict:
    """{name: (wall s, CPU s)}: each function's best call of ``repeat``, each call after the caches were evicted
    (:class:`_Evict`), the functions in turn."""
    global _evict
    if _evict is None:
        _evict = _Evict()
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for _ in range(repeat):
        for k, fn in fns.items():
            _evict()
            c0 = time.thread_time()
            t0 = time.perf_counter()
            fn()
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.thread_time() - c0)
    return {k: (float(np.min(wall[k])), float(np.min(cpu[k]))) for k in fns}


def tick_events(task, stages, ctx, repeat):
    """{tick: {floor name: (wall s, CPU s)}}: each goal change's work on the tick it runs (:class:`TickFloors`);
    the same with every floor timed cold (:func:`cold_best`); the samplers' floors (warm, cold); and our
    adaptations replayed on each goal tick's inputs against their floors (warm and cold)."""
    leader = stages.leader.get_history(stages.leader.GetMyContextFromRoot(ctx))
    follower = stages.follower.get_history(stages.follower.GetMyContextFromRoot(ctx))
    tf = TickFloors(task, stages)
    tick = lambda c: int(round(c * TICK_HZ))  # noqa: E731
    events, events_cold = {}, {}
    cold_repeat = max(repeat // 2, 5)

    def add(k, fns):
        cpu = {}
        wall = alternate(fns, repeat, number=1, cpu=cpu)
        for dest, got in ((events, {n: (wall[n], cpu[n]) for n in fns}), (events_cold, cold_best(fns, cold_repeat))):
            if "scene check, groups" in got:
                # The scene check's floor is the lesser of the two ways to certify the plan's clearance once.
                a, b = got.pop("scene check, groups"), got.pop("scene check, one library sweep")
                got["scene check"] = (min(a[0], b[0]), min(a[1], b[1]))
            dest.setdefault(k, {}).update(got)

    goal_of = {g.revision: g for _, g in stages.goals.events}
    replay = {}
    for i, (clock, after) in enumerate(leader):
        before = leader[i - 1][1] if i else None
        now = float(after.meta["anchor_time"])
        plan = stages.task.plan(goal_of[after.revision]) if i else stages.task.plan(stages.goals.events[0][1])
        # The follower adapts when the coupling sees the new leader plan: its own history says when.
        f_i = next((j for j, (c, tr) in enumerate(follower) if tr.revision == after.revision), None)
        # the command on the leader's tick: the new leader plan with the follower plan in effect then
        f_then = follower[f_i - 1][1] if f_i else follower[0][1]
        fns = {"leader adaptation": tf.leader_fn(plan.leader, before, now),
               "coupling_command": _checked(tf.command_fn(after, f_then),
                                            stages.coupling.command(after, f_then).poses, "coupling_command")}
        if tf.repair is not None:
            fns["scene check, groups"] = tf.clearance_fn(after.poses, now if i else -np.inf)
            fns["scene check, one library sweep"] = tf.sweep_fn(after.poses, now if i else -np.inf)
        add(tick(clock), fns)
        if i:
            # Ours on the same inputs, outside the simulation: the leader's adaptation without its scene check
            # (the repair hook is another stage's work), against the floor of the same work.
            via = ViaPoses(after.revision, plan.times, plan.leader)
            repair, stages.leader._repair = stages.leader._repair, None
            try:
                cpu = {}
                pair = {"ours": lambda: stages.leader.adapt(via, now, before), "floor": fns["leader adaptation"]}
                w = alternate(pair, repeat, number=1, cpu=cpu)
                cold = cold_best(pair, cold_repeat)
            finally:
                stages.leader._repair = repair
            replay[tick(clock)] = ("leader", w, cpu, cold)
        if f_i is not None:
            f_clock, f_after = follower[f_i]
            later = tick(f_clock) != tick(clock)
            if later:
                # the leader plan's part of the follower's via-poses is made on the leader plan's own tick
                events[tick(clock)]["coupling_via (the leader plan's part)"] = _timed(tf.held_via_fn(after), repeat)
                events_cold[tick(clock)]["coupling_via (the leader plan's part)"] = cold_best(
                    {"fn": tf.held_via_fn(after)}, cold_repeat)["fn"]
            fns = {"coupling_via + follower adaptation": tf.follower_fn(
                after, follower[f_i - 1][1] if f_i else None, float(f_after.meta["anchor_time"]), plan,
                tf.held_via_fn(after)() if later else None)}
            if later:
                fns["coupling_command (follower)"] = _checked(
                    tf.command_fn(after, f_after, leader_done=True), stages.coupling.command(after, f_after).poses,
                    "coupling_command (follower)")
            add(tick(f_clock), fns)
            if f_i:
                f_before, f_now = follower[f_i - 1][1], float(f_after.meta["anchor_time"])
                f_via = stages.coupling.follower_via(after, goal_of[after.revision])
                cpu = {}
                pair = {"ours": lambda: (stages.coupling.follower_via(after, goal_of[after.revision]),
                                         stages.follower.adapt(f_via, f_now, f_before)),
                        "floor": fns["coupling_via + follower adaptation"]}
                w = alternate(pair, repeat, number=1, cpu=cpu)
                replay[tick(f_clock)] = ("coupling_via + follower", w, cpu, cold_best(pair, cold_repeat))
    cpu = {}
    sam = {"samplers": tf.sample_fn(leader[-1][1]),
           "samplers, in the hold": tf.sample_fn(leader[-1][1], stages.coupling.T_obj)}
    wall = alternate(sam, 200, cpu=cpu)
    return events, {k: (wall[k], cpu[k]) for k in wall}, replay, events_cold, cold_best(sam, 2 * cold_repeat)


def _best_of_runs(runs) -> np.ndarray:
    """Rows (tick, measured, floor) with each tick's least measured time and least floor over the runs (the ticks
    every run has)."""
    common = set.intersection(*(set(r[:, 0].tolist()) for r in runs))
    out = []
    for k in sorted(common):
        rows = [r[r[:, 0] == k][0] for r in runs]
        out.append((k, min(x[1] for x in rows), min(x[2] for x in rows)))
    return np.array(out)


def _timed(fn, repeat):
    """(wall s, CPU s) of ``fn``: best of alternated batches."""
    cpu = {}
    wall = alternate({"fn": fn}, repeat, number=1, cpu=cpu)
    return wall["fn"], cpu["fn"]


def _checked(fn, ours, what):
    """``fn`` after checking that it computes ``ours`` (to 1e-12): a floor must do the stage's work."""
    got = fn()
    if got.shape != ours.shape or not np.allclose(got, ours, rtol=0.0, atol=1e-12):
        raise AssertionError(f"the floor of {what} does not compute its result "
                             f"(worst {np.max(np.abs(got - ours)):.2e})")
    return fn


def tick_table(runs: int, repeat: int = 30):
    """The pick-and-place's LfD stages per tick against the floor of each tick (:class:`TickFloors`).

    Each run is made twice, its stages' latency log on the wall clock and on this thread's CPU time.
    """
    task = prepare_task(PickAndPlaceOptions(kinematic=True, cache_dir=default_cache_dir()))
    out = {True: [], False: []}
    load0 = os.getloadavg()[0]
    last = None
    parts = {}
    for _ in range(runs):
        for cpu_clock in (False, True):
            carry, result, _ = _run(task, cpu_clock)
            stages = carry.stages
            events, samplers, replay, events_cold, samplers_cold = tick_events(task, stages, result.context, repeat)
            per_tick, stage_tick = {}, {}
            for stage, ticks in stages.latency.per_stage.items():
                for k, sec in ticks.items():
                    per_tick[k] = per_tick.get(k, 0.0) + sec
                    stage_tick.setdefault(k, {})[stage] = sec
            c = int(cpu_clock)
            rows = []
            t_a, t_b = task.skill.hold_interval
            phase = carry.telemetry.phase_at(np.array(sorted(per_tick), float) / TICK_HZ + 1.0 / TICK_HZ)
            in_hold = dict(zip(sorted(per_tick), (phase >= t_a - 1e-9) & (phase <= t_b + 1e-9)))
            for k in sorted(per_tick):
                which = "samplers, in the hold" if in_hold[k] else "samplers"
                sampled = "samplers" in stage_tick[k]
                floor = (samplers[which][c] if sampled else 0.0) + sum(v[c] for v in events.get(k, {}).values())
                cold = (samplers_cold[which][c] if sampled else 0.0) + \
                    sum(v[c] for v in events_cold.get(k, {}).values())
                rows.append((k, per_tick[k], floor, cold))
            out[cpu_clock].append(np.array(rows))
            last = (events, stage_tick, samplers, replay, in_hold, events_cold, samplers_cold) if cpu_clock else last
            parts[cpu_clock] = (events, samplers, in_hold, events_cold, samplers_cold)
    print(f"\npick-and-place LfD stages per tick (kinematic, default schedule, no Meshcat), {runs} runs x 2 clocks; "
          f"load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after\n")
    print("| per-tick LfD stages | clock | measured (ms) | floor (ms) | measured / floor | <= 2x on this definition |")
    print("|---|---|---|---|---|---|")
    for cpu_clock in (False, True):
        a = np.concatenate(out[cpu_clock])
        m, f = a[:, 1] * 1e3, a[:, 2] * 1e3
        name = "CPU" if cpu_clock else "wall"
        for q in (50, 99):
            mq, fq = np.percentile(m, q), np.percentile(f, q)
            target = f"<= 2x: {'met' if mq <= 2 * fq else 'NOT met'}" if q == 99 else ""
            print(f"| p{q} | {name} | {mq:.3f} | {fq:.3f} | {mq / fq:.2f} | {target} |")
        print(f"| max | {name} | {m.max():.3f} | {f.max():.3f} | {m.max() / f.max():.2f} | |")
        heavy = a[:, 2] > 0.05e-3 + np.median(a[:, 2])
        print(f"| the {int(heavy.sum())} ticks with a goal's work (sum) | {name} | {m[heavy].sum():.3f} | "
              f"{f[heavy].sum():.3f} | {m[heavy].sum() / f[heavy].sum():.2f} | |")
        if runs > 1:
            # The floors are each the best of alternated batches; the same for ours: each tick's best of the runs
            # (the runs are deterministic, the same work on the same tick).  Beside the target's row, not for it.
            best = _best_of_runs(out[cpu_clock])
            mq, fq = np.percentile(best[:, 1] * 1e3, 99), np.percentile(best[:, 2] * 1e3, 99)
            print(f"| p99, each tick the best of the {runs} runs (as the floors are of their batches) | {name} | "
                  f"{mq:.3f} | {fq:.3f} | {mq / fq:.2f} | (for comparison) |")
    print("\nthe same ticks against the floors timed cold (each floor call after the caches were evicted, as a goal "
          "tick's stages run in the loop: a second definition, beside the first, not instead of it)\n")
    print("| per-tick LfD stages | clock | measured (ms) | floor timed cold (ms) | measured / floor |")
    print("|---|---|---|---|---|")
    for cpu_clock in (False, True):
        a = np.concatenate(out[cpu_clock])
        m, f = a[:, 1] * 1e3, a[:, 3] * 1e3
        name = "CPU" if cpu_clock else "wall"
        mq, fq = np.percentile(m, 99), np.percentile(f, 99)
        print(f"| p99 | {name} | {mq:.3f} | {fq:.3f} | {mq / fq:.2f} |")
        heavy = a[:, 2] > 0.05e-3 + np.median(a[:, 2])
        print(f"| the {int(heavy.sum())} ticks with a goal's work (sum) | {name} | {m[heavy].sum():.3f} | "
              f"{f[heavy].sum():.3f} | {m[heavy].sum() / f[heavy].sum():.2f} |")
    in_situ_table(task, runs, parts, out)
    events, stage_tick, samplers, replay, in_hold, events_cold, samplers_cold = last
    print("\nour adaptations on the goal ticks' own inputs, replayed outside the simulation (the leader's without "
          "its scene check), against their floors: best of alternated batches (ms)\n")
    print("| tick | what | ours, wall | floor, wall | ratio | ours, CPU | floor, CPU | ratio on CPU | target | "
          "cold: ours, CPU | cold: floor, CPU | cold: ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for k, (what, w, c, cold) in sorted(replay.items()):
        r = c["ours"] / c["floor"]
        oc, fc = cold["ours"][1], cold["floor"][1]
        print(f"| {k} | {what} | {w['ours'] * 1e3:.3f} | {w['floor'] * 1e3:.3f} | {w['ours'] / w['floor']:.2f} | "
              f"{c['ours'] * 1e3:.3f} | {c['floor'] * 1e3:.3f} | {r:.2f} | <= 2x: {'met' if r <= 2 else 'NOT met'} | "
              f"{oc * 1e3:.3f} | {fc * 1e3:.3f} | {oc / fc:.2f} |")
    print("\nthe ticks with a goal's work (last run, CPU clock): each stage measured in the simulation, and each "
          "floor on that tick's own inputs (ms)\n")
    print("| tick | stages measured | floors | measured / floor | floors timed cold | measured / cold floor |")
    print("|---|---|---|---|---|---|")
    for k in sorted(events):
        st = stage_tick.get(k, {})
        which = "samplers, in the hold" if in_hold.get(k) else "samplers"
        fl = {n: v[1] for n, v in events[k].items()}
        fl["samplers"] = samplers[which][1]
        fc = {n: v[1] for n, v in events_cold[k].items()}
        fc["samplers"] = samplers_cold[which][1]
        meas = ", ".join(f"{n} {v * 1e3:.3f}" for n, v in sorted(st.items()))
        flo = ", ".join(f"{n} {v * 1e3:.3f}" for n, v in fl.items())
        floc = ", ".join(f"{n} {v * 1e3:.3f}" for n, v in fc.items())
        print(f"| {k} | {meas} | {flo} | {sum(st.values()) / sum(fl.values()):.2f} | {floc} | "
              f"{sum(st.values()) / sum(fc.values()):.2f} |")


def in_situ_table(task, runs: int, parts: dict, measured: dict):
    """The third definition: the adaptations' and the follower command's floors timed in situ
    (:class:`InSituFloors`), in runs of their own (the measurement runs above stay undisturbed), the order
    alternated between runs (run 1 the floor first, run 2 the stage first, ...). A tick's in-situ floor is its
    floors of the definition above with those replaced by their in-situ times (and a command the loop made
    twice on one tick counted twice, as its stage is); the rest of a goal tick's floors (the scene check, the
    leader plan's part of the follower's via-poses, the samplers) are the ones timed warm."""
    rows = {True: [], False: []}
    order = {True: [], False: []}
    detail = {}
    for r in range(runs):
        floor_first = r % 2 == 0
        for cpu_clock in (False, True):
            carry, result, hook = _run(task, cpu_clock, floor_first)
            events, samplers, in_hold, _, _ = parts[cpu_clock]
            c = int(cpu_clock)
            per_tick, stage_tick = {}, {}
            for stage, ticks in carry.stages.latency.per_stage.items():
                for k, sec in ticks.items():
                    per_tick[k] = per_tick.get(k, 0.0) + sec
                    stage_tick.setdefault(k, {})[stage] = sec
            for k, got in hook.times.items():
                if k not in events or any(n not in events[k] for n in got if n in InSituFloors.NAMES.values()):
                    raise AssertionError(f"tick {k}: the in-situ run adapted where the measured runs did not")
            run_rows = []
            for k in sorted(per_tick):
                which = "samplers, in the hold" if in_hold.get(k) else "samplers"
                floor = samplers[which][c] if "samplers" in stage_tick[k] else 0.0
                here = hook.times.get(k, {})
                # the warm floors of the tick, each timed in situ replaced by that; and what ran in situ only
                floor += sum(here.get(n, v[c]) for n, v in events.get(k, {}).items())
                floor += sum(v for n, v in here.items() if n not in events.get(k, {}))
                run_rows.append((k, per_tick[k], floor))
                if here and cpu_clock:
                    detail.setdefault(k, {})[floor_first] = (sum(stage_tick[k].values()), floor, here)
            rows[cpu_clock].append(np.array(run_rows))
            order[cpu_clock].append(floor_first)
    print("\nthe same ticks against the in-situ floor (the adaptations' and the follower command's floors timed inside "
          "the running diagram, on each goal tick's own inputs, next to the real stage, in its cache state; the order "
          "alternated between runs; the other floors of a goal tick as timed warm): a third definition, in runs of "
          "its own\n")
    print("| per-tick LfD stages | clock | runs | measured in these runs (ms) | in-situ floor (ms) | measured / floor | "
          "target | measured in the undisturbed runs (ms) |")
    print("|---|---|---|---|---|---|---|---|")
    for cpu_clock in (False, True):
        name = "CPU" if cpu_clock else "wall"
        plain = np.percentile(np.concatenate(measured[cpu_clock])[:, 1] * 1e3, 99)
        for label, pick in (("both orders", lambda f: True), ("floor first", lambda f: f),
                            ("stage first", lambda f: not f)):
            chosen = [a for a, f in zip(rows[cpu_clock], order[cpu_clock]) if pick(f)]
            if not chosen:
                continue
            a = np.concatenate(chosen)
            mq, fq = np.percentile(a[:, 1] * 1e3, 99), np.percentile(a[:, 2] * 1e3, 99)
            target = f"<= 2x: {'met' if mq <= 2 * fq else 'NOT met'}" if label == "both orders" else ""
            print(f"| p99 | {name} | {label} ({len(chosen)}) | {mq:.3f} | {fq:.3f} | {mq / fq:.2f} | {target} | "
                  f"{plain:.3f} |")
        a = np.concatenate(rows[cpu_clock])
        heavy = a[:, 2] > 0.05e-3 + np.median(a[:, 2])
        print(f"| the {int(heavy.sum())} ticks with a goal's work (sum) | {name} | both orders | "
              f"{a[heavy, 1].sum() * 1e3:.3f} | {a[heavy, 2].sum() * 1e3:.3f} | "
              f"{a[heavy, 1].sum() / a[heavy, 2].sum():.2f} | | |")
    print("\nthe goal ticks in the in-situ runs (CPU clock): the stages measured, the tick's in-situ floor, and the "
          "floors timed in situ, beside the same floors timed warm and cold (ms)\n")
    print("| tick | order | stages measured | in-situ floor | measured / floor | floors timed in situ | "
          "the same, warm | the same, cold |")
    print("|---|---|---|---|---|---|---|---|")
    events, _, _, events_cold, _ = parts[True]
    for k in sorted(detail):
        for floor_first, (m, f, here) in sorted(detail[k].items(), reverse=True):
            situ = ", ".join(f"{n} {v * 1e3:.3f}" for n, v in here.items())
            warm = ", ".join(f"{n} {events[k][n][1] * 1e3:.3f}" if n in events[k] else f"{n} -" for n in here)
            cold = ", ".join(f"{n} {events_cold[k][n][1] * 1e3:.3f}" if n in events_cold[k] else f"{n} -"
                             for n in here)
            print(f"| {k} | {'floor first' if floor_first else 'stage first'} | {m * 1e3:.3f} | {f * 1e3:.3f} | "
                  f"{m / f:.2f} | {situ} | {warm} | {cold} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=300, help="alternated batches per row")
    ap.add_argument("--ticks", action="store_true", help="also the pick-and-place LfD stages per tick")
    ap.add_argument("--ticks-only", action="store_true", help="only the per-tick table")
    ap.add_argument("--runs", type=int, default=3, help="with --ticks: runs of the diagram")
    args = ap.parse_args(argv)
    with contextlib.redirect_stderr(io.StringIO()):
        if not args.ticks_only:
            math_table(args.repeat)
        if args.ticks or args.ticks_only:
            tick_table(args.runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
