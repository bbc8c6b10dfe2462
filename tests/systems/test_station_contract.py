"""Both stations expose the same ports, so a diagram is wired once and the station chosen by mode."""

import numpy as np
import pytest
from pydrake.geometry import QueryObject
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import load_adam_plant
from drake_lfd.systems.physical_station import initialize_physical_station, load_simulation_spec
from drake_lfd.systems.scenario import load_scenario
from drake_lfd.systems.station import STATION_INPUTS, STATION_OUTPUTS
from drake_lfd.systems.wiring import add_station

GRIP_TIMES = (1.0, 2.0, 3.0)


@pytest.fixture(scope="module")
def scenario():
    s = load_scenario()
    s.simulation = load_simulation_spec()
    return s


def _ports(system, kind):
    n = system.num_input_ports() if kind == "input" else system.num_output_ports()
    get = system.get_input_port if kind == "input" else system.get_output_port
    return {get(i).get_name(): get(i) for i in range(n)}


@pytest.mark.parametrize("mode", ["kinematic", "physical"])
def test_every_station_exports_the_contract_ports(scenario, mode):
    builder = DiagramBuilder()
    station = add_station(builder, scenario, mode, GRIP_TIMES, phase_input=True)
    assert station.mode == mode
    inputs, outputs = _ports(station.diagram, "input"), _ports(station.diagram, "output")
    assert set(STATION_INPUTS) <= set(inputs) and set(STATION_OUTPUTS) <= set(outputs)
    assert inputs["adam_position_command"].size() == 12 and inputs["phase"].size() == 1
    assert outputs["adam_position_measured"].size() == 12 and outputs["box_pose"].size() == 7
    assert isinstance(outputs["query_object"].Allocate().get_value(), QueryObject)


@pytest.mark.parametrize("mode", ["kinematic", "physical"])
def test_one_wiring_drives_either_station(scenario, mode):
    """The same connections, by port name only: the arms hold still and the box rests at the pick pose."""
    q0 = scenario.initial_arm_q.q()
    control, _ = load_adam_plant()
    builder = DiagramBuilder()
    station = add_station(builder, scenario, mode, GRIP_TIMES, controller_plant=control)
    src = builder.AddSystem(ConstantVectorSource(q0))
    builder.Connect(src.get_output_port(), station.GetInputPort("adam_position_command"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    if mode == "physical":
        initialize_physical_station(station, sim.get_mutable_context(), diagram, q0)
    sim.AdvanceTo(0.5)
    ctx = station.diagram.GetMyContextFromRoot(sim.get_context())
    q = station.GetOutputPort("adam_position_measured").Eval(ctx)
    box = station.GetOutputPort("box_pose").Eval(ctx)
    assert np.abs(q - q0).max() < (1e-12 if mode == "kinematic" else 2e-3)
    assert np.linalg.norm(box[:3] - scenario.pick.X_WO.xyz) < (1e-9 if mode == "kinematic" else 3e-3)


def test_an_unknown_mode_is_refused(scenario):
    with pytest.raises(DrakeLfdError, match="mode"):
        add_station(DiagramBuilder(), scenario, "hydraulic", GRIP_TIMES)
