"""Synthetic human-hand input: a person carrying a box with the robot, seen by ADAM's head camera.

A person stands in front of ADAM and holds the far end of a box whose near end
the robot holds.  The box moves like a carried object (minimum-jerk moves
between a few key poses: a lift, a turn to each side, height changes, plus a
slow sway), and the two hands are rigidly attached to it, so the hand-to-hand
transform is constant (the closed chain of eq. 9).  From that motion this
module writes

* the true hand and box poses (``truth_left.csv``, ``truth_right.csv``,
  ``truth_box.csv``; ``x,y,z,qx,qy,qz,qw,time`` in the world frame),
* a video (640 x 480, 30 fps, ``cv2.VideoWriter``) with an ArUco marker on
  the back of each hand, degraded by blur, noise, partial occlusions (an
  object passing over a marker) and dropped (black) frames,
* a keypoint file (COCO-17, as YOLO-pose gives it: pixel x, y and confidence
  per keypoint; wrists are 9 (left) and 10 (right)) with a depth per keypoint
  (z in the camera frame, NaN where the depth image has a hole),
* ``frames.csv`` (per frame: dropped, occluded_left, occluded_right) and
  ``synth.json`` (the parameters, marker ids and size, grasp transforms).

"Left" and "right" are the person's.  The person faces the robot (-x), so
their left hand is on the robot's right (world -y).
"""

from __future__ import annotations

import csv
import json
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception.aruco import aruco_dictionary
from drake_lfd.perception.camera import CameraModel, load_camera
from drake_lfd.se3 import compose_pose7, matrix_to_pose7, pose7_to_matrix

#: COCO-17 keypoint names, in YOLO-pose order.
COCO_KEYPOINTS = ("nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
                  "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
                  "left_knee", "right_knee", "left_ankle", "right_ankle")
LEFT_WRIST, RIGHT_WRIST = 9, 10

@dataclass
class SynthConfig:
    """Parameters of a synthetic sequence (all seeded by ``seed``).

    Attributes
    ----------
    duration, fps : float
        Length (s) and frame rate (Hz) of the sequence.
    seed : int
    box_size : (3,) float
        Box extent (x toward the person, y across, z up), m.
    box_center : (3,) float
        Nominal box centre in the world, m (where ADAM's palms reach the
        box's near end and the head camera sees the hands).
    hold_start : float
        Seconds the person stands still before the carry begins (time for
        the robot to reach the box).
    marker_length : float
        Side of each ArUco marker's black square, m.
    marker_ids : (2,) int
        Marker ids on the left and right hand.
    dictionary : str
        ``cv2.aruco`` dictionary name.
    marker_tilt_deg : float
        How far the back of each hand (the marker normal) leans from straight
        up toward the robot, so the head camera sees the markers.
    drop_fraction : float
        Fraction of frames dropped (written black; no keypoints).
    occlusion_fraction : float
        Fraction of frames in which at least one marker is partly covered by
        short occlusions (3-12 frames each; the long occlusion comes on top).
    long_occlusion : float
        Length (s) of one occlusion of both hands in the middle of the
        sequence (0: none); long enough to make the follower stop.
    long_occlusion_at : float
        Start time (s) of the long occlusion; negative (default): centred.
    blur_sigma : float
        Gaussian blur of the rendered image, px.
    noise_sigma : float
        Gaussian pixel noise, grey levels.
    keypoint_sigma_px, depth_sigma_m : float
        Noise of keypoint pixels and depths.
    depth_hole_fraction : float
        Fraction of visible keypoints whose depth is NaN (holes in the depth image).
    """

    duration: float = 6.0
    fps: float = 30.0
    seed: int = 0
    box_size: tuple = (0.40, 0.20, 0.12)
    box_center: tuple = (0.52, 0.0, 0.76)
    hold_start: float = 0.6
    marker_length: float = 0.08
    marker_ids: tuple = (0, 1)
    dictionary: str = "DICT_4X4_50"
    marker_tilt_deg: float = 40.0
    drop_fraction: float = 0.1
    occlusion_fraction: float = 0.1
    long_occlusion: float = 0.0
    long_occlusion_at: float = -1.0
    blur_sigma: float = 0.8
    noise_sigma: float = 3.0
    keypoint_sigma_px: float = 1.5
    depth_sigma_m: float = 0.004
    depth_hole_fraction: float = 0.03

    def __post_init__(self):
        for key in ("duration", "fps", "marker_length"):
            if not float(getattr(self, key)) > 0:
                raise DrakeLfdError(f"{key}: expected a positive number, got {getattr(self, key)!r}")
        for key in ("drop_fraction", "occlusion_fraction", "depth_hole_fraction"):
            v = float(getattr(self, key))
            if not 0.0 <= v < 1.0:
                raise DrakeLfdError(f"{key}: expected a fraction in [0, 1), got {v!r}")
        if self.drop_fraction + self.occlusion_fraction + self.long_occlusion / self.duration >= 0.8:
            raise DrakeLfdError("drop_fraction + occlusion_fraction + long_occlusion / duration: must leave at "
                                "least 20 % of the frames clean (sum < 0.8)")
        if not 0.0 <= float(self.hold_start) < float(self.duration):
            raise DrakeLfdError(f"hold_start: expected a value in [0, duration), got {self.hold_start!r}")
        for key in ("long_occlusion", "blur_sigma", "noise_sigma", "keypoint_sigma_px", "depth_sigma_m"):
            if not float(getattr(self, key)) >= 0:
                raise DrakeLfdError(f"{key}: expected a non-negative number, got {getattr(self, key)!r}")
        if len(self.marker_ids) != 2 or self.marker_ids[0] == self.marker_ids[1]:
            raise DrakeLfdError(f"marker_ids: expected two different ids, got {self.marker_ids!r}")
        aruco_dictionary(self.dictionary)

    @property
    def n_frames(self) -> int:
        return int(round(self.duration * self.fps))


# --------------------------------------------------------------------------- motion

def _min_jerk(tau):
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


#: Key poses of the carry: (fraction of the carry's time, dx, dy, dz, yaw deg, pitch deg)
#: relative to the nominal box pose: lift and turn left, lower and turn right, settle.
_KEYS = np.array([
    [0.00, 0.00, 0.00, 0.00, 0.0, 0.0],
    [0.28, 0.03, 0.05, 0.05, 18.0, -3.0],
    [0.58, -0.02, -0.05, -0.04, -15.0, 2.5],
    [0.83, 0.02, 0.02, 0.02, 6.0, 0.0],
    [1.00, 0.00, 0.00, 0.00, 0.0, 0.0],
])


@dataclass
class CarryMotion:
    """True poses of a carry, sampled at the frame times.

    Attributes
    ----------
    t : (N,) frame times, s
    box, left, right : (N, 7) pose7 rows in the world (box centre, hand markers)
    X_box_left, X_box_right : (7,) grasp poses of the hands in the box frame
    """

    t: np.ndarray
    box: np.ndarray
    left: np.ndarray
    right: np.ndarray
    X_box_left: np.ndarray
    X_box_right: np.ndarray


def hand_grasps(config: SynthConfig) -> tuple[np.ndarray, np.ndarray]:
    """Poses (7,) of the left and right hand markers in the box frame.

    The hands hold the far (+x) end of the box's sides; each marker's z axis
    (the back of the hand) leans ``marker_tilt_deg`` from up toward the robot,
    its y axis points away from the robot, so the camera sees it upright.
    """
    sx, sy, sz = config.box_size
    a = np.deg2rad(config.marker_tilt_deg)
    z = np.array([-np.sin(a), 0.0, np.cos(a)])
    y = np.array([np.cos(a), 0.0, np.sin(a)])
    R = np.stack([np.cross(y, z), y, z], axis=1)
    q = Rotation.from_matrix(R).as_quat()
    grip_x = 0.5 * sx - 0.05
    left = np.concatenate([[grip_x, -(0.5 * sy + 0.02), 0.0], q])
    right = np.concatenate([[grip_x, 0.5 * sy + 0.02, 0.0], q])
    return left, right


def carry_motion(config: SynthConfig) -> CarryMotion:
    """The box and hand trajectories of one carry (smooth, seeded)."""
    rng = np.random.default_rng(config.seed)
    n = config.n_frames
    t = np.arange(n) / config.fps
    # The person stands still for hold_start, then carries until the end.
    tau = np.clip((t - config.hold_start) / max(t[-1] - config.hold_start, 1e-9), 0.0, 1.0)
    keys = _KEYS.copy()
    # Seeded variation of the inner key poses, so seeds give different carries.
    keys[1:-1, 1:] *= rng.uniform(0.7, 1.2, size=(keys.shape[0] - 2, 5))
    offs = np.zeros((n, 5))
    for (t0, *k0), (t1, *k1) in zip(keys[:-1], keys[1:]):
        m = (tau >= t0) & (tau <= t1)
        s = _min_jerk((tau[m] - t0) / (t1 - t0))[:, None]
        offs[m] = np.asarray(k0) + s * (np.asarray(k1) - np.asarray(k0))
    # A slow sway (people do not hold still), a few mm and a degree.
    ph = rng.uniform(0, 2 * np.pi, size=5)
    amp = np.array([0.004, 0.005, 0.004, 1.0, 0.6])
    offs += amp * np.sin(2 * np.pi * np.outer(t, [0.35, 0.27, 0.41, 0.3, 0.23]) + ph)
    pos = np.asarray(config.box_center, float) + offs[:, :3]
    rot = Rotation.from_euler("ZY", offs[:, 3:5], degrees=True)
    box = np.concatenate([pos, rot.as_quat()], axis=1)
    gl, gr = hand_grasps(config)
    return CarryMotion(t, box, compose_pose7(box, gl), compose_pose7(box, gr), gl, gr)


def body_keypoints(motion: CarryMotion, config: SynthConfig) -> np.ndarray:
    """COCO-17 keypoints (N, 17, 3) in the world of the person carrying the box.

    The person stands 0.3 m beyond the box's far end, facing the robot and
    turning with the box; the wrists are the true hand positions.
    """
    n = motion.t.size
    X_WB = pose7_to_matrix(motion.box)
    # Person frame P: x toward the robot, y the person's left, z up, on the floor.
    X_BP = np.eye(4)
    X_BP[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    X_BP[:3, 3] = [0.5 * config.box_size[0] + 0.30, 0.0, 0.0]
    X_WP = X_WB @ X_BP
    X_WP[:, 2, 3] = 0.0
    body = np.array([
        [0.09, 0.0, 1.62], [0.08, 0.035, 1.66], [0.08, -0.035, 1.66], [0.0, 0.075, 1.63], [0.0, -0.075, 1.63],
        [0.0, 0.19, 1.40], [0.0, -0.19, 1.40], [0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0],
        [0.0, 0.12, 0.95], [0.0, -0.12, 0.95], [0.03, 0.11, 0.50], [0.03, -0.11, 0.50],
        [0.0, 0.11, 0.08], [0.0, -0.11, 0.08]])
    kp = np.einsum("nij,kj->nki", X_WP[:, :3, :3], body) + X_WP[:, None, :3, 3]
    kp[:, LEFT_WRIST] = motion.left[:, :3]
    kp[:, RIGHT_WRIST] = motion.right[:, :3]
    for elbow, shoulder, wrist, side in ((7, 5, 9, 1.0), (8, 6, 10, -1.0)):
        out = X_WP[:, :3, 1] * side * 0.06 - np.array([0, 0, 0.15])
        kp[:, elbow] = 0.5 * (kp[:, shoulder] + kp[:, wrist]) + out
    return kp.reshape(n, 17, 3)


# --------------------------------------------------------------------------- events

def _spans(rng, n, budget, lo, hi, forbidden):
    """Random spans [a, b) of lengths in [lo, hi] covering about ``budget`` frames, avoiding ``forbidden``."""
    mask = np.zeros(n, bool)
    tries = 0
    while mask.sum() < budget and tries < 1000:
        tries += 1
        length = int(min(rng.integers(lo, hi + 1), budget - mask.sum()))
        if length <= 0:
            break
        a = int(rng.integers(0, max(1, n - length)))
        if forbidden[a:a + length].any() or mask[max(0, a - 2):a + length + 2].any():
            continue
        mask[a:a + length] = True
    return mask


def frame_events(config: SynthConfig) -> dict:
    """Per-frame booleans: ``dropped``, ``occluded_left``, ``occluded_right`` (seeded)."""
    rng = np.random.default_rng(config.seed + 1)
    n = config.n_frames
    occ_l = np.zeros(n, bool)
    occ_r = np.zeros(n, bool)
    n_long = int(round(config.long_occlusion * config.fps))
    if n_long > 0:
        a = max(0, (n - n_long) // 2) if config.long_occlusion_at < 0 else \
            min(int(round(config.long_occlusion_at * config.fps)), max(n - n_long, 0))
        occ_l[a:a + n_long] = occ_r[a:a + n_long] = True
    budget = int(round(config.occlusion_fraction * n))
    short = _spans(rng, n, max(budget, 0), 3, 12, occ_l | occ_r)
    # Each short occlusion covers one hand or, one time in four, both.
    which = rng.uniform(size=n)
    idx = np.flatnonzero(short)
    starts = idx[np.r_[True, np.diff(idx) > 1]] if idx.size else idx
    for s in starts:
        e = s
        while e < n and short[e]:
            e += 1
        u = which[s]
        if u < 0.375 or u >= 0.75:
            occ_l[s:e] = True
        if u >= 0.375:
            occ_r[s:e] = True
    n_drop = int(round(config.drop_fraction * n))
    free = np.flatnonzero(~(occ_l | occ_r))
    dropped = np.zeros(n, bool)
    if n_drop:
        # Dropped frames come singly or in short bursts, as a loaded USB link drops them.
        for _ in range(100 * n):
            if dropped.sum() >= n_drop:
                break
            a = int(rng.choice(free))
            burst = int(min(rng.integers(1, 4), n_drop - dropped.sum()))
            sl = slice(a, min(n, a + burst))
            if not (occ_l[sl] | occ_r[sl]).any():
                dropped[sl] = True
    return {"dropped": dropped, "occluded_left": occ_l & ~dropped, "occluded_right": occ_r & ~dropped}


# --------------------------------------------------------------------------- rendering

class Renderer:
    """Draws the scene of a carry as the camera sees it (flat-shaded primitives + warped markers)."""

    def __init__(self, camera: CameraModel, config: SynthConfig):
        self.camera = camera
        self.config = config
        rng = np.random.default_rng(config.seed + 2)
        h, w = camera.height, camera.width
        # A floor with texture (so the image is not trivially clean) under a wall.
        yy, xx = np.mgrid[0:h, 0:w]
        base = 120 + 40 * (yy / h) + 6 * np.sin(xx / 17.0) * np.cos(yy / 23.0)
        tex = cv2.GaussianBlur(rng.normal(0, 12, (h, w)).astype(np.float32), (0, 0), 3)
        bg = np.clip(base + tex, 0, 255).astype(np.uint8)
        self.background = cv2.merge([bg, (bg * 0.95).astype(np.uint8), (bg * 0.85).astype(np.uint8)])
        dictionary = aruco_dictionary(config.dictionary)
        cells = int(dictionary.markerSize) + 2
        px = 24 * cells
        self.markers = []
        for mid in config.marker_ids:
            img = cv2.aruco.generateImageMarker(dictionary, int(mid), px)
            pad = 24  # one cell of white quiet zone around the marker
            img = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
            self.markers.append(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
        self.marker_pad_ratio = (px + 2 * pad) / px
        self._rng = np.random.default_rng(config.seed + 3)
        self._noise = []
        if config.noise_sigma > 0:
            for _ in range(8):
                n = np.rint(self._rng.normal(0.0, config.noise_sigma, (h, w, 3))).clip(-255, 255)
                self._noise.append((np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8)))

    def _poly(self, img, pts_W, color):
        uv, z = self.camera.project(pts_W)
        if np.any(~np.isfinite(uv)) or np.any(z <= 0.05):
            return
        cv2.fillConvexPoly(img, np.round(uv * 16).astype(np.int32), color, cv2.LINE_AA, shift=4)

    def _box(self, img, box_pose):
        sx, sy, sz = 0.5 * np.asarray(self.config.box_size)
        X = pose7_to_matrix(box_pose)
        corners = np.array([[x, y, z] for x in (-sx, sx) for y in (-sy, sy) for z in (-sz, sz)])
        faces = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
        normals = [(-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)]
        pts = corners @ X[:3, :3].T + X[:3, 3]
        cam = self.camera.X_WC[:3, 3]
        shade = {(0, 0, 1): 1.0, (0, 0, -1): 0.5}
        order = []
        for f, nrm in zip(faces, normals):
            n_W = X[:3, :3] @ np.asarray(nrm, float)
            c = pts[list(f)].mean(axis=0)
            if n_W @ (cam - c) > 0:  # facing the camera
                order.append((np.linalg.norm(cam - c), f, shade.get(nrm, 0.75)))
        for _, f, s in sorted(order, reverse=True):
            self._poly(img, pts[list(f)], tuple(int(s * v) for v in (60, 120, 170)))

    def _arm(self, img, shoulder_W, hand_W):
        uv, z = self.camera.project(np.stack([shoulder_W, hand_W]))
        if np.all(np.isfinite(uv)) and np.all(z > 0.05):
            thick = int(max(8, 0.09 * self.camera.fx / z[1]))
            p = [tuple(int(v) for v in np.clip(u, -10000, 10000)) for u in uv]
            cv2.line(img, p[0], p[1], (110, 140, 190), thick, cv2.LINE_AA)

    def _marker(self, img, pose, k, occluded):
        L = self.config.marker_length * self.marker_pad_ratio
        h = 0.5 * L
        # ArUco corner order: top-left, top-right, bottom-right, bottom-left in the
        # marker frame (x right, y up, z out of the face), as solvePnP's IPPE_SQUARE expects.
        obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
        X = pose7_to_matrix(pose)
        uv, z = self.camera.project(obj @ X[:3, :3].T + X[:3, 3])
        if np.any(~np.isfinite(uv)) or np.any(z <= 0.05):
            return
        # Skin of the hand around the marker.
        hand = np.array([[-1.4 * h, 1.3 * h, -0.01], [1.4 * h, 1.3 * h, -0.01], [1.5 * h, -1.8 * h, -0.01],
                         [-1.5 * h, -1.8 * h, -0.01]])
        self._poly(img, hand @ X[:3, :3].T + X[:3, 3], (120, 150, 200))
        mk = self.markers[k]
        s = mk.shape[0] - 1
        # Warp into the marker's bounding box only (a full-frame warp costs 10x more).
        x0, y0 = np.maximum(np.floor(uv.min(axis=0)).astype(int) - 1, 0)
        x1 = min(int(np.ceil(uv[:, 0].max())) + 2, img.shape[1])
        y1 = min(int(np.ceil(uv[:, 1].max())) + 2, img.shape[0])
        if x1 <= x0 or y1 <= y0:
            return
        H = cv2.getPerspectiveTransform(np.float32([[0, 0], [s, 0], [s, s], [0, s]]), np.float32(uv - [x0, y0]))
        size = (x1 - x0, y1 - y0)
        warped = cv2.warpPerspective(mk, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                                     borderValue=(0, 0, 0))
        mask = cv2.warpPerspective(np.full(mk.shape[:2], 255, np.uint8), H, size) > 127
        roi = img[y0:y1, x0:x1]
        roi[mask] = warped[mask]
        if occluded:
            # Something (the other arm, a strap, the box edge) passes over part
            # of the marker: a dark band over its centre and one of its sides.
            c = uv.mean(axis=0)
            r = 0.5 * np.linalg.norm(uv[0] - uv[2])
            ang = self._rng.uniform(0, np.pi)
            d = np.array([np.cos(ang), np.sin(ang)])
            nrm = np.array([-d[1], d[0]])
            off = c + nrm * r * self._rng.uniform(0.0, 0.3)
            band = np.array([off - 2 * r * d - 0.55 * r * nrm, off + 2 * r * d - 0.55 * r * nrm,
                             off + 2 * r * d + 0.55 * r * nrm, off - 2 * r * d + 0.55 * r * nrm])
            cv2.fillConvexPoly(img, np.round(band).astype(np.int32), (70, 80, 95), cv2.LINE_AA)

    def render(self, box_pose, left, right, shoulders, occ_left, occ_right) -> np.ndarray:
        img = self.background.copy()
        self._box(img, box_pose)
        for k, (pose, occ, sh) in enumerate(((left, occ_left, shoulders[0]), (right, occ_right, shoulders[1]))):
            self._arm(img, sh, pose[:3])
            self._marker(img, pose, k, occ)
        cfg = self.config
        if cfg.blur_sigma > 0:
            img = cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma)
        if cfg.noise_sigma > 0:
            # A seeded bank of noise frames, one picked per frame: drawing 0.9 M normals per
            # frame was 70 % of the rendering time. Added and subtracted as saturating uint8.
            pos, neg = self._noise[int(self._rng.integers(len(self._noise)))]
            img = cv2.subtract(cv2.add(img, pos), neg)
        return img


# --------------------------------------------------------------------------- writing

def _write_pose_csv(path: Path, t, poses):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x", "y", "z", "qx", "qy", "qz", "qw", "time"])
        for ti, p in zip(t, poses):
            w.writerow([f"{v:.9g}" for v in p] + [f"{ti:.9g}"])


def keypoint_columns() -> list:
    """Header of a keypoint file: frame, time, then x, y, conf, depth per COCO keypoint."""
    cols = ["frame", "time"]
    for i in range(17):
        cols += [f"kp{i}_x", f"kp{i}_y", f"kp{i}_conf", f"kp{i}_depth"]
    return cols


def synth_keypoints(motion: CarryMotion, events: dict, camera: CameraModel, config: SynthConfig) -> np.ndarray:
    """Rows (N, 2 + 17*4) of the keypoint file: what a YOLO-pose + depth pipeline would report."""
    rng = np.random.default_rng(config.seed + 4)
    kp_W = body_keypoints(motion, config)
    n = motion.t.size
    rows = np.zeros((n, 2 + 17 * 4))
    rows[:, 0] = np.arange(n)
    rows[:, 1] = motion.t
    for i in range(n):
        uv, z = camera.project(kp_W[i])
        inside = camera.in_image(uv) & (z > 0.05)
        conf = np.where(inside, rng.uniform(0.75, 0.98, 17), rng.uniform(0.0, 0.1, 17))
        uv = uv + rng.normal(0.0, config.keypoint_sigma_px, uv.shape)
        depth = z + rng.normal(0.0, config.depth_sigma_m, 17)
        depth[~inside | (rng.uniform(size=17) < config.depth_hole_fraction)] = np.nan
        for wrist, key in ((LEFT_WRIST, "occluded_left"), (RIGHT_WRIST, "occluded_right")):
            if events[key][i]:
                # An occluded wrist: the estimator guesses, with low confidence, and the depth is of the occluder.
                conf[wrist] = rng.uniform(0.05, 0.3)
                depth[wrist] = z[wrist] - rng.uniform(0.05, 0.2) if rng.uniform() < 0.5 else np.nan
        if events["dropped"][i]:
            uv[:] = 0.0
            conf[:] = 0.0
            depth[:] = np.nan
        uv = np.where(np.isfinite(uv), uv, 0.0)
        rows[i, 2:] = np.column_stack([uv, conf, depth]).reshape(-1)
    return rows


def _write_keypoints(path: Path, rows):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keypoint_columns())
        for r in rows:
            w.writerow([str(int(r[0])), f"{r[1]:.6f}"] + [("nan" if not np.isfinite(v) else f"{v:.4f}") for v in r[2:]])


@dataclass
class SynthOutput:
    """Paths written by :func:`write_synthetic`."""

    directory: Path
    video: Path
    keypoints: Path
    truth_left: Path
    truth_right: Path
    truth_box: Path
    frames: Path
    meta: Path
    n_frames: int = 0
    events: dict = field(default_factory=dict)


def _progress(k, n, stream, label):
    if stream is None:
        return
    if not (hasattr(stream, "isatty") and stream.isatty()):
        if k == n or k % max(1, n // 4) == 0:
            stream.write(f"{label}: {k}/{n} frames\n")
            stream.flush()
        return
    if k == n or k % max(1, n // 20) == 0:
        bar = "#" * int(30 * k / n)
        stream.write(f"\r{label} [{bar:<30}] {k}/{n} frames")
        if k == n:
            stream.write("\n")
        stream.flush()


def write_synthetic(out_dir, config: SynthConfig | None = None, camera: CameraModel | None = None,
                    video_name: str = "hands.avi", progress=sys.stderr) -> SynthOutput:
    """Generate one synthetic sequence into ``out_dir`` (created if needed).

    The video codec follows the suffix of ``video_name``: ``.avi`` is written
    as MJPG (OpenCV's built-in writer, always available), ``.mp4`` as mp4v.
    Progress goes to ``progress`` (stderr; None for quiet).
    """
    config = config or SynthConfig()
    camera = camera or load_camera()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise DrakeLfdError(f"out_dir: cannot create {str(out)!r}: {err.strerror}") from None
    suffix = Path(video_name).suffix.lower()
    fourccs = {".avi": "MJPG", ".mp4": "mp4v"}
    if suffix not in fourccs:
        raise DrakeLfdError(f"video_name: expected a .avi or .mp4 file name, got {video_name!r}")
    paths = SynthOutput(out, out / video_name, out / "keypoints.csv", out / "truth_left.csv",
                        out / "truth_right.csv", out / "truth_box.csv", out / "frames.csv", out / "synth.json")
    motion = carry_motion(config)
    events = frame_events(config)
    kp_W = body_keypoints(motion, config)
    renderer = Renderer(camera, config)
    writer = cv2.VideoWriter(str(paths.video), cv2.VideoWriter_fourcc(*fourccs[suffix]), float(config.fps),
                             (camera.width, camera.height))
    if not writer.isOpened():
        raise DrakeLfdError(f"video_name: OpenCV cannot open {str(paths.video)!r} for writing ({fourccs[suffix]})")
    n = motion.t.size
    black = np.zeros((camera.height, camera.width, 3), np.uint8)
    try:
        for i in range(n):
            if events["dropped"][i]:
                writer.write(black)
            else:
                writer.write(renderer.render(motion.box[i], motion.left[i], motion.right[i],
                                             (kp_W[i, 5], kp_W[i, 6]),
                                             events["occluded_left"][i], events["occluded_right"][i]))
            _progress(i + 1, n, progress, "synth-hands: video")
    finally:
        writer.release()
    _write_keypoints(paths.keypoints, synth_keypoints(motion, events, camera, config))
    _write_pose_csv(paths.truth_left, motion.t, motion.left)
    _write_pose_csv(paths.truth_right, motion.t, motion.right)
    _write_pose_csv(paths.truth_box, motion.t, motion.box)
    with open(paths.frames, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", "time", "dropped", "occluded_left", "occluded_right"])
        for i in range(n):
            w.writerow([i, f"{motion.t[i]:.6f}", int(events["dropped"][i]), int(events["occluded_left"][i]),
                        int(events["occluded_right"][i])])
    meta = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()},
            "camera": {"name": camera.name, "width": camera.width, "height": camera.height,
                       "fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
                       "X_WC": matrix_to_pose7(camera.X_WC).tolist()},
            "X_box_left": motion.X_box_left.tolist(), "X_box_right": motion.X_box_right.tolist(),
            "files": {"video": paths.video.name, "keypoints": paths.keypoints.name,
                      "truth_left": paths.truth_left.name, "truth_right": paths.truth_right.name,
                      "truth_box": paths.truth_box.name, "frames": paths.frames.name},
            "frames": n, "dropped": int(events["dropped"].sum()),
            "occluded_any": int((events["occluded_left"] | events["occluded_right"]).sum())}
    paths.meta.write_text(json.dumps(meta, indent=2))
    paths.n_frames = n
    paths.events = events
    return paths
