"""Hand poses from ArUco markers on the hands: ``cv2.aruco`` detection + ``solvePnP``.

Each hand carries one square marker of known side; its pose in the camera
frame comes from the four detected corners by IPPE for squares (Collins &
Bartoli 2014), which returns the two poses a square can have under
perspective.  Of the two, the one with the lower reprojection error is kept,
unless both reproject about equally well, and then the one closer to the
previous pose of that hand (the classic planar-pose flip of small markers).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception.camera import CameraModel
from drake_lfd.perception.observation import IDENTITY_POSE7, HandObservation, TrackingReport
from drake_lfd.se3 import matrix_to_pose7

_EYE3 = np.eye(3)
_EYE4 = np.eye(4)
_IDENTITY2 = np.tile(IDENTITY_POSE7, (2, 1))


def _quaternion_of_rotation(m) -> list | None:
    """The unit quaternion (x, y, z, w) of an orthogonal rotation matrix (3, 3): scipy's ``from_matrix``.

    Markley's method as scipy's own code runs it (the largest of the trace and
    the diagonal picks the case, then one normalization), in scalar arithmetic:
    bitwise scipy's result (tested), without its per-call overhead, which was
    most of the tracker's own time beside OpenCV's.  None for a matrix that is not right-handed.
    """
    return _quaternion_of_floats(float(m[0, 0]), float(m[0, 1]), float(m[0, 2]), float(m[1, 0]), float(m[1, 1]),
                                 float(m[1, 2]), float(m[2, 0]), float(m[2, 1]), float(m[2, 2]))


def _quaternion_of_floats(m00, m01, m02, m10, m11, m12, m20, m21, m22) -> list | None:
    """:func:`_quaternion_of_rotation` of the matrix's elements, row by row."""
    if m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20) <= 0:
        return None  # not right-handed: scipy's own error
    tr = m00 + m11 + m22
    d = (m00, m11, m22, tr)
    c = 0
    for i in (1, 2, 3):  # the first maximum, as argmax
        if d[i] > d[c]:
            c = i
    if c == 0:
        q = (1 - tr + 2 * m00, m10 + m01, m20 + m02, m21 - m12)
    elif c == 1:
        q = (m10 + m01, 1 - tr + 2 * m11, m21 + m12, m02 - m20)
    elif c == 2:
        q = (m20 + m02, m21 + m12, 1 - tr + 2 * m22, m10 - m01)
    else:
        q = (m21 - m12, m02 - m20, m10 - m01, 1 + tr)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [q[0] / n, q[1] / n, q[2] / n, q[3] / n]


def transforms_to_pose7(X) -> np.ndarray:
    """pose7 rows (N, 7) of rigid transforms (N, 4, 4): :func:`drake_lfd.se3.matrix_to_pose7`, bitwise.

    A rotation block that is not orthogonal to scipy's own tolerance (or not
    right-handed) goes through scipy itself (which orthogonalizes it, or refuses it).
    """
    X = np.asarray(X, float)
    R = X[:, :3, :3]
    if not np.all(np.abs(R @ np.swapaxes(R, 1, 2) - _EYE3) <= 1e-12 + 1e-5 * _EYE3):
        return matrix_to_pose7(X)
    out = np.empty((X.shape[0], 7))
    out[:, :3] = X[:, :3, 3]
    for k in range(X.shape[0]):
        q = _quaternion_of_rotation(R[k])
        if q is None:
            return matrix_to_pose7(X)
        out[k, 3:] = q
    return out


def _world_poses7(world) -> np.ndarray:
    """:func:`transforms_to_pose7` of a list of one or two transforms (4, 4), one at a time on floats.

    The same rows, bitwise: the positions copied, the rotation by
    :func:`_quaternion_of_rotation` when it is orthogonal to scipy's own
    tolerance (``R R^T`` to 1e-12 off the diagonal, 1e-5 on it: a tracked
    rotation is orthogonal to rounding, 1e-16), the whole list through
    :func:`transforms_to_pose7` otherwise.
    """
    out = []
    for X in world:
        (r00, r01, r02, x), (r10, r11, r12, y), (r20, r21, r22, z) = X[:3].tolist()
        a, b, c = (r00, r01, r02), (r10, r11, r12), (r20, r21, r22)
        for u, v, eye in ((a, a, 1.0), (b, b, 1.0), (c, c, 1.0), (a, b, 0.0), (a, c, 0.0), (b, c, 0.0)):
            d = u[0] * v[0] + u[1] * v[1] + u[2] * v[2] - eye
            if not abs(d) <= 1e-12 + 1e-5 * eye:  # R R^T is symmetric: six of its nine elements
                return transforms_to_pose7(np.stack(world))
        q = _quaternion_of_floats(r00, r01, r02, r10, r11, r12, r20, r21, r22)
        if q is None:
            return transforms_to_pose7(np.stack(world))
        out.append([x, y, z, *q])
    return np.array(out)


ARUCO_DICTIONARIES = {name: getattr(cv2.aruco, name) for name in dir(cv2.aruco) if name.startswith("DICT_")}


def aruco_dictionary(name: str):
    """``cv2.aruco`` predefined dictionary by name (e.g. ``"DICT_4X4_50"``)."""
    if name not in ARUCO_DICTIONARIES:
        raise DrakeLfdError(f"dictionary: unknown ArUco dictionary {name!r}; e.g. DICT_4X4_50, DICT_5X5_100")
    return cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARIES[name])


class ArucoHandTracker:
    """Track two hands, each wearing an ArUco marker, in single images.

    Parameters
    ----------
    camera : CameraModel
        Intrinsics (for PnP) and extrinsics (camera pose in the world).
    marker_length : float
        Side of the markers' black square, m.
    marker_ids : (2,) int
        Ids of the left and right hand markers.
    dictionary : str
        ``cv2.aruco`` dictionary name.
    max_reprojection_px : float
        A pose whose corners reproject worse than this (RMS, px) is invalid.
    ambiguity_ratio : float
        When the second IPPE solution's reprojection error is within this
        factor of the best one, the two are ambiguous and the one closer to
        the previous orientation is taken.
    near_last : bool
        Look for each marker near where it was in the last frame first (see
        :meth:`detect`); False: the whole image, every frame.
    """

    def __init__(self, camera: CameraModel, marker_length: float = 0.08, marker_ids=(0, 1),
                 dictionary: str = "DICT_4X4_50", max_reprojection_px: float = 2.0, ambiguity_ratio: float = 1.5,
                 near_last: bool = True):
        if not marker_length > 0:
            raise DrakeLfdError(f"marker_length: expected a positive side in m, got {marker_length!r}")
        if len(marker_ids) != 2 or marker_ids[0] == marker_ids[1]:
            raise DrakeLfdError(f"marker_ids: expected two different ids, got {marker_ids!r}")
        self.camera = camera
        self.marker_length = float(marker_length)
        self.marker_ids = tuple(int(i) for i in marker_ids)
        self.max_reprojection_px = float(max_reprojection_px)
        self.ambiguity_ratio = float(ambiguity_ratio)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)
        self._dictionary = dictionary
        self.near_last = bool(near_last)
        self._near = {}  # larger side of a region (px) -> its detector (the perimeter limits in the image's pixels)
        self._last = None  # the markers' corners (4, 2) in the last frame, and their motion since the one before
        #: frames whose markers were found near the last ones, and frames searched whole, since the last reset
        self.frames_near, self.frames_whole = 0, 0
        h = 0.5 * self.marker_length
        self._obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
        self._K = camera.K
        self._dist = camera.distortion
        self._prev_R = [None, None]

    def reset(self):
        """Forget the previous poses (used to disambiguate flips) and where the markers were."""
        self._prev_R = [None, None]
        self._last = None
        self.frames_near, self.frames_whole = 0, 0

    def detect(self, grey) -> dict:
        """``{marker id: corners (1, 4, 2) float32}`` of this tracker's markers in a grey image.

        ``ArucoDetector.detectMarkers`` on the whole image, or -- when both
        markers were found in the last frame -- on a region around each of
        them, the same detection: a marker's candidate, its identification
        and its corner refinement depend on the pixels within a few of its
        contour only (adaptive threshold windows up to 23 px, corner windows
        up to 5 px, candidates grouped within an eighth of their perimeter),
        the perimeter limits are set to the whole image's in pixels, and a
        marker found closer than ``_guard`` to a region's inner border, not
        found, or found twice in its region sends the frame to the whole-image
        search.  The corners agree with the whole image's to float rounding
        (3e-5 px; ``tests/perception/test_aruco.py``).  The regions take about
        a tenth of a 640x480 frame and the detection about half its time.
        """
        found = self._detect_near(grey) if self.near_last and self._last is not None else None
        if found is None:
            corners, ids, _ = self._detector.detectMarkers(grey)
            found = {} if ids is None else {int(i): c for i, c in zip(ids.reshape(-1), corners)}
            self.frames_whole += 1
        else:
            self.frames_near += 1
        pts = [found[m].reshape(4, 2) if m in found else None for m in self.marker_ids]
        if any(p is None for p in pts):
            self._last = None
        else:
            motion = [0.0, 0.0] if self._last is None else [
                float(np.abs(p.mean(axis=0) - q.mean(axis=0)).max()) for p, q in zip(pts, self._last[0])]
            self._last = (pts, motion)
        return found

    @staticmethod
    def _guard(pts) -> float:
        """Pixels a marker (corners (4, 2)) must keep from a search region's inner border: the threshold's
        window and the candidates' grouping distance (an eighth of the perimeter), with room."""
        perimeter = float(np.sum(np.linalg.norm(pts - np.roll(pts, 1, axis=0), axis=1)))
        return max(16.0, 0.15 * perimeter)

    def _region_detector(self, side: int):
        """A detector whose perimeter limits, on an image of larger side ``side``, are the whole image's in pixels."""
        det = self._near.get(side)
        if det is None:
            full = self._detector.getDetectorParameters()
            params = cv2.aruco.DetectorParameters()
            for name in ("adaptiveThreshWinSizeMin", "adaptiveThreshWinSizeMax", "adaptiveThreshWinSizeStep",
                         "adaptiveThreshConstant", "polygonalApproxAccuracyRate", "minCornerDistanceRate",
                         "minDistanceToBorder", "minMarkerDistanceRate", "cornerRefinementMethod",
                         "cornerRefinementWinSize", "relativeCornerRefinmentWinSize", "cornerRefinementMaxIterations",
                         "cornerRefinementMinAccuracy", "markerBorderBits", "perspectiveRemovePixelPerCell",
                         "perspectiveRemoveIgnoredMarginPerCell", "maxErroneousBitsInBorderRate", "minOtsuStdDev",
                         "errorCorrectionRate", "minGroupDistance"):
                if hasattr(full, name):
                    setattr(params, name, getattr(full, name))
            # OpenCV: limit = (unsigned)(rate * max(cols, rows)); the whole image's integer limits, on this side
            big = max(self.camera.width, self.camera.height)
            params.minMarkerPerimeterRate = (int(full.minMarkerPerimeterRate * big) + 0.5) / side
            params.maxMarkerPerimeterRate = (int(full.maxMarkerPerimeterRate * big) + 0.5) / side
            det = self._near[side] = cv2.aruco.ArucoDetector(aruco_dictionary(self._dictionary), params)
        return det

    def _detect_near(self, grey):
        """:meth:`detect` near the last frame's markers; None where that is not the whole image's result."""
        pts_last, motion = self._last
        H, W = grey.shape[:2]
        found = {}
        for mid, pts, move in zip(self.marker_ids, pts_last, motion):
            guard = self._guard(pts)
            margin = guard + max(8.0, 2.0 * move)
            x0, y0 = max(int(math.floor(float(pts[:, 0].min()) - margin)), 0), \
                max(int(math.floor(float(pts[:, 1].min()) - margin)), 0)
            x1, y1 = min(int(math.ceil(float(pts[:, 0].max()) + margin)) + 1, W), \
                min(int(math.ceil(float(pts[:, 1].max()) + margin)) + 1, H)
            if x1 - x0 < 8 or y1 - y0 < 8:
                return None
            corners, ids, _ = self._region_detector(max(x1 - x0, y1 - y0)).detectMarkers(grey[y0:y1, x0:x1])
            hits = [] if ids is None else [c for i, c in zip(ids.reshape(-1).tolist(), corners) if i == mid]
            if len(hits) != 1:
                return None
            c = hits[0].reshape(4, 2)
            # Too close to an inner border of the region (one that is not the image's): the whole image decides.
            if (x0 > 0 and c[:, 0].min() < guard) or (y0 > 0 and c[:, 1].min() < guard) or \
                    (x1 < W and c[:, 0].max() > x1 - x0 - 1 - guard) or (y1 < H and c[:, 1].max() > y1 - y0 - 1 - guard):
                return None
            found[mid] = hits[0] + np.array([x0, y0], np.float32)
        return found

    def _pose(self, corners, k):
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(self._obj, corners.reshape(4, 1, 2).astype(np.float64),
                                                    self._K, self._dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if n == 0:
            return None, np.inf
        e = np.asarray(errs, float).reshape(-1).tolist()
        # The errors as floats: np.argmin (the first minimum), min and max, without numpy's per-call overhead on
        # two values; a NaN error (np.argmin's pick) keeps numpy's own reading.
        if all(map(math.isfinite, e)):
            lo, hi = min(e), max(e)
            best = e.index(lo)
        else:
            errs = np.asarray(e)
            best, lo, hi = int(np.argmin(errs)), errs.min(), errs.max()
        if n > 1 and self._prev_R[k] is not None and hi < self.ambiguity_ratio * max(lo, 0.05):
            angles = [Rotation.from_matrix(self._prev_R[k].T @ cv2.Rodrigues(r)[0]).magnitude() for r in rvecs]
            best = int(np.argmin(angles))
        X_CM = _EYE4.copy()
        X_CM[:3, :3] = cv2.Rodrigues(rvecs[best])[0]
        X_CM[:3, 3] = np.asarray(tvecs[best]).reshape(3)
        return X_CM, float(e[best])

    def track(self, image, time: float, frame: int = -1) -> HandObservation:
        """Poses of both hands in the world from one BGR or grey image."""
        if image is None or not hasattr(image, "shape") or image.ndim not in (2, 3):
            raise DrakeLfdError(f"image: expected an HxW or HxWx3 array, got {type(image).__name__}")
        if image.shape[:2] != (self.camera.height, self.camera.width):
            raise DrakeLfdError(f"image: size {image.shape[1]}x{image.shape[0]} does not match the camera's "
                                f"{self.camera.width}x{self.camera.height}")
        grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        found = self.detect(grey)
        poses = _IDENTITY2.copy()
        valid = np.zeros(2, bool)
        reason = ["not detected", "not detected"]
        reproj = np.array([np.nan, np.nan])
        world = []
        for k, mid in enumerate(self.marker_ids):
            if mid not in found:
                continue
            X_CM, err = self._pose(found[mid], k)
            if X_CM is None or not all(map(math.isfinite, X_CM[:3].ravel().tolist())) or X_CM[2, 3] <= 0:
                reason[k] = "no PnP solution"
                continue
            reproj[k] = err
            if err > self.max_reprojection_px:
                reason[k] = f"reprojection {err:.2f} px > {self.max_reprojection_px} px"
                continue
            self._prev_R[k] = X_CM[:3, :3]
            world.append(self.camera.pose_to_world(X_CM))
            valid[k] = True
            reason[k] = ""
        if world:
            poses[valid] = _world_poses7(world)
        return HandObservation(float(time), poses, valid, True, int(frame), tuple(reason), reprojection_px=reproj)


def open_video(path) -> tuple[cv2.VideoCapture, float, int]:
    """Open a video file; returns (capture, fps, frame count). Clear errors if it cannot be read."""
    path = Path(path)
    if not path.exists():
        raise DrakeLfdError(f"input: video file {str(path)!r} does not exist")
    if path.is_dir():
        raise DrakeLfdError(f"input: {str(path)!r} is a directory, expected a video file")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DrakeLfdError(f"input: OpenCV cannot open {str(path)!r} as a video (unreadable or unknown format)")
    ok, first = cap.read()
    if not ok or first is None:
        cap.release()
        raise DrakeLfdError(f"input: {str(path)!r} opens but holds no readable frame")
    cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
    return cap, fps, int(cap.get(cv2.CAP_PROP_FRAME_COUNT))


class VideoHandSource:
    """Iterate a video file frame by frame, yielding :class:`HandObservation`.

    Time stamps are ``frame / fps`` (a recorded file has no capture clock).
    After the iteration, :attr:`report` says how many frames had each hand,
    and is ``stopped`` if no marker was ever detected.

    Parameters
    ----------
    path : str or Path
    tracker : ArucoHandTracker
    fps : float, optional
        Overrides the frame rate stored in the file.
    grey_decode : bool
        Decode an MJPG file's frames straight to grey (default; see :meth:`__iter__`).
    """

    def __init__(self, path, tracker: ArucoHandTracker, fps: float | None = None, grey_decode: bool = True):
        self.path = Path(path)
        self.tracker = tracker
        cap, file_fps, header_count = open_video(self.path)
        size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC))
        codec = "".join(chr((fourcc >> (8 * i)) & 0xFF) for i in range(4))
        # The header's count is what the file announces; a truncated file holds fewer. Count them now (grab
        # skips the decoding), so the run's length is the real one and the shortfall is said, not silent.
        readable = 0
        while cap.grab():
            readable += 1
        cap.release()
        self.frame_count = readable
        #: a note when the file holds fewer frames than its header announces (None otherwise)
        self.truncation_note = None
        if header_count > 0 and readable < header_count:
            self.truncation_note = (f"input: {str(self.path)!r} holds {readable} readable frames of the "
                                    f"{header_count} its header announces (truncated or damaged): the run uses "
                                    f"those {readable}")
        cam = tracker.camera
        if size != (0, 0) and size != (cam.width, cam.height):
            # Refused here, before a run starts, not at the first frame inside it.
            raise DrakeLfdError(f"input: {str(self.path)!r} is {size[0]}x{size[1]}, the camera file says "
                                f"{cam.width}x{cam.height}")
        self.fps = float(fps) if fps else file_fps
        if not self.fps > 0:
            raise DrakeLfdError(f"fps: expected a positive frame rate, got {self.fps!r}")
        self.report = TrackingReport()
        self.decode_ms, self.track_ms = [], []  # wall time per frame of the last iteration
        #: whether frames are decoded straight to grey (see :meth:`__iter__`); else colour, then converted
        self.grey_decode = bool(grey_decode) and codec.upper() == "MJPG" and self._grey_frames_decode()

    def _open_grey(self):
        """The file opened for its compressed frames (FFmpeg's raw mode), or None where the backend has none."""
        cap, _, _ = open_video(self.path)
        if cap.getBackendName() == "FFMPEG" and cap.set(cv2.CAP_PROP_FORMAT, -1):
            return cap
        cap.release()
        return None

    def _grey_frames_decode(self) -> bool:
        """Whether the file's compressed frames decode to grey images of the camera's size (checked on the first)."""
        cap = self._open_grey()
        if cap is None:
            return False
        try:
            ok, packet = cap.read()
            grey = cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE) if ok and packet is not None else None
        finally:
            cap.release()
        cam = self.tracker.camera
        return grey is not None and grey.shape == (cam.height, cam.width)

    def _read_grey(self, cap):
        """The next frame decoded straight to grey, ``(ok, image)``."""
        ok, packet = cap.read()
        if not ok or packet is None:
            return False, None
        grey = cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE)
        if grey is None:
            raise DrakeLfdError(f"input: {str(self.path)!r} holds a frame that does not decode as JPEG")
        return True, grey

    def __iter__(self):
        """The observations frame by frame.

        An MJPG file's frames are decoded straight to grey (the marker
        detection's input): the JPEG's luminance only, without the colour
        planes and the colour-to-grey conversion (about 0.3 ms of 0.75 a
        640x480 frame).  The grey values are the JPEG's own luminance, within
        a few levels of a colour decode's converted back to grey; the poses
        differ from a colour decode's by far less than their error against
        the truth (``tests/perception/test_aruco.py``).  Other codecs are
        decoded in colour.
        """
        grey = self.grey_decode
        cap = self._open_grey() if grey else None
        if cap is None:
            grey, cap = False, open_video(self.path)[0]
        read = (lambda: self._read_grey(cap)) if grey else cap.read
        self.tracker.reset()
        self.report = TrackingReport()
        self.decode_ms, self.track_ms = [], []
        try:
            k = 0
            while True:
                t0 = time.perf_counter()
                ok, img = read()
                self.decode_ms.append((time.perf_counter() - t0) * 1e3)
                if not ok:
                    break
                t = k / self.fps
                if img.shape[:2] != (self.tracker.camera.height, self.tracker.camera.width):
                    raise DrakeLfdError(f"input: {str(self.path)!r} frame {k} is {img.shape[1]}x{img.shape[0]}, "
                                        f"the camera file says {self.tracker.camera.width}x"
                                        f"{self.tracker.camera.height}")
                t0 = time.perf_counter()
                obs = self.tracker.track(img, t, k)
                self.track_ms.append((time.perf_counter() - t0) * 1e3)
                self.report.add(obs)
                yield obs
                k += 1
        finally:
            cap.release()
            self.report.finish(f"video {self.path.name!r}")

    def read_all(self) -> list:
        """All observations of the file (a list), with :attr:`report` filled in."""
        return list(self)
