"""ADAM's physically simulated station: a sub-diagram with the kinematic one's ports.

The ports are the station contract of :mod:`drake_lfd.systems.station`
(inputs ``adam_position_command``, ``phase``; outputs
``adam_position_measured`` -- the plant's joint angles --, ``box_pose`` -- the
free box's pose7 --, ``query_object``), plus ``adam_state_estimated`` (24),
``contact_results`` and ``box_max_contact_force`` (1, N: the largest contact force on the box).

Inside, everything on the plant's step is one of Drake's C++ systems: a
discrete :class:`MultibodyPlant` (time step, contact model, solver from the
scenario's ``simulation`` block; friction, stiffness and dissipation from the
scenario's ``box`` and the URDF's palm pads), the plant-side PD of the URDF's
``drake:controller_gains`` fed through the desired-state port by a
:class:`StateInterpolatorWithDiscreteDerivative` (the commanded angles and
their finite-difference velocities), gravity compensation by
:class:`InverseDynamics` (``kGravityCompensation``) on an ADAM-only plant, and
:class:`MatrixGain` selections that turn the plant's state into ``box_pose``
and ``adam_position_measured``.  The only Python system, :class:`SqueezeMonitor`,
reads the contact results at the 30 Hz tick, not every plant step.

Contact: each palm carries a 3 x 3 grid of 1 cm point-contact pads
(``models/adam/adam.urdf``) and the box is compliant-hydroelastic, so with
``hydroelastic_with_fallback`` each palm touches the box at nine points: the
box cannot spin about the palm-to-palm line, which a single flat face with
point contact lets it do (``ADAM_MODEL.md``), and nine point constraints cost
SAP far less than nine meshed hydroelastic patches.  The box rests on the
table and shelf by hydroelastic contact.  The squeeze is a force: a
:class:`GraspFeedforward` adds ``J^T f`` joint torques (the scenario's
``grasp.squeeze_force`` along the palm-to-palm line, and half the box's
weight per arm while lifted) to the gravity compensation, and the commanded
palm poses lie only ``grasp.press_depth`` inside the faces (the skill's grasp
offsets and ``T_obj``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import ContactResults, MultibodyPlantConfig
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem, ValueProducer
from pydrake.systems.primitives import Adder, MatrixGain, PassThrough, StateInterpolatorWithDiscreteDerivative

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import (
    ARM_SIDES,
    arm_joint_indices,
    arm_joint_names,
    control_plant_instance,
    models_dir,
    palm_pads,
    tcp_frame_name,
)
from drake_lfd.systems.lfd import TICK_HZ
from drake_lfd.systems.scenario import Scenario, ScenarioError, build_scene, load_scenario, validate_simulation
from drake_lfd.systems.settings import load_control_settings
from drake_lfd.systems.station import Station, connect_phase


class PhysicalSetupError(DrakeLfdError):
    """A scenario or goal that a physical run cannot carry out (says why)."""


def default_simulation_path():
    """``models/scenarios/physical_simulation.yaml``: the physical run's plant settings."""
    return models_dir() / "scenarios" / "physical_simulation.yaml"


def load_simulation_spec(path=None):
    """Drake's :class:`MultibodyPlantConfig` from a YAML file (its fields at top level).

    Raises
    ------
    PhysicalSetupError
        If the file cannot be read or a field is unknown or has a bad value (names the file).
    """
    path = default_simulation_path() if path is None else path
    try:
        spec = yaml_load_typed(schema=MultibodyPlantConfig, data=open(path).read())
    except (OSError, RuntimeError) as err:
        raise PhysicalSetupError(f"simulation settings {str(path)!r}: {err}") from err
    try:
        validate_simulation(spec, f"simulation settings {str(path)!r}: field")
    except ScenarioError as err:
        raise PhysicalSetupError(str(err)) from err
    return spec


def check_physical_scenario(scenario: Scenario) -> None:
    """Refuse settings with which a physical carry cannot hold the box, before any run.

    Raises
    ------
    PhysicalSetupError
        Naming the field and the value: a non-positive friction or contact
        stiffness, a continuous plant, or a box whose faces are smaller than
        the palm pads' grid (some pads would press on air and the box could
        pivot about the others), or a box too narrow for the press depth.
        A box too wide for the arms is refused by the caller's reachability
        check at the pick pose.
    """
    box, sim = scenario.box, scenario.simulation
    src = f"scenario {scenario.source or '<in memory>'!r}"
    if not box.friction > 0.0:
        raise PhysicalSetupError(f"{src}: box.friction must be > 0 for the palms to hold the box by friction, "
                                 f"got {box.friction}")
    for name in ("point_stiffness", "hydroelastic_modulus", "mass"):
        if not getattr(box, name) > 0.0:
            raise PhysicalSetupError(f"{src}: box.{name} must be > 0, got {getattr(box, name)}")
    if not sim.time_step > 0.0:
        raise PhysicalSetupError(f"{src}: simulation.time_step must be > 0 (the PD acts through a discrete "
                                 f"plant's desired-state port), got {sim.time_step}")
    pads = palm_pads()  # from the URDF the plant is built from
    pad_extent = pads.extent
    depth, width, height = (float(v) for v in box.size)
    for name, v in (("depth (size[0])", depth), ("height (size[2])", height)):
        if v < pad_extent:
            raise PhysicalSetupError(f"{src}: box {name} {v:.3f} m is smaller than the palm pads' grid "
                                     f"({pad_extent:.2f} m): the palms cannot press on the face with every pad")
    min_width = 2.0 * (scenario.grasp.press_depth + pads.radius)
    if width < min_width:
        raise PhysicalSetupError(f"{src}: box width (size[1]) {width:.3f} m is too narrow: the palms, pressing "
                                 f"{scenario.grasp.press_depth * 1e3:.1f} mm into each face, would meet inside it "
                                 f"(needs >= {min_width:.3f} m)")
    # Friction must hold the weight: two palms, each pressing with the squeeze force.
    weight = box.mass * 9.81
    squeeze = scenario.grasp.squeeze_force
    if not 2.0 * box.friction * squeeze >= weight:
        need = weight / (2.0 * box.friction)
        raise PhysicalSetupError(f"{src}: grasp.squeeze_force {squeeze:g} N cannot hold the {box.mass:g} kg box by "
                                 f"friction {box.friction:g}: two palms need >= {need:.1f} N each (about "
                                 f"{2 * need:.0f} N for a safety factor of 2)")
    if not 0.0 <= scenario.grasp.press_depth <= pads.radius:
        raise PhysicalSetupError(f"{src}: grasp.press_depth {scenario.grasp.press_depth} m must be in "
                                 f"[0, {pads.radius}] (deeper and the palm plate, not the pads, meets the box)")


@dataclass
class SqueezeLog:
    """What :class:`SqueezeMonitor` recorded, one row per tick."""

    t: list = field(default_factory=list)
    #: force each palm exerts on the box along the box's y axis (the squeeze), N; (ticks, 2) left, right
    squeeze: list = field(default_factory=list)
    #: total contact force magnitude box <-> everything else (table, shelf), N
    support: list = field(default_factory=list)
    #: per tick, the names of the other bodies the box touched (besides the palms)
    touching: list = field(default_factory=list)

    def arrays(self):
        return np.asarray(self.t, float), np.asarray(self.squeeze, float).reshape(-1, 2), np.asarray(self.support)


@dataclass(frozen=True)
class BoxContacts:
    """The contact forces on the box at one instant, from the plant's contact results.

    ``palm_force``: the force each palm (left, right) exerts on the box, N (world frame, (3,) each);
    ``support``: the summed magnitude of the box's other contact forces (table, shelf), N;
    ``touching``: the body indices of those other bodies; ``max_force``: the largest single
    contact force on the box, N (every hydroelastic contact counts: the box is the only
    compliant-hydroelastic body).
    """

    palm_force: tuple
    support: float
    touching: frozenset
    max_force: float

    def __deepcopy__(self, memo):  # immutable: Drake's value copies need not copy it
        return self


class SqueezeMonitor(LeafSystem):
    """Reads the plant's contact results at the tick: each palm's squeeze on the box.

    The contact results are walked once per plant state (a cache entry), for both the
    squeeze log and the ``box_max_contact_force`` output the watchdog reads.

    Input ports
    -----------
    contact_results : ContactResults
    box_pose : BasicVector (7), pose7 (the squeeze axis is the box's y)

    Output ports
    ------------
    box_max_contact_force : BasicVector (1), N
        The largest contact force on the box (:attr:`BoxContacts.max_force`).

    Records into :attr:`log` (a :class:`SqueezeLog`) on a periodic publish event.

    Args:
        plant, scene_graph: the station's plant (finalized) and its SceneGraph.
        adam, box_body: the ADAM instance and the box's body.
        period: the reading period, s.
    """

    def __init__(self, plant, scene_graph, adam, box_body, period: float = 1.0 / TICK_HZ):
        super().__init__()
        self.plant, self._scene_graph = plant, scene_graph
        self._box = box_body.index()
        self._palm = {plant.GetBodyByName(f"{s}_palm_link", adam).index(): k for k, s in enumerate(ARM_SIDES)}
        # The same as plain ints: the walk below compares and looks up every contact's bodies every tick,
        # and a BodyIndex compared or hashed is a pybind call each time (about 1 us), an int is not.
        self._box_int = int(self._box)
        self._palm_int = {int(b): k for b, k in self._palm.items()}
        self._contacts = self.DeclareAbstractInputPort("contact_results", AbstractValue.Make(ContactResults()))
        self._box_pose = self.DeclareVectorInputPort("box_pose", 7)
        self._body_of_geometry = {}
        self.log = SqueezeLog()
        none = BoxContacts((np.zeros(3), np.zeros(3)), 0.0, frozenset(), 0.0)
        self._box_contacts = self.DeclareCacheEntry(
            "box contacts", ValueProducer(allocate=AbstractValue.Make(none).Clone, calc=self._calc_box_contacts),
            prerequisites_of_calc={self.input_port_ticket(self._contacts.get_index())})
        self.DeclareVectorOutputPort("box_max_contact_force", 1,
                                     lambda c, o: o.SetAtIndex(0, self._box_contacts.Eval(c).max_force),
                                     prerequisites_of_calc={self._box_contacts.ticket()})
        self.DeclarePeriodicPublishEvent(period, 0.0, self._read)

    def _body(self, inspector, gid):
        b = self._body_of_geometry.get(gid)
        if b is None:
            b = self._body_of_geometry[gid] = int(self.plant.GetBodyFromFrameId(inspector.GetFrameId(gid)).index())
        return b

    def box_contacts(self, results) -> BoxContacts:
        """The :class:`BoxContacts` of a plant's contact results."""
        # Forces on the box summed per palm first, projected once (this runs every tick).
        palm_force = [np.zeros(3), np.zeros(3)]
        support, touching, worst2 = 0.0, set(), 0.0
        box, palm = self._box_int, self._palm_int
        info_of = results.point_pair_contact_info  # bound once: this loop runs over every contact, every tick
        for i in range(results.num_point_pair_contacts()):
            info = info_of(i)
            a, b = int(info.bodyA_index()), int(info.bodyB_index())
            if box != a and box != b:
                continue
            other = a if b == box else b
            k = palm.get(other)
            f = info.contact_force()
            # Squared norms compared, one square root at the end.
            f2 = float(f @ f)
            worst2 = max(worst2, f2)
            if k is not None:
                palm_force[k] += f
            else:
                support += math.sqrt(f2)
                touching.add(BodyIndex(other))
        n_hydro = results.num_hydroelastic_contacts()
        if n_hydro:
            inspector = self._scene_graph.model_inspector()
            for i in range(n_hydro):
                info = results.hydroelastic_contact_info(i)
                f = info.F_Ac_W().translational()
                worst2 = max(worst2, float(f @ f))  # the box is the only compliant-hydroelastic body
                surf = info.contact_surface()
                a, b = self._body(inspector, surf.id_M()), self._body(inspector, surf.id_N())
                if box != a and box != b:
                    continue
                other = a if b == box else b
                k = palm.get(other)
                if k is not None:
                    palm_force[k] += f
                else:
                    support += np.linalg.norm(f)
                    touching.add(BodyIndex(other))
        return BoxContacts(tuple(palm_force), support, frozenset(touching), math.sqrt(worst2))

    def _calc_box_contacts(self, context, value):
        value.set_value(self.box_contacts(self._contacts.Eval(context)))

    def _read(self, context):
        c = self._box_contacts.Eval(context)
        x, y, z, w = self._box_pose.Eval(context)[3:]
        # The box's y axis in the world (second column of its rotation matrix): the squeeze direction.
        axis = np.array([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)])
        self.log.t.append(context.get_time())
        self.log.squeeze.append(np.abs([c.palm_force[0] @ axis, c.palm_force[1] @ axis]))
        self.log.support.append(c.support)
        self.log.touching.append(sorted(self.plant.get_body(b).name() for b in c.touching) if c.touching else [])


def _smoothstep(x):
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


class GraspFeedforward(LeafSystem):
    """Joint torques that squeeze the box between the palms and carry its weight, at the tick.

    While the box is held, each palm pushes towards the other palm with
    ``squeeze_force`` (the box's width axis, the direction of ``T_obj``'s
    translation) and, with payload compensation, up with half the box's
    weight; the torques are ``J_v(q)^T f`` of each tool-centre point.  They
    ramp in smoothly around the grasp, the weight ramps out as the box is set
    on the slot, the squeeze ramps out before the release.  Computed at the
    30 Hz tick and held (a state output port, so the plant's steps in between
    call no Python).

    Input ports
    -----------
    arm_positions : BasicVector (12), the measured joint angles (left then right)
    phase : BasicVector (1), the skill's time (when ``phase_input``; else the clock)

    Output ports
    ------------
    generalized_force : BasicVector (nv of the ADAM-only plant)

    Args:
        controller_plant, adam: the ADAM-only plant (the gravity compensation's).
        squeeze_force: N per palm.
        payload_mass: kg carried (0: no payload compensation).
        t_grasp, t_slot, t_release: the skill's grasp, on-the-slot and release times.
        ramp: the squeeze's ramp-in time around the grasp, s (default: ``grasp_feedforward.ramp``
            in ``models/scenarios/control.yaml``).
    """

    def __init__(self, controller_plant, adam, squeeze_force: float, payload_mass: float, t_grasp: float,
                 t_slot: float, t_release: float, ramp: float | None = None, phase_input: bool = True,
                 period: float = 1.0 / TICK_HZ):
        super().__init__()
        if not (t_grasp < t_slot <= t_release):
            raise DrakeLfdError(f"t_grasp, t_slot, t_release: expected increasing times, got "
                                f"{t_grasp}, {t_slot}, {t_release}")
        self.plant, self.adam = controller_plant, adam
        self._ctx = controller_plant.CreateDefaultContext()
        self.squeeze_force, self.payload_mass = float(squeeze_force), float(payload_mass)
        ramp = load_control_settings().grasp_feedforward.ramp if ramp is None else ramp
        self.t_grasp, self.t_slot, self.t_release, self.ramp = (float(t_grasp), float(t_slot), float(t_release),
                                                                 float(ramp))
        self._q_idx = {s: arm_joint_indices(controller_plant, adam, s) for s in ARM_SIDES}
        self._v_idx = {s: np.array([controller_plant.GetJointByName(n, adam).velocity_start()
                                    for n in arm_joint_names(s)]) for s in ARM_SIDES}
        self._frames = {s: controller_plant.GetFrameByName(tcp_frame_name(s), adam) for s in ARM_SIDES}
        nv = controller_plant.num_velocities()
        self._q = self.DeclareVectorInputPort("arm_positions", 12)
        self._phase = self.DeclareVectorInputPort("phase", 1) if phase_input else None
        self._tau = self.DeclareDiscreteState(nv)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)  # lets tests and tools step it by hand
        self.DeclareStateOutputPort("generalized_force", self._tau)

    def weights(self, phase: float):
        """(squeeze, payload) ramp weights in [0, 1] at the skill's time ``phase``."""
        r = self.ramp
        squeeze = _smoothstep((phase - (self.t_grasp - r)) / (2 * r)) * (
            1.0 - _smoothstep((phase - (self.t_release - r)) / r))
        payload = 0.0
        if self.payload_mass > 0.0:
            payload = _smoothstep((phase - self.t_grasp) / (2 * r)) * (
                1.0 - _smoothstep((phase - (self.t_slot - 1.5 * r)) / (1.5 * r)))
        return squeeze, payload

    def torques(self, q, phase: float) -> np.ndarray:
        """The feed-forward generalized forces for joint angles q (12,) at ``phase``."""
        squeeze, payload = self.weights(phase)
        tau = np.zeros(self.plant.num_velocities())
        if squeeze == 0.0 and payload == 0.0:
            return tau
        full = np.zeros(self.plant.num_positions())
        full[self._q_idx["left"]], full[self._q_idx["right"]] = q[:6], q[6:]
        self.plant.SetPositions(self._ctx, full)
        world = self.plant.world_frame()
        p = {s: self._frames[s].CalcPoseInWorld(self._ctx).translation() for s in ARM_SIDES}
        axis = p["right"] - p["left"]
        axis /= max(np.linalg.norm(axis), 1e-9)
        lift = np.array([0.0, 0.0, 0.5 * self.payload_mass * 9.81 * payload])
        for s, sign in (("left", 1.0), ("right", -1.0)):
            f = sign * squeeze * self.squeeze_force * axis + lift
            Jv = self.plant.CalcJacobianTranslationalVelocity(self._ctx, JacobianWrtVariable.kV, self._frames[s],
                                                             np.zeros(3), world, world)
            tau[self._v_idx[s]] += Jv[:, self._v_idx[s]].T @ f
        return tau

    def _update(self, context, state):
        phase = context.get_time() if self._phase is None else float(self._phase.Eval(context)[0])
        squeeze, payload = self.weights(phase)
        if squeeze == 0.0 and payload == 0.0 and not context.get_discrete_state(self._tau).get_value().any():
            # Outside the grasp, and the torques already zero: leave the state (and the plant's
            # input computed from it) alone.
            return EventStatus.DidNothing()
        q = np.asarray(self._q.Eval(context), float)
        tau = self.torques(q, phase) if np.all(np.isfinite(q)) else np.zeros(self.plant.num_velocities())
        state.get_mutable_vector(self._tau).SetFromVector(tau)


def add_physical_station(builder, scenario, *, monitor_period: float = 1.0 / TICK_HZ,
                         command_period: float = 1.0 / TICK_HZ, grip_times=None,
                         phase_input: bool = False, controller_plant=None,
                         name: str = "physical_station") -> Station:
    """Add the physically simulated ADAM, the scene and the free box as a sub-diagram (see the module doc).

    Its ports are the station contract of :mod:`drake_lfd.systems.station`,
    plus ``adam_state_estimated`` (24), ``contact_results`` and ``box_max_contact_force`` (1, N).

    Parameters
    ----------
    builder : DiagramBuilder
    scenario : Scenario or str or Path
    monitor_period : float
        How often the squeeze is read from the contact results, s.
    command_period : float
        Sampling period of ``adam_position_command`` (the LfD tick): the
        desired velocities are its finite differences over this period.
    grip_times : (t_grasp, t_slot, t_release), optional
        The skill's grasp, on-the-slot and release times: with them (and a
        ``grasp.squeeze_force`` or ``grasp.payload_compensation``) a
        :class:`GraspFeedforward` adds its torques to the gravity compensation.
    phase_input : bool
        The caller connects ``phase`` (a speed governor's); otherwise the clock drives it.
    controller_plant : MultibodyPlant, optional
        The run's ADAM-only control plant, for the gravity compensation and the
        feed-forward (shared with the IK and the governor); one is loaded if omitted.

    Returns
    -------
    Station
        ``mode == "physical"``; ``systems`` holds ``interpolator``,
        ``gravity_compensation``, ``grasp_feedforward`` (or None), ``squeeze_monitor`` and ``scene``
        (the :class:`~drake_lfd.systems.scenario.SceneHandles`).
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    check_physical_scenario(scenario)
    inner = DiagramBuilder()
    scene = build_scene(inner, scenario)
    plant, adam = scene.plant, scene.adam
    n = plant.num_positions(adam)
    if n != 12 or plant.num_actuated_dofs(adam) != 12:
        raise DrakeLfdError(f"ADAM must have 12 actuated joints, got {n} positions")
    interp = inner.AddNamedSystem("desired_state", StateInterpolatorWithDiscreteDerivative(n, command_period, True))
    inner.Connect(interp.GetOutputPort("state"), plant.get_desired_state_input_port(adam))
    controller_plant, controller_adam = control_plant_instance(controller_plant)
    gravity = inner.AddNamedSystem("gravity_compensation", InverseDynamics(
        controller_plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation))
    inner.Connect(plant.get_state_output_port(adam), gravity.get_input_port_estimated_state())
    # The phase enters through a pass-through, so the port exists whether or not the feed-forward reads it.
    phase = inner.AddNamedSystem("phase", PassThrough(1))
    feedforward = None
    if grip_times is not None and (scenario.grasp.squeeze_force > 0.0 or scenario.grasp.payload_compensation):
        # Gravity compensation (C++, every plant step) plus the grasp's feed-forward (Python, at the tick).
        feedforward = inner.AddNamedSystem("grasp_feedforward", GraspFeedforward(
            controller_plant, controller_adam, scenario.grasp.squeeze_force,
            scenario.box.mass if scenario.grasp.payload_compensation else 0.0, *grip_times))
        inner.Connect(phase.get_output_port(), feedforward.GetInputPort("phase"))
        total = inner.AddNamedSystem("actuation", Adder(2, controller_plant.num_velocities()))
        inner.Connect(gravity.get_output_port_generalized_force(), total.get_input_port(0))
        inner.Connect(feedforward.GetOutputPort("generalized_force"), total.get_input_port(1))
        inner.Connect(total.get_output_port(), plant.get_actuation_input_port(adam))
    else:
        inner.Connect(gravity.get_output_port_generalized_force(), plant.get_actuation_input_port(adam))
    # Drake's free-body state is (qw, qx, qy, qz, x, y, z, w, v): pose7 is a fixed permutation of it.
    P = np.zeros((7, plant.get_state_output_port(scene.box).size()))
    for row, col in enumerate((4, 5, 6, 1, 2, 3, 0)):
        P[row, col] = 1.0
    box_pose = inner.AddNamedSystem("box_pose", MatrixGain(P))
    inner.Connect(plant.get_state_output_port(scene.box), box_pose.get_input_port())
    S = np.hstack([np.eye(n), np.zeros((n, plant.num_velocities(adam)))])
    measured = inner.AddNamedSystem("arm_positions_measured", MatrixGain(S))
    inner.Connect(plant.get_state_output_port(adam), measured.get_input_port())
    if feedforward is not None:
        inner.Connect(measured.get_output_port(), feedforward.GetInputPort("arm_positions"))
    monitor = inner.AddNamedSystem("squeeze_monitor", SqueezeMonitor(plant, scene.scene_graph, adam, scene.box_body,
                                                                     monitor_period))
    inner.Connect(plant.get_contact_results_output_port(), monitor.GetInputPort("contact_results"))
    inner.Connect(box_pose.get_output_port(), monitor.GetInputPort("box_pose"))
    inner.ExportInput(interp.GetInputPort("position"), "adam_position_command")
    inner.ExportInput(phase.get_input_port(), "phase")
    inner.ExportOutput(measured.get_output_port(), "adam_position_measured")
    inner.ExportOutput(box_pose.get_output_port(), "box_pose")
    inner.ExportOutput(scene.scene_graph.get_query_output_port(), "query_object")
    inner.ExportOutput(plant.get_state_output_port(adam), "adam_state_estimated")
    inner.ExportOutput(plant.get_contact_results_output_port(), "contact_results")
    inner.ExportOutput(monitor.GetOutputPort("box_max_contact_force"), "box_max_contact_force")
    diagram = builder.AddNamedSystem(name, inner.Build())
    station = Station("physical", diagram, plant, scene.scene_graph, adam, scene.box_body, scenario,
                      {"interpolator": interp, "gravity_compensation": gravity, "squeeze_monitor": monitor,
                       "scene": scene, "plant": plant, "grasp_feedforward": feedforward,
                       "box_pose": box_pose, "arm_positions_measured": measured,
                       "controller_plant": controller_plant})  # InverseDynamics keeps only a reference to it
    connect_phase(builder, station, phase_input)
    return station


def initialize_physical_station(station: Station, root_context, diagram=None, q0=None) -> None:
    """Start the arms at rest at ``q0`` (12,), with the commanded state equal to it."""
    q0 = np.asarray(q0, float)
    plant = station.plant
    plant.SetPositions(plant.GetMyMutableContextFromRoot(root_context), station.adam, q0)
    interp = station.systems["interpolator"]
    interp.set_initial_position(interp.GetMyMutableContextFromRoot(root_context), q0)
