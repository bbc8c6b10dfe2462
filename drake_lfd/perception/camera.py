"""Pinhole camera model of ADAM's head camera: intrinsics, extrinsics, (de)projection.

Frames: ``W`` is the world (ADAM's base_footprint, welded at the origin unless
``base_in_world`` says otherwise), ``C`` the camera's optical frame (z along
the optical axis, x to the image right, y to the image bottom: OpenCV's
convention, so ``solvePnP`` poses are ``X_CM`` directly).  Depth is the
z-coordinate in ``C`` (what a RealSense depth image holds), not the range.

The file format is YAML, see ``models/cameras/adam_head_d435i.yaml``::

    camera:
      name: ...
      width: 640
      height: 480
      horizontal_fov_deg: 60.0      # or fx, fy, cx, cy (pixels)
      distortion: [k1, k2, p1, p2, k3]   # optional, OpenCV order
      extrinsics:                   # either ADAM's head ...
        head_origin: [x, y, z]      # tilt-joint origin in base_footprint
        tilt_rad: 0.785             # pitch down, R = Ry(+tilt)
        optical_offset: [x, y, z]   # optical centre in the tilted head frame
        base_in_world: [x, y, z, qx, qy, qz, qw]   # optional
      # ... or, instead of the head parameters, the camera pose directly:
      #   X_WC: [x, y, z, qx, qy, qz, qw]   (of the optical frame)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.files import models_dir
from drake_lfd.se3 import invert, matrix_to_pose7, pose7_to_matrix

#: Rotation from a body frame (x forward, y left, z up) to the optical frame
#: (z forward, x right, y down): columns are the optical axes in body terms.
R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0],
                           [-1.0, 0.0, 0.0],
                           [0.0, -1.0, 0.0]])

#: ADAM_MODEL.md: tilt-joint origin in base_footprint, default tilt, optical offset.
ADAM_HEAD_ORIGIN = (0.007, 0.0, 1.254)
ADAM_HEAD_TILT = np.pi / 4
ADAM_HEAD_OPTICAL_OFFSET = (0.115, 0.0, 0.03)


def default_camera_path() -> Path:
    """Path of ``models/cameras/adam_head_d435i.yaml``."""
    return models_dir() / "cameras" / "adam_head_d435i.yaml"


def adam_head_camera_pose(tilt: float = ADAM_HEAD_TILT, head_origin=ADAM_HEAD_ORIGIN,
                          optical_offset=ADAM_HEAD_OPTICAL_OFFSET, X_WB=None) -> np.ndarray:
    """``X_WC`` (4x4) of ADAM's head camera optical frame.

    The head is pitched by ``tilt`` so its forward axis points ``tilt`` below
    the horizontal (``R = Ry(+tilt)``: the camera looks down at the workspace
    in front of the robot).  A rotation of +tilt about -y would point it *up*;
    the "about -y" in ADAM's description therefore goes with a negative joint
    angle, or a joint frame flipped relative to base_footprint.
    """
    R_BH = Rotation.from_euler("y", tilt).as_matrix()
    X_BC = np.eye(4)
    X_BC[:3, :3] = R_BH @ R_BODY_OPTICAL
    X_BC[:3, 3] = np.asarray(head_origin, float) + R_BH @ np.asarray(optical_offset, float)
    return X_BC if X_WB is None else np.asarray(X_WB, float) @ X_BC


@dataclass
class CameraModel:
    """A pinhole camera with its pose in the world.

    Attributes
    ----------
    width, height : int
        Image size in pixels.
    fx, fy, cx, cy : float
        Intrinsics in pixels.
    X_WC : ndarray, shape (4, 4)
        Pose of the optical frame in the world.
    distortion : ndarray, shape (5,)
        OpenCV distortion coefficients (k1, k2, p1, p2, k3); the synthetic
        renderer and :meth:`project` assume zero, the ArUco tracker passes them
        to ``solvePnP``.
    name : str
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    X_WC: np.ndarray = field(default_factory=lambda: adam_head_camera_pose())
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    name: str = "camera"

    def __post_init__(self):
        for key in ("width", "height"):
            v = getattr(self, key)
            if int(v) != v or v <= 0:
                raise DrakeLfdError(f"{key}: expected a positive integer number of pixels, got {v!r}")
            setattr(self, key, int(v))
        for key in ("fx", "fy", "cx", "cy"):
            v = float(getattr(self, key))
            if not np.isfinite(v) or (key in ("fx", "fy") and v <= 0):
                raise DrakeLfdError(f"{key}: expected a finite{' positive' if key[0] == 'f' else ''} value, got {v!r}")
            setattr(self, key, v)
        self.X_WC = np.asarray(self.X_WC, float)
        if self.X_WC.shape != (4, 4) or not np.all(np.isfinite(self.X_WC)):
            raise DrakeLfdError(f"X_WC: expected a finite 4x4 transform, got shape {self.X_WC.shape}")
        R = self.X_WC[:3, :3]
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise DrakeLfdError("X_WC: rotation block is not a proper rotation")
        self.distortion = np.asarray(self.distortion, float).reshape(-1)
        if self.distortion.size not in (4, 5, 8, 12, 14):
            raise DrakeLfdError(f"distortion: expected 4, 5, 8, 12 or 14 OpenCV coefficients, got {self.distortion.size}")
        self._X_CW = invert(self.X_WC)

    @classmethod
    def from_fov(cls, width=640, height=480, horizontal_fov_deg=60.0, **kwargs) -> "CameraModel":
        """Square pixels, principal point at the image centre."""
        if not 0.0 < horizontal_fov_deg < 180.0:
            raise DrakeLfdError(f"horizontal_fov_deg: expected a value in (0, 180), got {horizontal_fov_deg!r}")
        f = 0.5 * width / np.tan(0.5 * np.deg2rad(horizontal_fov_deg))
        return cls(width, height, f, f, 0.5 * width, 0.5 * height, **kwargs)

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def X_CW(self) -> np.ndarray:
        return self._X_CW

    def to_camera(self, p_W) -> np.ndarray:
        """Points (N, 3) in the world -> points (N, 3) in the camera frame."""
        p = np.atleast_2d(np.asarray(p_W, float))
        return p @ self._X_CW[:3, :3].T + self._X_CW[:3, 3]

    def to_world(self, p_C) -> np.ndarray:
        """Points (N, 3) in the camera frame -> points (N, 3) in the world."""
        p = np.atleast_2d(np.asarray(p_C, float))
        return p @ self.X_WC[:3, :3].T + self.X_WC[:3, 3]

    def pose_to_world(self, X_CM) -> np.ndarray:
        """``X_WM = X_WC X_CM`` for transforms (..., 4, 4)."""
        return self.X_WC @ np.asarray(X_CM, float)

    def project(self, p_W) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> pixels (N, 2) and depths (N,) (z in the camera frame).

        Points at or behind the camera plane get NaN pixels.
        """
        p = self.to_camera(p_W)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            zs = np.where(z > 1e-9, z, np.nan)
            uv = np.stack([self.fx * p[:, 0] / zs + self.cx, self.fy * p[:, 1] / zs + self.cy], axis=1)
        return uv, z

    def deproject(self, uv, depth) -> np.ndarray:
        """Pixels (N, 2) with depths (N,) -> points (N, 3) in the camera frame.

        NaN depths give NaN points (the caller decides what invalid means).
        """
        uv = np.atleast_2d(np.asarray(uv, float))
        d = np.asarray(depth, float).reshape(-1)
        if uv.shape[1:] != (2,) or uv.shape[0] != d.size:
            raise DrakeLfdError(f"uv, depth: expected (N, 2) pixels and (N,) depths, got {uv.shape} and {d.shape}")
        return np.stack([(uv[:, 0] - self.cx) / self.fx * d, (uv[:, 1] - self.cy) / self.fy * d, d], axis=1)

    def in_image(self, uv, margin: float = 0.0) -> np.ndarray:
        """Which pixels (N, 2) lie inside the image (by at least ``margin`` px)."""
        uv = np.atleast_2d(np.asarray(uv, float))
        with np.errstate(invalid="ignore"):
            return ((uv[:, 0] >= margin) & (uv[:, 0] <= self.width - 1 - margin)
                    & (uv[:, 1] >= margin) & (uv[:, 1] <= self.height - 1 - margin))


def _field(d: dict, key: str, source: str, where: str, kind=float, shape=None, default=None):
    if key not in d:
        if default is not None:
            return default
        raise DrakeLfdError(f"{source}: missing field '{where}{key}'")
    v = d[key]
    try:
        if shape is None:
            if isinstance(v, (list, dict, bool)) or v is None:
                raise TypeError
            out = kind(v)
        else:
            out = np.asarray(v, dtype=float)
            if out.shape != shape:
                raise TypeError
    except (TypeError, ValueError):
        want = f"a list of {shape[0]} numbers" if shape else f"a {kind.__name__}"
        raise DrakeLfdError(f"{source}: field '{where}{key}' must be {want}, got {v!r}") from None
    finite = np.all(np.isfinite(out)) if (shape is not None or kind is float) else True
    if not finite:
        raise DrakeLfdError(f"{source}: field '{where}{key}' must be finite, got {v!r}")
    return out


def camera_from_dict(data, source: str = "camera") -> CameraModel:
    """Build a :class:`CameraModel` from the ``camera:`` mapping of a YAML file."""
    if not isinstance(data, dict) or "camera" not in data or not isinstance(data["camera"], dict):
        raise DrakeLfdError(f"{source}: expected a top-level mapping 'camera:'")
    c = data["camera"]
    known = {"name", "width", "height", "horizontal_fov_deg", "fx", "fy", "cx", "cy", "distortion", "extrinsics", "X_WC"}
    unknown = sorted(set(c) - known)
    if unknown:
        raise DrakeLfdError(f"{source}: unknown field(s) {['camera.' + u for u in unknown]}; known: {sorted(known)}")
    name = str(c.get("name", Path(source).stem))
    width = _field(c, "width", source, "camera.", int)
    height = _field(c, "height", source, "camera.", int)
    distortion = _field(c, "distortion", source, "camera.", shape=(len(c.get("distortion", []) or [0] * 5),),
                        default=np.zeros(5))
    have_fov = "horizontal_fov_deg" in c
    have_k = [k for k in ("fx", "fy", "cx", "cy") if k in c]
    if have_fov and have_k:
        raise DrakeLfdError(f"{source}: give either 'camera.horizontal_fov_deg' or 'camera.fx/fy/cx/cy', not both")
    if "X_WC" in c and "extrinsics" in c:
        raise DrakeLfdError(f"{source}: give either 'camera.extrinsics' or 'camera.X_WC', not both")
    if "X_WC" in c:
        X_WC = pose7_to_matrix(_field(c, "X_WC", source, "camera.", shape=(7,)))
    else:
        e = c.get("extrinsics")
        if not isinstance(e, dict):
            raise DrakeLfdError(f"{source}: missing field 'camera.extrinsics' (or 'camera.X_WC')")
        unknown = sorted(set(e) - {"head_origin", "tilt_rad", "optical_offset", "base_in_world"})
        if unknown:
            raise DrakeLfdError(f"{source}: unknown field(s) {['camera.extrinsics.' + u for u in unknown]}")
        w = "camera.extrinsics."
        tilt = _field(e, "tilt_rad", source, w)
        if not 0.0 <= tilt <= np.pi / 2 + 1e-9:
            raise DrakeLfdError(f"{source}: field '{w}tilt_rad' = {tilt} is outside ADAM's tilt range [0, pi/2]")
        base = _field(e, "base_in_world", source, w, shape=(7,), default=np.array([0, 0, 0, 0, 0, 0, 1.0]))
        X_WC = adam_head_camera_pose(tilt, _field(e, "head_origin", source, w, shape=(3,)),
                                     _field(e, "optical_offset", source, w, shape=(3,)),
                                     pose7_to_matrix(base))
    try:
        if have_k:
            return CameraModel(width, height, *(_field(c, k, source, "camera.") for k in ("fx", "fy", "cx", "cy")),
                               X_WC=X_WC, distortion=distortion, name=name)
        fov = _field(c, "horizontal_fov_deg", source, "camera.")
        return CameraModel.from_fov(width, height, fov, X_WC=X_WC, distortion=distortion, name=name)
    except DrakeLfdError as err:
        raise DrakeLfdError(f"{source}: camera.{err}") from None


def load_camera(path=None) -> CameraModel:
    """Load a camera YAML (``models/cameras/adam_head_d435i.yaml`` if ``path`` is None).

    A bare name (no suffix, no directory) is looked up in ``models/cameras/``.
    Errors name the file and the field.
    """
    if path is None:
        path = default_camera_path()
    path = Path(path)
    if path.suffix == "" and path.parent == Path(".") and not path.exists():
        path = models_dir() / "cameras" / f"{path.name}.yaml"
    try:
        text = path.read_text()
    except OSError as err:
        raise DrakeLfdError(f"camera: cannot read camera file {str(path)!r}: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise DrakeLfdError(f"camera: {str(path)!r} is not valid YAML: {err}") from None
    return camera_from_dict(data, str(path))


def camera_pose7(camera: CameraModel) -> np.ndarray:
    """``X_WC`` as a pose7 row, e.g. for a replay marker."""
    return matrix_to_pose7(camera.X_WC)
