"""ADAM's plant and scene as a station with a fixed set of ports.

The LfD stages talk to the robot only through these ports, so the kinematic
station here and a physical one (discrete plant, PD, contact) are
interchangeable without rewiring the LfD stages:

* input ``arm_positions`` (12): commanded joint angles, left then right;
* output ``arm_positions_measured`` (12);
* output ``box_pose`` (7): the carried box's pose7;
* the station's SceneGraph, for visualizers.

Kinematic mode: the commanded joint angles are the robot's (no dynamics);
the box moves rigidly with the leader's grasp frame between the grasp and
the release, and otherwise stays where it was.  The MultibodyPlant is not a
simulated system here: :class:`~pydrake.systems.rendering.MultibodyPositionToGeometryPose`
poses its geometry from the joint angles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from drake_lfd.systems.adam import ARM_SIDES, add_adam, arm_joint_indices, make_parser, tcp_frame_name
from drake_lfd.systems.lfd import TICK_HZ, pose7_to_rigid_transform, rigid_transform_to_pose7
from drake_lfd.systems.scenario import (Scenario, add_box, add_fixed_model, load_scenario,
                                        set_default_arm_positions)


@dataclass
class Station:
    """Handles of a station added to a builder."""

    mode: str
    plant: MultibodyPlant
    scene_graph: SceneGraph
    adam: object
    box_body: object
    scenario: Scenario
    arm_positions_input: object
    arm_positions_output: object
    box_pose_output: object
    systems: dict


class KinematicBox(LeafSystem):
    """The box's pose in kinematic mode, and the full plant positions for drawing.

    Between ``hold_interval[0]`` and ``hold_interval[1]`` the box keeps the
    pose relative to the holding tcp it had when the hold began; otherwise it
    stays where it is.

    Input ports
    -----------
    arm_positions : BasicVector (12)

    Output ports
    ------------
    plant_positions : BasicVector (plant.num_positions())
    box_pose : BasicVector (7), pose7

    Args:
        plant, adam, box_body: the finalized plant and its ADAM instance and box.
        X_WO0: the box's initial pose7.
        hold_interval: (t_grasp, t_release).
        holder: which tcp the box rides with ("left" or "right").
    """

    def __init__(self, plant, adam, box_body, X_WO0, hold_interval, holder="left", phase_input: bool = False):
        super().__init__()
        self.plant = plant
        self._ctx = plant.CreateDefaultContext()
        self._idx = {s: arm_joint_indices(plant, adam, s) for s in ARM_SIDES}
        self._box_start = box_body.floating_positions_start()
        self._frame = plant.GetFrameByName(tcp_frame_name(holder), adam)
        self.hold_interval = tuple(float(x) for x in hold_interval)
        self._q = self.DeclareVectorInputPort("arm_positions", 12)
        # With a phase input (a SpeedGovernor's), the hold interval is on the phase, not the clock.
        self._phase = self.DeclareVectorInputPort("phase", 1) if phase_input else None
        # state: [held flag, X_1O (7), X_WO (7)]
        self._state = self.DeclareDiscreteState(BasicVector(np.r_[0.0, np.zeros(6), 1.0, np.asarray(X_WO0, float)]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / TICK_HZ, 0.0, self._update)
        self.DeclareVectorOutputPort("plant_positions", plant.num_positions(), self._calc_positions)
        self.DeclareVectorOutputPort("box_pose", 7, self._calc_box, prerequisites_of_calc={self.xd_ticket()})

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

    def _update(self, context, state):
        s = context.get_discrete_state(self._state).get_value().copy()
        t = context.get_time() if self._phase is None else float(self._phase.Eval(context)[0])
        held = self.hold_interval[0] - 1e-9 <= t < self.hold_interval[1] - 1e-9
        if not held and s[0] < 0.5:
            return  # resting: nothing moves
        X_W1 = self._tcp(self._q.Eval(context))
        if held and s[0] < 0.5:
            s[1:8] = rigid_transform_to_pose7(X_W1.inverse() @ pose7_to_rigid_transform(s[8:15]))  # X_1O at grasp
            s[0] = 1.0
        else:
            # Riding with the holder; on release it stays where it was let go.
            s[8:15] = rigid_transform_to_pose7(X_W1 @ pose7_to_rigid_transform(s[1:8]))
            if not held:
                s[0] = 0.0
        state.get_mutable_discrete_state(self._state).set_value(s)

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


def add_kinematic_station(builder, scenario, hold_interval, holder="left", phase_input: bool = False) -> Station:
    """Add ADAM, the scene and the box in kinematic mode (see the module doc).

    With ``phase_input`` the box's hold interval is on the phase of a
    :class:`~drake_lfd.systems.governor.SpeedGovernor`: connect its ``phase``
    output to ``station.systems["box"].GetInputPort("phase")``.
    """
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    scene_graph = builder.AddSystem(SceneGraph())
    scene_graph.set_name("scene_graph")
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = make_parser(plant)
    adam = add_adam(plant, parser, scenario.X_WRobot.to_rigid_transform())
    for model in scenario.fixed_models:
        add_fixed_model(plant, parser, model, scenario.source)
    _, box_body = add_box(plant, scenario.box)
    plant.Finalize()
    set_default_arm_positions(plant, adam, scenario.initial_arm_q)
    X_WO0 = rigid_transform_to_pose7(scenario.pick.X_WO.to_rigid_transform())
    box = builder.AddSystem(KinematicBox(plant, adam, box_body, X_WO0, hold_interval, holder, phase_input))
    box.set_name("kinematic_box")
    to_pose = builder.AddSystem(MultibodyPositionToGeometryPose(plant))
    to_pose.set_name("plant_geometry")
    builder.Connect(box.GetOutputPort("plant_positions"), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    return Station("kinematic", plant, scene_graph, adam, box_body, scenario,
                   box.GetInputPort("arm_positions"), None, box.GetOutputPort("box_pose"),
                   {"box": box, "to_pose": to_pose, "plant": plant})
