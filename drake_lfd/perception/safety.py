"""Safety filter between a hand source and the follower's via-points.

The human's measured hands become the leader's via-points (eq. 9-10), so
whatever the tracker does reaches the robot.  This filter makes sure that

* a via-point never moves faster than ``max_speed`` (m/s) nor turns faster
  than ``max_angular_speed`` (rad/s), whatever the measurements do (a lost
  marker found again 10 cm away is approached at the limit, not jumped to),
  and while the follower's speed scale ramps up again the limits ramp with it;
* its orientation stays within ``max_orientation_change`` (rad) of the
  reference (the paper reports large orientation changes as the limitation on
  the real robot) and its position within an optional workspace box;
* a measurement that implies an implausible hand speed (``outlier_speed``)
  since the last accepted one is rejected as a misdetection;
* when tracking is lost (occlusion, low confidence, dropped frame) the last
  valid constraint is held; after ``hold_timeout`` s without tracking the
  follower is stopped smoothly (``speed_scale`` falls from 1 to 0 along a
  smoothstep over ``stop_duration``) and when tracking returns it resumes
  (``speed_scale`` rises the same way over ``resume_duration``) while the
  via-points catch up at the speed limit;
* the output is never NaN: non-finite measurements are invalid ones.

Several poses (both hands) share one state: they are valid only together and
move by the same fraction of their way to the measurement on each step (one
fraction for positions, one for orientations), so the hand-to-hand transform
of a rigid box is about kept while catching up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception import scalar_se3 as ss

TRACKING, HOLDING, STOPPING, STOPPED, WAITING = "tracking", "holding", "stopping", "stopped", "waiting"


def _smoothstep(s):
    s = min(max(s, 0.0), 1.0) if isinstance(s, float) else np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _angle(q_a, q_b):
    """Angles (K,) between unit quaternions (K, 4) (or (..., 4)), in [0, pi]."""
    q_a, q_b = np.asarray(q_a, float), np.asarray(q_b, float)
    if q_a.ndim != 2 or q_b.shape != q_a.shape:
        return 2.0 * np.arccos(np.clip(np.abs(np.sum(q_a * q_b, axis=-1)), 0.0, 1.0))
    # The tick's row or two: on floats, the same arithmetic in the same order.
    out = []
    for a, b in zip(np.asarray(q_a, float).tolist(), np.asarray(q_b, float).tolist()):
        d = abs(((a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]) + a[3] * b[3])
        out.append(2.0 * math.acos(min(max(d, 0.0), 1.0)))
    return np.array(out)


def _angle_rows(q_a, q_b) -> list:
    """:func:`_angle` of rows given as lists of 4 floats."""
    return [2.0 * math.acos(min(max(abs(((a[0] * b[0] + a[1] * b[1]) + a[2] * b[2]) + a[3] * b[3]), 0.0), 1.0))
            for a, b in zip(q_a, q_b)]


def _slerp_row(a, b, f: float) -> tuple:
    """:func:`_slerp` of one row (4 floats each) by the fraction f."""
    v = ss.log_map_rows(b, a)
    return ss.exp_map_rows((f * v[0], f * v[1], f * v[2]), a)


def _slerp(q_a, q_b, f):
    """Per-row slerp from q_a to q_b by fractions f (K,), the short way (:func:`drake_lfd.se3.slerp`, row by row
    on floats)."""
    out = []
    for a, b, fk in zip(np.asarray(q_a, float).tolist(), np.asarray(q_b, float).tolist(),
                        np.broadcast_to(np.asarray(f, float), (len(q_a),)).tolist()):
        v = ss.log_map_rows(b, a)
        out.append(ss.exp_map_rows((fk * v[0], fk * v[1], fk * v[2]), a))
    return np.array(out).reshape(-1, 4)


@dataclass
class FilterOutput:
    """One step of the filter.

    Attributes
    ----------
    time : float
    poses : (K, 7) via-point poses to use (always finite, unit quaternions)
    valid : bool
        Whether this step had an accepted measurement.
    mode : str
        ``waiting`` (nothing seen yet), ``tracking``, ``holding``, ``stopping`` or ``stopped``.
    speed_scale : float
        In [0, 1]: how fast the follower should advance (1 normal, 0 stopped).
    time_since_valid : float
        Seconds since the last accepted measurement (inf before the first).
    rejected : bool
        Whether a measurement was offered but rejected as an outlier.
    """

    time: float
    poses: np.ndarray
    valid: bool
    mode: str
    speed_scale: float
    time_since_valid: float
    rejected: bool = False

    def __deepcopy__(self, memo):  # never mutated once made: Drake's value copies need not copy it
        return self


class ViaPointSafetyFilter:
    """Rate-limit, clamp, hold and stop via-points derived from tracked hands.

    Parameters
    ----------
    initial_poses : (K, 7) array
        Via-points before anything is seen (e.g. the hands where the robot's
        grasp puts them); also the orientation reference unless
        ``reference_orientations`` is given.
    max_speed : float
        Via-point speed limit, m/s.
    max_angular_speed : float
        Via-point angular speed limit, rad/s.
    max_orientation_change : float
        Largest allowed angle between a via-point's orientation and its
        reference, rad.
    hold_timeout : float
        Seconds of lost tracking before the stop begins.
    stop_duration, resume_duration : float
        Lengths of the smooth speed-scale ramps, s.
    resume_floor : float
        While the speed scale ramps up, the via-point limits are scaled by it,
        but by at least this fraction (so a first fix is approached at all).
    outlier_speed : float
        Measurements implying a faster hand than this since the last accepted
        one are rejected, m/s (after ``max_rejections`` rejections in a row the
        next one is accepted: the hand did move).
    workspace : ((3,), (3,)) or None
        Lower and upper corner of the box via-point positions are clamped to.
    reference_orientations : (K, 4) or None
    """

    def __init__(self, initial_poses, max_speed: float = 0.5, max_angular_speed: float = 0.8,
                 max_orientation_change: float = np.deg2rad(45.0), hold_timeout: float = 0.3,
                 stop_duration: float = 0.5, resume_duration: float = 0.5, resume_floor: float = 0.1,
                 outlier_speed: float = 3.0,
                 max_rejections: int = 3, workspace=None, reference_orientations=None):
        p = np.array(initial_poses, dtype=float)
        if p.ndim == 1:
            p = p[None]
        if p.ndim != 2 or p.shape[1] != 7 or not np.all(np.isfinite(p)):
            raise DrakeLfdError(f"initial_poses: expected finite pose7 rows (K, 7), got shape {p.shape}")
        n = np.linalg.norm(p[:, 3:], axis=1)
        if np.any(np.abs(n - 1) > 1e-3):
            raise DrakeLfdError("initial_poses: quaternions must be unit")
        p[:, 3:] /= n[:, None]
        for name, v in (("max_speed", max_speed), ("max_angular_speed", max_angular_speed),
                        ("max_orientation_change", max_orientation_change), ("stop_duration", stop_duration),
                        ("resume_duration", resume_duration), ("outlier_speed", outlier_speed)):
            if not (np.isfinite(v) and v > 0):
                raise DrakeLfdError(f"{name}: expected a positive finite value, got {v!r}")
        if not (np.isfinite(hold_timeout) and hold_timeout >= 0):
            raise DrakeLfdError(f"hold_timeout: expected a non-negative value, got {hold_timeout!r}")
        self.max_speed = float(max_speed)
        self.max_angular_speed = float(max_angular_speed)
        self.max_orientation_change = float(max_orientation_change)
        self.hold_timeout = float(hold_timeout)
        self.stop_duration = float(stop_duration)
        self.resume_duration = float(resume_duration)
        if not 0.0 < resume_floor <= 1.0:
            raise DrakeLfdError(f"resume_floor: expected a fraction in (0, 1], got {resume_floor!r}")
        self.resume_floor = float(resume_floor)
        self.outlier_speed = float(outlier_speed)
        self.max_rejections = int(max_rejections)
        if workspace is not None:
            lo, hi = (np.asarray(w, float) for w in workspace)
            if lo.shape != (3,) or hi.shape != (3,) or np.any(lo > hi):
                raise DrakeLfdError("workspace: expected (lower (3,), upper (3,)) with lower <= upper")
            workspace = (lo, hi)
        self.workspace = workspace
        ref = p[:, 3:] if reference_orientations is None else np.asarray(reference_orientations, float)
        if ref.shape != (p.shape[0], 4):
            raise DrakeLfdError(f"reference_orientations: expected shape ({p.shape[0]}, 4), got {ref.shape}")
        self.reference = ref / np.linalg.norm(ref, axis=1, keepdims=True)
        self._reference_rows = self.reference.tolist()
        self._workspace_rows = None if workspace is None else (workspace[0].tolist(), workspace[1].tolist())
        self.initial = p
        self.reset()

    def reset(self):
        self.poses = self.initial.copy()
        self.time = None
        self.last_valid_time = None
        self.last_accepted = None
        self.rejections = 0
        self.ramp = 0.0  # speed-scale phase in [0, 1]; the scale is smoothstep(ramp)
        self.mode = WAITING

    # The filter acts on a pose or two per tick: its arithmetic runs on Python floats, row by row, in the
    # numpy expressions' own order (rows' norms and dot products summed in order; slerp and angles as
    # drake_lfd.perception.scalar_se3), bitwise the arrays' results at a fraction of their calls.

    def _clamp_target(self, meas):
        """The accepted rows (lists of 7) clamped: orientation within the limit of the reference, the workspace."""
        target = [list(r) for r in meas]
        ref = self._reference_rows
        ang = _angle_rows(ref, [r[3:] for r in target])
        over = [a > self.max_orientation_change for a in ang]
        if any(over):
            f = [self.max_orientation_change / max(a, 1e-12) if o else 1.0 for a, o in zip(ang, over)]
            for r, qr, fk in zip(target, ref, f):
                r[3:] = _slerp_row(qr, r[3:], fk)
        if self.workspace is not None:
            lo, hi = self._workspace_rows
            for r in target:
                r[:3] = [min(max(v, a), b) for v, a, b in zip(r[:3], lo, hi)]
        return target

    def _accept(self, t, meas, valid):
        """``(rows, rejected)``: the measurement's rows (lists of 7, quaternions normalized) if accepted, else None."""
        if not (all(valid) and all(math.isfinite(v) for r in meas for v in r)):
            return None, False
        out = []
        for r in meas:
            n = math.sqrt(((r[3] * r[3] + r[4] * r[4]) + r[5] * r[5]) + r[6] * r[6])
            if n < 0.5 or n > 1.5:
                return None, False
            out.append([r[0], r[1], r[2], r[3] / n, r[4] / n, r[5] / n, r[6] / n])
        if self.last_accepted is not None:
            t_prev, m_prev = self.last_accepted
            dt = max(t - t_prev, 1e-6)
            jump = max(ss.norm3((a[0] - b[0], a[1] - b[1], a[2] - b[2])) for a, b in zip(out, m_prev))
            if jump > self.outlier_speed * dt and self.rejections < self.max_rejections:
                self.rejections += 1
                return None, True
        self.rejections = 0
        self.last_accepted = (t, out)
        return out, False

    def step(self, t: float, measured_poses, valid) -> FilterOutput:
        """Advance to time ``t`` with this step's measurements (K, 7) and validity (K,)."""
        t = float(t)
        if not math.isfinite(t):
            raise DrakeLfdError("t: time must be finite")
        meas = np.asarray(measured_poses, dtype=float).reshape(self.initial.shape).tolist()
        valid = np.asarray(valid, bool)
        valid = valid.tolist() if valid.shape == (self.initial.shape[0],) else np.broadcast_to(
            valid, (self.initial.shape[0],)).tolist()
        dt = 0.0 if self.time is None else t - self.time
        if dt < 0:
            raise DrakeLfdError(f"t: time went backwards ({t} after {self.time})")
        self.time = t
        accepted, rejected = self._accept(t, meas, valid)
        if accepted is not None:
            self.last_valid_time = t
            target = self._clamp_target(accepted)
            poses = self.poses.tolist()
            for p, r in zip(poses, target):
                if ((p[3] * r[3] + p[4] * r[4]) + p[5] * r[5]) + p[6] * r[6] < 0:
                    r[3:] = [-r[3], -r[4], -r[5], -r[6]]  # q and -q are one rotation; take the short way
            dp = [ss.norm3((r[0] - p[0], r[1] - p[1], r[2] - p[2])) for p, r in zip(poses, target)]
            da = _angle_rows([p[3:] for p in poses], [r[3:] for r in target])
            # One fraction for all poses (they move together: rigid-box consistency),
            # separate ones for position and orientation, so that orientation noise
            # (a degree or two per frame from a small marker) does not slow the position.
            # While the speed scale ramps up (first fix, resume after a stop) the limits ramp
            # with it: the via-points catch up gently, not at full speed from a standstill.
            self.ramp = min(1.0, self.ramp + dt / self.resume_duration) if self.mode != WAITING else 0.0
            scale = max(float(_smoothstep(self.ramp)), self.resume_floor)
            f_p = 1.0 if max(dp) == 0 else min(1.0, scale * self.max_speed * dt / max(dp))
            f_r = 1.0 if max(da) == 0 else min(1.0, scale * self.max_angular_speed * dt / max(da))
            self.poses = np.array([[p[0] + f_p * (r[0] - p[0]), p[1] + f_p * (r[1] - p[1]), p[2] + f_p * (r[2] - p[2]),
                                    *_slerp_row(p[3:], r[3:], f_r)] for p, r in zip(poses, target)])
            self.mode = TRACKING
        else:
            since = np.inf if self.last_valid_time is None else t - self.last_valid_time
            if self.last_valid_time is None:
                self.mode = WAITING
            elif since <= self.hold_timeout:
                self.mode = HOLDING
            else:
                self.ramp = max(0.0, self.ramp - dt / self.stop_duration)
                self.mode = STOPPING if self.ramp > 0 else STOPPED
        since = np.inf if self.last_valid_time is None else t - self.last_valid_time
        return FilterOutput(t, self.poses.copy(), accepted is not None, self.mode, float(_smoothstep(self.ramp)),
                            float(since), rejected)
