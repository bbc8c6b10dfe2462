"""Meshcat bound to localhost and its replay written whole; the simulation loop's timing and run-on."""

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_lfd.systems.meshcat_replay import add_meshcat_replay, make_meshcat
from drake_lfd.systems.simulation import make_simulator, simulate


def test_meshcat_listens_on_localhost_by_default():
    meshcat = make_meshcat()
    assert "localhost" in meshcat.web_url() or "127.0.0.1" in meshcat.web_url()


def test_replay_records_the_run_and_writes_one_html_file(tmp_path):
    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    replay = add_meshcat_replay(builder, scene_graph, camera=((1.0, -1.0, 1.0), (0.0, 0.0, 0.5)))
    diagram = builder.Build()
    result = simulate(make_simulator(diagram), 0.5, replay=replay)
    assert result.recorded and result.duration == 0.5 and result.wall > 0
    replay.write_html(tmp_path / "r.html")
    html = (tmp_path / "r.html").read_text()
    assert html.lstrip().lower().startswith("<!doctype html") or "<html" in html[:200].lower()
    assert "animation" in html.lower()


def test_simulate_runs_on_while_unfinished_and_times_every_step():
    builder = DiagramBuilder()
    builder.AddSystem(ConstantVectorSource(np.zeros(1)))
    diagram = builder.Build()
    calls = []

    def unfinished(t):
        calls.append(t)
        return t < 1.7

    result = simulate(make_simulator(diagram), 1.0, unfinished=unfinished, extend_step=0.5, extend_max=5.0,
                      time_steps=True)
    assert result.planned == 1.0 and result.duration == 2.0 and calls[-1] == 2.0
    assert not result.recorded
    # Never past duration + extend_max, however long the run stays unfinished.
    capped = simulate(make_simulator(diagram), 1.0, unfinished=lambda t: True, extend_step=0.5, extend_max=1.2)
    assert capped.duration == 2.2


def test_a_live_run_reports_its_simulated_time_every_quarter_second():
    import io
    import re

    import pytest
    from pydrake.systems.primitives import ZeroOrderHold

    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource(np.zeros(1)))
    hold = builder.AddSystem(ZeroOrderHold(1.0 / 30, 1))  # a 30 Hz tick, as the diagrams have
    builder.Connect(src.get_output_port(), hold.get_input_port())
    diagram = builder.Build()
    out = io.StringIO()
    simulate(make_simulator(diagram), 1.0, progress=out)
    times = [float(m.group(1)) for m in re.finditer(r"simulated time (\S+) s", out.getvalue())]
    # One line at the first step and one at the first step at or past each quarter second, none twice.
    assert len(times) == 5 and times[0] == pytest.approx(1.0 / 30, abs=1e-3) and times[-1] == pytest.approx(1.0)
    assert all(k * 0.25 - 1e-9 <= t <= k * 0.25 + 1.0 / 30 + 1e-3 for k, t in enumerate(times))
    with pytest.raises(ValueError, match="progress_every"):
        simulate(make_simulator(diagram), 1.0, progress=out, progress_every=0.0)
