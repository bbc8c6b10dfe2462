"""Scenario files, their errors, and the scene build_scene makes from them."""

import numpy as np
import pytest
from pydrake.multibody.plant import ContactModel, DiscreteContactApproximation
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import ADAM_NOMINAL_Q, ARM_SIDES
from drake_lfd.systems.scenario import (
    BoxSpec,
    Scenario,
    ScenarioError,
    Slot,
    build_scene,
    carry_waypoints,
    default_scenario_path,
    load_scenario,
)

SCENARIOS = ["box_shelf", "box_shelf_wide"]


def build(scenario=None, time_step=None):
    builder = DiagramBuilder()
    scene = build_scene(builder, scenario, time_step=time_step)
    diagram = builder.Build()
    return scene, diagram, diagram.CreateDefaultContext()


def test_default_scenario_loads_into_typed_dataclasses():
    scenario = load_scenario()
    assert scenario.source == str(default_scenario_path())
    assert isinstance(scenario, Scenario)
    assert isinstance(scenario.box, BoxSpec)
    assert all(isinstance(s, Slot) for s in scenario.slots)
    assert scenario.pick.name == "pick"
    assert len(scenario.slots) >= 3
    heights = {round(s.X_WO.xyz[2], 3) for s in scenario.slots}
    depths = {round(s.X_WO.xyz[0], 3) for s in scenario.slots}
    assert len(heights) >= 2 and len(depths) >= 2
    assert scenario.box.width == pytest.approx(0.20)
    assert scenario.slot("low_front").name == "low_front"
    assert scenario.slot("pick") is scenario.pick
    with pytest.raises(ScenarioError, match="no slot 'attic'"):
        scenario.slot("attic")


def test_wide_scenario_has_a_wider_box():
    assert load_scenario("box_shelf_wide").box.width > \
        load_scenario().box.width


@pytest.mark.parametrize("time_step", [0.0, 0.004])
def test_build_scene_adds_robot_scene_and_free_box(time_step):
    scenario = load_scenario()
    scene, _, context = build(scenario, time_step)
    plant = scene.plant
    assert plant.time_step() == time_step
    assert plant.num_positions() == 12 + 7  # arms + the free box
    assert set(scene.fixed) == {"table", "shelf"}
    assert plant.GetModelInstanceName(scene.box) == "box"
    assert scene.box_body.default_mass() == pytest.approx(scenario.box.mass)
    assert {s: f.name() for s, f in scene.tcp.items()} == {
        "left": "left_tcp", "right": "right_tcp"}
    assert {s: f.name() for s, f in scene.tool0.items()} == {
        "left": "left_tool0", "right": "right_tool0"}
    plant_context = plant.GetMyContextFromRoot(context)
    X_WO = plant.EvalBodyPoseInWorld(plant_context, scene.box_body)
    np.testing.assert_allclose(X_WO.translation(), scenario.pick.X_WO.xyz)
    q = plant.GetPositions(plant_context, scene.adam)
    np.testing.assert_allclose(q, scenario.initial_arm_q.q())
    assert plant.get_contact_model() == \
        ContactModel.kHydroelasticWithFallback
    if time_step > 0:
        assert plant.get_discrete_contact_approximation() == \
            DiscreteContactApproximation.kSap


def test_initial_posture_defaults_to_nominal(tmp_path):
    path = tmp_path / "bare.yaml"
    path.write_text("pick: {name: pick, X_WO: {xyz: [0.4, 0.0, 0.8]}}\n")
    np.testing.assert_allclose(load_scenario(path).initial_arm_q.q(),
                               ADAM_NOMINAL_Q)


@pytest.mark.parametrize("name", SCENARIOS)
def test_scene_starts_without_contact_between_robot_and_world(name):
    """In the default state nothing of the robot touches the box, the table
    or the rack: a simulation can start from it."""
    scene, _, context = build(name)
    query = scene.scene_graph.get_query_output_port().Eval(
        scene.scene_graph.GetMyContextFromRoot(context))
    inspector = query.inspector()
    adam_bodies = {b for b in scene.plant.GetBodyIndices(scene.adam)}
    closest = np.inf
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.05):
        owners = {scene.plant.GetBodyFromFrameId(inspector.GetFrameId(g))
                  for g in (pair.id_A, pair.id_B)}
        indices = {b.index() for b in owners}
        if indices & adam_bodies and not indices <= adam_bodies:
            closest = min(closest, pair.distance)
    assert closest > 0.01


def test_scene_holds_still_under_pd_and_gravity():
    """Half a second of the discrete scene with plant-side PD holding the
    initial posture: the box stays on the table, the arms barely sag."""
    scenario = load_scenario()
    builder = DiagramBuilder()
    scene = build_scene(builder, scenario)
    q0 = scenario.initial_arm_q.q()
    source = builder.AddSystem(ConstantVectorSource(
        np.concatenate([q0, np.zeros(12)])))
    builder.Connect(source.get_output_port(),
                    scene.plant.get_desired_state_input_port(scene.adam))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.5)
    plant_context = scene.plant.GetMyContextFromRoot(
        simulator.get_context())
    X_WO = scene.plant.EvalBodyPoseInWorld(plant_context, scene.box_body)
    np.testing.assert_allclose(X_WO.translation(), scenario.pick.X_WO.xyz,
                               atol=1e-3)
    sag = np.abs(scene.plant.GetPositions(plant_context, scene.adam) - q0)
    assert sag.max() < 0.05


def test_time_step_argument_overrides_the_file():
    scene, _, _ = build(load_scenario(), 0.002)
    assert scene.plant.time_step() == 0.002
    scene, _, _ = build("box_shelf")
    assert scene.plant.time_step() == 0.004


@pytest.mark.parametrize("name", SCENARIOS)
def test_box_rests_on_its_support_at_every_place(name):
    """At the pick pose and every slot the box touches its support, with no
    gap and no penetration (slot data and rack geometry agree)."""
    scenario = load_scenario(name)
    scene, diagram, context = build(scenario)
    plant, scene_graph = scene.plant, scene.scene_graph
    plant_context = plant.GetMyMutableContextFromRoot(context)
    box_ids = set(plant.GetCollisionGeometriesForBody(scene.box_body))
    fixed = set(scene.fixed.values())
    for place in [scenario.pick] + scenario.slots:
        plant.SetFreeBodyPose(plant_context, scene.box_body,
                              place.X_WO.to_rigid_transform())
        query = scene_graph.get_query_output_port().Eval(
            scene_graph.GetMyContextFromRoot(context))
        gaps = []
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.02):
            ids = {pair.id_A, pair.id_B}
            if not ids & box_ids:
                continue
            (other,) = ids - box_ids
            body = plant.GetBodyFromFrameId(
                query.inspector().GetFrameId(other))
            if body.model_instance() in fixed:
                gaps.append(pair.distance)
        assert gaps, f"{place.name}: the box is near no support"
        assert min(gaps) == pytest.approx(0.0, abs=1e-9), place.name
        assert min(gaps) > -1e-9, place.name


def test_carry_waypoints_run_from_pick_to_slot():
    scenario = load_scenario()
    way = carry_waypoints(scenario, "high_back")
    assert len(way) == 5
    np.testing.assert_allclose(way[0].translation(), scenario.pick.X_WO.xyz)
    np.testing.assert_allclose(way[-1].translation(),
                               scenario.slot("high_back").X_WO.xyz)
    assert way[1].translation()[0] == scenario.transport.carry_x
    assert way[3].translation()[2] == pytest.approx(
        way[-1].translation()[2] + scenario.transport.carry_above_slot)


def test_a_turned_slot_pose_gives_the_goal_keyframes():
    """goal_keyframes (the goals' keyframes) are carry_waypoints for any slot pose."""
    from pydrake.math import RigidTransform, RollPitchYaw

    from drake_lfd.systems.lfd import rigid_transform_to_pose7
    from drake_lfd.systems.wiring import goal_keyframes, slot_pose

    scenario = load_scenario()
    X = slot_pose(scenario, "low_back+yaw12")
    keys = goal_keyframes(scenario, X)
    way = carry_waypoints(scenario, X)
    np.testing.assert_array_equal(keys, [rigid_transform_to_pose7(w) for w in way])
    turned = RollPitchYaw(0, 0, np.deg2rad(12)).ToRotationMatrix()
    expected = turned @ scenario.slot("low_back").X_WO.to_rigid_transform().rotation()
    np.testing.assert_allclose(way[-1].rotation().matrix(), expected.matrix(), atol=1e-12)
    np.testing.assert_array_equal(way[2].rotation().matrix(), X.rotation().matrix())  # the slot's from in_front on
    np.testing.assert_array_equal(goal_keyframes(scenario, scenario.slot("low_back").X_WO.to_rigid_transform()),
                                  [rigid_transform_to_pose7(w) for w in carry_waypoints(scenario, "low_back")])
    assert isinstance(way[0], RigidTransform)


# -- errors ----------------------------------------------------------------


def write(tmp_path, text):
    path = tmp_path / "scene.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, field", [
    ("box: {mass: heavy}", "box.mass"),
    ("box: {mass: -1.0}", "box.mass"),
    ("box: {size: [0.2, 0.2]}", "box.size"),
    ("boxx: {mass: 1.0}", "boxx"),
    ("slots: [{name: a, X_WO: {xyz: [1, 2, x]}}]", "slots[0].X_WO.xyz[2]"),
    ("slots: [{name: a, X_WO: {xyz: [1, 2]}}]", "slots[0].X_WO.xyz"),
    ("slots: [{name: pick}]", "slots[0].name"),
    ("simulation: {time_step: -0.1}", "simulation.time_step"),
    ("simulation: {contact_model: soft}", "simulation.contact_model"),
    ("grasp: {press_depth: 0.5}", "grasp.press_depth"),
    ("initial_arm_q: {left: [0.0, 1.0]}", "initial_arm_q.left"),
    ("initial_arm_q: {right: 0.3}", "initial_arm_q.right"),
    ("directives: [{add_model: {name: t, file: 'package://drake_lfd_models/nope.sdf'}}]",
     "directives[0].add_model.file"),
    ("directives: [{add_model: {name: t, file: scene/table.sdf}}]",
     "directives[0].add_model.file"),
    ("directives: [{add_model: {name: box, file: 'package://drake_lfd_models/scene/table.sdf'}}]",
     "directives[0].add_model.name"),
    ("directives: [{add_modell: {name: t}}]", "directives[0].add_modell"),
    ("directives: [{add_weld: {parent: world, child: t, X_PC: {translation: [0, x, 0]}}}]",
     "directives[0].add_weld.X_PC"),
    ("simulation: {time_stepp: 0.1}", "simulation.time_stepp"),
])
def test_bad_scenario_errors_name_file_and_field(tmp_path, text, field):
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    assert field in message
    assert isinstance(info.value, DrakeLfdError)
    assert isinstance(info.value, ValueError)


def test_missing_scenario_file_names_the_path(tmp_path):
    with pytest.raises(ScenarioError, match="missing.yaml"):
        load_scenario(tmp_path / "missing.yaml")
    with pytest.raises(ScenarioError, match="no_such_scene"):
        load_scenario("no_such_scene")


def test_invalid_yaml_names_the_file(tmp_path):
    path = write(tmp_path, "box: [1, 2")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(path)


def test_missing_weld_frame_names_model_and_frame(tmp_path):
    path = write(tmp_path, "directives: [{add_model: {name: t, file: "
                           "'package://drake_lfd_models/scene/table.sdf'}}, "
                           "{add_weld: {parent: world, child: 't::legs'}}]")
    with pytest.raises(ScenarioError, match="legs"):
        build(load_scenario(path))


def test_sides_and_handles_cover_both_arms():
    scene, _, _ = build()
    assert set(scene.tcp) == set(ARM_SIDES) == set(scene.arm_base)
