"""One box pose per tick from both tracked hands: a gated, weighted mean on SE(3) and a constant-velocity filter.

The person holds one rigid box with two hands, so the two tracked hands are
two measurements of one pose.  Each hand ``k`` with its grasp ``X_B,k`` on
the box implies a box pose ``X_WB,k = X_W,k X_B,k^-1``; this module fuses
them into one box pose per tick, and the robot's two palms are both derived
from that one pose (eq. 9), so whatever the tracking noise does, the chain the
robot commands stays closed.

Per-hand confidences, from what the tracker reports
(:class:`~drake_lfd.perception.observation.HandObservation`):

* ArUco (``reprojection_px``): position and rotation standard deviations
  grow linearly with the marker's RMS reprojection error,
  ``sigma = sigma_0 (1 + e / e_scale)``;
* keypoints (``keypoint_confidence``, ``depth_m``): a wrist's position
  deviation is the pixel noise deprojected at its depth and the depth noise
  of a stereo camera (growing with the square of the depth), divided by the
  keypoint's confidence; a wrist without a valid depth is not a measurement.

The implied box position of a hand also carries its orientation error times
the lever from the hand to the box centre.  Weights are inverse variances:
the fused position is ``sum w_k p_k / sum w_k``, the fused rotation the
weighted Karcher mean (tangent-space mean, iterated), and the fused
measurement's variance ``1 / sum w_k``.

Keypoints give positions only.  The box orientation is then derived from
the two wrists (:func:`box_rotation_from_wrists`): the nominal box rotation
turned by the smallest rotation that takes the grasps' left-to-right
direction onto the measured wrist-to-wrist direction (their 3-D positions,
depths included).  That recovers the box's yaw and roll; a turn about the
wrist-to-wrist axis itself (the box's pitch, for hands on its sides) moves
neither wrist, is not observable and stays the nominal one.  Its deviation is
the two wrists' position deviations over their distance.  With one wrist
only, the orientation is the prediction's and the wrist updates the position.

Gate.  Two hands whose implied box poses differ by more than
``gate_distance`` or ``gate_angle`` disagree: the one that agrees with the
constant-velocity prediction is used (the other is dropped, and the estimate
says which and why); if neither or no prediction does, the tick has no
measurement.  Hands that disagree for longer than ``disagreement_timeout``
stop the estimate (``valid`` false, the reason given) until they agree again.
A single hand is used when it agrees with the prediction; starting (and
restarting after a gap longer than the prediction horizon) needs both hands,
agreeing: one hand alone cannot check the grasp it implies.

Filter.  A constant-velocity Kalman filter per axis (position, and the
world-frame rotation vector), measurement variance from the fused confidence,
white-acceleration process noise.  Through gaps of up to
``prediction_horizon`` it predicts at constant velocity (``valid``, mode
``predicted``); after that the estimate is held and invalid, and the safety
filter downstream holds, stops and resumes on it.  Its velocity is what the
approach's grasp via-point carries (a moving box is met moving with it).

Pure numpy (no Drake).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import yaml

from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception import scalar_se3 as ss
from drake_lfd.perception.observation import HandObservation
from drake_lfd.se3 import exp_map, log_map, quat_conjugate, quat_multiply, quat_rotate

IDENTITY_POSE7 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])
_Q_IDENTITY = IDENTITY_POSE7[3:]
_Q_ID_T = (0.0, 0.0, 0.0, 1.0)
_IDENTITY2 = np.tile(IDENTITY_POSE7, (2, 1))
HANDS = ("left", "right")

#: modes of a :class:`FusedBox`
WAITING, BOTH, LEFT, RIGHT, PREDICTED, LOST, DISAGREE = (
    "waiting", "both", "left only", "right only", "predicted", "lost", "disagree")


def default_fusion_path() -> Path:
    """``models/perception/hand_fusion.yaml``."""
    return Path(__file__).resolve().parents[2] / "models" / "perception" / "hand_fusion.yaml"


@dataclass(frozen=True)
class FusionSettings:
    """Gates, prediction horizon, confidences and filter noise of :class:`BoxPoseFusion` (SI units, angles in rad).

    See ``models/perception/hand_fusion.yaml`` for what each one means; the
    YAML gives angles in degrees (keys ending in ``_deg``).
    """

    gate_distance: float = 0.04
    gate_angle: float = np.deg2rad(15.0)
    disagreement_timeout: float = 0.3
    prediction_horizon: float = 0.2
    aruco_position_sigma: float = 0.003
    aruco_rotation_sigma: float = np.deg2rad(2.0)
    aruco_reprojection_scale_px: float = 0.5
    keypoint_pixel_sigma_px: float = 1.5
    keypoint_depth_sigma_at_1m: float = 0.004
    acceleration_sigma: float = 0.2
    angular_acceleration_sigma: float = 0.4
    initial_speed_sigma: float = 0.3
    initial_angular_speed_sigma: float = 0.5
    approach_lead: float = 0.5
    max_gain: float = 0.3

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float, np.floating)) and np.isfinite(v) and v > 0):
                raise DrakeLfdError(f"{f.name}: expected a positive finite number, got {v!r}")

    @classmethod
    def from_dict(cls, d: dict, where: str = "fusion settings") -> "FusionSettings":
        """From a mapping with the field names (angles as ``<name>_deg`` in degrees)."""
        if not isinstance(d, dict):
            raise DrakeLfdError(f"{where}: expected a mapping of settings, got {type(d).__name__}")
        names = {f.name for f in fields(cls)}
        kw = {}
        for key, v in d.items():
            name = key[:-4] if key.endswith("_deg") else key
            if name not in names:
                raise DrakeLfdError(f"{where}: unknown setting {key!r}; known: {sorted(names)}")
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise DrakeLfdError(f"{where}: {key} must be a number, got {v!r}") from None
            kw[name] = np.deg2rad(v) if key.endswith("_deg") else v
        return cls(**kw)


def load_fusion_settings(path=None) -> FusionSettings:
    """The ``fusion:`` block of a perception YAML (``models/perception/hand_fusion.yaml`` if None)."""
    path = Path(path) if path is not None else default_fusion_path()
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise DrakeLfdError(f"fusion: settings file {str(path)!r} does not exist") from None
    except (OSError, yaml.YAMLError) as err:
        raise DrakeLfdError(f"fusion: cannot read {str(path)!r}: {err}") from None
    if not isinstance(data, dict) or "fusion" not in data:
        raise DrakeLfdError(f"fusion: {str(path)!r} has no 'fusion:' block")
    return FusionSettings.from_dict(data["fusion"], f"fusion ({path.name})")


# --------------------------------------------------------------------------- SE(3) helpers

def _rotvec(q, q_ref) -> np.ndarray:
    """Rotation vectors of ``q_ref^-1 q`` (the body frame of q_ref), rows (N, 3) for q (N, 4) or (3,) for (4,)."""
    return log_map(np.asarray(q, float), np.asarray(q_ref, float))


def _exp(v, q_ref) -> np.ndarray:
    """``q_ref exp(v)`` (4,) for one rotation vector v (3,)."""
    return exp_map(np.asarray(v, float), np.asarray(q_ref, float))


def _angle(q_a, q_b) -> float:
    # One pair, on floats (bitwise the numpy path's, see drake_lfd.perception.scalar_se3).
    return ss.norm3(ss.log_map(np.asarray(q_b, float).tolist(), np.asarray(q_a, float).tolist()))


def weighted_mean_pose7(poses, w_position, w_rotation, iterations: int = 4) -> np.ndarray:
    """Weighted mean (7,) of pose7 rows (K, 7): positions by ``w_position``, rotations by ``w_rotation``.

    The rotation is the weighted Karcher mean: the tangent-space mean around
    the current estimate, iterated (from the heaviest rotation).  Weights must
    be non-negative with a positive sum (for the rotation, unless every
    rotation weight is zero: then the heaviest position's rotation is kept).
    """
    P = np.asarray(poses, float).reshape(-1, 7)
    wp = np.asarray(w_position, float).reshape(-1)
    wr = np.asarray(w_rotation, float).reshape(-1)
    if wp.shape != (P.shape[0],) or wr.shape != (P.shape[0],):
        raise DrakeLfdError(f"w_position, w_rotation: expected {P.shape[0]} weights each, got {wp.size} and {wr.size}")
    if np.any(wp < 0) or np.any(wr < 0) or not wp.sum() > 0 or not np.all(np.isfinite(np.r_[wp, wr])):
        raise DrakeLfdError("w_position, w_rotation: expected finite non-negative weights, positions' sum positive")
    return _weighted_mean_pose7(P, wp, wr, iterations)


def _weighted_mean_pose7(P, wp, wr, iterations: int = 4) -> np.ndarray:
    """:func:`weighted_mean_pose7` on checked arrays (the fusion's own weights: finite, non-negative)."""
    p = (wp[:, None] * P[:, :3]).sum(axis=0) / wp.sum()
    if not wr.sum() > 0:
        return np.concatenate([p, P[int(np.argmax(wp)), 3:]])
    wn = wr / wr.sum()
    if P.shape[0] == 2:
        # Two rotations: their weighted Karcher mean is the point at the weight's share along the geodesic.
        q0, q1 = P[0, 3:].tolist(), P[1, 3:].tolist()
        w1 = float(wn[1])
        v = ss.log_map(q1, q0)
        return np.concatenate([p, ss.exp_map((w1 * v[0], w1 * v[1], w1 * v[2]), q0)])
    q = P[int(np.argmax(wr)), 3:].copy()
    for _ in range(iterations):
        v = (wn[:, None] * _rotvec(P[:, 3:], q)).sum(axis=0)
        q = _exp(v, q)
        if np.linalg.norm(v) < 1e-15:
            break
    return np.concatenate([p, q])


def _swing(a, b):
    """Smallest rotation (quaternion) taking unit vector a onto unit vector b."""
    c = np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])
    d = float(a @ b)
    if d < -1.0 + 1e-12:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return np.r_[axis / np.linalg.norm(axis), 0.0]
    q = np.r_[c, 1.0 + d]
    return q / np.linalg.norm(q)


def box_rotation_from_wrists(p_left, p_right, X_B_hands, q_nominal) -> np.ndarray:
    """Box rotation (4,) from the two wrist positions in the world (3,) each.

    ``q_nominal`` turned (in the world) by the smallest rotation that takes
    the grasps' left-to-right direction (``X_B_hands`` (2, 7), box frame) as
    the nominal box holds it onto the measured left-to-right wrist direction.
    The turn about that direction is not observable and stays the nominal's.
    """
    X_B_hands = np.asarray(X_B_hands, float)
    d_B = X_B_hands[1, :3] - X_B_hands[0, :3]
    d_W = np.asarray(p_right, float) - np.asarray(p_left, float)
    if not (np.linalg.norm(d_B) > 1e-9 and np.linalg.norm(d_W) > 1e-9):
        raise DrakeLfdError("p_left, p_right: the wrists (or the grasps) coincide: no direction between them")
    q_nominal = np.asarray(q_nominal, float)
    a = quat_rotate(q_nominal, d_B / np.linalg.norm(d_B))
    q = quat_multiply(_swing(a, d_W / np.linalg.norm(d_W)), q_nominal)
    return q / np.linalg.norm(q)


# --------------------------------------------------------------------------- per-hand measurements

@dataclass
class HandBoxMeasurements:
    """The box poses the valid hands of one observation imply, with their standard deviations.

    ``poses`` (2, 7) (identity rows for invalid hands), ``valid`` (2,),
    ``sigma_position`` / ``sigma_rotation`` (2,) (inf for invalid hands; the
    rotation's inf also where a hand does not measure it), ``rotation_measured``
    (2,): whether the row's rotation is a measurement (else the reference's).
    """

    poses: np.ndarray
    valid: np.ndarray
    sigma_position: np.ndarray
    sigma_rotation: np.ndarray
    rotation_measured: np.ndarray


@dataclass
class FusedBox:
    """One tick of :class:`BoxPoseFusion`.

    Attributes
    ----------
    time : float
    pose : (7,) the box estimate in the world (finite, unit quaternion)
    twist : (6,) its linear (m/s) and angular (rad/s, world frame) velocity
    valid : bool
        Whether the estimate may lead the robot now (measured, or predicted
        within the horizon).
    mode : str
        ``waiting``, ``both``, ``left only``, ``right only``, ``predicted``,
        ``lost`` or ``disagree``.
    used : (2,) bool, which hands this tick's estimate used
    reason : str, why a hand was not used, or why the estimate is invalid ("" when both were used)
    disagreement : (2,) distance (m) and angle (rad) between the two hands' implied box poses (nan unless both seen)
    sigma : (2,) position and rotation deviation of this tick's fused measurement (nan without one)
    """

    time: float
    pose: np.ndarray
    twist: np.ndarray
    valid: bool
    mode: str
    used: np.ndarray = field(default_factory=lambda: np.zeros(2, bool))
    reason: str = ""
    disagreement: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    sigma: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))

    def __deepcopy__(self, memo):  # never mutated once made: Drake's value copies need not copy it
        return self


class _CV:
    """Constant-velocity Kalman filter shared by the axes of one group (isotropic covariance, 2x2)."""

    def __init__(self, accel_sigma: float):
        self.qa = float(accel_sigma) ** 2
        self.P = np.zeros((2, 2))
        self._fq = (None, None, None)  # (dt, F, Q) of the last prediction: the tick's dt repeats

    def predict(self, dt: float):
        if self._fq[0] != dt:
            self._fq = (dt, np.array([[1.0, dt], [0.0, 1.0]]),
                        self.qa * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]]))
        _, F, Q = self._fq
        self.P = F @ self.P @ F.T + Q

    def gain(self, r_var: float, k_max: float = 1.0) -> tuple[float, float]:
        """The update's gain (value, rate) for a measurement of variance r_var, its value share held to ``k_max``
        (the covariance then follows the gain actually used: Joseph form)."""
        # On floats: the array expressions' own elementwise operations (P[:, 0] / s, k * (k_max / k[0])).
        (p00, _), (p10, _) = self.P.tolist()
        r = float(r_var)
        s = p00 + r
        k0, k1 = p00 / s, p10 / s
        if k0 > k_max:
            f = k_max / k0
            k0, k1 = k0 * f, k1 * f
        # eye(2) - outer(k, e_0) and r_var outer(k, k), their elements written out (the same products and
        # differences); the matrix products stay numpy's.
        A = np.array([[1.0 - k0 * 1.0, 0.0 - k0 * 0.0], [0.0 - k1 * 1.0, 1.0 - k1 * 0.0]])
        self.P = A @ self.P @ A.T + np.array([[r * (k0 * k0), r * (k0 * k1)], [r * (k1 * k0), r * (k1 * k1)]])
        return k0, k1


class BoxPoseFusion:
    """Both tracked hands -> one box pose per tick (see the module docstring).

    Parameters
    ----------
    X_B_hands : (2, 7)
        The left and right hand's grasp (the tracked frame: marker or wrist) in the box frame.
    settings : FusionSettings, optional
    q_nominal : (4,), optional
        The box rotation as presented (the unobservable turn about the
        wrists' axis of a keypoint source); identity if omitted.
    focal_px : float
        The camera's focal length, px (keypoint pixel noise -> metres).
    """

    def __init__(self, X_B_hands, settings: FusionSettings | None = None, q_nominal=None, focal_px: float = 554.0):
        X = np.asarray(X_B_hands, float)
        if X.shape != (2, 7) or not np.all(np.isfinite(X)):
            raise DrakeLfdError(f"X_B_hands: expected finite pose7 rows (2, 7), got shape {X.shape}")
        n = np.linalg.norm(X[:, 3:], axis=1)
        if np.any(np.abs(n - 1.0) > 1e-6):
            raise DrakeLfdError("X_B_hands: quaternions must be unit")
        self.X_B_hands = X
        self._X_hands_B = np.concatenate([-quat_rotate(quat_conjugate(X[:, 3:]), X[:, :3]), quat_conjugate(X[:, 3:])], axis=1)
        self.lever = np.linalg.norm(X[:, :3], axis=1)  # hand -> box centre, m
        self._lever_t = self.lever.tolist()
        self._X_hands_B_t = [tuple(r) for r in self._X_hands_B.tolist()]
        self.settings = settings or FusionSettings()
        if not isinstance(self.settings, FusionSettings):
            raise DrakeLfdError(f"settings: expected FusionSettings, got {type(settings).__name__}")
        q = np.array([0.0, 0.0, 0.0, 1.0]) if q_nominal is None else np.asarray(q_nominal, float)
        if q.shape != (4,) or abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise DrakeLfdError(f"q_nominal: expected a unit quaternion (4,), got {q!r}")
        self.q_nominal = q
        if not (np.isfinite(focal_px) and focal_px > 0):
            raise DrakeLfdError(f"focal_px: expected a positive focal length in px, got {focal_px!r}")
        self.focal_px = float(focal_px)
        self.reset()

    def reset(self):
        self.time = None
        self.pose = None            # (7,) estimate, None before the first fix
        self.twist = np.zeros(6)
        self.last_update = None     # time of the last measurement update
        self.last_rotation_update = None  # ... of the last one that measured the rotation
        self._pos = _CV(self.settings.acceleration_sigma)
        self._rot = _CV(self.settings.angular_acceleration_sigma)
        self._disagree_since = None
        self._prediction = None  # (key of the estimate and time it was made from, the prediction (7,))
        self.history = []

    # ---- measurements

    def hand_sigmas(self, obs: HandObservation) -> tuple[np.ndarray, np.ndarray]:
        """Per-hand position and rotation standard deviations of the *hand* (2,) each, inf for invalid hands."""
        s = self.settings
        sp, sr = np.array([np.inf, np.inf]), np.array([np.inf, np.inf])
        for k in range(2):
            if not obs.valid[k]:
                continue
            if obs.has_orientation:
                e = obs.reprojection_px[k] if obs.reprojection_px is not None else 0.0
                e = 0.0 if not math.isfinite(e) else max(float(e), 0.0)
                f = 1.0 + e / s.aruco_reprojection_scale_px
                sp[k], sr[k] = s.aruco_position_sigma * f, s.aruco_rotation_sigma * f
            else:
                c = obs.keypoint_confidence[k] if obs.keypoint_confidence is not None else 1.0
                z = obs.depth_m[k] if obs.depth_m is not None else 1.0
                if not (math.isfinite(c) and c > 0 and math.isfinite(z) and z > 0):
                    continue  # a keypoint without a confidence or a depth is no measurement
                lateral = s.keypoint_pixel_sigma_px * z / self.focal_px
                sp[k] = np.hypot(lateral, s.keypoint_depth_sigma_at_1m * z * z) / c
        return sp, sr

    def implied(self, obs: HandObservation, q_reference=None) -> HandBoxMeasurements:
        """The box poses the observation's valid hands imply (see :class:`HandBoxMeasurements`).

        Keypoints: with both wrists valid the rotation comes from them
        (:func:`box_rotation_from_wrists`); with one, from ``q_reference``
        (the prediction; the nominal if None), and it is not a measurement.
        """
        if obs.has_orientation:
            return self._implied_aruco(obs)
        sp, sr = self.hand_sigmas(obs)
        valid = np.isfinite(sp)
        poses = _IDENTITY2.copy()
        measured = np.zeros(2, bool)
        q_ref = self.q_nominal if q_reference is None else np.asarray(q_reference, float)
        sr_box = np.array([np.inf, np.inf])
        if valid.all():
            q = box_rotation_from_wrists(obs.poses[0, :3], obs.poses[1, :3], self.X_B_hands, self.q_nominal)
            base = np.linalg.norm(obs.poses[1, :3] - obs.poses[0, :3])
            sr_box[:] = np.hypot(sp[0], sp[1]) / base
            measured[:] = True
        else:
            q = q_ref
        for k in np.flatnonzero(valid):
            poses[k] = np.concatenate([obs.poses[k, :3] - quat_rotate(q, self.X_B_hands[k, :3]), q])
        # The rotation's error moves the implied centre by the lever; with a held rotation it is not counted
        # (it is the prediction's, and it moves both hands' implied centres alike).
        sp_box = np.where(measured, np.sqrt(sp ** 2 + (self.lever * np.where(measured, sr_box, 0.0)) ** 2), sp)
        return HandBoxMeasurements(poses, valid, np.where(valid, sp_box, np.inf), sr_box, measured)

    def _implied_aruco(self, obs: HandObservation) -> HandBoxMeasurements:
        """:meth:`implied` of an observation with orientations (markers), one hand at a time on floats: the
        array expressions' elementwise operations (:meth:`hand_sigmas`, then ``sqrt(sp ** 2 + (lever sr) ** 2)``)."""
        st = self.settings
        seen = np.asarray(obs.valid).tolist()
        reproj = np.asarray(obs.reprojection_px, float).tolist() if obs.reprojection_px is not None else (0.0, 0.0)
        poses, sp_box, sr_box = _IDENTITY2.copy(), [math.inf, math.inf], [math.inf, math.inf]
        valid = [False, False]
        for k in range(2):
            if not seen[k]:
                continue
            e = reproj[k]
            e = 0.0 if not math.isfinite(e) else max(e, 0.0)
            f = 1.0 + e / st.aruco_reprojection_scale_px
            sp, sr = st.aruco_position_sigma * f, st.aruco_rotation_sigma * f
            if not math.isfinite(sp):
                continue  # (an absurd reprojection error) no measurement, as hand_sigmas' inf says
            valid[k] = True
            lr = self._lever_t[k] * sr
            sp_box[k], sr_box[k] = math.sqrt(sp * sp + lr * lr), sr
            poses[k] = ss.compose_pose7(obs.poses[k].tolist(), self._X_hands_B_t[k])  # the hand's box
        v = np.array(valid, bool)
        return HandBoxMeasurements(poses, v, np.array(sp_box), np.array(sr_box), v.copy())

    # ---- the filter

    def predicted(self, t: float):
        """The constant-velocity prediction (7,) at ``t``, or None (no fix yet, or beyond the horizon)."""
        if self.pose is None or self.last_update is None or not self._within_horizon(t):
            return None
        return self._constant_velocity(t).copy()

    def _constant_velocity(self, t: float) -> np.ndarray:
        """The estimate moved to ``t`` at its velocity (7,); a tick asks twice (the gate, then the update), so
        the one made last for this estimate and time is reused (a read-only array)."""
        key = (t, self.time, self.pose.tobytes(), self.twist.tobytes())
        if self._prediction is None or self._prediction[0] != key:
            dt = t - self.time
            # On floats: pose[:3] + twist[:3] * dt, and _world_turn(twist[3:] * dt, pose[3:]), elementwise.
            x, y, z, *q = self.pose.tolist()
            vx, vy, vz, wx, wy, wz = self.twist.tolist()
            pose = np.array([x + vx * dt, y + vy * dt, z + vz * dt,
                             *ss.unit4(ss.quat_multiply(ss.exp_map((wx * dt, wy * dt, wz * dt), _Q_ID_T), q))])
            pose.flags.writeable = False
            self._prediction = (key, pose)
        return self._prediction[1]

    def _within_horizon(self, t: float) -> bool:
        # The older of the last update and the last one that measured the rotation: a keypoint source's one
        # wrist keeps the position current, not the orientation.  Tick times are multiples of 1/30 s in
        # floating point: a gap of exactly the horizon counts as within.
        last = self.last_update if self.last_rotation_update is None else min(self.last_update,
                                                                             self.last_rotation_update)
        return t - last <= self.settings.prediction_horizon + 1e-9

    def _gated(self, m: HandBoxMeasurements, k: int, pred) -> tuple[bool, str]:
        """Whether hand k's implied pose agrees with the prediction, and if not why."""
        s = self.settings
        d = ss.norm3((m.poses[k, :3] - pred[:3]).tolist())
        a = (_angle(m.poses[k, 3:], pred[3:])) if m.rotation_measured[k] else 0.0
        if d <= s.gate_distance and a <= s.gate_angle:
            return True, ""
        return False, (f"{HANDS[k]} hand's box is {d * 100:.1f} cm / {np.rad2deg(a):.1f} deg from the prediction "
                       f"(gate {s.gate_distance * 100:.1f} cm / {np.rad2deg(s.gate_angle):.1f} deg)")

    def step(self, obs: HandObservation) -> FusedBox:
        """Advance to the observation's time with its hands; returns this tick's :class:`FusedBox`."""
        return self.step_at(obs.time, obs)

    def step_at(self, t: float, obs: HandObservation) -> FusedBox:
        """Advance to time ``t`` (the tick) with the observation ``obs`` (its hands count if valid)."""
        t = float(t)
        if not math.isfinite(t):
            raise DrakeLfdError("t: time must be finite")
        if self.time is not None and t < self.time - 1e-12:
            raise DrakeLfdError(f"t: time went backwards ({t} after {self.time})")
        if not isinstance(obs, HandObservation):
            raise DrakeLfdError(f"obs: expected a HandObservation, got {type(obs).__name__}")
        s = self.settings
        pred = self.predicted(t)
        m = self.implied(obs, None if pred is None else pred[3:])
        # The two hands' flags as Python bools (numpy's calls on two values cost more than the logic).
        mv = m.valid.tolist()
        if pred is None and self.pose is not None and not obs.has_orientation and sum(mv) == 1:
            m = self.implied(obs, self.pose[3:])
            mv = m.valid.tolist()
        disagreement = [np.nan, np.nan]
        use = list(mv)
        reasons = [f"{HANDS[k]} hand {obs.reason[k] or 'not seen'}" for k in range(2) if not mv[k]]
        stop_reason = ""
        if mv[0] and mv[1]:
            P = m.poses.tolist()
            d = ss.norm3((P[0][0] - P[1][0], P[0][1] - P[1][1], P[0][2] - P[1][2]))
            a = ss.norm3(ss.log_map(P[1][3:], P[0][3:]))  # _angle(P[0, 3:], P[1, 3:])
            disagreement = [d, a]
            if d <= s.gate_distance and a <= s.gate_angle:
                self._disagree_since = None
            else:
                self._disagree_since = t if self._disagree_since is None else self._disagree_since
                what = (f"the hands' boxes disagree by {d * 100:.1f} cm / {np.rad2deg(a):.1f} deg "
                        f"(gate {s.gate_distance * 100:.1f} cm / {np.rad2deg(s.gate_angle):.1f} deg)")
                if t - self._disagree_since > s.disagreement_timeout:
                    use = [False, False]
                    stop_reason = f"{what} for {t - self._disagree_since:.2f} s > {s.disagreement_timeout} s: stop"
                elif pred is None:
                    use = [False, False]
                    reasons.append(f"{what} and there is no prediction to choose by")
                else:
                    # Each hand alone, against the prediction (a keypoint hand with the predicted rotation).
                    solo = m if obs.has_orientation else self.implied(_one_hand(obs, 0), pred[3:])
                    solo_r = m if obs.has_orientation else self.implied(_one_hand(obs, 1), pred[3:])
                    ok0, why0 = self._gated(solo, 0, pred)
                    ok1, why1 = self._gated(solo_r, 1, pred)
                    if ok0 and ok1:  # both near the prediction, not near each other: the nearer one
                        e = [np.linalg.norm(solo.poses[0, :3] - pred[:3]), np.linalg.norm(solo_r.poses[1, :3] - pred[:3])]
                        ok0, ok1 = e[0] <= e[1], e[1] < e[0]
                    use = [bool(ok0), bool(ok1)]
                    if not obs.has_orientation and (ok0 or ok1):
                        m = solo if ok0 else solo_r
                    reasons.append(what)
                    reasons += [w for w in (why0, why1) if w]
        else:
            # A disagreement is cleared only by the two hands agreeing, not by a frame that misses one.
            if (mv[0] or mv[1]) and pred is not None:
                k = mv.index(True)
                ok, why = self._gated(m, k, pred)
                if not ok:
                    use[k] = False
                    reasons.append(why)
        restart = pred is None
        rm = m.rotation_measured.tolist()
        if (use[0] or use[1]) and not restart and not ((use[0] and rm[0]) or (use[1] and rm[1])) \
                and not self._within_horizon(t):
            # One wrist: positions only.  Its orientation is the prediction's, and no longer than the
            # prediction horizon (a box turning meanwhile would be followed a horizon late, then corrected
            # all at once).
            use = [False, False]
            reasons.append(f"no orientation measured for {t - self.last_rotation_update:.2f} s "
                           f"> {s.prediction_horizon} s (one wrist gives a position only)")
            pred = self.predicted(t)
        if (use[0] or use[1]) and restart and not (use[0] and use[1]):
            use = [False, False]
            reasons.append("one hand alone does not start the estimate: it needs both hands, agreeing")
        if use[0] or use[1]:
            out = self._update(t, m, use, restart)
            mode = BOTH if use[0] and use[1] else (LEFT if use[0] else RIGHT)
            valid = True
        else:
            self._advance(t)
            out = (np.array([np.nan, np.nan]),)
            if stop_reason:
                mode, valid = DISAGREE, False
                reasons = [stop_reason]
            elif self.pose is None:
                mode, valid = WAITING, False
            elif pred is not None:
                mode, valid = PREDICTED, True
            else:
                mode, valid = LOST, False
        pose = IDENTITY_POSE7.copy() if self.pose is None else self.pose.copy()
        twist = self.twist.copy() if mode != LOST and mode != DISAGREE and mode != WAITING else np.zeros(6)
        res = FusedBox(t, pose, twist, valid, mode, np.array(use, bool), "; ".join(reasons), np.array(disagreement),
                       out[0])
        self.history.append(res)
        return res

    def _advance(self, t: float):
        """Move the estimate to t at constant velocity (within the horizon) or hold it."""
        if self.pose is not None and self.time is not None:
            dt = t - self.time
            if self.last_update is not None and self._within_horizon(t) and dt > 0:
                self.pose = self._constant_velocity(t).copy()
                self._pos.predict(dt)
                self._rot.predict(dt)
            elif self.last_update is not None and not self._within_horizon(t):
                self.twist = np.zeros(6)  # held: a stale velocity is not extrapolated, nor handed on
        self.time = t

    def _update(self, t: float, m: HandBoxMeasurements, use, restart: bool):
        # Two hands: the weights, their sums (two terms: any order is the same sum) and the corrections on
        # floats, the array expressions' elementwise operations; the filters' matrix products stay numpy's.
        u, measured = np.asarray(use, bool).tolist(), m.rotation_measured.tolist()
        wp = [1.0 / (sg * sg) if uk else 0.0 for sg, uk in zip(m.sigma_position.tolist(), u)]
        wr = [1.0 / (sg * sg) if (uk and mk and math.isfinite(sg)) else 0.0
              for sg, uk, mk in zip(m.sigma_rotation.tolist(), u, measured)]
        sum_p, sum_r = wp[0] + wp[1], wr[0] + wr[1]
        # The weights are made here (non-negative, the positions' sum positive); finite unless a confidence is
        # absurd, which the validating mean then refuses.
        if math.isfinite(sum_p + sum_r):
            z = _weighted_mean_pose7_2(m.poses.tolist(), wp, wr, sum_p, sum_r)
        else:
            z = weighted_mean_pose7(m.poses, np.array(wp), np.array(wr)).tolist()
        var_p = 1.0 / sum_p
        var_r = 1.0 / sum_r if sum_r > 0 else math.inf
        s = self.settings
        if self.pose is None:
            self.pose = np.array(z)
            if not math.isfinite(var_r):  # never measured: the nominal rotation
                self.pose[3:] = self.q_nominal
            self.twist = np.zeros(6)
            self._pos.P = np.diag([var_p, s.initial_speed_sigma ** 2])
            self._rot.P = np.diag([var_r if math.isfinite(var_r) else s.gate_angle ** 2,
                                   s.initial_angular_speed_sigma ** 2])
        else:
            if restart:
                # After a gap beyond the horizon: the held estimate is no prediction (its velocity is gone, its
                # variance that of a gate), so the estimate converges on the hands at the capped gain over a few
                # ticks instead of jumping to them in one (which made the palms jump and the IK lag).
                self.twist = np.zeros(6)
                self.time = t
                self._pos.P = np.diag([s.gate_distance ** 2, s.initial_speed_sigma ** 2])
                self._rot.P = np.diag([s.gate_angle ** 2, s.initial_angular_speed_sigma ** 2])
            self._advance(t)
            k0, k1 = self._pos.gain(var_p, s.max_gain)
            pose, twist = self.pose.tolist(), self.twist.tolist()
            r = [z[0] - pose[0], z[1] - pose[1], z[2] - pose[2]]
            pose[:3] = [pose[0] + k0 * r[0], pose[1] + k0 * r[1], pose[2] + k0 * r[2]]
            twist[:3] = [twist[0] + k1 * r[0], twist[1] + k1 * r[1], twist[2] + k1 * r[2]]
            if math.isfinite(var_r):
                k0, k1 = self._rot.gain(var_r, s.max_gain)
                q = pose[3:]
                r = ss.log_map(z[3:], q)  # body frame of the estimate ...
                r = ss.quat_rotate(q, r)  # ... turned into the world frame
                pose[3:] = ss.unit4(ss.quat_multiply(ss.exp_map((k0 * r[0], k0 * r[1], k0 * r[2]), _Q_ID_T), q))
                twist[3:] = [twist[3] + k1 * r[0], twist[4] + k1 * r[1], twist[5] + k1 * r[2]]
            self.pose, self.twist = np.array(pose), np.array(twist)
        self.time = t
        self.last_update = t
        if math.isfinite(var_r):
            self.last_rotation_update = t
        return (np.array([math.sqrt(var_p), math.sqrt(var_r)]),)


def _weighted_mean_pose7_2(P, wp, wr, sum_p, sum_r) -> list:
    """:func:`_weighted_mean_pose7` of two rows (lists of 7) with their weights (two each) and their sums, on
    floats (the same elementwise operations; two-term sums)."""
    p = [(wp[0] * P[0][i] + wp[1] * P[1][i]) / sum_p for i in range(3)]
    if not sum_r > 0:
        return p + P[0 if wp[0] >= wp[1] else 1][3:]  # np.argmax: the first maximum
    q0 = P[0][3:]
    w1 = wr[1] / sum_r
    v = ss.log_map(P[1][3:], q0)
    return p + list(ss.exp_map((w1 * v[0], w1 * v[1], w1 * v[2]), q0))


def _world_turn(rotvec_world, q):
    """``exp(rotvec_world) * q``: q turned about a world-frame rotation vector (4,), on floats."""
    v = rotvec_world.tolist() if isinstance(rotvec_world, np.ndarray) else rotvec_world
    q = q.tolist() if isinstance(q, np.ndarray) else q
    return np.array(ss.unit4(ss.quat_multiply(ss.exp_map(v, _Q_ID_T), q)))


def _one_hand(obs: HandObservation, k: int) -> HandObservation:
    valid = np.zeros(2, bool)
    valid[k] = obs.valid[k]
    return HandObservation(obs.time, obs.poses, valid, obs.has_orientation, obs.frame, obs.reason,
                           obs.reprojection_px, obs.keypoint_confidence, obs.depth_m)


def velocity_at(pose, twist, point_pose) -> np.ndarray:
    """Linear and angular velocity (6,) of a frame rigidly attached to a body moving with ``twist`` at ``pose``.

    ``v_point = v + w x (p_point - p_body)``, ``w`` the same (world frame).
    """
    pose, twist, point_pose = (np.asarray(a, float) for a in (pose, twist, point_pose))
    w, r = twist[3:].tolist(), (point_pose[:3] - pose[:3]).tolist()
    # np.cross's arithmetic, written out (one vector: its call costs more than the product)
    return np.concatenate([twist[:3] + np.array([w[1] * r[2] - w[2] * r[1], w[2] * r[0] - w[0] * r[2],
                                                  w[0] * r[1] - w[1] * r[0]]), twist[3:]])
