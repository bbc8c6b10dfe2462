"""The task cycle after cycle: a goal after the skill's span starts a new cycle, and telemetry stays bounded."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from drake_lfd.errors import DrakeLfdError
from drake_lfd.memory import memory
from drake_lfd.ring import TickRing
from drake_lfd.se3 import rotation_angle_between
from drake_lfd.systems import pick_and_place as pp
from drake_lfd.systems.cycles import (
    Cycle,
    CycleRunner,
    repeat_cycles,
    return_duration,
    return_trajectory,
    return_waypoints,
    soak_cycles,
    split_cycles,
)
from drake_lfd.systems.lfd import TICK_HZ, LatencyLog
from drake_lfd.systems.simulation import make_simulator


# ------------------------------------------------------------------ ring buffers
def test_tick_ring_holds_the_last_ticks_in_fixed_memory():
    ring = TickRing(100)
    size = ring.nbytes
    for tick in range(1000):
        ring.add(tick, 1.0)
        ring.add(tick, float(tick))  # a second stage's time in the same tick adds up
    assert len(ring) == 100 and ring.nbytes == size and ring.n_ticks == 1000
    np.testing.assert_array_equal(ring.values(), 1.0 + np.arange(900, 1000))
    np.testing.assert_array_equal(ring.values(since=990, until=995), 1.0 + np.arange(990, 996))
    ring.add(850, 5.0)  # older than the window: dropped, nothing overwritten
    assert len(ring) == 100 and ring.values().min() == 901.0
    with pytest.raises(DrakeLfdError, match="capacity"):
        TickRing(0)


def test_latency_log_memory_does_not_grow_with_the_run():
    log = LatencyLog(window_s=10.0)
    for tick in range(int(60 * TICK_HZ)):  # a simulated minute, twice the stages a tick
        log.add(tick / TICK_HZ, 1e-3, "leader_adapter")
        log.add(tick / TICK_HZ, 2e-3, "samplers")
    size = log.nbytes
    for tick in range(int(60 * TICK_HZ), int(600 * TICK_HZ)):  # nine more
        log.add(tick / TICK_HZ, 1e-3, "leader_adapter")
        log.add(tick / TICK_HZ, 2e-3, "samplers")
    assert log.nbytes == size and log.n_ticks == int(600 * TICK_HZ)
    assert log.tick_ms().size == int(10 * TICK_HZ)  # the window only
    assert log.percentiles_ms((50,))[50] == pytest.approx(3.0)
    assert log.stage_max_ms() == pytest.approx({"leader_adapter": 1.0, "samplers": 2.0})
    log.since = 599.0  # a cycle's start: its own ticks only
    assert log.tick_ms().size == int(TICK_HZ)


# ------------------------------------------------------------------ schedules
def test_a_goal_after_the_span_starts_a_new_cycle():
    cycles = split_cycles([("high_front", 0.0), ("low_back", 4.5), ("high_back", 12.0), ("low_front", 14.0)], 11.27)
    assert cycles == [Cycle(((0.0, "high_front"), (4.5, "low_back")), 0.0),
                      Cycle(((0.0, "high_back"), (2.0, "low_front")), 12.0)]
    again = repeat_cycles(cycles, 2)
    assert [c.items for c in again] == [c.items for c in cycles] * 2 and again[2].not_before == 0.0
    with pytest.raises(DrakeLfdError, match="time 0"):
        split_cycles([("high_front", 1.0)], 11.27)
    with pytest.raises(DrakeLfdError, match="--cycles"):
        repeat_cycles(cycles, 0)


def test_soak_cycles_are_seeded_and_change_goals_in_time():
    specs = ["a", "b", "c"]
    first = [c for _, c in zip(range(50), soak_cycles(specs, np.random.default_rng(3), 3.0))]
    again = [c for _, c in zip(range(50), soak_cycles(specs, np.random.default_rng(3), 3.0))]
    assert first == again
    assert {len(c.items) for c in first} == {1, 2}
    for c in first:
        assert c.items[0][0] == 0.0 and all(1.0 <= t <= 3.0 for t, _ in c.items[1:])
        assert len({s for _, s in c.items}) == len(c.items)  # a change goes somewhere else


def test_return_trajectory_backs_away_and_ends_at_rest_on_its_poses():
    a = np.array([0.37, 0.35, 1.08, 0.0, 0.0, 0.0, 1.0])
    b = np.array([0.32, 0.10, 0.81, 0.0, 0.0, np.sin(0.4), np.cos(0.4)])
    way = return_waypoints(a, b)
    # Backed away from the rack at both ends of the middle leg, the orientation kept on the first and last.
    np.testing.assert_allclose(way[1:3, 0], [a[0] - 0.1, b[0] - 0.1], atol=1e-12)
    np.testing.assert_allclose(way[1, 3:], a[3:]) and np.testing.assert_allclose(way[2, 3:], b[3:])
    legs = [return_duration(way[i], way[i + 1]) for i in range(3)]
    traj = return_trajectory(way, 12.0, legs, 7)
    assert traj.revision == 7 and traj.t[0] == 12.0 and traj.t[-1] == pytest.approx(12.0 + sum(legs), abs=3 / TICK_HZ)
    assert np.all(np.diff(traj.t) > 0)
    np.testing.assert_allclose(traj.poses[0], a, atol=1e-12)
    np.testing.assert_allclose(traj.poses[-1], b, atol=1e-12)
    for corner in way[1:3]:  # every corner is passed exactly, at rest
        k = int(np.argmin(np.linalg.norm(traj.poses[:, :3] - corner[:3], axis=1)))
        np.testing.assert_allclose(traj.poses[k], corner, atol=1e-12)
    step = np.linalg.norm(np.diff(traj.poses[:, :3], axis=0), axis=1)
    assert step[0] < 1e-4 and step[-1] < 1e-4  # minimum-jerk: at rest at both ends
    assert np.max(step) * TICK_HZ <= 1.875 * 0.15 + 1e-6  # its peak speed for a mean of RETURN_SPEED
    np.testing.assert_allclose(np.linalg.norm(traj.poses[:, 3:], axis=1), 1.0, atol=1e-12)
    assert rotation_angle_between(traj.poses[-1, 3:], b[3:]) < 1e-9
    with pytest.raises(DrakeLfdError, match="durations"):
        return_trajectory(way, 0.0, [1.0, 1.0], 0)


# ------------------------------------------------------------------ runs
@pytest.fixture(scope="module")
def reuse_fit(box_skill):
    def fit(*_args):
        return box_skill[1], "fit reused"
    return fit


def test_the_issues_after_span_goal_no_longer_aborts_the_run(reuse_fit):
    # The issue's command: a goal change after the skill's span used to end in "anchor.time ... outside span".
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, goal="high_front@0,low_back@12", duration=13.0),
                           fit=reuse_fit)
    summary = pp.run_pick_and_place(task)[0]
    assert summary["cycles_completed"] == 1 and summary["cycles_met_every_target"] == 1
    first = summary["cycle_summaries"][0]
    assert first["goals"] == [{"time": 0.0, "slot": "high_front"}] and first["box_final_position_error_m"] <= 0.02
    assert any("not started" in m for m in summary["messages"])


def _built(task):
    builder = DiagramBuilder()
    carry = pp.add_pick_and_place(builder, task)
    diagram = builder.Build()
    return carry, make_simulator(diagram, [carry.initialize(task, diagram)])


def test_two_cycles_each_pick_the_next_box_and_place_it_with_bounded_records(reuse_fit):
    # The later goal starts a second cycle: the arms return to the start posture, the next box is
    # picked from the table and placed in the other slot; the records hold one cycle at a time.
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, goal="low_front@0,high_back@12"), fit=reuse_fit)
    carry, simulator = _built(task)
    sizes = []

    def measure(_record):
        root = simulator.get_context()
        sizes.append((carry.telemetry.arm_positions(root)[0].size, len(carry.governor.log),
                      len(carry.telemetry.history(root, "leader")), carry.stages.latency.nbytes))

    summary = CycleRunner(task, carry, simulator, on_cycle=measure).run(task.cycles)
    assert summary["cycles_completed"] == 2 and summary["cycles_met_every_target"] == 2, summary["targets_missed"]
    assert summary["returns_to_start"] == 1 and summary["returns_to_start_failed"] == 0
    assert summary["joint_limit_violations"] == 0 and summary["cycles_with_nonfinite_joint_commands"] == 0
    one, two = summary["cycle_summaries"]
    assert [g["slot"] for g in one["goals"]] == ["low_front"] and [g["slot"] for g in two["goals"]] == ["high_back"]
    assert two["cycle_start_s"] >= 12.0 and two["box_final_position_error_m"] <= 0.02
    # The box that ended in the second slot is not the one left in the first: it was picked from the table.
    t_box, box = carry.telemetry.box_poses(simulator.get_context())
    slot = task.scenario.slot("high_back").X_WO.xyz
    assert np.linalg.norm(box[-1, :3] - slot) <= 0.02
    # Each cycle's records are its own: the second holds no more ticks than a cycle has.
    ticks_per_cycle = int((task.skill.t_end + 3.0) * TICK_HZ)
    for n_q, n_gov, n_hist, nbytes in sizes:
        assert n_q <= ticks_per_cycle and n_gov <= ticks_per_cycle and n_hist <= 3
        assert nbytes == sizes[0][3]
    assert t_box[0] >= two["cycle_start_s"] - 1e-9
    # The run ends just as the arms are back at the start posture: the second cycle has no tick left and
    # is not started (it was summarized on zero ticks, a traceback), the first is as it was.
    carry, simulator = _built(task)
    cut = CycleRunner(task, carry, simulator).run(task.cycles, two["cycle_start_s"])
    assert cut["duration_s"] == pytest.approx(two["cycle_start_s"]) and cut["returns_to_start"] == 1
    assert cut["cycles_completed"] == 1 and cut["cycles_not_started"] == 1 and cut["cycles_unfinished"] == 0
    assert cut["cycle_summaries"][0]["box_final_position_error_m"] == one["box_final_position_error_m"]


def test_a_cycle_repeated_starts_from_the_same_posture_and_does_the_same(reuse_fit):
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, goal="low_back@0", cycles=2), fit=reuse_fit)
    summary = pp.run_pick_and_place(task)[0]
    one, two = summary["cycle_summaries"]
    assert one["outcome"] == two["outcome"] == "met"
    for key in ("box_final_position_error_m", "closed_chain_position_error_max_m", "via_point_error_max_m"):
        assert two[key] == pytest.approx(one[key], abs=1e-6)


@pytest.mark.parametrize("options, flag", [
    ({"cycles": 0}, "--cycles"), ({"cycles": 2.5}, "--cycles"), ({"soak": -1.0}, "--soak"),
    ({"soak": float("nan")}, "--soak"), ({"soak": 1.0, "goal": "low_back@0"}, "--goal"),
    ({"soak": 1.0, "duration": 5.0}, "--duration"), ({"cycles": 2, "no_governor": True}, "--no-governor"),
    ({"goal": "high_front@0,low_back@12", "no_governor": True}, "--no-governor"),
])
def test_bad_cycle_settings_are_refused_before_the_run(options, flag, reuse_fit):
    with pytest.raises(DrakeLfdError, match=flag):
        pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, **options), fit=reuse_fit)


def test_a_run_longer_than_its_cycle_holds_at_rest_with_its_records_dropped(reuse_fit):
    # One goal, a run twice the skill's span: the cycle is summarized when done and the arms hold at
    # the rest pose to the end, the placed box left where it is (the hold keeps no per-tick records).
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, goal="low_back@0", duration=25.0), fit=reuse_fit)
    carry, simulator = _built(task)
    summary = CycleRunner(task, carry, simulator).run(task.cycles, task.duration)
    assert summary["cycles_completed"] == 1 and summary["cycles_met_every_target"] == 1
    assert summary["duration_s"] == pytest.approx(25.0) and summary["held_at_rest_s"] > 8.0
    assert summary["holds_that_moved_the_placed_box"] == 0
    assert carry.telemetry.arm_positions(simulator.get_context())[0].size <= 0.5 * TICK_HZ + 1


def test_a_short_soak_reports_its_minutes_and_keeps_only_totals(reuse_fit, capsys):
    task = pp.prepare_task(pp.PickAndPlaceOptions(kinematic=True, soak=0.5, soak_seed=4), fit=reuse_fit)
    summary = pp.run_pick_and_place(task)[0]
    assert summary["duration_s"] == pytest.approx(30.0)
    assert summary["cycles_completed"] >= 1 and summary["cycles_met_every_target"] == summary["cycles_completed"]
    assert "cycle_summaries" not in summary  # a soak keeps totals, not every cycle
    (row,) = summary["minutes"]  # the half minute's row, at its end
    assert row["minute_end_s"] == pytest.approx(30.0) and row["rss_mb"] > 0
    # Memory from the end of the set-up (before the first tick) to the end, split so growth can be told apart.
    for key in ("rss", "rss_anon", "rss_file", "heap_in_use"):
        assert summary[f"{key}_mb_start"] > 0 and summary[f"{key}_mb_end"] > 0 and row[f"{key}_mb"] > 0
    assert summary["heap_bounded"] is (memory().heap_in_use is not None)  # glibc's allocator
    assert 0 < row["tick_ms_p50"] <= row["tick_ms_p99"] and 0 < row["lfd_ms_p50"] <= row["lfd_ms_p99"]
    assert set(summary["per_target"]) >= {"box_final_position_error_m", "closed_chain_position_error_max_m"}
    assert "rss" in capsys.readouterr().err
