"""What a hand source reports: two hand poses in the world, with validity and a timestamp."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: pose7 of the identity, the placeholder for a hand that was not seen
IDENTITY_POSE7 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0])


@dataclass
class HandObservation:
    """Both hands at one instant, as a source measured them.

    Attributes
    ----------
    time : float
        Capture time of the frame, s.
    poses : ndarray, shape (2, 7)
        Left and right hand poses in the world (x, y, z, qx, qy, qz, qw).  Rows
        of invalid hands hold the identity pose, never NaN.
    valid : ndarray of bool, shape (2,)
        Whether each hand was measured in this frame.
    has_orientation : bool
        False when the orientation is not measured but inferred (wrist
        keypoints): a consumer may then ignore it.
    frame : int
        Frame index in the source.
    reason : tuple of str
        Why each invalid hand is invalid ("" for valid ones).
    reprojection_px : (2,) float or None
        ArUco: each marker's RMS corner reprojection error, px (nan where not detected).
    keypoint_confidence, depth_m : (2,) float or None
        Keypoints: each wrist's keypoint confidence and its depth, m (as in the file).
        The fusion (:mod:`drake_lfd.perception.fusion`) weighs the hands by these.
    """

    time: float
    poses: np.ndarray
    valid: np.ndarray
    has_orientation: bool = True
    frame: int = -1
    reason: tuple = field(default_factory=lambda: ("", ""))
    reprojection_px: np.ndarray | None = None
    keypoint_confidence: np.ndarray | None = None
    depth_m: np.ndarray | None = None

    def __deepcopy__(self, memo):  # never mutated once made: Drake's value copies need not copy it
        return self

    @classmethod
    def invalid(cls, time: float, frame: int = -1, reason: str = "not seen", has_orientation=True):
        return cls(float(time), np.tile(IDENTITY_POSE7, (2, 1)), np.zeros(2, bool), has_orientation, frame,
                   (reason, reason))

    @property
    def both_valid(self) -> bool:
        return bool(self.valid.all())


@dataclass
class TrackingReport:
    """Summary of a source run over a whole recording.

    ``stopped`` is set (with ``stop_reason``) when the run cannot drive a
    follower at all, e.g. no marker was ever detected: the caller stops
    instead of crashing.
    """

    frames: int = 0
    valid_left: int = 0
    valid_right: int = 0
    valid_both: int = 0
    stopped: bool = False
    stop_reason: str = ""

    def add(self, obs: HandObservation):
        left, right = (bool(v) for v in np.asarray(obs.valid).tolist())
        self.frames += 1
        self.valid_left += left
        self.valid_right += right
        self.valid_both += left and right

    def finish(self, what: str) -> "TrackingReport":
        if self.frames == 0:
            self.stopped, self.stop_reason = True, f"{what}: no frames"
        elif self.valid_left + self.valid_right == 0:
            self.stopped, self.stop_reason = True, f"{what}: no hand detected in any of {self.frames} frames"
        return self
