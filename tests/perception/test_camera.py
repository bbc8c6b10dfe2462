import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.perception.camera import (
    CameraModel,
    adam_head_camera_pose,
    camera_from_dict,
    default_camera_path,
    load_camera,
)


def test_default_camera_is_adams_head_d435i():
    cam = load_camera()
    assert (cam.width, cam.height) == (640, 480)
    # 60 deg horizontal field of view: the image edge is 30 deg off the axis.
    assert np.isclose(np.degrees(np.arctan2(cam.width / 2, cam.fx)), 30.0)
    assert cam.fx == cam.fy and (cam.cx, cam.cy) == (320.0, 240.0)
    # Optical centre: head origin + Ry(pi/4) (0.115, 0, 0.03).
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    assert np.allclose(cam.X_WC[:3, 3], [0.007 + 0.115 * c + 0.03 * s, 0.0, 1.254 - 0.115 * s + 0.03 * c], atol=1e-12)


def test_camera_looks_down_at_the_workspace_in_front():
    cam = load_camera()
    axis = cam.X_WC[:3, 2]  # optical z in the world
    assert np.allclose(axis, [np.cos(np.pi / 4), 0.0, -np.sin(np.pi / 4)], atol=1e-12)
    # Image right is the robot's right (world -y), image down has a downward component.
    assert np.allclose(cam.X_WC[:3, 0], [0, -1, 0], atol=1e-12)
    assert cam.X_WC[2, 1] < 0
    # A point on the workspace in front of the robot is in the image, in front of the camera.
    uv, z = cam.project([[0.6, 0.0, 0.7]])
    assert cam.in_image(uv)[0] and z[0] > 0


def test_tilt_zero_looks_straight_ahead_and_tilt_pi_2_straight_down():
    assert np.allclose(adam_head_camera_pose(0.0)[:3, 2], [1, 0, 0], atol=1e-12)
    assert np.allclose(adam_head_camera_pose(np.pi / 2)[:3, 2], [0, 0, -1], atol=1e-12)


def test_project_deproject_round_trip():
    cam = load_camera()
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(0.4, 1.2, 50), rng.uniform(-0.4, 0.4, 50), rng.uniform(0.5, 1.0, 50)])
    uv, z = cam.project(p)
    assert np.allclose(cam.to_world(cam.deproject(uv, z)), p, atol=1e-12)
    # The principal point deprojects onto the optical axis.
    q = cam.deproject([[cam.cx, cam.cy]], [2.0])
    assert np.allclose(q, [[0, 0, 2.0]])


def test_points_behind_the_camera_get_nan_pixels():
    cam = load_camera()
    behind = cam.to_world([[0.0, 0.0, -1.0]])
    uv, z = cam.project(behind)
    assert z[0] < 0 and np.all(np.isnan(uv))
    assert not cam.in_image(uv)[0]


def _base():
    return {"camera": {"width": 640, "height": 480, "horizontal_fov_deg": 60.0,
                       "extrinsics": {"head_origin": [0.007, 0, 1.254], "tilt_rad": 0.785,
                                      "optical_offset": [0.115, 0, 0.03]}}}


def test_explicit_intrinsics_and_pose_variants():
    d = {"camera": {"width": 320, "height": 240, "fx": 300.0, "fy": 301.0, "cx": 160.0, "cy": 120.0,
                    "X_WC": [1, 2, 3, 0, 0, 0, 1]}}
    cam = camera_from_dict(d, "x.yaml")
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (300.0, 301.0, 160.0, 120.0)
    assert np.allclose(cam.X_WC[:3, 3], [1, 2, 3])


@pytest.mark.parametrize("edit, field", [
    (lambda c: c.pop("width"), "camera.width"),
    (lambda c: c.update(height="tall"), "camera.height"),
    (lambda c: c["extrinsics"].update(tilt_rad=2.0), "camera.extrinsics.tilt_rad"),
    (lambda c: c["extrinsics"].update(head_origin=[0, 1]), "camera.extrinsics.head_origin"),
    (lambda c: c["extrinsics"].pop("optical_offset"), "camera.extrinsics.optical_offset"),
    (lambda c: c.update(focal=3), "camera.focal"),
    (lambda c: c.update(fx=500.0), "fx"),
    (lambda c: c.update(horizontal_fov_deg=200.0), "horizontal_fov_deg"),
    (lambda c: c.pop("extrinsics"), "camera.extrinsics"),
])
def test_bad_fields_are_named_with_the_file(edit, field):
    d = _base()
    edit(d["camera"])
    with pytest.raises(DrakeLfdError) as e:
        camera_from_dict(d, "cams/bad.yaml")
    assert "cams/bad.yaml" in str(e.value) and field in str(e.value)


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(DrakeLfdError, match="cannot read camera file"):
        load_camera(tmp_path / "none.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera: [unclosed")
    with pytest.raises(DrakeLfdError, match="not valid YAML"):
        load_camera(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(DrakeLfdError, match="top-level mapping 'camera:'"):
        load_camera(bad)


def test_bare_name_is_found_in_models_cameras():
    assert np.allclose(load_camera("adam_head_d435i").X_WC, load_camera(default_camera_path()).X_WC)


def test_constructor_validates():
    with pytest.raises(DrakeLfdError, match="fx"):
        CameraModel(640, 480, -1.0, 500.0, 320.0, 240.0)
    with pytest.raises(DrakeLfdError, match="X_WC"):
        CameraModel(640, 480, 500.0, 500.0, 320.0, 240.0, X_WC=np.diag([1.0, 1.0, -1.0, 1.0]))


def test_perception_layer_does_not_import_pydrake():
    import subprocess
    import sys

    code = ("import sys; import drake_lfd.perception.camera, drake_lfd.perception.synth, drake_lfd.perception.aruco, "
            "drake_lfd.perception.keypoints, drake_lfd.perception.safety, drake_lfd.perception.synth_cli; "
            "print(any(m.split('.')[0] == 'pydrake' for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_urdf_head_camera_frame_agrees_with_the_camera_yaml():
    from pydrake.multibody.plant import MultibodyPlant

    from drake_lfd.perception.camera import camera_pose7, load_camera
    from drake_lfd.se3 import pose7_to_matrix
    from drake_lfd.systems.adam import add_adam, make_parser

    plant = MultibodyPlant(0.0)
    adam = add_adam(plant, make_parser(plant))
    plant.Finalize()
    X = plant.GetFrameByName("head_camera_optical", adam).CalcPoseInWorld(plant.CreateDefaultContext()).GetAsMatrix4()
    assert np.abs(X - pose7_to_matrix(camera_pose7(load_camera()))).max() < 1e-9
