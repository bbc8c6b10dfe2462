"""After a late goal change: the leader's plan joins the demonstration's carried path by the next keyframe.

A re-adaptation is anchored at the phase it happens (the plan leaves from the
command in effect, at its rate) and passes the goal's via-poses exactly, but a
via-pose fixes a position, not the velocity it is passed with.  A change made
early in the carry leaves the pathwise update seconds to move the box, and it
passes each keyframe close to the demonstration's velocity there (the default
schedule's changes: within 0.007 m/s).  A change made late -- to another board
half a second before the box is due in front of the rack -- must cover 22 cm in
that half second: the update passes the in-front keyframe still rising at
0.5 m/s, overshoots the slide-in by 12 cm and rings about the slot, 9 mm below
it as the box is set down (the palms slide down the box).  A change of board
0.8 s early passes it at 0.08 m/s downwards, and the next re-adaptation,
anchored to that rate, carries the box 2 cm below the slide-in, into the board's
front edge (``docs/generalization.md`` has the traces).  Pinning the velocity at
the keyframes as well (velocity via-points) does not cure it: the residual the
update must remove is large against the kernel's length-scale, and it rings
after the keyframe instead (5.6 cm below the slide-in, measured).

:class:`LateChangeBlend` is called by the leader's
:class:`~drake_lfd.systems.lfd.PathwiseAdapter` after each anchored adaptation.
When the plan would pass one of the carry's keyframes ahead (those more than
``min_lead`` after the anchor) at more than ``keyframe_speed`` off the velocity
the frame-carried demonstration has there, the plan becomes the carried
demonstration (the adapter's unanchored plan on the same via-poses, which meets
every one of them and slides in as the demonstration did) plus the anchored
plan's residual from it, faded out by a quintic from the anchor to the first
keyframe ahead: the plan still leaves the anchor with the command's pose, rate
and acceleration, meets every via-pose, and from that keyframe on is the
demonstration's path to the slot.  Below the threshold the plan is the anchored
adaptation, bitwise (every run whose changes come early).  The speed governor
keeps the joints within their limits on the steeper approach.

A change of board later still -- less than ``board_window`` before the box is
due in front of the rack, on the schedule's clock -- is too late for that join:
the anchored plan leaves the anchor at a metre a second, several times a
joint's limit from the first tick, and the governor cannot brake in time (the
pre-run check refused these before).  Its plan is the plan in effect *morphed*
into the demonstration carried to the new board: ``in_effect + s (carried -
in_effect)``, ``s`` a quintic from ``board_delay`` after the anchor to the
in-front keyframe.  The command goes on as it was (pose, rate, acceleration)
while the governor brakes, the box changes board in front of the rack (both
plans are in front of it until that keyframe), and from there on the plan is the
carried demonstration.  A change that comes while a late change's plan is under
way and just before its keyframe (within ``min_lead``) is morphed from it in the
same way, by the next keyframe.  Up a board, the hardest way, that places the box
within every target with the change 0.21 s (physical) / 0.23 s (kinematic)
before on the clock; ``pre_run.level_change_lead`` refuses what comes later.
"""

from __future__ import annotations

import numpy as np

from drake_lfd.frame_prior import quintic
from drake_lfd.se3 import quat_conjugate, quat_multiply, slerp
from drake_lfd.skill import CARRY_KEYS
from drake_lfd.systems.lfd import TICK_HZ
from drake_lfd.systems.settings import load_control_settings


def _rotation_matrices(q):
    """(N, 3, 3) rotation matrices of unit quaternions (N, 4) in x, y, z, w order."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)], axis=1)


def _poses_of(trajectory) -> np.ndarray:
    """The (Q, 7) poses of a :class:`~drake_lfd.trajectory.PoseTrajectory` (or of an array of them)."""
    return np.asarray(getattr(trajectory, "poses", trajectory), float)


class LateChangeBlend:
    """Fades a late re-adaptation's residual out by the next keyframe, where it would swing past the keyframes.

    Args:
        primitive: the leader's :class:`~drake_lfd.poses.PosePrimitive`.
        via_times, via_names: the skill's via times (V,) and names.
        t_grid: the adapter's tick grid (Q,) (it contains the via times).
        keyframe_speed: m/s; default ``late_change.keyframe_speed`` of ``control.yaml``.
        min_lead: s; a keyframe closer than this after the anchor is not blended to
            (default ``late_change.min_lead``).
        keys: the keyframes (via-point names) watched (default: the carry's, ``CARRY_KEYS``).

    Calling it with ``(adapter, poses, via_poses, anchor_time)`` -- the leader's
    :class:`~drake_lfd.poses.PoseAdapter`, its anchored adaptation (Q, 7), the
    via-poses it was conditioned on (V, 7) and the anchor's time -- returns
    ``(poses, meta)``: the same poses and ``{}`` below the threshold, else the
    blended poses and ``{"late_change_blend_until": keyframe name,
    "late_change_keyframe_speed": the worst m/s off}``.
    """

    def __init__(self, primitive, via_times, via_names, t_grid, keyframe_speed: float | None = None,
                 min_lead: float | None = None, keys=CARRY_KEYS, board_window: float | None = None):
        s = load_control_settings().late_change
        self.via_times = np.asarray(via_times, float)
        self.via_names = list(via_names)
        self.t_grid = np.asarray(t_grid, float)
        self.keyframe_speed = float(s.keyframe_speed if keyframe_speed is None else keyframe_speed)
        self.min_lead = float(s.min_lead if min_lead is None else min_lead)
        self._keys = np.array([self.via_names.index(k) for k in keys if k in self.via_names], int)
        # A change of board this late (s before the box is due in front) is morphed from the plan in effect.
        self.board_window = float(s.board_window if board_window is None else board_window)
        self.board_delay = float(s.board_delay)
        self.board_height = float(load_control_settings().pre_run.level_change_height)
        self._tick = 1.0 / TICK_HZ
        self._front = self.via_names.index("in_front") if "in_front" in self.via_names else None
        self._front_at = (int(np.searchsorted(self.t_grid, self.via_times[self._front] - 1e-9))
                          if self._front is not None else None)
        # The demonstration's own velocity (the GP mean's, positions) and orientation at the keyframes.
        vt, h = self.via_times[self._keys], 1e-4
        gmp = primitive.gmp
        self._mean_rate = (gmp.predict(vt + h)[0][:, :3] - gmp.predict(vt - h)[0][:, :3]) / (2 * h)
        self._mean_q = primitive.to_pose7(gmp.predict(vt)[0])[:, 3:]
        # The grid's neighbours either side of each keyframe (its velocity in a plan, by central difference).
        at = np.searchsorted(self.t_grid, vt)
        self._lo, self._hi = np.maximum(at - 1, 0), np.minimum(at + 1, self.t_grid.size - 1)

    def carried_rates(self, via_poses) -> np.ndarray:
        """The frame-carried demonstration's linear velocity (K, 3) at the keyframes, for these via-poses."""
        q = np.asarray(via_poses, float)[self._keys, 3:]
        R = _rotation_matrices(quat_multiply(q, quat_conjugate(self._mean_q)))
        return np.einsum("kij,kj->ki", R, self._mean_rate)

    def plan_rates(self, poses) -> np.ndarray:
        """A plan's linear velocity (K, 3) at the keyframes (central differences on the grid)."""
        p = np.asarray(poses, float)[:, :3]
        return (p[self._hi] - p[self._lo]) / (self.t_grid[self._hi] - self.t_grid[self._lo])[:, None]

    def speed_off(self, poses, via_poses, anchor_time: float) -> np.ndarray:
        """How far (m/s) the plan passes each keyframe ahead of ``anchor_time + min_lead`` off the carried
        demonstration's velocity; (K',) for those keyframes, in time order."""
        ahead = self.via_times[self._keys] > anchor_time + self.min_lead
        off = np.linalg.norm(self.plan_rates(poses) - self.carried_rates(via_poses), axis=1)
        return off[ahead]

    def board_change(self, via_poses, anchor_time: float, in_effect, since: float | None = None) -> bool:
        """Whether this adaptation is a change of board later than ``board_window`` before the box is due in
        front of the rack (on the schedule's clock, ``since``: every change that reaches the adapter on this
        tick came after that, so the pre-run check's rule of before refused it), with the box not yet
        there on the phase (``anchor_time``), and the new via-poses put it there at another board's height
        than the plan in effect does (``pre_run.level_change_height`` apart)."""
        if in_effect is None or self._front is None:
            return False
        t_front = float(self.via_times[self._front])
        since = anchor_time if since is None else float(since)
        if not (since - self._tick >= t_front - self.board_window - 1e-9 and anchor_time < t_front):
            return False
        cur = _poses_of(in_effect)
        if cur.shape[0] != self.t_grid.size:
            return False
        return abs(self._rise(via_poses, cur)) > self.board_height

    def _rise(self, via_poses, cur) -> float:
        return float(np.asarray(via_poses, float)[self._front, 2] - cur[self._front_at, 2])

    def from_plan_in_effect(self, adapter, via_poses, anchor_time: float, in_effect, key: int | None = None):
        """The plan in effect morphed into the demonstration carried through ``via_poses`` by the keyframe
        ``key`` (a via index; default the in-front one): ``in_effect + s (carried - in_effect)``, ``s`` a
        quintic from 0 at the anchor to 1 there (orientations slerped by ``s``).

        ``s`` has zero rate and acceleration at both ends, so the plan leaves the anchor exactly as the plan
        in effect does (pose, rate and acceleration: the command goes on without a jolt, and the speed
        governor sees the steeper stretch coming), changes board while both plans are still in front of the
        rack (neither has started the slide-in), and from that keyframe on is the carried demonstration,
        through every via-pose ahead.  The governor slows the phase to keep the joints within their limits.
        """
        cur = _poses_of(in_effect)
        t_k = float(self.via_times[self._front if key is None else key])
        carried = adapter.condition(via_poses)
        start = min(anchor_time + self.board_delay, 0.5 * (anchor_time + t_k))
        s = quintic((self.t_grid - start) / (t_k - start))
        out = cur.copy()
        out[:, :3] += s[:, None] * (carried[:, :3] - cur[:, :3])
        live = s > 0.0
        out[live, 3:] = slerp(cur[live, 3:], carried[live, 3:], s[live])
        done = s >= 1.0
        out[done] = carried[done]
        return out

    def _morphing(self, in_effect, anchor_time: float, late: bool) -> bool:
        """Whether ``in_effect`` is a late change's plan not yet at the keyframe it joins by, and this change
        must be morphed from it: always after a change of board's morph (:meth:`from_plan_in_effect`); after
        a residual's fade (the join below) only when this change is ``late`` too (it would be joined) and that
        keyframe is less than ``min_lead`` ahead -- the anchored plan would leave from the fade's steep
        stretch, and its own join, a keyframe later, would carry that swing into the slide-in."""
        meta = getattr(in_effect, "meta", None) or {}
        until = meta.get("late_change_blend_until")
        if until is None or _poses_of(in_effect).shape[0] != self.t_grid.size:
            return False
        t_k = float(self.via_times[self.via_names.index(until)])
        if not anchor_time < t_k:
            return False
        return "late_change_board_rise_m" in meta or (late and t_k - anchor_time <= self.min_lead)

    def __call__(self, adapter, poses, via_poses, anchor_time: float, in_effect=None, since: float | None = None):
        if self.board_change(via_poses, anchor_time, in_effect, since):
            rise = self._rise(via_poses, _poses_of(in_effect))
            return (self.from_plan_in_effect(adapter, via_poses, anchor_time, in_effect),
                    {"late_change_blend_until": "in_front", "late_change_board_rise_m": rise})
        off = self.speed_off(poses, via_poses, anchor_time)
        late = off.size > 0 and float(off.max()) > self.keyframe_speed
        if self._morphing(in_effect, anchor_time, late):
            # Another change while a late change's plan is under way, just before its keyframe (the slot
            # turned or shifted on the same board): morphed from it, by the first keyframe far enough ahead.
            # The anchored adaptation would leave from its steep stretch and swing past the slide-in.
            ahead = self._keys[self.via_times[self._keys] > anchor_time + self.min_lead]
            if ahead.size:
                return (self.from_plan_in_effect(adapter, via_poses, anchor_time, in_effect, int(ahead[0])),
                        {"late_change_blend_until": self.via_names[int(ahead[0])],
                         "late_change_board_rise_m": self._rise(via_poses, _poses_of(in_effect)),
                         "late_change_during_morph": True})
        if not late:
            return poses, {}
        ahead = self._keys[self.via_times[self._keys] > anchor_time + self.min_lead]
        t_k = float(self.via_times[ahead[0]])
        carried = adapter.condition(via_poses)  # unanchored: the demonstration carried through every via-pose
        # w: 1 up to the anchor, a quintic fade to 0 at the keyframe (zero rate and acceleration at both ends)
        w = 1.0 - quintic((self.t_grid - anchor_time) / (t_k - anchor_time))
        out = carried.copy()
        out[:, :3] += w[:, None] * (np.asarray(poses)[:, :3] - carried[:, :3])
        live = w > 0.0
        out[live, 3:] = slerp(carried[live, 3:], np.asarray(poses)[live, 3:], w[live])
        return out, {"late_change_blend_until": self.via_names[int(ahead[0])],
                     "late_change_keyframe_speed": float(off.max())}
