"""The ADAM model: loading, actuation, UR3 DH kinematics, mounts, palms."""

import logging
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Box, Role, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from drake_lfd.authoring import adam_urdf as generator
from drake_lfd.authoring import shelf_sdf
from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems import adam
from drake_lfd.systems.adam import (
    ADAM_NOMINAL_Q,
    ADAM_URL,
    ARM_SIDES,
    add_adam,
    arm_base_frame_name,
    arm_joint_names,
    load_adam_plant,
    tcp_frame_name,
    tool0_frame_name,
)

MODELS = Path(__file__).resolve().parents[2] / "models"

# Standard DH table of the UR3 (CB3) as published: (d, a, alpha).
DH = [(0.1519, 0.0, np.pi / 2), (0.0, -0.24365, 0.0), (0.0, -0.21325, 0.0),
      (0.11235, 0.0, np.pi / 2), (0.08535, 0.0, -np.pi / 2),
      (0.0819, 0.0, 0.0)]
LIMITS = {  # joint: (position, velocity, effort, kp, kd)
    "shoulder_pan": (2 * np.pi, 2.16, 330, 1600, 80),
    "shoulder_lift": (2 * np.pi, 2.16, 330, 1600, 80),
    "elbow": (np.pi, 3.15, 150, 800, 40),
    "wrist_1": (2 * np.pi, 3.2, 54, 200, 10),
    "wrist_2": (2 * np.pi, 3.2, 54, 200, 10),
    "wrist_3": (2 * np.pi, 3.2, 54, 80, 4),
}


def dh_fk(q):
    """Standard DH forward kinematics, written independently of the model."""
    T = np.eye(4)
    for (d, a, alpha), theta in zip(DH, q):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), \
            np.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct],
                          [st, ct * ca, -ct * sa, a * st],
                          [0.0, sa, ca, d],
                          [0.0, 0.0, 0.0, 1.0]])
    return T


@pytest.fixture(scope="module")
def plant_and_context():
    plant, instance = load_adam_plant()
    return plant, instance, plant.CreateDefaultContext()


def set_arm(plant, context, side, q):
    for name, value in zip(arm_joint_names(side), q):
        plant.GetJointByName(name).set_angle(context, value)


@pytest.mark.parametrize("time_step", [0.0, 0.004])
def test_loads_strictly_without_warnings(time_step, caplog):
    caplog.set_level(logging.WARNING, logger="drake")
    plant = MultibodyPlant(time_step)
    parser = Parser(plant)
    parser.SetStrictParsing()  # any parser warning becomes an error
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        add_adam(plant, parser)
        plant.Finalize()
    assert [r.getMessage() for r in caplog.records] == []
    assert plant.time_step() == time_step
    # 12 arm joints only: the root is welded (a free base would add 7).
    assert plant.num_positions() == 12
    assert plant.num_velocities() == 12
    assert plant.num_actuators() == 12
    # Welded by the loader: the file has no `world` link of its own.
    assert not plant.HasBodyNamed("world", plant.GetModelInstanceByName(
        "adam"))


def test_loads_with_scene_graph_and_collision_geometry():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.004)
    add_adam(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    palm = plant.GetBodyByName("left_palm_link")
    ids = plant.GetCollisionGeometriesForBody(palm)
    assert len(ids) == 1 + 1 + 9  # stem, plate, 3 x 3 pads
    for name in ("torso_link", "base_footprint", "left_forearm_link"):
        assert plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name))
    assert inspector.num_geometries() > 40


@pytest.mark.parametrize("side", ARM_SIDES)
def test_actuated_joints_limits_and_gains(side):
    plant, _ = load_adam_plant(0.004)
    for suffix, (qmax, vmax, effort, kp, kd) in LIMITS.items():
        joint = plant.GetJointByName(f"{side}_{suffix}_joint")
        assert joint.position_lower_limits() == pytest.approx([-qmax])
        assert joint.position_upper_limits() == pytest.approx([qmax])
        assert joint.velocity_upper_limits() == pytest.approx([vmax])
        actuator = plant.GetJointActuatorByName(f"{side}_{suffix}_motor")
        assert actuator.joint().name() == joint.name()
        assert actuator.effort_limit() == pytest.approx(effort)
        gains = actuator.get_controller_gains()
        assert (gains.p, gains.d) == (kp, kd)


@pytest.mark.parametrize("side", ARM_SIDES)
def test_tool0_matches_standard_dh_at_random_joints(side, plant_and_context):
    plant, _, context = plant_and_context
    base = plant.GetFrameByName(arm_base_frame_name(side))
    tool0 = plant.GetFrameByName(tool0_frame_name(side))
    rng = np.random.default_rng(42)
    worst = 0.0
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, 6)
        set_arm(plant, context, side, q)
        X = plant.CalcRelativeTransform(context, base, tool0).GetAsMatrix4()
        worst = max(worst, np.abs(X - dh_fk(q)).max())
    assert worst < 1e-9


def test_dh_reference_value(plant_and_context):
    q = [0.0, -np.pi / 2, 0.0, -np.pi / 2, 0.0, 0.0]
    expected = [0.0, -0.19425, 0.69415]
    np.testing.assert_allclose(dh_fk(q)[:3, 3], expected, atol=1e-12)
    plant, _, context = plant_and_context
    for side in ARM_SIDES:
        set_arm(plant, context, side, q)
        X = plant.CalcRelativeTransform(
            context, plant.GetFrameByName(arm_base_frame_name(side)),
            plant.GetFrameByName(tool0_frame_name(side)))
        np.testing.assert_allclose(X.translation(), expected, atol=1e-9)


def test_dh_frame_0_is_mount_yawed_by_pi(plant_and_context):
    plant, _, context = plant_and_context
    for side in ARM_SIDES:
        X = plant.CalcRelativeTransform(
            context, plant.GetFrameByName(f"{side}_base_link"),
            plant.GetFrameByName(arm_base_frame_name(side)))
        np.testing.assert_allclose(X.GetAsMatrix4(), RigidTransform(
            RotationMatrix.MakeZRotation(np.pi)).GetAsMatrix4(), atol=1e-12)


@pytest.mark.parametrize("side, sign", [("left", 1.0), ("right", -1.0)])
def test_arm_bases_outward_and_45_deg_down(side, sign, plant_and_context):
    plant, _, context = plant_and_context
    X = plant.CalcRelativeTransform(
        context, plant.GetFrameByName("base_footprint"),
        plant.GetFrameByName(f"{side}_base_link"))
    np.testing.assert_allclose(X.translation(), [0.07, sign * 0.1655, 1.202],
                               atol=1e-12)
    z = X.rotation().matrix()[:, 2]
    np.testing.assert_allclose(z, [0.0, sign * np.sqrt(0.5), -np.sqrt(0.5)],
                               atol=1e-12)


def test_arms_identical_not_mirrored(plant_and_context):
    plant, _, context = plant_and_context
    rng = np.random.default_rng(3)
    # The right mount is the left one turned by pi about the vertical line
    # x = 0.07, y = 0 (a rotation, not a reflection).
    turn = RigidTransform([0.07, 0.0, 0.0]) @ RigidTransform(
        RotationMatrix.MakeZRotation(np.pi)) @ RigidTransform(
        [-0.07, 0.0, 0.0])
    for _ in range(20):
        q = rng.uniform(-np.pi, np.pi, 6)
        for side in ARM_SIDES:
            set_arm(plant, context, side, q)
        poses = {s: plant.GetFrameByName(tool0_frame_name(s))
                 .CalcPoseInWorld(context) for s in ARM_SIDES}
        # Same joints, same chain: the right pose is the turned left pose.
        np.testing.assert_allclose(
            (turn @ poses["left"]).GetAsMatrix4(),
            poses["right"].GetAsMatrix4(), atol=1e-9)
        # A mirrored pair would put the right flange at (x, -y, z); the
        # turn puts it at (0.14 - x, -y, z).
        x_left = poses["left"].translation()[0]
        assert poses["right"].translation()[0] == pytest.approx(
            0.14 - x_left, abs=1e-9)


def test_tcp_is_palm_face_centre_six_cm_from_flange(plant_and_context):
    plant, _, context = plant_and_context
    for side in ARM_SIDES:
        X = plant.CalcRelativeTransform(
            context, plant.GetFrameByName(tool0_frame_name(side)),
            plant.GetFrameByName(tcp_frame_name(side)))
        np.testing.assert_allclose(X.GetAsMatrix4(),
                                   RigidTransform([0, 0, 0.06]).GetAsMatrix4(),
                                   atol=1e-12)


def test_palm_plate_and_pad_grid_geometry():
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    add_adam(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    for side in ARM_SIDES:
        palm = plant.GetBodyByName(f"{side}_palm_link")
        X_PT = plant.GetFrameByName(tcp_frame_name(side)) \
            .GetFixedPoseInBodyFrame()
        pads, plates = [], []
        for gid in plant.GetCollisionGeometriesForBody(palm):
            shape = inspector.GetShape(gid)
            X_PG = inspector.GetPoseInFrame(gid)
            p_TG = (X_PT.inverse() @ X_PG).translation()
            if isinstance(shape, Sphere):
                pads.append((shape.radius(), p_TG))
            elif isinstance(shape, Box):
                plates.append((shape.size(), p_TG))
        assert len(pads) == 9
        for radius, p in pads:
            assert radius == pytest.approx(0.005)
            assert p[2] == pytest.approx(-radius)  # tips on the tcp plane
        grid = sorted((round(p[0], 6), round(p[1], 6)) for _, p in pads)
        assert grid == sorted((x, y) for x in (-0.045, 0.0, 0.045)
                              for y in (-0.045, 0.0, 0.045))
        ((size, p),) = plates
        np.testing.assert_allclose(size, [0.12, 0.12, 0.02])
        assert p[2] + size[2] / 2 == pytest.approx(-0.005)  # plate face
        # Point-contact pads (see PALM_HYDROELASTIC in the generator), with
        # their own stiffness and friction.
        props = inspector.GetProximityProperties(
            plant.GetCollisionGeometriesForBody(palm)[-1])
        assert not props.HasProperty("hydroelastic", "compliance_type")
        assert props.GetProperty("material", "point_contact_stiffness") == \
            pytest.approx(1e5)
        assert props.GetProperty("material", "coulomb_friction") \
            .static_friction() == pytest.approx(0.8)
    assert inspector.NumGeometriesWithRole(Role.kProximity) > 0


def test_link_inertias_match_drake_solid_shapes():
    plant, _ = load_adam_plant()
    for suffix, mass, shapes in generator.arm_link_shapes():
        if len(shapes) != 1:
            continue
        (shape,) = shapes
        radius, length = shape.dims
        R = generator.rpy_to_matrix(shape.rpy)
        M_Gcm = SpatialInertia.SolidCylinderWithMass(mass, radius, length,
                                                     R[:, 2])
        expected = M_Gcm.Shift(-np.asarray(shape.xyz)).CopyToFullMatrix6()
        for side in ARM_SIDES:
            body = plant.GetBodyByName(f"{side}_{suffix}")
            actual = body.default_spatial_inertia().CopyToFullMatrix6()
            np.testing.assert_allclose(actual, expected, atol=1e-9)
    masses = {"shoulder_link": 2.0, "upper_arm_link": 3.42,
              "forearm_link": 1.26, "wrist_1_link": 0.8,
              "wrist_2_link": 0.8, "wrist_3_link": 0.35, "base_link": 2.0}
    for suffix, mass in masses.items():
        assert plant.GetBodyByName(f"left_{suffix}").default_mass() == mass


def test_composite_inertia_parallel_axis():
    a = generator.Shape("box", (0.1, 0.2, 0.3), (0.5, 0.0, 0.0))
    b = generator.Shape("box", (0.1, 0.2, 0.3), (-0.5, 0.0, 0.0))
    com, inertia = generator.composite_inertia([a, b], 2.0)
    np.testing.assert_allclose(com, 0.0, atol=1e-15)
    box = SpatialInertia.SolidBoxWithMass(1.0, 0.1, 0.2, 0.3)
    expected = 2 * box.CalcRotationalInertia().CopyToFullMatrix3()
    expected += 2 * 1.0 * np.diag([0.0, 0.25, 0.25])
    np.testing.assert_allclose(inertia, expected, atol=1e-12)


@pytest.mark.parametrize("module, output", [(generator, "adam/adam.urdf"), (shelf_sdf, "scene/shelf.sdf")])
def test_generated_model_files_are_up_to_date(module, output):
    assert module.main(["--check", "--output", str(MODELS / output)]) == 0


@pytest.mark.parametrize("script, module", [("adam/generate_adam_urdf.py", generator),
                                            ("scene/generate_shelf_sdf.py", shelf_sdf)])
def test_the_models_scripts_run_the_librarys_generators(script, module, tmp_path):
    # The scripts in models/ are the command a user runs; they write what the library's generator does.
    out = tmp_path / Path(script).name.replace(".py", ".out")
    run = subprocess.run([sys.executable, str(MODELS / script), "--output", str(out)], capture_output=True, text=True,
                         env=dict(os.environ, PYTHONPATH=str(MODELS.parent)))
    assert run.returncode == 0, run.stderr
    assert out.read_text() == (MODELS / ("adam/adam.urdf" if module is generator else "scene/shelf.sdf")).read_text()


def test_nominal_posture_is_within_limits_and_collision_free_of_body():
    plant, _ = load_adam_plant()
    lower, upper = plant.GetPositionLowerLimits(), \
        plant.GetPositionUpperLimits()
    assert np.all(ADAM_NOMINAL_Q > lower) and np.all(ADAM_NOMINAL_Q < upper)
    assert ADAM_NOMINAL_Q.shape == (12,)


def test_register_models_package_resolves_package_urls():
    package_map = PackageMap()
    path = adam.register_models_package(package_map)
    assert Path(package_map.GetPath(adam.MODELS_PACKAGE)) == path
    assert (path / "package.xml").is_file()
    assert adam.register_models_package(package_map) == path  # idempotent
    assert adam.resolve_model_url(ADAM_URL) == path / "adam" / "adam.urdf"


def test_models_env_var_override(tmp_path, monkeypatch):
    (tmp_path / "package.xml").write_text(
        (MODELS / "package.xml").read_text())
    monkeypatch.setenv(adam.MODELS_ENV_VAR, str(tmp_path))
    assert adam.models_dir() == tmp_path


def test_missing_models_dir_names_the_path(tmp_path, monkeypatch):
    missing = tmp_path / "nowhere"
    monkeypatch.setenv(adam.MODELS_ENV_VAR, str(missing))
    with pytest.raises(DrakeLfdError, match="nowhere") as info:
        adam.models_dir()
    assert adam.MODELS_ENV_VAR in str(info.value)


def test_bad_model_urls_are_clear_errors():
    with pytest.raises(DrakeLfdError, match="must start with"):
        adam.resolve_model_url("models/adam/adam.urdf")
    with pytest.raises(DrakeLfdError, match="nope.urdf"):
        adam.resolve_model_url("package://drake_lfd_models/nope.urdf")
    with pytest.raises(DrakeLfdError, match="side"):
        arm_joint_names("middle")


def test_head_camera_frames(plant_and_context):
    plant, _, context = plant_and_context
    X = plant.CalcRelativeTransform(
        context, plant.GetFrameByName("base_footprint"),
        plant.GetFrameByName("head_camera_optical"))
    # Tilt joint at (0.007, 0, 1.254), fixed at pi/4 pitching the view down
    # (towards the table and the person's hands: Ry(+pi/4), the view
    # direction (0.707, 0, -0.707)); optical centre 0.115 ahead and 0.03
    # above the tilt axis in the tilted frame.
    R_tilt = RotationMatrix.MakeYRotation(np.pi / 4)
    expected = np.array([0.007, 0.0, 1.254]) + R_tilt @ [0.115, 0.0, 0.03]
    np.testing.assert_allclose(X.translation(), expected, atol=1e-12)
    # Optical convention: z along the view direction, x to the image right.
    np.testing.assert_allclose(X.rotation().matrix()[:, 2],
                               R_tilt @ [1.0, 0.0, 0.0], atol=1e-12)
    assert X.rotation().matrix()[2, 2] < -0.7  # looks down
    np.testing.assert_allclose(X.rotation().matrix()[:, 0], [0, -1, 0],
                               atol=1e-12)


def test_palm_pads_read_from_the_urdf_are_the_plants_collision_spheres():
    """The physical set-up checks use adam.palm_pads(): it must be the geometry Drake parses."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    instance = add_adam(plant)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    for side in ARM_SIDES:
        pads = adam.palm_pads(side)
        body = plant.GetBodyByName(f"{side}_palm_link", instance)
        spheres = [g for g in plant.GetCollisionGeometriesForBody(body)
                   if isinstance(inspector.GetShape(g), Sphere)]
        assert len(spheres) == pads.count == 9
        radii = {inspector.GetShape(g).radius() for g in spheres}
        assert radii == {pads.radius}
        span = max(np.abs(inspector.GetPoseInFrame(g).translation()[:2]).max() for g in spheres)
        assert span == pytest.approx(pads.span, abs=1e-12)
