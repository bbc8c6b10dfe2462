"""Meshcat HTML replays rendered in a real browser (headless Chromium).

The check counts saturated pixels by hue, compares them with an empty Meshcat
scene rendered the same way (its gradient and grid are grey, but the axes
triad at the origin has a few coloured pixels), and has a negative control:
the same file with WebGL disabled must show none of the objects' colours, so
the check can fail. The pick-and-place replay is checked on its last frame,
against an empty scene and against itself with the /lfd drawings hidden.

Only the browser tests skip, and only where no Chromium is found.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from drake_lfd.systems.browser_check import (
    HUES,
    camera_commands,
    check_html,
    count_hues,
    find_chromium,
    hide_commands,
    hue_mask,
    render_html,
)

REPO = Path(__file__).resolve().parents[2]

CHROMIUM = find_chromium()
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no Chromium found (apt-get install --no-install-recommends chromium "
           "fonts-dejavu-core, or set DRAKE_LFD_CHROMIUM)")

# Measured on the 1280x800 default view: the red box and blue sphere give
# ~6000 pixels each, the empty scene <= 114 of any hue (the axes triad),
# WebGL disabled 0.
MIN_DRAWN = 2000
MAX_UNDRAWN = 300


def _write_scene(path, with_objects=False):
    from pydrake.geometry import Box, Meshcat, MeshcatParams, Rgba, Sphere
    from pydrake.math import RigidTransform

    params = MeshcatParams()
    params.host = "localhost"
    meshcat = Meshcat(params)
    if with_objects:
        meshcat.SetObject("red_box", Box(0.4, 0.4, 0.4), Rgba(0.9, 0.1, 0.1, 1.0))
        meshcat.SetTransform("red_box", RigidTransform([-0.4, 0.0, 0.2]))
        meshcat.SetObject("blue_sphere", Sphere(0.25), Rgba(0.1, 0.35, 0.95, 1.0))
        meshcat.SetTransform("blue_sphere", RigidTransform([0.4, 0.0, 0.25]))
    path.write_text(meshcat.StaticHtml())
    return path


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Counts for a red box + blue sphere scene, an empty scene, and the
    scene with WebGL disabled (negative control)."""
    if CHROMIUM is None:
        pytest.skip("no Chromium found")
    tmp = tmp_path_factory.mktemp("meshcat_html")
    scene = _write_scene(tmp / "scene.html", with_objects=True)
    empty = _write_scene(tmp / "empty.html", with_objects=False)
    out = {
        "scene": check_html(scene, png_path=tmp / "scene.png"),
        "empty": check_html(empty, png_path=tmp / "empty.png"),
        "no_webgl": check_html(scene, png_path=tmp / "no_webgl.png",
                               extra_flags=("--disable-3d-apis",)),
    }
    for name, result in out.items():
        print(name, result["counts"], result["page_errors"])
    return out


def _counts(rendered, name):
    return rendered[name]["counts"]


@needs_chromium
def test_empty_scene_has_almost_no_saturated_pixels(rendered):
    assert max(_counts(rendered, "empty").values()) < MAX_UNDRAWN, _counts(rendered, "empty")


@needs_chromium
@pytest.mark.parametrize("colour", ["red", "blue"])
def test_scene_objects_are_drawn(rendered, colour):
    assert _counts(rendered, "scene")[colour] > _counts(rendered, "empty")[colour] + MIN_DRAWN
    assert rendered["scene"]["page_errors"] == []


@needs_chromium
def test_scene_draws_no_colour_it_does_not_hold(rendered):
    # Green is in neither the objects nor the axes triad: stays at the baseline.
    assert _counts(rendered, "scene")["green"] <= _counts(rendered, "empty")["green"] + MAX_UNDRAWN


@needs_chromium
@pytest.mark.parametrize("colour", ["red", "blue"])
def test_negative_control_without_webgl_draws_nothing(rendered, colour):
    # Chromium exits 0 and writes a page without the objects: the check must
    # see none of their colour, and the failure shows as a page error.
    assert _counts(rendered, "no_webgl")[colour] < MAX_UNDRAWN, _counts(rendered, "no_webgl")
    assert any("WebGL" in e for e in rendered["no_webgl"]["page_errors"])


@needs_chromium
def test_uncaught_page_errors_are_reported(tmp_path):
    page = tmp_path / "bad.html"
    page.write_text('<html><body><script>throw new Error("boom")</script></body></html>')
    result = render_html(page, virtual_time_ms=500)
    assert result["png"].is_file()
    assert any("boom" in e for e in result["page_errors"]), result["console"]


# ---- the pick-and-place replay (diagrams/pick_and_place.py) ----

PICK_AND_PLACE = REPO / "diagrams" / "pick_and_place.py"
REPLAY_SECONDS = 12.0
# Close enough that the robot, box, shelf and paths fill the middle of the frame.
REPLAY_CAMERA = ((1.35, -0.95, 1.55), (0.38, -0.02, 1.0))
# The robot's light steel blue (hue ~206 deg) is only ~50-100 saturated: it
# is counted with S > 40 in its own narrow band (the background is S < 20).
ROBOT_HUE = {"robot": (195.0, 215.0)}
ROBOT_S_MIN = 40
# Measured on the last frame (box in its slot, the last adapted paths shown):
# red 354, blue 660, green 292, yellow 208 px; with /lfd hidden 0, 37, 0, 20;
# table + box ("orange") ~49000 and robot ~10900 against an empty scene's few
# hundred at most.
MIN_PATH_PIXELS = 100
MIN_ROBOT_PIXELS = 5000
MIN_TABLE_BOX_PIXELS = 20000


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    """Runs pick_and_place.py for a short duration and renders its last frame,
    the same with the /lfd drawings hidden, and an empty scene, all from the
    same camera."""
    if CHROMIUM is None:
        pytest.skip("no Chromium found")
    tmp = tmp_path_factory.mktemp("pick_and_place")
    html, summary = tmp / "replay.html", tmp / "summary.json"
    run = subprocess.run(
        [sys.executable, str(PICK_AND_PLACE), "--duration", str(REPLAY_SECONDS),
         "--html", str(html), "--summary", str(summary), "--cache-dir", str(tmp / "skill_cache")],
        cwd=REPO, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-4000:]
    # The whole animation, then some: the page's clock passes its end, and the
    # screenshot equals the frame that seeking the animator to its end gives
    # (checked once with Playwright; same pixel counts).
    out = {"summary": json.loads(summary.read_text())}
    # The run lasts longer than asked where the speed governor slowed the motion.
    budget = int(1000 * (out["summary"]["duration_s"] + 1.0))
    render = dict(virtual_time_ms=budget, camera=REPLAY_CAMERA)
    empty = _write_scene(tmp / "empty.html")
    for name, page, hide in [("full", html, ()), ("no_lfd", html, ("/lfd",)),
                             ("empty", empty, ())]:
        result = check_html(page, png_path=tmp / f"{name}.png", hide=hide, **render)
        result["counts"].update(count_hues(result["png"], ROBOT_HUE, s_min=ROBOT_S_MIN))
        print(name, result["counts"], result["page_errors"], result["png"])
        out[name] = result
    return out


@needs_chromium
def test_replay_renders_without_page_errors(replay):
    # At least as long as asked; longer by whole half-seconds where the speed governor slowed the motion.
    extra = replay["summary"]["duration_s"] - REPLAY_SECONDS
    assert extra >= -1e-9 and extra == pytest.approx(replay["summary"].get("time_scaling_extra_s", 0.0))
    assert replay["full"]["page_errors"] == []


@needs_chromium
def test_replay_draws_robot_and_table_and_box(replay):
    full, empty = _counts(replay, "full"), _counts(replay, "empty")
    assert full["robot"] > empty["robot"] + MIN_ROBOT_PIXELS, (full, empty)
    # Table top and the brown box (hue 33 deg) share the orange band.
    assert full["orange"] > empty["orange"] + MIN_TABLE_BOX_PIXELS, (full, empty)


@needs_chromium
@pytest.mark.parametrize("colour", ["red", "blue", "green", "yellow"])
def test_replay_draws_the_trajectories(replay, colour):
    # Leader path red, follower blue, via markers yellow and green: drawn,
    # and drawn by /lfd (hiding it takes the colour back to the baseline, so
    # the robot's bluish shading is not what is counted).
    full, no_lfd, empty = (_counts(replay, k) for k in ("full", "no_lfd", "empty"))
    baseline = max(no_lfd[colour], empty[colour])
    assert full[colour] > baseline + MIN_PATH_PIXELS, (colour, full, no_lfd, empty)
    assert no_lfd[colour] < MIN_PATH_PIXELS, (colour, no_lfd)


# ---- the pixel counter itself, on synthetic images (no browser needed) ----

def test_count_hues_counts_known_patches(tmp_path):
    import cv2

    image = np.full((40, 50, 3), 128, np.uint8)          # grey: no saturation
    image[0:10, 0:10] = (20, 20, 230)                    # BGR red, hue 0
    image[10:20, 0:7] = (230, 20, 230)                   # magenta, hue 300: none
    image[20:30, 0:5] = (240, 90, 25)                    # blue (0.1, 0.35, 0.95)
    image[30:40, 0:3] = (10, 10, 20)                     # dark red: V too low
    image[0:4, 20:24] = (200, 180, 230)                  # pale red: S too low
    path = tmp_path / "patches.png"
    cv2.imwrite(str(path), image)
    counts = count_hues(path)
    assert counts == {"red": 100, "orange": 0, "yellow": 0, "green": 0,
                      "cyan": 0, "blue": 50}


def test_hue_range_wraps_through_zero():
    import cv2

    hues = np.array([[0, 5, 175, 90]], np.uint8)          # OpenCV hue = deg / 2
    hsv = np.stack([hues, np.full_like(hues, 255), np.full_like(hues, 255)], axis=-1)
    bgr = cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)
    assert hue_mask(bgr, HUES["red"]).tolist() == [[True, True, True, False]]
    assert hue_mask(bgr, (170.0, 190.0)).tolist() == [[False, False, False, True]]


def test_camera_commands_match_drakes_set_camera_pose():
    # What Drake 1.51's Meshcat.SetCameraPose([2, -1, 1.5], [0.5, 0, 0.8]) sends:
    # Meshcat's camera frame is y-up, so world (x, y, z) -> (x, z, -y).
    cmds = camera_commands((2.0, -1.0, 1.5), (0.5, 0.0, 0.8))
    assert cmds[1]["path"] == "/Cameras/default/rotated/<object>"
    assert cmds[1]["value"] == [2.0, 1.5, 1.0]
    assert cmds[2] == {"type": "set_target", "value": [0.5, 0.8, -0.0]}
    assert hide_commands("/lfd") == [{"type": "set_property", "path": "/lfd",
                                      "property": "visible", "value": False}]


def test_missing_files_raise_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="html_path"):
        render_html(tmp_path / "absent.html")
    with pytest.raises(FileNotFoundError, match="png_path"):
        count_hues(tmp_path / "absent.png")
