"""The clearance check and repair on the ADAM scene: SceneGraph's field, the obstacle scenarios, refusals."""

import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.repair import RepairSettings
from drake_lfd.systems import pick_and_place as pp
from drake_lfd.systems.adam import models_dir
from drake_lfd.systems.clearance import ClearanceError, leader_adapter, static_scene_grid, static_scene_query
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK
from drake_lfd.systems.lfd import rigid_transform_to_pose7
from drake_lfd.systems.scenario import ClearanceSpec, load_scenario
from drake_lfd.systems.wiring import lfd_time_grid

OBSTACLE_SCENARIOS = sorted((models_dir() / "scenarios").glob("*obstacle*.yaml"))


def _task(box_skill, **options):
    return pp.prepare_task(pp.PickAndPlaceOptions(**options), fit=lambda *_: (box_skill[1], "fit reused"))


def _starts(task):
    X0 = DualArmDiffIK(task.q0).tcp_poses(task.q0)
    return rigid_transform_to_pose7(X0["left"]), rigid_transform_to_pose7(X0["right"])


def test_there_are_obstacle_scenarios_and_each_carries_its_goals():
    assert OBSTACLE_SCENARIOS
    for path in OBSTACLE_SCENARIOS:
        sc = load_scenario(path)
        assert sc.goals, path.name
        events = pp.goal_events_from_text(sc, sc.goals)
        assert len(events) >= 1
        assert any("obstacle" in d.add_model.file for d in sc.directives if d.add_model is not None)


def test_the_scenarios_clearance_block_is_the_repairs_settings():
    """One set of defaults: a block with nothing set is RepairSettings(), and every field of it is a key."""
    import dataclasses

    assert ClearanceSpec().settings() == RepairSettings()
    values = {"margin": 0.011, "max_rounds": 3, "per_round": 2, "min_separation": 0.4, "via_gap": 0.2,
              "overshoot": 0.004, "max_detour": 0.05, "tracking_allowance": 0.006}
    got = ClearanceSpec(**values).settings()
    assert dataclasses.asdict(got) == {("allowance" if k == "tracking_allowance" else k): v for k, v in values.items()}


def test_the_pre_run_check_sweeps_the_prior_that_runs(box_skill):
    """prepare_clearance conditions the leader with the run's --leader-prior, as the run's adapter does."""
    from drake_lfd.systems.lfd import PathwiseAdapter

    plans = {}
    for prior in ("additive", "frames"):
        task = _task(box_skill, scenario="box_shelf_beam_obstacle", kinematic=True, leader_prior=prior)
        tg = lfd_time_grid(task.skill, task.duration)
        via = task.skill.plan(task.goal_events[0][1].keyframes, *_starts(task)).leader
        ad = leader_adapter(task, tg)
        assert ad.prior_mode == prior
        plans[prior] = ad.condition(via)
        run = PathwiseAdapter(task.skill.leader, task.skill.via_times, tg, prior=prior).adapter
        assert np.array_equal(plans[prior], run.condition(via))
    assert np.abs(plans["frames"] - plans["additive"]).max() > 0.01  # the two priors plan differently here


def test_the_grid_reads_scenegraphs_signed_distances():
    sc = load_scenario("box_shelf_beam_obstacle")
    grid = static_scene_grid(sc, [0.20, -0.05, 0.95], [0.50, 0.25, 1.25], 0.01)
    _, _, query = static_scene_query(sc)
    qo = query()
    rng = np.random.default_rng(0)
    pts = rng.uniform([0.21, -0.04, 0.96], [0.49, 0.24, 1.24], (200, 3))
    exact = np.array([min([r.distance for r in qo.ComputeSignedDistanceToPoint(p, 0.3)] + [0.3]) for p in pts])
    # Trilinear interpolation is exact for a plane and off by a fraction of a step near an edge.
    assert np.abs(grid.distance(pts) - exact).max() < 0.005
    inside = np.array([[0.37, 0.13, 1.10]])
    assert grid.distance(inside)[0] < -0.008  # the beam's middle, 15 mm from its faces (the grid's nodes: 10 mm)


def test_plans_of_the_default_scene_are_not_touched(box_skill):
    """Nothing is close in the default scene: the repair leaves every goal's plan as adapted (the same array)."""
    task = _task(box_skill, goal=pp.PHYSICAL_DEFAULT_GOALS)
    starts = _starts(task)
    rep, notes = pp.prepare_clearance(task, *starts, lfd_time_grid(task.skill, task.duration))
    assert notes == []
    skill = task.skill
    ad = leader_adapter(task, lfd_time_grid(skill, task.duration))
    for _, g in task.goal_events:
        plan = ad.condition(skill.plan(g.keyframes, *starts).leader)
        res = rep.check(ad, plan)
        assert res.ok and res.repairs == 0 and res.poses is plan
        assert res.clearance_before >= rep.settings.required > rep.settings.margin  # margin + allowance kept


@pytest.mark.parametrize("path", OBSTACLE_SCENARIOS, ids=lambda p: p.stem)
def test_each_obstacle_scenario_is_repaired_before_the_run(box_skill, path):
    """With the default (frame-aware) leader each obstacle scene's plans go into its obstacle; repaired, they
    keep the margin plus the allowance, and the goal's via-points are where they were."""
    task = _task(box_skill, scenario=path.stem, kinematic=True)
    assert task.options.leader_prior == "frames"
    assert [g.name for _, g in task.goal_events] == [s.split("@")[0] for s in task.scenario.goals.split(",")]
    tg = lfd_time_grid(task.skill, task.duration)
    rep, notes = pp.prepare_clearance(task, *_starts(task), tg)
    assert notes and all("repaired with" in n for n in notes)
    skill = task.skill
    ad = leader_adapter(task, tg)
    k = [int(np.argmin(np.abs(tg - t))) for t in skill.via_times]
    for _, g in task.goal_events:
        plan = ad.condition(skill.plan(g.keyframes, *_starts(task)).leader)
        res = rep.check(ad, plan)
        assert res.clearance_before < 0 <= rep.settings.margin < rep.settings.required <= res.clearance_after
        assert np.abs(res.poses[k] - plan[k]).max() < 1e-9
        assert np.all(np.isfinite(res.poses))


def test_a_goal_behind_the_beam_is_refused_with_the_reason(box_skill):
    """The beam closes the low slots: the keyframe in front of one is inside it, so no repair can free it."""
    # Run anyway (kinematic, --allow-unreachable): the run's repair refuses the adaptation, naming the pin.
    with pytest.raises(ClearanceError, match="goal 'low_front'.*from a via-point.*pinned"):
        task = _task(box_skill, scenario="box_shelf_beam_obstacle", goal="low_front", kinematic=True,
                     allow_unreachable=True)
        pp.run_pick_and_place(task)
    # By default both modes refuse it before the fit, by the carry check at that keyframe.
    with pytest.raises(DrakeLfdError, match="refused before the run.*low_front.*beam"):
        _task(box_skill, scenario="box_shelf_beam_obstacle", goal="low_front", kinematic=True)
    with pytest.raises(pp.PhysicalSetupError, match="low_front.*beam"):
        _task(box_skill, scenario="box_shelf_beam_obstacle", goal="low_front")


def test_a_goal_change_with_no_free_path_keeps_the_plan_in_effect(box_skill):
    """During the run: a change to a slot behind the beam; its adaptation is refused, the old plan kept."""
    from drake_lfd.poses import PoseAnchor
    from drake_lfd.systems.wiring import slot_keyframes

    task = _task(box_skill, scenario="box_shelf_beam_obstacle", kinematic=True)
    skill, tg = task.skill, lfd_time_grid(task.skill, task.duration)
    starts = _starts(task)
    rep, _ = pp.prepare_clearance(task, *starts, tg)
    ad = leader_adapter(task, tg)
    in_effect = rep.check(ad, ad.condition(skill.plan(task.goal_events[0][1].keyframes, *starts).leader)).poses
    k = int(np.argmin(np.abs(tg - 5.0)))
    six = skill.leader.to_tangent(in_effect[k - 1:k + 2])
    anchor = PoseAnchor(tg[k], in_effect[k], (six[2] - six[0]) / (tg[k + 1] - tg[k - 1]))
    closed = slot_keyframes(task.scenario, "low_front")
    plan = ad.condition(skill.plan(closed, *starts).leader, anchor=anchor)
    out, meta = rep(ad, plan, tg[k], True, in_effect)
    assert meta["repair_held"] and not meta["repair_ok"] and "pinned" in meta["repair_reason"]
    assert np.array_equal(out, in_effect)
    assert meta["clearance_unrepaired_m"] < 0 and meta["clearance_m"] >= rep.settings.required
    assert all(np.all(np.isfinite(np.asarray(v, float))) for v in (out, meta["clearance_m"], meta["repair_seconds"]))


@pytest.mark.parametrize("path", OBSTACLE_SCENARIOS, ids=lambda p: p.stem)
def test_each_obstacle_scene_physically_with_and_without_the_repair(run_pick_and_place, path):
    """The default leader: without the repair the held box strikes the obstacle; with it the box is placed and
    the run keeps the margin."""
    model = next(d.add_model.name for d in load_scenario(path).directives
                 if d.add_model is not None and "obstacle" in d.add_model.file)
    repaired = run_pick_and_place(scenario=path.stem)
    assert repaired["repairs"] >= 1 and repaired["clearance_min_unrepaired_m"] < 0
    # The plans keep the margin plus the tracking allowance, and so the run itself (SceneGraph on the logged
    # joints and box) keeps the margin.
    assert repaired["clearance_allowance_m"] > 0
    assert repaired["clearance_min_planned_m"] >= repaired["clearance_margin_m"] + repaired["clearance_allowance_m"]
    assert repaired["clearance_min_m"] >= repaired["clearance_margin_m"] and repaired["box_touched_while_held"] == []
    assert not repaired["box_dropped"] and repaired["box_final_position_error_m"] < 0.02
    assert repaired["box_slip_max_m"] <= 0.010 and repaired["joint_limit_violations"] == 0
    assert repaired["closed_chain_position_error_max_m"] <= 0.005
    assert repaired["closed_chain_rotation_error_max_rad"] <= np.radians(2.0)
    assert repaired["targets_missed"] == []
    unrepaired = run_pick_and_place(scenario=path.stem, no_repair=True)
    assert unrepaired["repairs"] == 0 and unrepaired["clearance_min_planned_m"] < 0
    assert unrepaired["clearance_min_m"] < 0                       # the run went into the obstacle
    assert f"obstacle_{model}" in unrepaired["box_touched_while_held"]
    assert unrepaired["targets_missed"]
