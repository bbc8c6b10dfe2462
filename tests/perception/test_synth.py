import json

import cv2
import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception.synth import (
    LEFT_WRIST,
    RIGHT_WRIST,
    SynthConfig,
    carry_motion,
    frame_events,
    keypoint_columns,
)
from drake_lfd.se3 import relative_pose7, rotation_angle_between


def test_hands_are_rigidly_attached_to_the_box(seq20):
    # The closed chain: the hand-to-hand transform is the same in every frame.
    rel = relative_pose7(seq20.truth[:, 0], seq20.truth[:, 1])
    assert np.allclose(rel[:, :3], rel[0, :3], atol=1e-8)  # the CSV holds 9 significant digits
    assert np.all(rotation_angle_between(rel[:, 3:], rel[0, 3:]) < 1e-7)


def test_motion_is_smooth_and_human_like():
    cfg = SynthConfig(duration=6.0)
    m = carry_motion(cfg)
    dt = 1.0 / cfg.fps
    v = np.diff(m.left[:, :3], axis=0) / dt
    a = np.diff(v, axis=0) / dt
    speed = np.linalg.norm(v, axis=1)
    # A box carried by hand: under 0.5 m/s, accelerations a few m/s^2 at most, no step.
    assert speed.max() < 0.5 and np.linalg.norm(a, axis=1).max() < 3.0
    # It turns (both ways) and changes height.
    yaw = np.degrees(np.unwrap(2 * np.arctan2(m.box[:, 5], m.box[:, 6])))
    assert yaw.max() > 10 and yaw.min() < -10
    assert np.ptp(m.box[:, 2]) > 0.06


def test_events_have_the_configured_fractions():
    cfg = SynthConfig(duration=5.0, drop_fraction=0.1, occlusion_fraction=0.1, long_occlusion=1.0)
    ev = frame_events(cfg)
    n = cfg.n_frames
    assert ev["dropped"].sum() == round(0.1 * n)
    occ = ev["occluded_left"] | ev["occluded_right"]
    assert occ.sum() == round(0.1 * n) + round(1.0 * cfg.fps)
    assert not (occ & ev["dropped"]).any()
    # The long occlusion covers both hands for 1 s in the middle.
    both = ev["occluded_left"] & ev["occluded_right"]
    mid = slice(n // 2 - 10, n // 2 + 10)
    assert both[mid].all()


def test_seeded():
    a, b, c = (carry_motion(SynthConfig(seed=s)) for s in (1, 1, 2))
    assert np.array_equal(a.left, b.left) and not np.allclose(a.left, c.left)
    ea, eb = frame_events(SynthConfig(seed=1)), frame_events(SynthConfig(seed=1))
    assert all(np.array_equal(ea[k], eb[k]) for k in ea)


def test_video_and_files(seq20):
    out = seq20.out
    cap = cv2.VideoCapture(str(out.video))
    frames = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    assert len(frames) == seq20.config.n_frames == seq20.t.size
    assert frames[0].shape == (480, 640, 3)
    assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    dropped = np.flatnonzero(seq20.events["dropped"])
    assert all(frames[i].max() < 40 for i in dropped)  # black (up to codec noise)
    meta = json.loads(out.meta.read_text())
    assert meta["config"]["marker_ids"] == [0, 1] and meta["frames"] == len(frames)
    header = out.keypoints.read_text().splitlines()[0].split(",")
    assert header == keypoint_columns() and len(header) == 2 + 17 * 4


def test_keypoint_depths_are_camera_z_of_the_wrists(seq20, camera):
    data = np.genfromtxt(seq20.out.keypoints, delimiter=",", names=True)
    for w, k in ((LEFT_WRIST, 0), (RIGHT_WRIST, 1)):
        _, z = camera.project(seq20.truth[:, k, :3])
        d = data[f"kp{w}_depth"]
        ok = ~seq20.lost[:, k] & np.isfinite(d)
        assert ok.sum() > 0.8 * (~seq20.lost[:, k]).sum()
        assert np.abs(d[ok] - z[ok]).max() < 0.03
        # Dropped frames carry no keypoints: zero confidence, NaN depth.
        assert np.all(data[f"kp{w}_conf"][seq20.events["dropped"]] == 0)
        assert np.all(np.isnan(d[seq20.events["dropped"]]))


@pytest.mark.parametrize("kwargs, field", [
    ({"drop_fraction": 1.2}, "drop_fraction"), ({"duration": 0}, "duration"),
    ({"marker_ids": (3, 3)}, "marker_ids"), ({"dictionary": "DICT_9X9"}, "dictionary"),
    ({"drop_fraction": 0.5, "occlusion_fraction": 0.4}, "clean"),
])
def test_bad_config(kwargs, field):
    with pytest.raises(DrakeLfdError, match=field):
        SynthConfig(**kwargs)


def test_cli(tmp_path, capsys):
    from drake_lfd.cli import main

    rc = main(["synth-hands", "--out", str(tmp_path / "s"), "--duration", "0.5", "--hold-start", "0.1", "--seed", "4"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "15/15 frames" in err  # progress on stderr
    for name in ("hands.avi", "keypoints.csv", "truth_left.csv", "truth_right.csv", "frames.csv", "synth.json"):
        assert (tmp_path / "s" / name).stat().st_size > 0
    assert main(["synth-hands", "--out", str(tmp_path / "s"), "--drop-fraction", "2", "--quiet"]) == 2
    assert "--drop-fraction" in capsys.readouterr().err
