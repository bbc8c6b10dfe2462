"""ADAM's plant and scene as a station: a sub-diagram with one port contract.

The LfD stages and the IK talk to the robot only through the station's
exported ports, the same for the kinematic station here and the physical one
(:func:`drake_lfd.systems.physical_station.add_physical_station`), so a
diagram is wired once and the station chosen by mode
(:func:`drake_lfd.systems.wiring.add_station`):

Input ports
-----------
adam_position_command : BasicVector (12)
    Commanded joint angles, rad, left arm then right arm (base to wrist).
phase : BasicVector (1)
    The skill's time, s: a :class:`~drake_lfd.systems.governor.SpeedGovernor`'s
    ``phase``, or the clock (:class:`Clock`, which the ``add_*`` functions
    connect unless ``phase_input`` is set).  The grasp (the kinematic box's
    hold, the physical grasp's feed-forward) keys on it.

Output ports
------------
adam_position_measured : BasicVector (12)
    The robot's joint angles (kinematic: the command itself).
box_pose : BasicVector (7)
    The carried box's pose7 (x, y, z, qx, qy, qz, qw) in the world.
query_object : QueryObject
    The station's SceneGraph query port, for visualizers
    (``MeshcatVisualizer.AddToBuilder(builder, station.GetOutputPort("query_object"), ...)``).

The physical station adds ``adam_state_estimated`` (24) and
``contact_results``; :data:`STATION_INPUTS` and :data:`STATION_OUTPUTS` are
what every station has.

Kinematic mode: the commanded joint angles are the robot's (no dynamics);
the box moves rigidly with the leader's grasp frame between the grasp and
the release, and otherwise stays where it was.  The MultibodyPlant is not a
simulated system here: :class:`~pydrake.systems.rendering.MultibodyPositionToGeometryPose`
poses its geometry from the joint angles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import PassThrough
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import ARM_SIDES, arm_joint_indices, tcp_frame_name
from drake_lfd.systems.lfd import TICK_HZ, pose7_to_rigid_transform, rigid_transform_to_pose7
from drake_lfd.systems.scenario import Scenario, load_scenario, populate_scene

#: The input ports every station exports.
STATION_INPUTS = ("adam_position_command", "phase")
#: The output ports every station exports.
STATION_OUTPUTS = ("adam_position_measured", "box_pose", "query_object")
#: The station modes :func:`drake_lfd.systems.wiring.add_station` knows.
STATION_MODES = ("kinematic", "physical")


@dataclass
class Station:
    """Handles of a station added to a builder.

    ``diagram`` is the station's sub-diagram (its ports are the contract in
    the module doc); ``plant`` and ``scene_graph`` live inside it (reach
    their contexts with ``GetMyContextFromRoot``).  ``systems`` holds the
    station's inner systems by name.
    """

    mode: str
    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    adam: object
    box_body: object
    scenario: Scenario
    systems: dict

    def GetInputPort(self, name):
        """The station's exported input port ``name``."""
        return self.diagram.GetInputPort(name)

    def GetOutputPort(self, name):
        """The station's exported output port ``name``."""
        return self.diagram.GetOutputPort(name)

    @property
    def arm_positions_input(self):
        """``adam_position_command``."""
        return self.diagram.GetInputPort("adam_position_command")

    @property
    def arm_positions_output(self):
        """``adam_position_measured``."""
        return self.diagram.GetOutputPort("adam_position_measured")

    @property
    def box_pose_output(self):
        """``box_pose``."""
        return self.diagram.GetOutputPort("box_pose")


class Clock(LeafSystem):
    """The context time as a 1-vector: the phase of an ungoverned run.

    Output ports
    ------------
    phase : BasicVector (1), s
    """

    def __init__(self):
        super().__init__()
        self.DeclareVectorOutputPort("phase", 1, lambda c, o: o.SetAtIndex(0, c.get_time()),
                                     prerequisites_of_calc={self.time_ticket()})


def connect_phase(builder, station: Station, phase_input: bool) -> None:
    """Drive the station's ``phase`` by a :class:`Clock` unless the caller connects it (``phase_input``)."""
    if not phase_input:
        clock = builder.AddNamedSystem(f"{station.diagram.get_name()}_clock", Clock())
        builder.Connect(clock.GetOutputPort("phase"), station.GetInputPort("phase"))


class KinematicBox(LeafSystem):
    """The box's pose in kinematic mode, and the full plant positions for drawing.

    While the phase is in ``[hold_interval[0], hold_interval[1])`` the box
    keeps the pose relative to the holding tcp it had when the hold began;
    otherwise it stays where it is.  The held flag, that relative pose and
    the box pose are discrete state, updated at the tick.

    Input ports
    -----------
    arm_positions : BasicVector (12)
    phase : BasicVector (1), the skill's time, s

    Output ports
    ------------
    plant_positions : BasicVector (plant.num_positions())
    box_pose : BasicVector (7), pose7

    Args:
        plant, adam, box_body: the finalized plant and its ADAM instance and box.
        X_WO0: the box's initial pose7.
        hold_interval: (t_grasp, t_release), on the phase.
        holder: which tcp the box rides with ("left" or "right").
    """

    def __init__(self, plant, adam, box_body, X_WO0, hold_interval, holder="left"):
        super().__init__()
        self.plant = plant
        self._ctx = plant.CreateDefaultContext()
        self._idx = {s: arm_joint_indices(plant, adam, s) for s in ARM_SIDES}
        self._box_start = box_body.floating_positions_start()
        self._frame = plant.GetFrameByName(tcp_frame_name(holder), adam)
        self.hold_interval = tuple(float(x) for x in hold_interval)
        self._q = self.DeclareVectorInputPort("arm_positions", 12)
        self._phase = self.DeclareVectorInputPort("phase", 1)
        # state: [held flag, X_1O (7), X_WO (7)]
        self._state = self.DeclareDiscreteState(BasicVector(np.r_[0.0, np.zeros(6), 1.0, np.asarray(X_WO0, float)]))
        # A discrete update (its state is numeric): at the tick it reads the same command and phase an
        # unrestricted one would (both are other systems' discrete states, updated in the same pass), and
        # while the box rides along it does not make Drake write back every unrestricted state of the tick
        # (the adapters' trajectories), which a changed unrestricted update does.
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / TICK_HZ, 0.0, self._update)
        self.DeclareVectorOutputPort("plant_positions", plant.num_positions(), self._calc_positions,
                                     prerequisites_of_calc={self.xd_ticket(),
                                                            self.input_port_ticket(self._q.get_index())})
        self.DeclareVectorOutputPort("box_pose", 7, self._calc_box, prerequisites_of_calc={self.xd_ticket()})

    def place(self, context, pose7) -> None:
        """Put the box, not held, at ``pose7`` in ``context`` (the next box of a task done cycle after cycle)."""
        pose7 = np.asarray(pose7, float)
        if pose7.shape != (7,) or not np.all(np.isfinite(pose7)):
            raise DrakeLfdError(f"pose7: expected a finite (7,) pose, got {pose7}")
        context.get_mutable_discrete_state(self._state).set_value(np.r_[0.0, np.zeros(6), 1.0, pose7])

    def _tcp(self, q) -> RigidTransform:
        full = np.zeros(self.plant.num_positions())
        full[self._idx["left"]] = q[:6]
        full[self._idx["right"]] = q[6:]
        full[self._box_start] = 1.0  # unit quaternion of the (irrelevant here) box
        self.plant.SetPositions(self._ctx, full)
        return self._frame.CalcPoseInWorld(self._ctx)

    def _box(self, context):
        # The update keeps the box pose current every tick (held or not), so outputs only read it.
        return context.get_discrete_state(self._state).get_value()[8:15]

    def _update(self, context, discrete_state):
        s = context.get_discrete_state(self._state).get_value().copy()
        t = float(self._phase.Eval(context)[0])
        held = self.hold_interval[0] - 1e-9 <= t < self.hold_interval[1] - 1e-9
        if not held and s[0] < 0.5:
            # Resting: nothing moves, and saying so keeps Drake from writing the state back (and
            # invalidating what is computed from it).
            return EventStatus.DidNothing()
        X_W1 = self._tcp(self._q.Eval(context))
        if held and s[0] < 0.5:
            s[1:8] = rigid_transform_to_pose7(X_W1.inverse() @ pose7_to_rigid_transform(s[8:15]))  # X_1O at grasp
            s[0] = 1.0
        else:
            # Riding with the holder; on release it stays where it was let go.
            s[8:15] = rigid_transform_to_pose7(X_W1 @ pose7_to_rigid_transform(s[1:8]))
            if not held:
                s[0] = 0.0
        discrete_state.get_mutable_vector(self._state).SetFromVector(s)

    def _calc_box(self, context, out):
        out.SetFromVector(self._box(context))

    def _calc_positions(self, context, out):
        q = self._q.Eval(context)
        full = np.zeros(self.plant.num_positions())
        for s in ARM_SIDES:
            full[self._idx[s]] = q[:6] if s == "left" else q[6:]
        b = self._box(context)
        # Drake's floating-body positions are quaternion (w, x, y, z) then translation.
        full[self._box_start:self._box_start + 7] = [b[6], b[3], b[4], b[5], b[0], b[1], b[2]]
        out.SetFromVector(full)


def add_kinematic_scene(builder, scenario: Scenario):
    """The scene on a kinematic plant (not a simulated system) and its SceneGraph, in ``builder``.

    Returns ``(scene, to_pose)``: the :class:`~drake_lfd.systems.scenario.SceneHandles`
    and the :class:`MultibodyPositionToGeometryPose` whose input (the plant's
    full positions) poses the geometry.
    """
    scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    scene = populate_scene(plant, scenario, scene_graph)
    to_pose = builder.AddNamedSystem("plant_geometry", MultibodyPositionToGeometryPose(plant))
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    return scene, to_pose


def add_kinematic_station(builder, scenario, hold_interval, holder="left", phase_input: bool = False,
                          name: str = "kinematic_station", make_box=None) -> Station:
    """Add ADAM, the scene and the box in kinematic mode, as a sub-diagram (see the module doc).

    Parameters
    ----------
    builder : DiagramBuilder
    scenario : Scenario or str or Path
    hold_interval : (t_grasp, t_release)
        On the phase: the box rides with the ``holder``'s tcp in between.
    holder : {"left", "right"}
    phase_input : bool
        The caller connects ``phase`` (a speed governor's); otherwise a
        :class:`Clock` drives it.
    name : str
        The sub-diagram's name.
    make_box : callable, optional
        ``make_box(plant, adam, box_body)`` returns the box system in place of
        a :class:`KinematicBox` (same ports, e.g. another hold signal); its
        other input ports are exported by their names.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    inner = DiagramBuilder()
    scene, to_pose = add_kinematic_scene(inner, scenario)
    if make_box is None:
        X_WO0 = rigid_transform_to_pose7(scenario.pick.X_WO.to_rigid_transform())
        box = KinematicBox(scene.plant, scene.adam, scene.box_body, X_WO0, hold_interval, holder)
    else:
        box = make_box(scene.plant, scene.adam, scene.box_body)
    box = inner.AddNamedSystem("kinematic_box", box)
    command = inner.AddNamedSystem("adam_position_command", PassThrough(12))
    inner.Connect(command.get_output_port(), box.GetInputPort("arm_positions"))
    inner.Connect(box.GetOutputPort("plant_positions"), to_pose.get_input_port())
    inner.ExportInput(command.get_input_port(), "adam_position_command")
    for i in range(box.num_input_ports()):
        port = box.get_input_port(i)
        if port.get_name() != "arm_positions":
            inner.ExportInput(port, port.get_name())
    inner.ExportOutput(command.get_output_port(), "adam_position_measured")
    inner.ExportOutput(box.GetOutputPort("box_pose"), "box_pose")
    inner.ExportOutput(scene.scene_graph.get_query_output_port(), "query_object")
    diagram = builder.AddNamedSystem(name, inner.Build())
    station = Station("kinematic", diagram, scene.plant, scene.scene_graph, scene.adam, scene.box_body, scenario,
                      {"box": box, "to_pose": to_pose, "plant": scene.plant, "scene": scene})
    connect_phase(builder, station, phase_input)
    return station
