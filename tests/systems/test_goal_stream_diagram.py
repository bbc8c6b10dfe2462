"""Goal streams in the pick-and-place diagram: one re-adaptation per changed tick, via-points exact at each,
the commanded chain exact, an out-of-reach goal held, and a stream that steps once is the one-change schedule."""

import json

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_lfd.authoring import goal_streams
from drake_lfd.errors import DrakeLfdError
from drake_lfd.goal_stream import format_goal_stream, load_goal_stream
from drake_lfd.systems import pick_and_place as pp
from drake_lfd.systems.adam import models_dir
from drake_lfd.systems.goal_stream import stream_goal_events
from drake_lfd.systems.pick_and_place_summary import summarize
from drake_lfd.systems.simulation import make_simulator, simulate

LOW_BACK = np.array([0.505, 0.13, 1.06, 0, 0, 0, 1.0])


def _run(box_skill, **options):
    """(summary, carry, result) of a kinematic run on the session's fit."""
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, **options),
                           fit=lambda *_a: (box_skill[1], "fit reused"))
    builder = DiagramBuilder()
    carry = pp.add_pick_and_place(builder, task)
    diagram = builder.Build()
    result = simulate(make_simulator(diagram, [carry.initialize(task, diagram)]), task.duration,
                      unfinished=carry.unfinished(task.duration))
    summary, _ = summarize(task, carry, result)
    return summary, carry, result


def _yaw(deg):
    return np.array([0, 0, np.sin(np.deg2rad(deg) / 2), np.cos(np.deg2rad(deg) / 2)])


def test_a_stream_that_steps_once_is_the_schedule_with_one_change(box_skill, tmp_path):
    path = tmp_path / "step.csv"
    path.write_text("time,slot\n0,low_back\n4.5,low_back+yaw12\n")
    s_stream, c_stream, r_stream = _run(box_skill, goal_stream=path)
    s_sched, c_sched, r_sched = _run(box_skill, goal="low_back@0,low_back+yaw12@4.5")
    assert s_stream["goal_changes"] == s_sched["goal_changes"] == 1
    assert s_stream["leader_readaptations"] == 1
    h_stream, h_sched = (c.telemetry.history(r.context) for c, r in ((c_stream, r_stream), (c_sched, r_sched)))
    assert [round(t, 9) for t, _ in h_stream] == [round(t, 9) for t, _ in h_sched]
    for (_, a), (_, b) in zip(h_stream, h_sched):
        np.testing.assert_array_equal(a.poses, b.poses)
    q_stream, q_sched = c_stream.telemetry.arm_positions(r_stream.context)[1], \
        c_sched.telemetry.arm_positions(r_sched.context)[1]
    np.testing.assert_array_equal(q_stream, q_sched)


def _random_wander(rng, rate, t0=3.5, t1=7.0, end=9.0):
    """A smooth random wander about low_back at ``rate`` Hz (random amplitudes, rates and phases; up, never
    down into the board), back at the start."""
    t = np.arange(0.0, end, 1.0 / rate)
    u = np.clip((t - t0) / (t1 - t0), 0, 1)
    env = np.sin(np.pi * u) ** 2
    a = rng.uniform(-1, 1, 4) * np.array([0.025, 0.02, 0.01, 8.0])
    w = rng.uniform(0.5, 2.0, 4)
    ph = rng.uniform(0, 2 * np.pi, 4)
    d = env[:, None] * a * np.sin(2 * np.pi * w * u[:, None] + ph)
    poses = np.tile(LOW_BACK, (t.size, 1))
    d[:, 2] = np.abs(d[:, 2])  # never into the board: the box rests on it
    poses[:, :3] += d[:, :3]
    poses[:, 3:] = np.array([_yaw(v) for v in d[:, 3]])
    return t, poses


@pytest.mark.parametrize("seed, rate", [(1, 30.0), (2, 47.0)])
def test_a_stream_moving_every_tick_readapts_once_per_changed_tick_with_exact_via_points(box_skill, tmp_path,
                                                                                        seed, rate):
    path = tmp_path / f"wander_{seed}.csv"
    path.write_text(format_goal_stream(*_random_wander(np.random.default_rng(seed), rate)))
    s, carry, result = _run(box_skill, goal_stream=path)
    # The ticks whose goal changed, counted independently from the file.
    scenario = box_skill[0]
    events, held = stream_goal_events(scenario, load_goal_stream(path))
    assert not held.spans
    assert s["goal_changes"] == len(events) - 1 > 60  # it moves on most ticks of its 3.5 s (not where it stands)
    assert s["leader_readaptations"] == s["goal_changes"]
    assert s["goal_stream"]["changed_ticks"] == s["goal_changes"]
    # Every adaptation: its via-points ahead of its anchor met to 1e-9 (position and orientation).
    history = carry.telemetry.history(result.context)
    goals = {g.revision: g for _, g in carry.stages.goals.events}
    worst_p = worst_q = 0.0
    for _, traj in history[1:]:
        plan = carry.stages.task.plan(goals[traj.revision])
        for tv, pv in zip(plan.times, plan.leader):
            if tv >= traj.meta["anchor_time"] - 1e-9:
                got = traj.at(tv)
                worst_p = max(worst_p, float(np.linalg.norm(got[:3] - pv[:3])))
                worst_q = max(worst_q, float(1 - abs(got[3:] @ pv[3:])))
    assert worst_p < 1e-9 and worst_q < 1e-12
    assert s["closed_chain_command_error_max_m"] < 1e-9
    assert s["joint_limit_violations"] == 0
    assert s["box_final_position_error_m"] < 0.02
    json.dumps(s, allow_nan=False)


def test_a_goal_out_of_reach_mid_stream_is_held_and_reported(box_skill, tmp_path):
    t = np.arange(0.0, 9.0, 1.0 / 30)
    poses = np.tile(LOW_BACK, (t.size, 1))
    away = (t >= 5.0) & (t < 5.5)
    poses[away, 0] += 0.6  # 60 cm into the wall: nothing can hold it there
    path = tmp_path / "away.csv"
    path.write_text(format_goal_stream(t, poses))
    s, _, _ = _run(box_skill, goal_stream=path)
    spans = s["goal_stream"]["held_unreachable"]
    assert len(spans) == 1
    assert spans[0]["from_s"] == pytest.approx(5.0, abs=1e-6) and spans[0]["until_s"] == pytest.approx(5.5, abs=1e-6)
    assert spans[0]["max_distance_m"] == pytest.approx(0.6, abs=1e-6)
    assert s["goal_changes"] == 0  # it came back to the goal held: nothing ever changed
    assert any("out of reach" in m for m in s["messages"])
    json.dumps(s, allow_nan=False)  # nothing NaN
    assert s["box_final_position_error_m"] < 0.02


def test_a_stream_starting_out_of_reach_and_a_stream_with_goal_are_refused(box_skill, tmp_path):
    path = tmp_path / "far.csv"
    path.write_text(format_goal_stream([0.0, 1.0], np.tile(LOW_BACK + [0.6, 0, 0, 0, 0, 0, 0], (2, 1))))
    with pytest.raises(DrakeLfdError, match=r"first goal \(row 2\) is out of reach"):
        _run(box_skill, goal_stream=path)
    with pytest.raises(DrakeLfdError, match=r"--goal-stream: give either --goal or --goal-stream"):
        _run(box_skill, goal_stream=path, goal="low_back@0")


@pytest.mark.parametrize("name", ["slide_turn.csv", "wander.csv"])
def test_shipped_streams_load_and_are_up_to_date(name):
    s = load_goal_stream(models_dir() / "goal_streams" / name)
    assert len(s) > 300 and not any(s.slots)
    assert goal_streams.main(["--check"]) == 0
