"""The shipped dual-arm box-carry demonstrations (models/demos)."""

import copy
import csv
import itertools
from pathlib import Path

import numpy as np
import pytest
import yaml
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform

from drake_lfd.systems import demo_recording
from drake_lfd.systems.adam import ARM_SIDES
from drake_lfd.systems.dual_arm_ik import DualArmIK
from drake_lfd.systems.scenario import load_scenario

DEMOS = Path(__file__).resolve().parents[2] / "models" / "demos"
TAGS = ["", "_2", "_3"]
HEADER = ["x", "y", "z", "qx", "qy", "qz", "qw", "time", "phase"]
PHASES = ["approach", "grasp", "lift", "transport", "place", "release",
          "retreat"]
HOLDING = ("lift", "transport", "place")


def read_demo(tag, side):
    """(N, 8) numbers x..qw,time and the phase labels of one CSV."""
    with (DEMOS / f"box_demo{tag}_{side}.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == HEADER
    data = np.array([[float(v) for v in row[:8]] for row in rows[1:]])
    return data, [row[8] for row in rows[1:]]


def pose(row):
    q = Quaternion(w=row[6], x=row[3], y=row[4], z=row[5])
    return RigidTransform(q, row[:3])


@pytest.fixture(scope="module")
def demos():
    return {tag: {side: read_demo(tag, side) for side in ARM_SIDES}
            for tag in TAGS}


@pytest.fixture(scope="module")
def ik():
    return DualArmIK()


@pytest.mark.parametrize("tag", TAGS)
def test_times_are_consistent_and_about_30_hz(demos, tag):
    (left, phases), (right, phases_r) = demos[tag]["left"], \
        demos[tag]["right"]
    assert 200 <= len(left) <= 600
    np.testing.assert_array_equal(left[:, 7], right[:, 7])
    assert phases == phases_r
    t = left[:, 7]
    assert t[0] == 0.0
    dt = np.diff(t)
    assert np.all(dt > 0)
    np.testing.assert_allclose(dt, 1 / 30, atol=2e-4)


@pytest.mark.parametrize("tag", TAGS)
def test_quaternions_are_unit_and_sign_continuous(demos, tag):
    for side in ARM_SIDES:
        data, _ = demos[tag][side]
        quats = data[:, 3:7]
        np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0,
                                   atol=1e-8)
        assert np.all(np.sum(quats[1:] * quats[:-1], axis=1) > 0)


@pytest.mark.parametrize("tag", TAGS)
def test_phases_come_once_each_in_order(demos, tag):
    _, phases = demos[tag]["left"]
    assert [k for k, _ in itertools.groupby(phases)] == PHASES


@pytest.mark.parametrize("tag", TAGS)
def test_closed_chain_through_the_box_while_holding(demos, tag):
    (left, phases), (right, _) = demos[tag]["left"], demos[tag]["right"]
    holding = [i for i, p in enumerate(phases) if p in HOLDING]
    rel = [pose(left[i]).inverse() @ pose(right[i]) for i in holding]
    p0, R0 = rel[0].translation(), rel[0].rotation()
    drift = max(np.linalg.norm(X.translation() - p0) for X in rel)
    turn = max(R0.InvertAndCompose(X.rotation()).ToAngleAxis().angle()
               for X in rel)
    assert drift < 2e-3
    assert turn < np.deg2rad(0.5)
    # The palms are the squeezed width apart (the press the demo was
    # recorded with), facing each other.
    meta = yaml.safe_load((DEMOS / f"box_demo{tag}.yaml").read_text())
    width = meta["box_size"][1] - 2 * meta["press_depth"]
    np.testing.assert_allclose(p0, [0.0, 0.0, width], atol=5e-4)


@pytest.mark.parametrize("tag", TAGS)
def test_box_goes_from_the_table_to_the_slot(demos, tag):
    meta = yaml.safe_load((DEMOS / f"box_demo{tag}.yaml").read_text())
    scenario = load_scenario()
    (left, phases), (right, _) = demos[tag]["left"], demos[tag]["right"]
    middle = 0.5 * (left[:, :3] + right[:, :3])
    first = phases.index("lift")
    last = len(phases) - 1 - phases[::-1].index("place")
    np.testing.assert_allclose(middle[first], scenario.pick.X_WO.xyz,
                               atol=2e-3)
    np.testing.assert_allclose(middle[last],
                               scenario.slot(meta["slot"]).X_WO.xyz,
                               atol=2e-3)


@pytest.mark.parametrize("tag", TAGS)
def test_motion_is_smooth_and_starts_and_ends_at_rest(demos, tag):
    for side in ARM_SIDES:
        data, _ = demos[tag][side]
        speed = np.linalg.norm(np.diff(data[:, :3], axis=0), axis=1) * 30
        assert speed.max() < 0.5
        # Only the hand tremor moves the palms at the ends.
        assert speed[:3].max() < 0.015 and speed[-3:].max() < 0.015


@pytest.mark.parametrize("tag", TAGS)
def test_recorded_poses_are_forward_kinematics_of_joints(demos, tag, ik):
    joints = np.loadtxt(DEMOS / f"box_demo{tag}_joints.csv", delimiter=",",
                        skiprows=1)
    lower = ik.plant.GetPositionLowerLimits()[:12]
    upper = ik.plant.GetPositionUpperLimits()[:12]
    assert np.all(joints[:, 1:] >= lower) and np.all(joints[:, 1:] <= upper)
    assert np.abs(np.diff(joints[:, 1:], axis=0)).max() < 0.15  # no jumps
    for i in range(0, len(joints), 7):
        reached = ik.tcp_poses(joints[i, 1:])
        for side in ARM_SIDES:
            row = demos[tag][side][0][i]
            assert np.linalg.norm(reached[side].translation() - row[:3]) \
                < 2e-6


def test_repetitions_differ_in_timing_and_jitter(demos):
    lengths = {len(demos[tag]["left"][0]) for tag in TAGS}
    assert len(lengths) > 1
    a, b = demos[""]["left"][0], demos["_2"]["left"][0]
    n = min(len(a), len(b))
    assert np.abs(a[:n, :3] - b[:n, :3]).max() > 1e-3


def test_recording_is_reproducible_from_its_seed(tmp_path, ik):
    # Recorded with the press depth the shipped demo was recorded with.
    meta = yaml.safe_load((DEMOS / "box_demo_2.yaml").read_text())
    scenario = copy.deepcopy(ik.scenario)
    scenario.grasp.press_depth = meta["press_depth"]
    recording = demo_recording.record(scenario, "low_front", seed=1, ik=ik)
    demo_recording.write_csvs(recording, tmp_path, "_2")
    for side in ARM_SIDES:
        fresh, _ = read_demo_from(tmp_path / f"box_demo_2_{side}.csv")
        shipped, _ = read_demo("_2", side)
        np.testing.assert_allclose(fresh, shipped, atol=1e-5)


def read_demo_from(path):
    with path.open() as f:
        rows = list(csv.reader(f))
    return np.array([[float(v) for v in row[:8]] for row in rows[1:]]), \
        [row[8] for row in rows[1:]]
