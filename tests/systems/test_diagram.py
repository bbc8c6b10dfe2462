"""The pick-and-place diagram end to end, and the systems it is built of that touch the robot."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.dual_arm_diff_ik import DualArmDiffIK, DualArmDiffIKIntegrators
from drake_lfd.systems.pick_and_place import DEFAULT_GOALS, PickAndPlaceOptions, parse_goals, prepare_task

ROOT = Path(__file__).resolve().parents[2]


def _run(run_pick_and_place, **options):
    return run_pick_and_place(kinematic=True, **options)


def test_default_run_meets_the_kinematic_targets(run_pick_and_place):
    s = _run(run_pick_and_place)
    assert s["mode"] == "kinematic" and s["goal_changes"] >= 2
    assert any("yaw" in g["slot"] for g in s["goals"])           # one goal is a rotated slot
    assert s["closed_chain_command_error_max_m"] <= 1e-6
    assert s["closed_chain_command_error_max_rad"] <= 1e-6
    assert s["closed_chain_position_error_max_m"] <= 1e-3
    assert s["closed_chain_rotation_error_max_rad"] <= np.deg2rad(0.5)
    assert s["via_point_error_max_m"] <= 1e-6
    assert s["box_final_position_error_m"] <= 0.02 and not s["box_dropped"]
    assert s["joint_limit_violations"] == 0 and not s["nonfinite_joint_commands"]


def test_unreachable_goal_is_reported_and_the_arms_stay_within_limits(run_pick_and_place):
    # The slot moved 0.6 m beyond the rack: out of both arms' reach. Run anyway (it is refused by default).
    s = _run(run_pick_and_place, goal="high_front@0,high_back+dx0.6@4.5", allow_unreachable=True)
    assert s["joint_limit_violations"] == 0 and not s["nonfinite_joint_commands"]
    assert s["box_final_position_error_m"] > 0.02
    assert any("unreachable" in m or "saturated" in m for m in s["messages"])
    assert any("not reached" in m for m in s["messages"])


@pytest.mark.parametrize("goal, width, reason", [
    # 0.6 m beyond the rack.
    ("high_front@0,high_back+dx0.6@4.5", None, "looks unreachable"),
    # Drawn by bench_generalization (seed 1, #8): deeper, turned, a wide box -- the left elbow would have to
    # straighten past the IK's margin on the way in.
    ("low_front@0,high_back@4.60,high_back+yaw-11.8+dy0.009+dx0.007@5.39", "0.2301", "would not be clear"),
])
def test_an_out_of_reach_schedule_is_refused_before_the_fit_in_kinematic_mode_too(goal, width, reason):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    cmd = [sys.executable, str(ROOT / "diagrams" / "pick_and_place.py"), "--kinematic", "--no-meshcat",
           "--goal", goal] + (["--box-width", width] if width else [])
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 2, run.stderr[-2000:]
    assert "refused before the run" in run.stderr and reason in run.stderr and "--allow-unreachable" in run.stderr
    assert "simulating" not in run.stderr


def test_allow_unreachable_is_refused_on_a_physical_run():
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([sys.executable, str(ROOT / "diagrams" / "pick_and_place.py"), "--allow-unreachable",
                          "--no-meshcat"], cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 2 and "--allow-unreachable: kinematic mode only" in run.stderr, run.stderr[-2000:]
    assert "learning" not in run.stderr


def test_bad_goal_name_is_a_clear_error_before_the_fit():
    # The script itself, as a user runs it: exit code 2 and the slot named, before anything is learned.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([sys.executable, str(ROOT / "diagrams" / "pick_and_place.py"), "--kinematic", "--no-meshcat",
                          "--goal", "no_such_slot@0"], cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 2, run.stderr[-2000:]
    assert "no_such_slot" in run.stderr and "learning" not in run.stderr


@pytest.mark.parametrize("goal, reason", [("no_such_slot@0", "no_such_slot"), ("high_front@soon", "TIME in seconds"),
                                          (",", "at least one"), ("low_back+tilt3@0", "modifier")])
def test_bad_goal_schedules_are_refused_before_the_fit(goal, reason):
    def no_fit(*_args):
        raise AssertionError("the fit ran before the goals were checked")

    with pytest.raises(DrakeLfdError, match=reason):
        prepare_task(PickAndPlaceOptions(kinematic=True, goal=goal), fit=no_fit)


def test_python_and_cpp_ik_reach_the_same_targets(box_skill):
    scenario, skill = box_skill
    q0 = np.loadtxt(ROOT / "models" / "demos" / "box_demo_joints.csv", delimiter=",", skiprows=1, max_rows=1)[1:13]
    py = DualArmDiffIK(q0)
    X0 = py.tcp_poses(q0)
    target = {s: RigidTransform(X0[s].rotation(), X0[s].translation() + [0.0, 0.0, 0.02]) for s in X0}
    q = q0
    for _ in range(10):
        q, status = py.step(q, target)
    Xp = py.tcp_poses(q)
    b = DiagramBuilder()
    cpp = b.AddSystem(DualArmDiffIKIntegrators(q0))
    for s in ("left", "right"):
        src = b.AddSystem(ConstantValueSource(AbstractValue.Make(target[s])))
        b.Connect(src.get_output_port(), cpp.GetInputPort(f"{s}_pose_desired"))
    d = b.Build()
    sim = Simulator(d)
    cpp.initialize(sim.get_mutable_context(), d)
    sim.AdvanceTo(10 / 30)
    qc = cpp.GetOutputPort("arm_positions").Eval(cpp.GetMyContextFromRoot(sim.get_context()))
    Xc = py.tcp_poses(qc)
    for s in ("left", "right"):
        assert np.linalg.norm(Xp[s].translation() - target[s].translation()) < 1e-5
        assert np.linalg.norm(Xc[s].translation() - target[s].translation()) < 1e-4


def test_ik_saturates_within_limits_on_an_unreachable_pose(box_skill):
    q0 = np.loadtxt(ROOT / "models" / "demos" / "box_demo_joints.csv", delimiter=",", skiprows=1, max_rows=1)[1:13]
    ik = DualArmDiffIK(q0)
    far = {s: RigidTransform([2.0, 0.0, 1.0]) for s in ("left", "right")}
    q = q0
    for _ in range(60):
        q_next, status = ik.step(q, far)
        lo = np.r_[ik.limits["left"][0], ik.limits["right"][0]]
        hi = np.r_[ik.limits["left"][1], ik.limits["right"][1]]
        vmax = np.r_[ik.limits["left"][2], ik.limits["right"][2]]
        assert np.all(np.isfinite(q_next))
        assert np.all(q_next >= lo - 1e-12) and np.all(q_next <= hi + 1e-12)
        assert np.all(np.abs(q_next - q) <= vmax / 30 + 1e-12)
        q = q_next
    assert status["left"]["tracking_error_m"] > 0.5


def test_kinematic_box_rides_with_the_holder_during_the_hold(box_skill):
    from drake_lfd.systems.lfd import rigid_transform_to_pose7
    from drake_lfd.systems.station import add_kinematic_station

    scenario, skill = box_skill
    q0 = np.loadtxt(ROOT / "models" / "demos" / "box_demo_joints.csv", delimiter=",", skiprows=1, max_rows=1)[1:13]
    b = DiagramBuilder()
    st = add_kinematic_station(b, scenario, (0.1, 0.5))
    from pydrake.systems.primitives import ConstantVectorSource

    src = b.AddSystem(ConstantVectorSource(q0))
    b.Connect(src.get_output_port(), st.arm_positions_input)
    d = b.Build()
    sim = Simulator(d)
    box = st.systems["box"]
    ctx = lambda: box.GetMyContextFromRoot(sim.get_context())  # noqa: E731
    X_pick = rigid_transform_to_pose7(scenario.pick.X_WO.to_rigid_transform())
    sim.AdvanceTo(0.05)
    np.testing.assert_allclose(box.GetOutputPort("box_pose").Eval(ctx())[:3], X_pick[:3], atol=1e-12)
    sim.AdvanceTo(0.3)  # held; the arms do not move, so neither does the box
    np.testing.assert_allclose(box.GetOutputPort("box_pose").Eval(ctx())[:3], X_pick[:3], atol=1e-9)
    assert box.GetOutputPort("plant_positions").Eval(ctx()).size == st.plant.num_positions()


def test_every_goal_of_the_default_schedule_is_reachable(box_skill):
    """Including the rotated slot: both arms hold the box there at once, collision-free."""
    from drake_lfd.systems.dual_arm_ik import DualArmIK
    from drake_lfd.systems.wiring import slot_pose

    scenario, _ = box_skill
    ik = DualArmIK(scenario)
    specs = [spec for spec, _ in parse_goals(DEFAULT_GOALS)]
    assert any("+yaw" in s for s in specs)
    for spec in specs:
        res = ik.solve_box(slot_pose(scenario, spec))
        assert res.success, (spec, res)
        assert res.min_singular_value > 0.05, (spec, res.min_singular_value)


class CountingFit:
    """Stands in for the learner: returns the session's skill and counts how often the fit ran."""

    def __init__(self, skill):
        self.skill, self.calls = skill, 0

    def __call__(self, *_args):
        self.calls += 1
        return self.skill, "fit counted"


def _cached_task(tmp_path, fit, **options):
    return prepare_task(PickAndPlaceOptions(kinematic=True, cache_dir=tmp_path, **options), fit=fit)


def test_skill_is_fitted_once_then_loaded_from_the_cache(box_skill, tmp_path):
    fit = CountingFit(box_skill[1])
    first = _cached_task(tmp_path, fit)
    assert fit.calls == 1 and first.fit_report.startswith("fitted skill in")
    (cached,) = tmp_path.glob("*.npz")
    assert str(cached) in first.fit_report
    second = _cached_task(tmp_path, fit)
    assert fit.calls == 1, "the second run fitted again"
    assert second.fit_report == f"loaded cached skill from {cached} (fit skipped)"
    # The loaded skill is the fitted one: the same plans and predictions, bit for bit.
    t = np.linspace(0.0, box_skill[1].t_end, 57)
    for role in ("leader", "follower"):
        a, b = getattr(first.skill, role).predict(t), getattr(second.skill, role).predict(t)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    goal = first.goal_events[-1][1]
    np.testing.assert_array_equal(first.skill.plan(goal.keyframes, *_starts(first)).leader,
                                  second.skill.plan(goal.keyframes, *_starts(second)).leader)
    # --refit fits again (and caches the new fit).
    third = _cached_task(tmp_path, fit, refit=True)
    assert fit.calls == 2 and "--refit" in third.fit_report


def _starts(task):
    X0 = DualArmDiffIK(task.q0).tcp_poses(task.q0)
    return [np.r_[X0[s].translation(), 0.0, 0.0, 0.0, 1.0] for s in ("left", "right")]


def test_corrupt_or_foreign_cache_files_are_refitted_with_a_message(box_skill, tmp_path):
    fit = CountingFit(box_skill[1])
    _cached_task(tmp_path, fit)
    (cached,) = tmp_path.glob("*.npz")
    cached.write_bytes(cached.read_bytes()[:1000])           # truncated: not a readable model file
    task = _cached_task(tmp_path, fit)
    assert fit.calls == 2 and "unusable" in task.fit_report
    # A skill of other settings (another seed) copied under this key's name: its stored key differs.
    _cached_task(tmp_path / "other", fit, seed=1)
    assert fit.calls == 3
    (other_file,) = (tmp_path / "other").glob("*.npz")
    assert other_file.name != cached.name                   # the seed is part of the key
    cached.write_bytes(other_file.read_bytes())
    task = _cached_task(tmp_path, fit)
    assert fit.calls == 4 and "other demonstrations or settings" in task.fit_report
    assert _cached_task(tmp_path, fit).fit_report.endswith("(fit skipped)") and fit.calls == 4
