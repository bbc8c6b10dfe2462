"""The transport's box rides with the palm lazily: every pose it reports is the eager update's, to the bit."""

import numpy as np

from drake_lfd.systems.lfd import pose7_to_rigid_transform, rigid_transform_to_pose7


def test_the_lazy_box_reports_the_eager_boxs_poses_through_grasp_ride_and_release():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    from drake_lfd.systems.hands import GraspTriggeredBox
    from drake_lfd.systems.scenario import load_scenario
    from drake_lfd.systems.station import add_kinematic_station

    class EagerBox(GraspTriggeredBox):
        """The update as it was: the box pose made on every tick it rides."""

        def _update(self, context, discrete_state):
            s = context.get_discrete_state(self._state).get_value().copy()
            held = self._grasped.Eval(context)[0] > 0.5
            if not held and s[0] < 0.5:
                return
            X_W1 = self._tcp(self._q.Eval(context))
            if held and s[0] < 0.5:
                s[1:8] = rigid_transform_to_pose7(X_W1.inverse() @ pose7_to_rigid_transform(s[8:15]))
                s[0] = 1.0
            else:
                s[8:15] = rigid_transform_to_pose7(X_W1 @ pose7_to_rigid_transform(s[1:8]))
                if not held:
                    s[0] = 0.0
            discrete_state.get_mutable_vector(self._state).SetFromVector(s)

        def _box(self, context):
            return context.get_discrete_state(self._state).get_value()[8:15]

    scenario = load_scenario(None)
    scenario.directives = []
    q0 = scenario.initial_arm_q.q()
    X_WO0 = np.array([0.55, 0.0, 0.85, 0.0, 0.0, 0.0, 1.0])

    class Schedule(LeafSystem):
        """Arm positions moving on every tick; the grasp from 0.3 s to 0.9 s (then released), again from 1.2 s."""

        def __init__(self):
            super().__init__()
            self.DeclareVectorOutputPort("q", 12, lambda c, o: o.SetFromVector(
                q0 + 0.1 * np.sin(np.arange(1, 13) * c.get_time())))
            self.DeclareVectorOutputPort("grasped", 1, lambda c, o: o.SetFromVector(
                [float(0.3 <= c.get_time() < 0.9 or c.get_time() >= 1.2)]))

    b = DiagramBuilder()
    src = b.AddSystem(Schedule())
    stations = {}
    for name, cls in (("lazy", GraspTriggeredBox), ("eager", EagerBox)):
        stations[name] = add_kinematic_station(b, scenario, None, "left", name=name,
                                               make_box=lambda p, a, bb, cls=cls: cls(p, a, bb, X_WO0, "left"))
        b.Connect(src.GetOutputPort("q"), stations[name].arm_positions_input)
        b.Connect(src.GetOutputPort("grasped"), stations[name].GetInputPort("grasped"))
    diagram = b.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    poses = []
    for k in range(1, 50):
        sim.AdvanceTo(k / 30.0)
        out = {}
        for name, st in stations.items():
            ctx = st.diagram.GetMyContextFromRoot(sim.get_context())
            out[name] = (np.array(st.GetOutputPort("box_pose").Eval(ctx)),
                         np.array(st.systems["box"].GetOutputPort("plant_positions").Eval(
                             st.systems["box"].GetMyContextFromRoot(sim.get_context()))))
        np.testing.assert_array_equal(out["lazy"][0], out["eager"][0])
        np.testing.assert_array_equal(out["lazy"][1], out["eager"][1])
        poses.append(out["lazy"][0])
    poses = np.array(poses)
    moved = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1)
    # It rode (moved) while held, stayed put before the grasp and after the release.
    assert moved[:8].max() == 0.0 and moved[9:27].sum() > 0.05 and moved[27:36].max() == 0.0 and moved[36:].sum() > 0.03
