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
        lower = np.asarray(self.lower, float).reshape(-1)
        values = np.asarray(self.values, float)
        if lower.shape != (3,) or not np.all(np.isfinite(lower)):
            raise DrakeLfdError(f"lower: expected 3 finite numbers (m), got {self.lower!r}")
        if not (np.isfinite(self.spacing) and self.spacing > 0):
            raise DrakeLfdError(f"spacing: expected a grid step > 0 m, got {self.spacing!r}")
        if values.ndim != 3 or min(values.shape) < 2 or not np.all(np.isfinite(values)):
            raise DrakeLfdError(f"values: expected finite distances on a grid of at least 2 x 2 x 2, got shape "
                                f"{values.shape}")
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "spacing", float(self.spacing))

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
        p = np.asarray(points, float).reshape(-1, 3)
        n = np.array(self.values.shape)
        u = np.clip((p - self.lower) / self.spacing, 0.0, n - 1.0)
        i0 = np.minimum(np.floor(u).astype(int), n - 2)
        f = u - i0
        v = self.values
        out = np.zeros(p.shape[0])
        for dx in (0, 1):
            wx = f[:, 0] if dx else 1.0 - f[:, 0]
            for dy in (0, 1):
                wy = f[:, 1] if dy else 1.0 - f[:, 1]
                for dz in (0, 1):
                    wz = f[:, 2] if dz else 1.0 - f[:, 2]
                    out += wx * wy * wz * v[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
        return out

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


def sweep(grid: SdfGrid, t, poses, probes) -> Sweep:
    """Clearance of the probes carried by ``poses`` (Q, 7) at times ``t`` (Q,) against ``grid``."""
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
        idx = np.flatnonzero((t >= probe.window[0] - 1e-9) & (t <= probe.window[1] + 1e-9))
        if idx.size == 0:
            continue
        world = np.einsum("qij,pj->qpi", R[idx], probe.points) + poses[idx, None, :3]     # (q, P, 3)
        d = grid.distance(world.reshape(-1, 3)).reshape(idx.size, -1) - probe.radii[None, :]
        k = np.argmin(d, axis=1)
        dk = d[np.arange(idx.size), k]
        better = dk < best[idx]
        sel = idx[better]
        best[sel] = dk[better]
        point[sel] = world[np.flatnonzero(better), k[better]]
        which[sel] = j
    return Sweep(best, point, which)


# ------------------------------------------------------------------ the repair
@dataclass(frozen=True)
class RepairSettings:
    """How a plan is repaired (the scenario's ``clearance`` block sets these).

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
    """

    margin: float = 0.02
    max_rounds: int = 4
    per_round: int = 3
    min_separation: float = 0.3
    via_gap: float = 0.25
    overshoot: float = 0.005

    def __post_init__(self):
        for name in ("margin", "min_separation", "via_gap", "overshoot"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise DrakeLfdError(f"clearance.{name}: expected a value >= 0, got {v!r}")
        for name in ("max_rounds", "per_round"):
            if int(getattr(self, name)) < 1:
                raise DrakeLfdError(f"clearance.{name}: expected at least 1, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class RepairResult:
    """What :func:`repair` did.

    Attributes
    ----------
    poses : ndarray (Q, 7)
        The repaired plan (the input array itself when nothing needed repair).
    ok : bool
        The plan's clearance is at least the margin everywhere it is checked.
    clearance_before, clearance_after : float
        The plan's smallest clearance before and after the repair, m.
    via_times : ndarray (e,)
        Times of the repair via-points added (empty if none).
    via_positions : ndarray (e, 3)
        Their positions (of the trajectory's frame).
    rounds : int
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

    @property
    def repairs(self) -> int:
        """How many via-points the repair added."""
        return int(self.via_times.size)


def repair(grid: SdfGrid, adapter, poses, probes, settings: RepairSettings = RepairSettings(),
           anchor_time: float | None = None, anchor_velocity: bool = False) -> RepairResult:
    """Push the plan ``poses`` (Q, 7) on ``adapter.t_query`` out of the scene to ``settings.margin``.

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
    s = sweep(grid, t, poses, probes)
    before = s.minimum
    if before >= settings.margin:
        return RepairResult(poses, True, before, before)
    # Where a repair row may go: away from the via-points and the anchor (the path is pinned there).
    pinned = np.asarray(adapter.via_times, float)
    if anchor_time is not None:
        pinned = np.r_[pinned, float(anchor_time)]
    free = np.min(np.abs(t[:, None] - pinned[None, :]), axis=1) > settings.via_gap
    if anchor_time is not None:
        free &= t > float(anchor_time)  # the past is not replanned
    x0 = poses[:, :3]
    current = poses
    rows: dict[int, np.ndarray] = {}   # grid index -> target position
    rounds = 0
    reason = ""
    for rounds in range(1, settings.max_rounds + 1):
        low = s.clearance < settings.margin
        pick = _worst_minima(s.clearance, low & free, t, settings, rows)
        if not pick:
            stuck = np.flatnonzero(low & ~free)
            k = stuck[np.argmin(s.clearance[stuck])] if stuck.size else int(np.argmin(s.clearance))
            reason = (f"clearance {s.clearance[k] * 1e3:.1f} mm at t = {t[k]:.2f} s "
                      f"({probes[s.probe[k]].name}) where the path is pinned by a via-point or the anchor")
            break
        at = np.array([i for _, i in pick])
        n = grid.gradient(s.point[at])
        if np.any(np.linalg.norm(n, axis=1) == 0):
            reason = "the scene's distance field has no direction to push along there"
            break
        for (r, i), ni in zip(pick, n):
            push = settings.margin + settings.overshoot - s.clearance[i]
            rows[r] = rows.get(r, current[r, :3]) + push * ni
        idx = np.array(sorted(rows))
        Kqe, Kee = adapter.residual_covariance(t[idx], anchor_time, anchor_velocity)
        y = np.array([rows[i] for i in idx])
        new = poses.copy()
        for m in range(3):
            K = Kee[m] + 1e-12 * max(float(np.trace(Kee[m])), 1e-300) * np.eye(idx.size)
            new[:, m] = x0[:, m] + Kqe[m] @ np.linalg.solve(K, y[:, m] - x0[idx, m])
        current = new
        s = sweep(grid, t, current, probes)
        if s.minimum >= settings.margin:
            reason = ""
            break
    else:
        k = int(np.argmin(s.clearance))
        reason = (f"still {s.clearance[k] * 1e3:.1f} mm at t = {t[k]:.2f} s ({probes[s.probe[k]].name}) after "
                  f"{settings.max_rounds} rounds: no free path found near the plan")
    idx = np.array(sorted(rows), int)
    ok = s.minimum >= settings.margin
    return RepairResult(current, ok, before, s.minimum, t[idx], np.array([rows[i] for i in idx]).reshape(-1, 3),
                        rounds, "" if ok else (reason or "clearance below the margin"))


def _worst_minima(c, allowed, t, settings, rows) -> list:
    """Up to ``per_round`` pairs (row index, sample index) at the worst local minima of ``c`` where ``allowed``.

    A sample within ``min_separation`` of a row already placed pushes that row
    again (by the sample's deficit); otherwise it becomes a new row, at least
    ``min_separation`` from every other row.
    """
    order = np.flatnonzero(allowed)
    order = order[np.argsort(c[order], kind="stable")]
    chosen: list = []
    used: set = set()
    for i in order:
        if len(chosen) >= settings.per_round:
            break
        taken = np.array(sorted(set(rows) | {r for r, _ in chosen}), int)
        near = taken[np.abs(t[taken] - t[i]) < settings.min_separation] if taken.size else taken
        if near.size:
            r = int(near[np.argmin(np.abs(t[near] - t[i]))])
            if r in rows and r not in used:
                chosen.append((r, int(i)))
                used.add(r)
            continue
        chosen.append((int(i), int(i)))
        used.add(int(i))
    return chosen
