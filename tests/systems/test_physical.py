"""The physical station and the physical pick-and-place run.

The station keeps the kinematic station's port contract with Drake's own C++
systems on the plant's step; the run carries the box by contact (squeezed
between the palm pads) through two goal changes, one to a rotated slot; an
uncoupled follower on the same run shows that the coupling is what holds the
box; bad settings and goals are refused before the run.
"""

from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.physical_station import (
    PhysicalSetupError,
    add_physical_station,
    check_physical_scenario,
    initialize_physical_station,
    load_simulation_spec,
)
from drake_lfd.systems.pick_and_place import PickAndPlaceOptions, prepare_task
from drake_lfd.systems.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
DEMO_Q0 = np.loadtxt(ROOT / "models" / "demos" / "box_demo_joints.csv", delimiter=",", skiprows=1, max_rows=1)[1:13]


@pytest.fixture(scope="module")
def coupled(run_pick_and_place):
    return run_pick_and_place()


@pytest.fixture(scope="module")
def uncoupled(run_pick_and_place):
    # Unwatched, to show what the coupling does (the watchdog would stop the run when the box slips out).
    return run_pick_and_place(uncoupled=True, no_watchdog=True)


def test_station_ports_hold_still_and_report_the_box():
    scenario = load_scenario()
    scenario.simulation = load_simulation_spec()
    builder = DiagramBuilder()
    station = add_physical_station(builder, scenario)
    assert station.mode == "physical"
    src = builder.AddSystem(ConstantVectorSource(DEMO_Q0))
    builder.Connect(src.get_output_port(), station.arm_positions_input)
    diagram = builder.Build()
    # Everything on the plant's step is Drake's own C++ (the Python monitor runs at the tick only).
    for name in ("interpolator", "gravity_compensation"):
        assert type(station.systems[name]).__module__.startswith("pydrake")
    for name in ("box_pose", "arm_positions_measured"):
        assert type(station.systems[name]).__module__.startswith("pydrake")
    assert station.arm_positions_input.size() == 12
    assert station.arm_positions_output.size() == 12 and station.box_pose_output.size() == 7
    sim = Simulator(diagram)
    initialize_physical_station(station, sim.get_mutable_context(), diagram, DEMO_Q0)
    sim.AdvanceTo(1.0)
    ctx = sim.get_context()
    def read(port, name):
        return port.Eval(station.diagram.GetMyContextFromRoot(ctx))

    q = read(station.arm_positions_output, "arm_positions_measured")
    # Gravity compensation + PD: the arms stay where commanded (without it they sag ~0.05 rad).
    assert np.abs(q - DEMO_Q0).max() < 2e-3
    box = read(station.box_pose_output, "box_pose")
    X = station.plant.EvalBodyPoseInWorld(station.plant.GetMyContextFromRoot(ctx), station.box_body)
    np.testing.assert_allclose(box[:3], X.translation(), atol=1e-12)
    q_wxyz = X.rotation().ToQuaternion().wxyz()
    assert abs(abs(np.dot(box[[6, 3, 4, 5]], q_wxyz)) - 1) < 1e-9
    # At rest on the table at the pick pose, the palms clear of it: nothing squeezes.
    assert np.linalg.norm(box[:3] - scenario.pick.X_WO.xyz) < 0.003
    log = station.systems["squeeze_monitor"].log
    assert len(log.t) >= 30 and np.allclose(log.arrays()[1], 0.0)
    assert log.touching[-1] == ["table"]
    # The monitor's walk (ints for the body indices) against the contacts summed plainly, body by body.
    monitor = station.systems["squeeze_monitor"]
    results = station.plant.get_contact_results_output_port().Eval(station.plant.GetMyContextFromRoot(ctx))
    got = monitor.box_contacts(results)
    box_i, inspector = station.box_body.index(), monitor._scene_graph.model_inspector()
    forces = []  # (the other body's name, the force on the box)
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        a, b = info.bodyA_index(), info.bodyB_index()
        if box_i in (a, b):
            forces.append((station.plant.get_body(a if b == box_i else b).name(), info.contact_force()))
    for i in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(i)
        surf = info.contact_surface()
        a, b = (station.plant.GetBodyFromFrameId(inspector.GetFrameId(g)).index() for g in (surf.id_M(), surf.id_N()))
        if box_i in (a, b):
            forces.append((station.plant.get_body(a if b == box_i else b).name(), info.F_Ac_W().translational()))
    assert forces, "the box at rest on the table has contacts"
    others = [(n, f) for n, f in forces if not n.endswith("_palm_link")]
    assert sorted(station.plant.get_body(b).name() for b in got.touching) == sorted({n for n, _ in others}) == ["table"]
    np.testing.assert_allclose(got.support, sum(np.linalg.norm(f) for _, f in others), rtol=1e-12)
    np.testing.assert_allclose(got.max_force, max(np.linalg.norm(f) for _, f in forces), rtol=1e-12)
    assert not np.any(got.palm_force[0]) and not np.any(got.palm_force[1])


def test_coupled_run_carries_the_box_to_the_changed_slot(coupled):
    s = coupled
    assert s["mode"] == "physical" and s["goal_changes"] >= 2
    assert any("yaw" in g["slot"] for g in s["goals"])
    assert s["contact_model"].startswith("hydroelastic") and s["time_step_s"] > 0
    assert not s["box_dropped"]
    assert s["box_final_position_error_m"] <= 0.02
    assert s["box_slip_max_m"] <= 0.010
    assert s["box_tilt_max_rad"] <= np.deg2rad(3.0)
    assert s["closed_chain_position_error_max_m"] <= 0.005            # executed, during transport
    assert s["closed_chain_rotation_error_max_rad"] <= np.deg2rad(2.0)
    assert s["closed_chain_command_error_max_m"] <= 1e-9
    assert s["joint_limit_violations"] == 0 and s["commanded_joint_limit_violations"] == 0
    assert s["box_touched_while_held"] == []
    # The squeeze holds the box by friction: 2 mu N above its weight (1 kg, mu 0.8) on average.
    assert 2 * 0.8 * s["squeeze_force_n_mean"] > 9.81
    assert s["squeeze_force_n_max"] >= s["squeeze_force_n_mean"] >= s["squeeze_force_n_min"] > 0


def test_uncoupled_follower_breaks_the_chain_and_tilts_the_box(coupled, uncoupled):
    assert uncoupled["coupled"] is False and coupled["coupled"] is True
    # Same goals, same plant: only the follower's coupling differs.
    assert uncoupled["goals"] == coupled["goals"]
    assert uncoupled["closed_chain_position_error_max_m"] > 4 * coupled["closed_chain_position_error_max_m"]
    assert uncoupled["closed_chain_position_error_max_m"] > 0.01
    assert uncoupled["box_tilt_max_rad"] > 2 * coupled["box_tilt_max_rad"]
    assert uncoupled["box_tilt_max_rad"] > np.deg2rad(3.0)                # out of tolerance


@pytest.mark.parametrize("field, value, reason", [
    ("friction", 0.0, "friction must be > 0"),
    ("point_stiffness", -1.0, "point_stiffness must be > 0"),
    ("hydroelastic_modulus", 0.0, "hydroelastic_modulus must be > 0"),
])
def test_non_positive_contact_parameters_are_refused(field, value, reason):
    scenario = load_scenario()
    setattr(scenario.box, field, value)
    with pytest.raises(PhysicalSetupError, match=reason):
        check_physical_scenario(scenario)


def test_box_smaller_than_the_pads_or_too_narrow_is_refused():
    scenario = load_scenario()
    scenario.box.size = [0.06, 0.20, 0.16]
    with pytest.raises(PhysicalSetupError, match="smaller than the palm pads"):
        check_physical_scenario(scenario)
    scenario.box.size = [0.16, 0.010, 0.16]
    with pytest.raises(PhysicalSetupError, match="too narrow"):
        check_physical_scenario(scenario)
    scenario = load_scenario()
    scenario.simulation.time_step = 0.0
    with pytest.raises(PhysicalSetupError, match="time_step must be > 0"):
        check_physical_scenario(scenario)


@pytest.mark.parametrize("options, reason", [
    ({"box_width": 0.5}, "too wide or too narrow"),
    ({"box_width": 0.010}, "too narrow"),
    ({"goal": "high_front@0,high_back+dx0.6@4.5"}, "unreachable"),
])
def test_bad_box_or_goal_is_refused_before_the_run(box_skill, options, reason):
    # prepare_task is all that runs before the diagram is built: a refusal there comes before the run.
    with pytest.raises(DrakeLfdError, match=reason):
        prepare_task(PickAndPlaceOptions(**options), fit=lambda *a: (box_skill[1], "fit reused"))


def test_bad_friction_in_a_scenario_file_is_refused_before_the_fit(tmp_path):
    text = (ROOT / "models" / "scenarios" / "box_shelf.yaml").read_text().replace("friction: 0.8", "friction: -0.1")
    path = tmp_path / "bad.yaml"
    path.write_text(text)

    def no_fit(*_args):
        raise AssertionError("the fit ran before the scenario was checked")

    with pytest.raises(DrakeLfdError, match="friction"):
        prepare_task(PickAndPlaceOptions(scenario=str(path)), fit=no_fit)


def test_box_width_moves_the_grasp_offsets_and_T_obj(box_skill):
    _, skill = box_skill
    wide = skill.for_box_width(0.20, 0.26, 0.004)
    T_obj = wide.T_obj
    assert wide is not skill and skill.T_obj is not T_obj
    # The palms' targets move 3 cm out each; the leader (left) along +y of the box.
    assert wide.X_O_leader[1] - skill.X_O_leader[1] == pytest.approx(0.03)
    assert wide.X_O_follower_pre[1] - skill.X_O_follower_pre[1] == pytest.approx(-0.03)
    # Palm to palm: the new width less twice the press depth, and nothing refitted.
    assert np.linalg.norm(T_obj[:3]) == pytest.approx(0.26 - 0.008)
    assert wide.leader is skill.leader and wide.follower is skill.follower


def test_grasp_feedforward_is_the_squeeze_and_the_weight_through_the_jacobians():
    """tau = sum_palms J_v^T f: its power for any joint velocity equals the palm forces' power."""
    from pydrake.multibody.tree import JacobianWrtVariable

    from drake_lfd.systems.adam import ARM_SIDES, load_adam_plant, tcp_frame_name
    from drake_lfd.systems.physical_station import GraspFeedforward

    plant, adam = load_adam_plant()
    ff = GraspFeedforward(plant, adam, squeeze_force=12.0, payload_mass=1.0, t_grasp=3.0, t_slot=8.0,
                          t_release=9.0)
    # The ramps: nothing before the grasp or after the release, the full squeeze and weight while carried,
    # the weight gone once the box is on the slot.
    assert ff.weights(2.0) == (0.0, 0.0) and ff.weights(9.5) == (0.0, 0.0)
    assert ff.weights(5.0) == pytest.approx((1.0, 1.0))
    assert ff.weights(8.5)[1] == 0.0 and ff.weights(8.5)[0] == pytest.approx(1.0)
    q = DEMO_Q0
    tau = ff.torques(q, 5.0)
    assert np.all(np.isfinite(tau)) and np.abs(tau).max() > 0.1
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    world = plant.world_frame()
    p = {s: plant.GetFrameByName(tcp_frame_name(s), adam).CalcPoseInWorld(ctx).translation() for s in ARM_SIDES}
    axis = (p["right"] - p["left"]) / np.linalg.norm(p["right"] - p["left"])
    forces = {"left": 12.0 * axis + [0, 0, 0.5 * 9.81], "right": -12.0 * axis + [0, 0, 0.5 * 9.81]}
    rng = np.random.default_rng(0)
    for _ in range(5):
        v = rng.normal(size=plant.num_velocities())
        power = sum(forces[s] @ (plant.CalcJacobianTranslationalVelocity(
            ctx, JacobianWrtVariable.kV, plant.GetFrameByName(tcp_frame_name(s), adam), np.zeros(3), world,
            world) @ v) for s in ARM_SIDES)
        assert tau @ v == pytest.approx(power, rel=1e-9)
    assert not np.any(ff.torques(q, 1.0))  # no squeeze before the grasp


def test_squeeze_that_friction_cannot_hold_the_box_with_is_refused():
    scenario = load_scenario()
    scenario.grasp.squeeze_force = 5.0  # 2 x 0.8 x 5 N = 8 N < 9.8 N of a 1 kg box
    with pytest.raises(PhysicalSetupError, match="grasp.squeeze_force 5 N cannot hold"):
        check_physical_scenario(scenario)


def test_governor_keeps_a_late_goal_change_within_the_joint_limits(run_pick_and_place):
    """The same late change (5.0 s / 6.5 s to high_back) with and without the speed governor."""
    goals = "high_front@0,low_back@5.0,high_back@6.5"
    governed = run_pick_and_place(goal=goals)
    free = run_pick_and_place(goal=goals, no_governor=True, no_watchdog=True)  # unwatched: to show what happens
    assert governed["speed_governor"] and not free["speed_governor"]
    assert governed["speed_scale_min"] < 0.9 and governed["time_scaling_extra_s"] > 0
    # At the clock's pace the IK runs into its speed cap, and the PD past the joints' limits...
    assert free["commanded_joint_velocity_max_fraction_of_limit"] >= 0.92 - 1e-6
    assert free["joint_velocity_max_fraction_of_limit"] > 1.0 and free["joint_limit_violations"] > 0
    assert free["joint_velocity_max_fraction_of_limit"] > governed["joint_velocity_max_fraction_of_limit"]
    # (measured: without the governor 1.05 x the limit and the box lost; with it 0.83, nothing lost)
    # ... governed, every target holds.
    assert governed["joint_limit_violations"] == 0 and not governed["box_dropped"]
    assert governed["box_slip_max_m"] <= 0.010 and governed["closed_chain_position_error_max_m"] <= 0.005
