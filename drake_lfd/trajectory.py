"""Sampled pose trajectories, the values the LfD systems pass to each other."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

from drake_lfd.coupling import couple
from drake_lfd.errors import DrakeLfdError


@dataclass(frozen=True)
class PoseTrajectory:
    """Poses (Q, 7) on a time grid (Q,), with a revision number.

    ``revision`` grows every time the trajectory is re-adapted, so consumers
    can tell a new trajectory from an old one without comparing arrays.
    ``variance`` (Q, 6), when present, is that of the position and tangent
    coordinates (for drawing an uncertainty tube).
    """

    t: np.ndarray
    poses: np.ndarray
    revision: int = 0
    variance: np.ndarray | None = None
    label: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.poses.shape != (self.t.size, 7):
            raise DrakeLfdError(f"poses: expected shape ({self.t.size}, 7), got {self.poses.shape}")
        if not np.all(np.isfinite(self.poses)):
            raise DrakeLfdError(f"poses: trajectory {self.label!r} contains NaN or inf")

    def __deepcopy__(self, memo):
        # Immutable value: Drake copies abstract values between caches, and a deep copy
        # of a whole trajectory on every tick would cost more than the LfD work itself.
        return self

    def _bracket(self, time):
        # Scalar code on purpose: this runs on every tick, where numpy's per-call
        # overhead on 0-d values costs more than the arithmetic.
        ts = self.meta.get("_tlist")
        if ts is None:
            ts = self.meta["_tlist"] = _time_list(self.t)
        time = min(max(float(time), ts[0]), ts[-1])
        k = min(max(bisect.bisect_right(ts, time) - 1, 0), len(ts) - 2)
        s = (time - ts[k]) / (ts[k + 1] - ts[k])
        return k, min(max(s, 0.0), 1.0)

    def at(self, time: float) -> np.ndarray:
        """pose7 at ``time`` (clamped to the grid): lerp position, nlerp quaternion."""
        k, s = self._bracket(time)
        # The lerp in scalar arithmetic (numpy's per-call overhead on seven values costs more than it), the
        # same IEEE operations as ``(1 - s) a + s b`` elementwise; the two dot products stay numpy's own on the
        # same layout (a row's quaternion, and the result's), so that their rounding is the one they had.
        r = 1.0 - s
        a, b = self.poses[k].tolist(), self.poses[k + 1].tolist()
        if self._flipped(k):  # the shorter way round
            out = np.array([r * a[0] + s * b[0], r * a[1] + s * b[1], r * a[2] + s * b[2],
                            r * a[3] - s * b[3], r * a[4] - s * b[4], r * a[5] - s * b[5], r * a[6] - s * b[6]])
        else:
            out = np.array([r * a[0] + s * b[0], r * a[1] + s * b[1], r * a[2] + s * b[2],
                            r * a[3] + s * b[3], r * a[4] + s * b[4], r * a[5] + s * b[5], r * a[6] + s * b[6]])
        out[3:] /= np.sqrt(out[3:] @ out[3:])
        return out

    def at_floats(self, time: float) -> list:
        """:meth:`at` as 7 Python floats, for a caller that reads one pose a tick and does its own scalar
        arithmetic on it (the speed governor's lag check): the same lerp, short-way sign and normalization
        written out in scalars, with the same roundings (``tests/systems/test_governor_exact.py``)."""
        if type(self).at is not PoseTrajectory.at:  # a subclass's own at() is what it means
            return self.at(time).tolist()
        return self._lerp_floats(time)

    def _lerp_floats(self, time: float) -> list:
        got = self.meta.get("_rows")
        if got is None or got[0] is not self.poses:  # (a meta dict handed on to another trajectory's poses)
            got = self.meta["_rows"] = (self.poses, self.poses.tolist())
        k, s = self._bracket(time)
        a, b = got[1][k], got[1][k + 1]
        u = 1.0 - s
        ax, ay, az, aqx, aqy, aqz, aqw = a
        bx, by, bz, bqx, bqy, bqz, bqw = b
        dot = aqx * bqx + aqy * bqy + aqz * bqz + aqw * bqw
        if abs(dot) < 1e-6:  # (never, on a trajectory's grid) the short way's sign left to at() itself
            return self.at(time).tolist()
        if dot < 0:  # the shorter way round
            qx, qy, qz, qw = u * aqx - s * bqx, u * aqy - s * bqy, u * aqz - s * bqz, u * aqw - s * bqw
        else:
            qx, qy, qz, qw = u * aqx + s * bqx, u * aqy + s * bqy, u * aqz + s * bqz, u * aqw + s * bqw
        n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        return [u * ax + s * bx, u * ay + s * by, u * az + s * bz, qx / n, qy / n, qz / n, qw / n]

    def _flipped(self, k: int) -> bool:
        """Whether the quaternions of samples ``k`` and ``k + 1`` are on opposite sides (kept per segment)."""
        got = self.meta.get("_flips")
        if got is None or got[0] is not self.poses:  # (a meta dict handed on to another trajectory's poses)
            got = self.meta["_flips"] = (self.poses, {})
        flips = got[1]
        f = flips.get(k)
        if f is None:
            f = flips[k] = bool(self.poses[k, 3:] @ self.poses[k + 1, 3:] < 0)
        return f

    def positions(self) -> np.ndarray:
        return self.poses[:, :3]

    def sample(self, times) -> np.ndarray:
        """pose7 rows (N, 7) at ``times`` (N,): :meth:`at` for many times at once (vectorized)."""
        # np.clip's values through minimum / maximum (a third of its call's cost), and the short way round
        # as a sign on s (``x + (-s) y`` is ``x - s y`` exactly) rather than masked assignments.
        if isinstance(times, np.ndarray) and times.ndim == 1 and 0 < times.size <= _SCALAR_TIMES:
            got = self._sample_few(times)
            if got is not None:
                return got
        t = self.t
        times = np.minimum(np.maximum(np.asarray(times, float), t[0]), t[-1])
        k = np.minimum(np.maximum(np.searchsorted(t, times, side="right") - 1, 0), t.size - 2)
        s = np.minimum(np.maximum((times - t[k]) / (t[k + 1] - t[k]), 0.0), 1.0)[:, None]
        a, b = self.poses[k], self.poses[k + 1]
        r = 1.0 - s
        out = r * a + s * b
        flip = np.einsum("ij,ij->i", a[:, 3:], b[:, 3:]) < 0  # the shorter way round
        if flip.any():
            out[:, 3:] = r * a[:, 3:] + (s * np.where(flip, -1.0, 1.0)[:, None]) * b[:, 3:]
        out[:, 3:] /= np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
        return out

    def _sample_few(self, times: np.ndarray):
        """:meth:`sample` at a few times (a goal tick's passed via times): the lerp in scalar arithmetic (the same
        IEEE operations, element by element), the norm numpy's own (``np.linalg.norm(x, axis=1)`` is
        ``sqrt(add.reduce(x * x, axis=1))``), so bitwise its numbers in a handful of calls; None when a segment's
        short way is within rounding of a right angle (then the vectorized sign decides, as it always has)."""
        ts = self.meta.get("_tlist")
        if ts is None:
            ts = self.meta["_tlist"] = _time_list(self.t)
        t0, t1, last = ts[0], ts[-1], len(ts) - 2
        rows = []
        P = self.poses
        for x in times.tolist():
            x = min(max(x, t0), t1)
            k = min(max(bisect.bisect_right(ts, x) - 1, 0), last)
            s = min(max((x - ts[k]) / (ts[k + 1] - ts[k]), 0.0), 1.0)
            r = 1.0 - s
            a, b = P[k].tolist(), P[k + 1].tolist()
            dot = a[3] * b[3] + a[4] * b[4] + a[5] * b[5] + a[6] * b[6]
            if abs(dot) < 1e-6:
                return None
            if dot < 0:
                rows.append([r * a[0] + s * b[0], r * a[1] + s * b[1], r * a[2] + s * b[2], r * a[3] + (-s) * b[3],
                             r * a[4] + (-s) * b[4], r * a[5] + (-s) * b[5], r * a[6] + (-s) * b[6]])
            else:
                rows.append([r * a[i] + s * b[i] for i in range(7)])
        out = np.array(rows)
        q = out[:, 3:]
        q /= np.sqrt(np.add.reduce(q * q, axis=1, keepdims=True))
        return out


#: up to how many times :meth:`PoseTrajectory.sample` lerps in scalar arithmetic
_SCALAR_TIMES = 8


@dataclass(frozen=True)
class CoupledPoseTrajectory(PoseTrajectory):
    """A follower's command: its own trajectory, and ``leader * T_obj`` inside the hold interval.

    ``poses`` holds the composition on the grid (for drawing and metrics); in
    between grid points :meth:`at` and :meth:`sample` compose the leader's
    *interpolated* pose with ``T_obj``, so the closed chain holds at every
    time the command is read, not only on the grid (interpolating the two
    arms' poses separately bends the chain by the square of the rotation
    between grid points: about 1e-6 m at the carry's speed).
    """

    leader: PoseTrajectory | None = None
    T_obj: np.ndarray | None = None
    hold: tuple = (0.0, -1.0)

    def _held(self, time):
        return self.hold[0] - 1e-9 <= time <= self.hold[1] + 1e-9

    def at(self, time: float, leader_pose=None) -> np.ndarray:
        """pose7 at ``time``; ``leader_pose``: ``leader.at(time)``, when the caller has it already."""
        if self.leader is not None and self._held(float(time)):
            return _compose_one(self.leader.at(time) if leader_pose is None else leader_pose, self.T_obj)
        return super().at(time)

    def at_floats(self, time: float) -> list:
        """:meth:`at` as 7 Python floats (:meth:`PoseTrajectory.at_floats`; held, the composition's)."""
        if type(self).at is not CoupledPoseTrajectory.at or (self.leader is not None and self._held(float(time))):
            return self.at(time).tolist()
        return self._lerp_floats(time)

    def sample(self, times, leader_poses=None) -> np.ndarray:
        """pose7 rows at ``times``; ``leader_poses``: ``leader.sample(times)``, when the caller has it already
        (its rows are the leader's own at each time, so only the held ones are read)."""
        out = super().sample(times)
        if self.leader is not None:
            times = np.asarray(times, float)
            held = (times >= self.hold[0] - 1e-9) & (times <= self.hold[1] + 1e-9)
            if held.any():
                lead = self.leader.sample(times[held]) if leader_poses is None else np.asarray(leader_poses)[held]
                out[held] = couple(lead, self.T_obj)
        return out


_TIME_LISTS: dict = {}


def _time_list(t: np.ndarray) -> list:
    """``t.tolist()``, shared by the trajectories on one grid array (an adapter's every plan, the commands made
    from them): a new plan's first lookup on the tick then does not convert the grid again."""
    got = _TIME_LISTS.get(id(t))
    if got is not None and got[0] is t:
        return got[1]
    if len(_TIME_LISTS) > 16:
        _TIME_LISTS.clear()
    ts = t.tolist()
    _TIME_LISTS[id(t)] = (t, ts)
    return ts


def _compose_one(a, b) -> np.ndarray:
    """pose7 of X_a @ X_b for two single unit-quaternion poses (plain float arithmetic: this is on the tick)."""
    # (an array's tolist() gives the floats float() of each element would, in one call)
    ax, ay, az, qx, qy, qz, qw = a.tolist() if isinstance(a, np.ndarray) else (float(v) for v in a)
    bx, by, bz, rx, ry, rz, rw = b.tolist() if isinstance(b, np.ndarray) else (float(v) for v in b)
    # p = p_a + R_a p_b, with R_a v = v + 2 w (u x v) + 2 u x (u x v)
    tx, ty, tz = 2 * (qy * bz - qz * by), 2 * (qz * bx - qx * bz), 2 * (qx * by - qy * bx)
    px = ax + bx + qw * tx + (qy * tz - qz * ty)
    py = ay + by + qw * ty + (qz * tx - qx * tz)
    pz = az + bz + qw * tz + (qx * ty - qy * tx)
    # q = q_a q_b
    x = qw * rx + qx * rw + qy * rz - qz * ry
    y = qw * ry - qx * rz + qy * rw + qz * rx
    z = qw * rz + qx * ry - qy * rx + qz * rw
    w = qw * rw - qx * rx - qy * ry - qz * rz
    n = (x * x + y * y + z * z + w * w) ** 0.5
    return np.array([px, py, pz, x / n, y / n, z / n, w / n])
