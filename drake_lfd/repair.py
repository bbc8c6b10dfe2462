"""Clearance of an adapted plan against a static scene, and its repair by conditioning (math layer).

An adapted trajectory is exact at its via-points and free of obstacles only
where the demonstration happened to be.  This module sweeps a plan against a
signed distance field of the static scene and, where the clearance falls
below a margin, adds position via-points -- the plan's own positions pushed
out along the field's gradient, at the times of the worst penetration -- and
re-conditions with the same pathwise machinery: the new rows border the via
rows (and the run-time anchor) through
:meth:`~drake_lfd.pathwise.PathwiseAdapter.residual_covariance`, so nothing is
refitted or refactorized, and every original via-point and the anchor stay
exact.  A bounded number of rounds, each adding a few rows.

What is swept is a set of :class:`RigidProbe` s: points (with radii) fixed in
the frame the trajectory moves -- a palm's plate, the held box's surface, the
other palm through the grasp-to-grasp transform -- each checked over a time
window of the skill (the carry, where the path is free to move; at the grasp
and in the slot the via-points put the hands and the box next to their
supports by design).  The field is a :class:`SdfGrid` sampled once from the
scene (``drake_lfd.systems.clearance`` fills it from Drake's SceneGraph);
reading it is trilinear interpolation, all samples at once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError


# ------------------------------------------------------------------ the field
@dataclass(frozen=True)
class SdfGrid:
    """A signed distance field on a regular grid (m): ``values[i, j, k]`` at ``lower + spacing * (i, j, k)``.

    Reading it is trilinear interpolation; points outside the grid read the
    value at the nearest point of the grid's box (build the grid over the
    region the plans can reach).  Values may be capped (a field built with a
    query distance reads that distance wherever the scene is farther).
    """

    lower: np.ndarray
    spacing: float
    values: np.ndarray

    def __post_init__(self):
        lower = np.array(self.lower, float).reshape(-1)
        values = np.asarray(self.values, float)
        if lower.shape != (3,) or not np.all(np.isfinite(lower)):
            raise DrakeLfdError(f"lower: expected 3 finite numbers (m), got {self.lower!r}")
        if not (np.isfinite(self.spacing) and self.spacing > 0):
            raise DrakeLfdError(f"spacing: expected a grid step > 0 m, got {self.spacing!r}")
        if values.ndim != 3 or min(values.shape) < 2 or not np.all(np.isfinite(values)):
            raise DrakeLfdError(f"values: expected finite distances on a grid of at least 2 x 2 x 2, got shape "
                                f"{values.shape}")
        values = values.copy()
        values.flags.writeable = False  # shared between runs of a scene: never changed after sampling
        lower.flags.writeable = False
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "spacing", float(self.spacing))
        n = values.shape
        strides = np.array([n[1] * n[2], n[2], 1], np.intp)
        object.__setattr__(self, "_strides", strides)
        object.__setattr__(self, "_sx", int(strides[0]))
        object.__setattr__(self, "_sy", int(strides[1]))
        object.__setattr__(self, "_top", np.array(n, float) - 1.0)
        object.__setattr__(self, "_last", np.array(n, np.intp) - 2)
        object.__setattr__(self, "_flat", values.reshape(-1))

    @classmethod
    def from_function(cls, distance, lower, upper, spacing: float) -> SdfGrid:
        """Sample ``distance(points (N, 3)) -> (N,)`` on the grid covering the box ``[lower, upper]``."""
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        if not np.all(upper > lower):
            raise DrakeLfdError(f"upper: expected every coordinate above lower {lower.tolist()}, got {upper.tolist()}")
        n = np.ceil((upper - lower) / spacing).astype(int) + 1
        axes = [lower[i] + spacing * np.arange(n[i]) for i in range(3)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return cls(lower, spacing, np.asarray(distance(pts), float).reshape(tuple(n)))

    @property
    def upper(self) -> np.ndarray:
        return self.lower + self.spacing * (np.array(self.values.shape) - 1)

    @property
    def points(self) -> np.ndarray:
        """The grid's points (nx * ny * nz, 3), in the order of ``values.reshape(-1)``."""
        axes = [self.lower[i] + self.spacing * np.arange(self.values.shape[i]) for i in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)

    def distance(self, points) -> np.ndarray:
        """Signed distance (N,) at ``points`` (N, 3), m (negative inside an obstacle)."""
        u = np.asarray(points, float).reshape(-1, 3) - self.lower
        u /= self.spacing
        np.clip(u, 0.0, self._top, out=u)
        # Trilinear on the flat array: the cell's lower corner (the last cell for points on the upper faces), its
        # eight corners read as four pairs along z (adjacent in memory), the weights folded one axis at a time.
        i0 = u.astype(np.intp)
        np.minimum(i0, self._last, out=i0)
        f = u - i0
        sx, sy = self._sx, self._sy
        base = i0[:, 0] * sx + i0[:, 1] * sy + i0[:, 2]
        v = self._flat
        fz = f[:, 2]
        pairs = []
        for off in (0, sy, sx, sx + sy):
            a = v[base + off]
            pairs.append(a + fz * (v[base + (off + 1)] - a))
        fy = f[:, 1]
        y0 = pairs[0] + fy * (pairs[1] - pairs[0])
        y1 = pairs[2] + fy * (pairs[3] - pairs[2])
        return y0 + f[:, 0] * (y1 - y0)

    def gradient(self, points) -> np.ndarray:
        """Unit direction of increasing distance (N, 3) at ``points``: central differences one grid step wide.

        Where the field is flat to rounding (far from everything, or capped), the
        direction is zero.
        """
        p = np.asarray(points, float).reshape(-1, 3)
        h = self.spacing
        g = np.empty_like(p)
        for i in range(3):
            e = np.zeros(3)
            e[i] = h
            g[:, i] = (self.distance(p + e) - self.distance(p - e)) / (2.0 * h)
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        return np.where(norm > 1e-9, g / np.maximum(norm, 1e-300), 0.0)


# ------------------------------------------------------------------ what is swept
@dataclass(frozen=True)
class RigidProbe:
    """Points (P, 3) with radii (P,) fixed in the frame a trajectory moves, checked over ``window`` (s).

    A point's clearance is the field's distance at it minus its radius.
    """

    name: str
    points: np.ndarray
    radii: np.ndarray
    window: tuple

    def __post_init__(self):
        pts = np.asarray(self.points, float).reshape(-1, 3)
        radii = np.broadcast_to(np.asarray(self.radii, float), (pts.shape[0],)).copy()
        if pts.shape[0] == 0 or not np.all(np.isfinite(pts)):
            raise DrakeLfdError(f"probe {self.name!r}: points must be finite (P, 3) with P >= 1, got {pts.shape}")
        if not np.all(radii >= 0):
            raise DrakeLfdError(f"probe {self.name!r}: radii must be >= 0 m")
        w = tuple(float(x) for x in self.window)
        if len(w) != 2 or not w[0] <= w[1]:
            raise DrakeLfdError(f"probe {self.name!r}: window must be (t0, t1) with t0 <= t1, got {self.window!r}")
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "radii", radii)
        object.__setattr__(self, "window", w)
        object.__setattr__(self, "_clusters", _octants(pts, radii))
        object.__setattr__(self, "_flat", _flat_groups(pts, radii, self._clusters))

    @property
    def clusters(self) -> tuple:
        """The points in groups (the octants about their centroid): ``(indices, centre, reach)`` each,
        ``reach`` the farthest any of them (with its radius) lies from ``centre``."""
        return self._clusters


def _octants(points, radii, levels: int = 1) -> tuple:
    """The points split ``levels`` times into the octants about their centroid (groups of 8 or fewer kept whole)."""
    def group(idx):
        c = points[idx].mean(axis=0)
        return idx, c, float(np.max(np.linalg.norm(points[idx] - c, axis=1) + radii[idx]))

    groups = [np.arange(len(points))]
    for _ in range(levels):
        split = []
        for idx in groups:
            if len(idx) <= 8:
                split.append(idx)
                continue
            key = (points[idx] > points[idx].mean(axis=0)) @ np.array([1, 2, 4])
            split += [idx[key == k] for k in np.unique(key)]
        groups = split
    return tuple(group(idx) for idx in groups)


def _flat_groups(points, radii, clusters) -> tuple:
    """The groups' centres (C, 3) and reaches (C,), and their octants as flat arrays: centres (G, 3), reaches
    (G,), the group of each (G,), its members (G, P_max) -- a short octant padded with its first member (a
    repeated point changes no minimum) -- and its member nearest its centre (G,)."""
    centres = np.array([c for _, c, _ in clusters])
    reach = np.array([r for _, _, r in clusters])
    sub = [(g, members[idx], c, r) for g, (members, _, _) in enumerate(clusters)
           for idx, c, r in _octants(points[members], radii[members])]
    width = max(len(m) for _, m, _, _ in sub)
    s_members = np.array([np.r_[m, np.full(width - len(m), m[0])] for _, m, _, _ in sub], np.intp)
    s_mid = np.array([m[np.argmin(np.linalg.norm(points[m] - c, axis=1))] for _, m, c, _ in sub], np.intp)
    return (centres, reach, np.array([c for _, _, c, _ in sub]), np.array([r for _, _, _, r in sub]),
            np.array([g for g, _, _, _ in sub], np.intp), s_members, s_mid)


@dataclass(frozen=True)
class Sweep:
    """The clearance of a plan, per sample.

    ``clearance`` (Q,): the smallest over the probes checked at that sample (+inf
    where none is); ``point`` (Q, 3): where it is (world); ``probe`` (Q,): whose
    (index into the probes, -1 where none).
    """

    clearance: np.ndarray
    point: np.ndarray
    probe: np.ndarray

    @property
    def minimum(self) -> float:
        """The smallest clearance of the plan (m); +inf if nothing was checked."""
        return float(np.min(self.clearance)) if self.clearance.size else float("inf")


def sweep(grid: SdfGrid, t, poses, probes, cutoff: float = np.inf, t_min: float = -np.inf) -> Sweep:
    """Clearance of the probes carried by ``poses`` (Q, 7) at times ``t`` (Q,) against ``grid``.

    Samples whose clearance is certainly at least ``cutoff`` (by the field's
    Lipschitz bound) may read a lower bound of it instead: a repair needs the
    exact value only below its margin.  Samples before ``t_min`` (an anchored
    plan's past, which nothing replans) are not swept: they read +inf.
    """
    t = np.asarray(t, float)
    poses = np.asarray(poses, float)
    Q = t.size
    if poses.shape != (Q, 7):
        raise DrakeLfdError(f"poses: expected shape ({Q}, 7) (one pose per time), got {poses.shape}")
    best = np.full(Q, np.inf)
    point = np.zeros((Q, 3))
    which = np.full(Q, -1)
    if not probes:
        return Sweep(best, point, which)
    R = Rotation.from_quat(poses[:, 3:]).as_matrix()
    for j, probe in enumerate(probes):
        idx = np.flatnonzero((t >= probe.window[0] - 1e-9) & (t <= probe.window[1] + 1e-9) & (t >= t_min))
        if idx.size == 0:
            continue
        if probe.points.shape[0] <= _DIRECT:
            _read_probe(grid, R[idx], poses[idx, :3], idx, probe, j, best, point, which)
        else:
            _sweep_probe(grid, R[idx], poses[idx, :3], idx, probe, cutoff, j, best, point, which)
    return Sweep(best, point, which)


#: A probe of this many points or fewer is read point by point at every sample (one read of the field):
#: bounding its groups first would cost more reads and calls than it saves.
_DIRECT = 16


def _read_probe(grid, R, x, idx, probe, j, best, point, which) -> None:
    """One small probe's part of :func:`sweep`: every point at every sample ``idx``, exact."""
    world = np.matmul(probe.points[None], np.swapaxes(R, 1, 2)) + x[:, None]                  # (q, P, 3)
    d = grid.distance(world.reshape(-1, 3)).reshape(idx.size, -1) - probe.radii
    k = np.argmin(d, axis=1)
    rows = np.arange(idx.size)
    v = d[rows, k]
    up = v < best[idx]
    sel = idx[up]
    best[sel], point[sel], which[sel] = v[up], world[up, k[up]], j


def _sweep_probe(grid, R, x, idx, probe, cutoff, j, best, point, which) -> None:
    """One probe's part of :func:`sweep` at the samples ``idx`` (rotations ``R`` (q, 3, 3), positions ``x`` (q, 3)).

    The field is 1-Lipschitz: a group of points whose centre is farther from the
    scene than the group's reach cannot come nearer than that.  Groups certainly
    beyond ``cutoff`` leave that bound as the sample's value; of the others, the
    octants (bounded the same way) that could still come below both the cutoff
    and the best so far are read point by point
    -- all samples and octants at once, three reads of the field in all.  Every
    minimum below ``cutoff`` is the exact one over all of the probe's points.
    """
    centres, reach, s_centres, s_reach, s_group, s_members, s_mid = probe._flat
    Rt = np.swapaxes(R, 1, 2)
    c_world = np.matmul(centres[None], Rt) + x[:, None]                                   # (q, C, 3)
    bound = grid.distance(c_world.reshape(-1, 3)).reshape(idx.size, -1) - reach[None, :]
    rows = np.arange(idx.size)
    far = bound >= cutoff
    if far.any():
        fb = np.where(far, bound, np.inf)
        k = np.argmin(fb, axis=1)
        v = fb[rows, k]
        up = v < best[idx]
        sel = idx[up]
        best[sel], point[sel], which[sel] = v[up], c_world[up, k[up]], j
    b = best[idx]
    near = bound < np.minimum(b, cutoff)[:, None]                                        # (q, C)
    qs, gs = np.nonzero(near[:, s_group])                                                # (sample, octant) pairs
    if qs.size == 0:
        return
    # Of each octant, its centre less its reach bounds its points from below, and its point nearest the centre
    # is a value the sample's minimum cannot exceed: octants not below both are not read point by point.
    Rq = Rt[qs]
    o_world = np.matmul(np.stack([s_centres[gs], probe.points[s_mid[gs]]], axis=1), Rq) + x[qs][:, None]
    d_o = grid.distance(o_world.reshape(-1, 3)).reshape(-1, 2)
    lb = d_o[:, 0] - s_reach[gs]
    d_mid = d_o[:, 1] - probe.radii[s_mid[gs]]
    ub = np.full(idx.size, np.inf)
    np.minimum.at(ub, qs, d_mid)
    keep = lb < np.minimum(np.minimum(b, ub), cutoff)[qs]
    cand_q, cand_d, cand_w = qs, d_mid, o_world[:, 1]
    cut = lb >= cutoff
    if cut.any():
        # Octants certainly beyond the cutoff leave their bound, as far groups do.
        cand_q, cand_d, cand_w = np.r_[cand_q, qs[cut]], np.r_[cand_d, lb[cut]], np.vstack([cand_w, o_world[cut, 0]])
    qs, gs, Rq = qs[keep], gs[keep], Rq[keep]
    if qs.size:
        m = s_members[gs]                                                                # (T, P_max)
        world = np.matmul(probe.points[m], Rq) + x[qs][:, None]                           # (T, P_max, 3)
        d = grid.distance(world.reshape(-1, 3)).reshape(qs.size, -1) - probe.radii[m]
        k = np.argmin(d, axis=1)
        t_ = np.arange(qs.size)
        cand_q, cand_d, cand_w = np.r_[cand_q, qs], np.r_[cand_d, d[t_, k]], np.vstack([cand_w, world[t_, k]])
    order = np.lexsort((cand_d, cand_q))                                                 # each sample's least first
    f = order[np.r_[True, cand_q[order][1:] != cand_q[order][:-1]]]
    f = f[cand_d[f] < b[cand_q[f]]]
    sel = idx[cand_q[f]]
    best[sel], point[sel], which[sel] = cand_d[f], cand_w[f], j


# ------------------------------------------------------------------ the repair
@dataclass(frozen=True)
class RepairSettings:
    """How a plan is repaired (the scenario's ``clearance`` block sets these; its defaults are these).

    The defaults of ``margin`` and ``allowance`` are the ADAM scenes' (``docs/clearance.md`` says why):
    the allowance is the clearance the physical runs were measured to lose between plan and execution,
    the margin what the default scenes' runs then keep.

    Attributes
    ----------
    margin : float
        Clearance below which a plan is repaired, m.
    max_rounds : int
        Rounds of (sweep, add via-points, re-condition) at most.
    per_round : int
        Via-points added per round at most (at the worst local minima).
    min_separation : float
        Repair via-points at least this far apart in time, s (closer rows
        would make their covariance near singular without moving the path
        differently).
    via_gap : float
        No repair via-point closer than this to a via-point or the anchor, s:
        next to a row the path is pinned, and pushing it there takes a kink.
    overshoot : float
        Each push aims this far beyond the margin, m (the push is along the
        gradient at one point; the next round corrects what it misjudged).
    max_detour : float
        Farther than ``min_separation`` from every push, the path may move at
        most this far, m: beyond it, rows holding the plan's own positions are
        added (with a long length-scale one push would swing the whole carry).
    allowance : float
        What execution takes off the plan's clearance (tracking error, the box
        moving in the palms), m: the plans are held to ``margin + allowance``
        (:attr:`required`) so that the run keeps ``margin``.
    """

    margin: float = 0.002
    max_rounds: int = 8
    per_round: int = 3
    min_separation: float = 0.5
    via_gap: float = 0.25
    overshoot: float = 0.005
    max_detour: float = 0.03
    allowance: float = 0.007

    def __post_init__(self):
        for name in ("margin", "min_separation", "via_gap", "overshoot", "max_detour", "allowance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise DrakeLfdError(f"clearance.{name}: expected a value >= 0, got {v!r}")
        for name in ("max_rounds", "per_round"):
            if int(getattr(self, name)) < 1:
                raise DrakeLfdError(f"clearance.{name}: expected at least 1, got {getattr(self, name)!r}")

    @property
    def required(self) -> float:
        """The clearance a plan must keep, m: the margin plus the execution's allowance."""
        return self.margin + self.allowance

    @property
    def exact_below(self) -> float:
        """Below this clearance a sweep reads exact values, m: the required clearance (what is decided on) or
        2 cm above the margin (the replay's bands), whichever is larger; above, a lower bound."""
        return max(self.required, self.margin + 0.02)


@dataclass(frozen=True)
class RepairResult:
    """What :func:`repair` did.

    Attributes
    ----------
    poses : ndarray (Q, 7)
        The repaired plan (the input array itself when nothing needed repair).
    ok : bool
        The plan's clearance is at least ``settings.required`` everywhere it is checked.
    clearance_before, clearance_after : float
        The plan's smallest clearance before and after the repair, m.
    via_times : ndarray (e,)
        Times of the repair via-points added (empty if none).
    via_positions : ndarray (e, 3)
        Their positions (of the trajectory's frame).
    rounds : int
    keep_times, keep_positions : ndarray (k,), (k, 3)
        The rows that hold the plan's own positions against a swing (``max_detour``).
    sweep : Sweep
        The sweep of ``poses`` (the one the result was decided on; the anchored past reads +inf).
    reason : str
        Why the plan could not be repaired (empty if ``ok``).
    """

    poses: np.ndarray
    ok: bool
    clearance_before: float
    clearance_after: float
    via_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    via_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    rounds: int = 0
    reason: str = ""
    keep_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    keep_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sweep: Sweep | None = None

    @property
    def repairs(self) -> int:
        """How many via-points the repair added (pushed out, and held)."""
        return int(self.via_times.size + self.keep_times.size)


def repair(grid: SdfGrid, adapter, poses, probes, settings: RepairSettings = RepairSettings(),
           anchor_time: float | None = None, anchor_velocity: bool = False) -> RepairResult:
    """Push the plan ``poses`` (Q, 7) on ``adapter.t_query`` out of the scene to ``settings.required``
    (the margin plus the execution's allowance).

    ``adapter`` is the plan's :class:`~drake_lfd.poses.PoseAdapter` (or any
    object with ``t_query``, ``via_times`` and ``residual_covariance``);
    ``anchor_time`` / ``anchor_velocity`` describe the anchor the plan was
    conditioned on, so the repair keeps it exact too.  Only positions are
    moved (orientations are the plan's): the probes translate with the frame.

    A plan already clear returns itself (the same array): an obstacle far from
    the path changes nothing.
    """
    t = np.asarray(adapter.t_query, float)
    poses = np.asarray(poses, float)
    cutoff = settings.exact_below

    def swept(p):  # the past (before the anchor) is not replanned: not swept
        return sweep(grid, t, p, probes, cutoff, -np.inf if anchor_time is None else float(anchor_time))

    s = swept(poses)
    before = s.minimum
    if before >= settings.required:
        return RepairResult(poses, True, before, before, sweep=s)
    # Where a repair row may go: away from the via-points and the anchor (the path is pinned there).
    pinned = np.asarray(adapter.via_times, float)
    if anchor_time is not None:
        pinned = np.r_[pinned, float(anchor_time)]
    free = np.min(np.abs(t[:, None] - pinned[None, :]), axis=1) > settings.via_gap
    if anchor_time is not None:
        free &= t > float(anchor_time)
    at_pin = np.min(np.abs(t[:, None] - pinned[None, :]), axis=1) <= 1e-9 * max(1.0, float(np.ptp(t)))
    stuck = np.flatnonzero((s.clearance < settings.required) & at_pin)
    if stuck.size:
        # At a via-point (or the anchor) itself nothing may move the path: no repair can reach the margin there.
        k = stuck[np.argmin(s.clearance[stuck])]
        tp = pinned[np.argmin(np.abs(pinned - t[k]))]
        what = "the anchor" if anchor_time is not None and tp == float(anchor_time) else "a via-point"
        return RepairResult(poses, False, before, before, sweep=s,
                            reason=f"clearance {s.clearance[k] * 1e3:.1f} mm at t = {t[k]:.2f} s "
                                   f"({probes[s.probe[k]].name}), {abs(t[k] - tp):.2f} s from {what} "
                                   f"(t = {tp:.2f} s): the path is pinned there")
    x0 = poses[:, :3]
    # A keep row holds the plan where it was: only where it was clear (elsewhere it would hold it into the scene).
    clear0 = s.clearance >= settings.required
    current = poses
    rows: dict[int, np.ndarray] = {}   # grid index -> target position (pushed out)
    keep: dict[int, np.ndarray] = {}   # grid index -> the plan's own position (held against a swing)
    rounds = 0
    reason = ""
    for rounds in range(1, settings.max_rounds + 1):
        low = s.clearance < settings.required
        pick = _worst_minima(s.clearance, low & (t > (-np.inf if anchor_time is None else float(anchor_time))),
                             free, t, settings, rows, keep)
        if not pick:
            k = int(np.argmin(s.clearance))
            reason = (f"clearance {s.clearance[k] * 1e3:.1f} mm at t = {t[k]:.2f} s "
                      f"({probes[s.probe[k]].name}) where the path is pinned by a via-point or the anchor")
            break
        target = settings.required + settings.overshoot
        moves = [_push(grid, t[i], current[i], probes, target - s.clearance[i], target) for _, i in pick]
        if any(not np.any(m) for m in moves):
            k = pick[[not np.any(m) for m in moves].index(True)][1]
            reason = (f"no translation raises the clearance at t = {t[k]:.2f} s ({probes[s.probe[k]].name}, "
                      f"{s.clearance[k] * 1e3:.1f} mm): enclosed")
            break
        for (r, i), m in zip(pick, moves):
            keep.pop(r, None)  # a held row next to a low sample is pushed from where it holds the path
            rows[r] = rows.get(r, current[r, :3]) + m
        current = _condition_rows(adapter, poses, rows, keep, anchor_time, anchor_velocity)
        # A long length-scale turns a local push into a swing of the whole carry: where the path moved
        # more than max_detour away from every push, a keep row holds it where it was (a few per round).
        for _ in range(settings.per_round):
            far = free & clear0
            for r in list(rows) + list(keep):
                far &= np.abs(t - t[r]) >= settings.min_separation
            moved = np.linalg.norm(current[:, :3] - x0, axis=1) * far
            k = int(np.argmax(moved))
            if moved[k] <= settings.max_detour:
                break
            keep[k] = x0[k].copy()
            current = _condition_rows(adapter, poses, rows, keep, anchor_time, anchor_velocity)
        s = swept(current)
        if s.minimum >= settings.required:
            reason = ""
            break
    else:
        k = int(np.argmin(s.clearance))
        reason = (f"still {s.clearance[k] * 1e3:.1f} mm at t = {t[k]:.2f} s ({probes[s.probe[k]].name}) after "
                  f"{settings.max_rounds} rounds: no free path found near the plan")
    idx = np.array(sorted(rows), int)
    kdx = np.array(sorted(keep), int)
    ok = s.minimum >= settings.required
    return RepairResult(current, ok, before, s.minimum, t[idx], np.array([rows[i] for i in idx]).reshape(-1, 3),
                        rounds, "" if ok else (reason or "clearance below the margin"), t[kdx],
                        np.array([keep[i] for i in kdx]).reshape(-1, 3), s)


#: The directions a push is searched along: the 26 neighbours of a cube's centre, unit length.
_DIRECTIONS = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)],
                       float)
_DIRECTIONS /= np.linalg.norm(_DIRECTIONS, axis=1, keepdims=True)
#: Push lengths tried along the chosen direction, in units of the sample's deficit.
_STEPS = np.array([1.0, 1.5, 2.0, 3.0, 4.0, 6.0])


def _push(grid, t, pose, probes, deficit, target) -> np.ndarray:
    """The translation (3,) of the frame at ``pose`` that lifts its probes' clearance to ``target``.

    A search, not a gradient: inside a board thinner than the body the field's
    gradient points to the board's nearest face -- often sideways, through the
    board -- while the body must back out the way it came.  The probes are
    swept translated ``max(deficit, 20 mm)`` along each of 26 directions and the
    best direction is taken; along it, the shortest of a few lengths (multiples
    of the deficit) that reaches ``target``, else the longest.  Zero if no
    direction raises the clearance.
    """
    pose = np.asarray(pose, float)
    h = max(float(deficit), 0.02)
    # The pose itself and its 26 translates in one sweep (each sample's clearance is its own).
    trial = np.tile(pose, (len(_DIRECTIONS) + 1, 1))
    trial[1:, :3] += h * _DIRECTIONS
    c = sweep(grid, np.full(len(_DIRECTIONS) + 1, float(t)), trial, probes).clearance
    here, c = c[0], c[1:]
    best = int(np.argmax(c))
    if not c[best] > here:
        return np.zeros(3)
    d = _DIRECTIONS[best]
    lengths = deficit * _STEPS
    trial = np.tile(pose, (len(lengths), 1))
    trial[:, :3] += lengths[:, None] * d
    c = sweep(grid, np.full(len(lengths), float(t)), trial, probes).clearance
    ok = np.flatnonzero(c >= target)
    return (lengths[ok[0]] if ok.size else lengths[int(np.argmax(c))]) * d


def _condition_rows(adapter, poses, rows, keep, anchor_time, anchor_velocity) -> np.ndarray:
    """``poses`` re-conditioned on extra position rows (grid index -> target), the via rows and the anchor exact."""
    t = np.asarray(adapter.t_query, float)
    both = {**keep, **rows}
    idx = np.array(sorted(both))
    Kqe, Kee = adapter.residual_covariance(t[idx], anchor_time, anchor_velocity)
    y = np.array([both[i] for i in idx])
    out = np.array(poses, float)
    x0 = np.asarray(poses, float)[:, :3]
    for m in range(3):
        K = Kee[m] + 1e-12 * max(float(np.trace(Kee[m])), 1e-300) * np.eye(idx.size)
        out[:, m] = x0[:, m] + Kqe[m] @ np.linalg.solve(K, y[:, m] - x0[idx, m])
    return out


def _worst_minima(c, low, free, t, settings, rows, keep=()) -> list:
    """Up to ``per_round`` pairs (row index, sample index) at the worst samples of ``c`` where ``low``.

    A sample within ``min_separation`` of a row already placed (pushed, or one
    of the ``keep`` rows holding the plan) pushes the nearest such row again
    (by the sample's deficit); otherwise it becomes a new row, at least
    ``min_separation`` from every other row.  A sample next to a via-point (not
    ``free``) is pushed through the nearest free sample, up to ``2 via_gap``
    away: the path is pinned at the via-point, not beside it.
    """
    order = np.flatnonzero(low)
    order = order[np.argsort(c[order], kind="stable")]
    free_idx = np.flatnonzero(free)
    chosen: list = []
    used: set = set()
    for i in order:
        if len(chosen) >= settings.per_round:
            break
        j = int(i)
        if not free[j]:
            if free_idx.size == 0:
                continue
            j = int(free_idx[np.argmin(np.abs(t[free_idx] - t[i]))])
            if abs(t[j] - t[i]) > 2.0 * settings.via_gap:
                continue
        taken = np.array(sorted(set(rows) | set(keep) | {r for r, _ in chosen}), int)
        near = taken[np.abs(t[taken] - t[j]) < settings.min_separation] if taken.size else taken
        if near.size:
            r = int(near[np.argmin(np.abs(t[near] - t[j]))])
            if (r in rows or r in keep) and r not in used:
                chosen.append((r, int(i)))
                used.add(r)
            continue
        chosen.append((j, int(i)))
        used.add(j)
    return chosen
