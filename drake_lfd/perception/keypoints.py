"""Hand positions from recorded body keypoints with depth (COCO-17, as YOLO-pose exports them).

File format (CSV with a header, one row per frame)::

    frame,time,kp0_x,kp0_y,kp0_conf,kp0_depth,...,kp16_x,kp16_y,kp16_conf,kp16_depth

``kp{i}_x, kp{i}_y`` are pixel coordinates of COCO keypoint ``i`` (YOLO-pose's
``keypoints.data[person, i]``), ``kp{i}_conf`` its confidence in [0, 1] and
``kp{i}_depth`` the depth (m, z in the camera frame) at that pixel, from the
aligned depth image; ``nan`` where the depth image has a hole.  Only the
wrist keypoints (9 left, 10 right by default) are used; other keypoint
columns may be absent.

A wrist gives a position only.  The reported hand orientation is the
``nominal_orientation`` turned about the vertical by the heading of the
left-to-right wrist vector (a carried box turns with the hands), low-pass
filtered (two wrists 0.24 m apart with 5 mm of noise each give a heading that
jitters by about 0.03 rad per frame), and the observation says
``has_orientation=False``.
"""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception.camera import CameraModel
from drake_lfd.perception.observation import IDENTITY_POSE7, HandObservation, TrackingReport

N_COCO = 17
_KP = re.compile(r"^kp(\d+)_(x|y|conf|depth)$")


def read_keypoint_file(path, wrists=(9, 10)) -> dict:
    """Parse a keypoint CSV.

    Returns
    -------
    dict with ``frame`` (N,) int, ``time`` (N,) float, and for each wrist index
    ``i`` in ``wrists`` the arrays ``xy[i]`` (N, 2), ``conf[i]`` (N,), ``depth[i]`` (N,).

    Raises
    ------
    DrakeLfdError
        Missing or unreadable file, missing ``frame``/``time`` columns,
        keypoint columns with an index outside 0..16 or an unknown field,
        wrist indices outside 0..16, a wrist lacking one of its four columns,
        non-numeric cells, or frame numbers / times that do not increase.
    """
    path = Path(path)
    for w in wrists:
        if not (isinstance(w, (int, np.integer)) and 0 <= int(w) < N_COCO):
            raise DrakeLfdError(f"wrists: keypoint index {w!r} is out of range for COCO-17 (0..16)")
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise DrakeLfdError(f"input: keypoint file {str(path)!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as err:
        raise DrakeLfdError(f"input: cannot read keypoint file {str(path)!r}: {err}") from None
    if len(rows) < 2:
        raise DrakeLfdError(f"input: {str(path)!r} has no data rows (expected a header and one row per frame)")
    header = [h.strip() for h in rows[0]]
    for need in ("frame", "time"):
        if need not in header:
            raise DrakeLfdError(f"input: {str(path)!r} has no {need!r} column; header is {header[:6]}...")
    for h in header:
        if h in ("frame", "time"):
            continue
        m = _KP.match(h)
        if m is None:
            raise DrakeLfdError(f"input: {str(path)!r} has an unknown column {h!r} "
                                f"(expected frame, time, kp<i>_x/_y/_conf/_depth)")
        if int(m.group(1)) >= N_COCO:
            raise DrakeLfdError(f"input: {str(path)!r} column {h!r}: keypoint index {m.group(1)} is out of range "
                                f"for COCO-17 (0..16)")
    col = {h: j for j, h in enumerate(header)}
    for w in wrists:
        missing = [f"kp{w}_{f}" for f in ("x", "y", "conf", "depth") if f"kp{w}_{f}" not in col]
        if missing:
            raise DrakeLfdError(f"input: {str(path)!r} lacks columns {missing} for wrist keypoint {w}")
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    data = np.empty((len(body), len(header)))
    for i, r in enumerate(body):
        if len(r) != len(header):
            raise DrakeLfdError(f"input: {str(path)!r} line {i + 2} has {len(r)} fields, the header has {len(header)}")
        try:
            data[i] = [float(c) for c in r]
        except ValueError:
            bad = next(c for c in r if not _is_float(c))
            raise DrakeLfdError(f"input: {str(path)!r} line {i + 2}: {bad!r} is not a number") from None
    frame = data[:, col["frame"]]
    time = data[:, col["time"]]
    if not np.all(np.isfinite(frame)) or np.any(frame < 0) or np.any(frame != np.round(frame)):
        raise DrakeLfdError(f"input: {str(path)!r} 'frame' must hold non-negative integers")
    if np.any(np.diff(frame) <= 0):
        raise DrakeLfdError(f"input: {str(path)!r} 'frame' must increase from row to row")
    if not np.all(np.isfinite(time)) or np.any(np.diff(time) <= 0):
        raise DrakeLfdError(f"input: {str(path)!r} 'time' must be finite and increasing")
    out = {"frame": frame.astype(int), "time": time, "xy": {}, "conf": {}, "depth": {}}
    for w in wrists:
        out["xy"][w] = data[:, [col[f"kp{w}_x"], col[f"kp{w}_y"]]]
        out["conf"][w] = data[:, col[f"kp{w}_conf"]]
        out["depth"][w] = data[:, col[f"kp{w}_depth"]]
    return out


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


class KeypointHandSource:
    """Hand poses in the world from wrist keypoints with depth.

    A wrist is invalid when its confidence is below ``min_confidence``, its
    depth is NaN or outside ``depth_range``, or its pixel is outside the image.

    Parameters
    ----------
    path : str or Path
        Keypoint CSV (see module docstring).
    camera : CameraModel
    wrists : (2,) int
        Keypoint indices of the left and right wrist (COCO: 9, 10).
    min_confidence : float
    depth_range : (2,) float
        Plausible depths, m (a D435i sees 0.2 m .. a few m).
    nominal_orientation : (4,) or (2, 4) quaternion, optional
        Hand orientation(s) at zero heading; identity if omitted.
    heading_time_constant : float
        Time constant (s) of the first-order filter on the wrist-pair heading; 0 for none.
    """

    def __init__(self, path, camera: CameraModel, wrists=(9, 10), min_confidence: float = 0.5,
                 depth_range=(0.2, 4.0), nominal_orientation=None, heading_time_constant: float = 0.15):
        self.path = Path(path)
        self.camera = camera
        self.wrists = tuple(wrists)
        if len(self.wrists) != 2:
            raise DrakeLfdError(f"wrists: expected two keypoint indices (left, right), got {wrists!r}")
        self.data = read_keypoint_file(self.path, self.wrists)
        if not 0.0 <= min_confidence <= 1.0:
            raise DrakeLfdError(f"min_confidence: expected a value in [0, 1], got {min_confidence!r}")
        self.min_confidence = float(min_confidence)
        self.depth_range = (float(depth_range[0]), float(depth_range[1]))
        q = np.tile([0.0, 0.0, 0.0, 1.0], (2, 1)) if nominal_orientation is None else \
            np.broadcast_to(np.asarray(nominal_orientation, float), (2, 4))
        self.nominal = Rotation.from_quat(q)
        if not heading_time_constant >= 0:
            raise DrakeLfdError(f"heading_time_constant: expected a non-negative time, got {heading_time_constant!r}")
        self.heading_time_constant = float(heading_time_constant)
        self._heading0 = None
        self._heading = None  # (time, filtered heading relative to the first)
        self.report = TrackingReport()

    def __len__(self):
        return self.data["frame"].size

    def observation(self, i: int) -> HandObservation:
        """The observation of row ``i``."""
        d = self.data
        poses = np.tile(IDENTITY_POSE7, (2, 1))
        valid = np.zeros(2, bool)
        reason = ["", ""]
        for k, w in enumerate(self.wrists):
            uv = d["xy"][w][i]
            conf = d["conf"][w][i]
            z = d["depth"][w][i]
            if not np.isfinite(conf) or conf < self.min_confidence:
                reason[k] = f"confidence {conf:.2f} < {self.min_confidence}"
            elif not np.isfinite(z):
                reason[k] = "no depth (NaN)"
            elif not self.depth_range[0] <= z <= self.depth_range[1]:
                reason[k] = f"depth {z:.3f} m outside {self.depth_range}"
            elif not (np.all(np.isfinite(uv)) and self.camera.in_image(uv[None])[0]):
                reason[k] = "pixel outside the image"
            else:
                poses[k, :3] = self.camera.to_world(self.camera.deproject(uv[None], [z]))[0]
                valid[k] = True
        if valid.all():
            d_lr = poses[1, :3] - poses[0, :3]
            heading = np.arctan2(d_lr[1], d_lr[0])
            if self._heading0 is None:
                self._heading0 = heading
            rel = heading - self._heading0
            t = float(d["time"][i])
            if self._heading is not None and self.heading_time_constant > 0:
                t_prev, h_prev = self._heading
                rel = h_prev + np.angle(np.exp(1j * (rel - h_prev)))  # unwrap next to the previous value
                a = 1.0 - np.exp(-max(t - t_prev, 0.0) / self.heading_time_constant)
                rel = h_prev + a * (rel - h_prev)
            self._heading = (t, rel)
        turn = Rotation.from_euler("z", 0.0 if self._heading is None else self._heading[1])
        for k in range(2):
            if valid[k]:
                poses[k, 3:] = (turn * self.nominal[k]).as_quat()
        conf = np.array([d["conf"][w][i] for w in self.wrists], float)
        depth = np.array([d["depth"][w][i] for w in self.wrists], float)
        return HandObservation(float(d["time"][i]), poses, valid, False, int(d["frame"][i]), tuple(reason),
                               keypoint_confidence=conf, depth_m=depth)

    def __iter__(self):
        self._heading0 = None
        self._heading = None
        self.report = TrackingReport()
        for i in range(len(self)):
            obs = self.observation(i)
            self.report.add(obs)
            yield obs
        self.report.finish(f"keypoints {self.path.name!r}")

    def read_all(self) -> list:
        return list(self)
