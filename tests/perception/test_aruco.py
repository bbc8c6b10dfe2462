import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception.aruco import ArucoHandTracker, VideoHandSource, open_video
from drake_lfd.se3 import rotation_angle_between


def _errors(obs, seq, k):
    valid = np.array([o.valid[k] for o in obs])
    P = np.array([o.poses[k] for o in obs])
    e = np.linalg.norm(P[valid, :3] - seq.truth[valid, k, :3], axis=1)
    a = np.degrees(rotation_angle_between(P[valid, 3:], seq.truth[valid, k, 3:]))
    return valid, e, a


def test_every_clean_frame_is_tracked_and_lost_ones_are_invalid(seq20, tracked20):
    obs, report = tracked20
    assert not report.stopped and report.frames == seq20.t.size
    for k in range(2):
        valid, _, _ = _errors(obs, seq20, k)
        assert np.all(valid[~seq20.lost[:, k]])
        assert not np.any(valid[seq20.lost[:, k]])


def test_pose_error_against_truth(seq20, tracked20):
    obs, _ = tracked20
    for k in range(2):
        _, e, a = _errors(obs, seq20, k)
        assert e.mean() < 0.004 and e.max() < 0.012  # m
        assert a.mean() < 2.0 and a.max() < 6.0  # deg


def test_observations_carry_time_frame_and_never_nan(seq20, tracked20):
    obs, _ = tracked20
    assert np.allclose([o.time for o in obs], seq20.t)
    assert [o.frame for o in obs] == list(range(len(obs)))
    assert all(np.all(np.isfinite(o.poses)) for o in obs)
    lost = [o for o in obs if not o.valid.all()]
    assert all(r for o in lost for r, v in zip(o.reason, o.valid) if not v)


def test_missing_and_unreadable_video(tmp_path, camera):
    tracker = ArucoHandTracker(camera)
    with pytest.raises(DrakeLfdError, match="does not exist"):
        VideoHandSource(tmp_path / "none.avi", tracker)
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"this is not a video" * 100)
    with pytest.raises(DrakeLfdError, match="input: "):
        open_video(junk)
    with pytest.raises(DrakeLfdError, match="directory"):
        open_video(tmp_path)


def test_no_marker_ever_is_a_reported_stop(tmp_path, camera):
    import cv2

    path = tmp_path / "empty.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for i in range(10):
        w.write(np.full((480, 640, 3), 90 + i, np.uint8))
    w.release()
    src = VideoHandSource(path, ArucoHandTracker(camera))
    obs = src.read_all()
    assert len(obs) == 10 and not any(o.valid.any() for o in obs)
    assert src.report.stopped and "no hand detected in any of 10 frames" in src.report.stop_reason


def test_wrong_image_size_and_bad_arguments(camera):
    tracker = ArucoHandTracker(camera)
    with pytest.raises(DrakeLfdError, match="does not match"):
        tracker.track(np.zeros((100, 100, 3), np.uint8), 0.0)
    with pytest.raises(DrakeLfdError, match="marker_ids"):
        ArucoHandTracker(camera, marker_ids=(1, 1))
    with pytest.raises(DrakeLfdError, match="marker_length"):
        ArucoHandTracker(camera, marker_length=0.0)


def test_video_of_the_wrong_size_is_refused_before_reading(tmp_path, camera):
    import cv2

    path = tmp_path / "small.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    for _ in range(3):
        w.write(np.zeros((240, 320, 3), np.uint8))
    w.release()
    with pytest.raises(DrakeLfdError, match="320x240, the camera file says 640x480") as e:
        VideoHandSource(path, ArucoHandTracker(camera))
    assert "small.avi" in str(e.value)


def test_transforms_to_pose7_is_scipys_conversion_bitwise():
    """The tracker's own matrix -> quaternion gives scipy's result to the bit (random rotations of every size,
    every branch of Markley's method, proper and slightly non-orthogonal matrices) and refuses what scipy
    refuses."""
    import cv2

    from drake_lfd.perception.aruco import transforms_to_pose7
    from drake_lfd.se3 import matrix_to_pose7

    rng = np.random.default_rng(7)
    X = np.tile(np.eye(4), (4000, 1, 1))
    for i in range(X.shape[0]):
        r = rng.normal(size=3)
        r *= rng.choice([1e-9, 1e-3, 0.5, 3.0, np.pi]) / np.linalg.norm(r)
        X[i, :3, :3] = cv2.Rodrigues(r)[0]
        X[i, :3, 3] = rng.normal(size=3)
    for pair in X.reshape(-1, 2, 4, 4):
        assert np.array_equal(transforms_to_pose7(pair), matrix_to_pose7(pair))
    # Each of the four branches (largest of the diagonal and the trace) is among them.
    R = X[:, :3, :3]
    branch = np.argmax(np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2], np.trace(R, axis1=1, axis2=2)], 1), 1)
    assert set(branch) == {0, 1, 2, 3}
    skew = X[:2].copy()
    skew[0, :3, :3] *= 1.001  # not orthogonal: scipy orthogonalizes it, and so does this
    assert np.array_equal(transforms_to_pose7(skew), matrix_to_pose7(skew))
    mirror = X[:1].copy()
    mirror[0, :3, 0] *= -1.0
    with pytest.raises(ValueError):
        transforms_to_pose7(mirror)


def test_world_poses_on_floats_are_transforms_to_pose7_bitwise():
    """The tracker's per-hand conversion on floats gives :func:`transforms_to_pose7`'s rows to the bit (one or
    two transforms, every branch), and hands a matrix that is not a rotation to it (scipy's own handling)."""
    import cv2

    from drake_lfd.perception.aruco import _world_poses7, transforms_to_pose7

    rng = np.random.default_rng(3)
    for _ in range(2000):
        n = int(rng.integers(1, 3))
        world = []
        for _ in range(n):
            X = np.eye(4)
            r = rng.normal(size=3)
            r *= rng.choice([1e-9, 1e-3, 0.5, 3.0, np.pi]) / np.linalg.norm(r)
            X[:3, :3] = cv2.Rodrigues(r)[0]
            X[:3, 3] = rng.normal(size=3)
            world.append(X)
        assert np.array_equal(_world_poses7(world), transforms_to_pose7(np.stack(world)))
    skew = [world[0].copy()]
    skew[0][:3, :3] *= 1.001
    assert np.array_equal(_world_poses7(skew), transforms_to_pose7(np.stack(skew)))
    mirror = [world[0].copy()]
    mirror[0][:3, 0] *= -1.0
    with pytest.raises(ValueError):
        _world_poses7(mirror)


def test_grey_decode_tracks_as_the_colour_decode(seq20, camera, tracked20):
    """An MJPG file is decoded straight to grey (the JPEG's luminance): the same hands valid in the same frames,
    and poses within a small fraction of their error against the truth of the colour decode's."""
    colour = VideoHandSource(seq20.out.video, ArucoHandTracker(camera, seq20.config.marker_length), grey_decode=False)
    grey = VideoHandSource(seq20.out.video, ArucoHandTracker(camera, seq20.config.marker_length))
    assert grey.grey_decode and not colour.grey_decode
    oc, og = colour.read_all(), tracked20[0]
    assert len(oc) == len(og) == seq20.t.size
    vc, vg = np.array([o.valid for o in oc]), np.array([o.valid for o in og])
    assert np.array_equal(vc, vg)
    P, Q = np.array([o.poses for o in oc])[vc], np.array([o.poses for o in og])[vg]
    assert np.max(np.linalg.norm(P[:, :3] - Q[:, :3], axis=1)) < 0.001  # m; the error against the truth: 4-12 mm
    assert np.max(np.degrees(rotation_angle_between(P[:, 3:], Q[:, 3:]))) < 0.5
    assert not np.array_equal(P, Q)  # the grey path did run: the luminance is not the colour round trip's grey


def test_a_video_that_is_not_mjpg_is_decoded_in_colour(tmp_path, camera):
    import cv2

    path = tmp_path / "other.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"XVID"), 30.0, (640, 480))
    if not w.isOpened():
        pytest.skip("this OpenCV build writes no XVID")
    for i in range(5):
        w.write(np.full((480, 640, 3), 60 + 10 * i, np.uint8))
    w.release()
    src = VideoHandSource(path, ArucoHandTracker(camera))
    assert not src.grey_decode
    obs = src.read_all()
    assert len(obs) == 5 and not any(o.valid.any() for o in obs)


def _grey_frames(path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            return frames
        frames.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))


@pytest.mark.parametrize("order", ["in order", "shuffled"])
def test_detection_near_the_last_markers_is_the_whole_images(seq20, seq_long, camera, order):
    """Searching near the last frame's markers finds what the whole image's search finds: the same markers in
    every frame, the corners to well within the corner refinement's own accuracy (0.1 px), nearly all to float
    rounding; frames in a shuffled order (markers jumping far between frames) too, by the whole-image search."""
    rng = np.random.default_rng(7)
    for seq in (seq20, seq_long):
        frames = _grey_frames(seq.out.video)
        if order == "shuffled":
            frames = [frames[i] for i in rng.permutation(len(frames))]
        whole = ArucoHandTracker(camera, seq.config.marker_length, near_last=False)
        near = ArucoHandTracker(camera, seq.config.marker_length)
        diffs = []
        for grey in frames:
            a, b = whole.detect(grey), near.detect(grey)
            assert sorted(a) == sorted(b)
            diffs += [float(np.abs(a[m] - b[m]).max()) for m in a]
        diffs = np.array(diffs)
        assert diffs.max() < 0.05 and np.mean(diffs < 1e-4) > 0.98
        if order == "in order":
            assert near.frames_near > 0.5 * len(frames) and whole.frames_near == 0
        else:  # the jumps sent many frames to the whole image
            assert near.frames_whole > 0.4 * len(frames)


def test_tracking_near_the_last_markers_gives_the_same_observations(seq20, camera, tracked20):
    src = VideoHandSource(seq20.out.video, ArucoHandTracker(camera, seq20.config.marker_length, near_last=False))
    oa, ob = src.read_all(), tracked20[0]
    assert np.array_equal([o.valid for o in oa], [o.valid for o in ob])
    assert [o.reason for o in oa] == [o.reason for o in ob]
    assert np.max(np.abs(np.array([o.poses for o in oa]) - np.array([o.poses for o in ob]))) < 1e-4
