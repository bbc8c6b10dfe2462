"""The human-robot transport diagram end to end on a short synthetic video (kinematic, no Meshcat)."""

from pathlib import Path

import numpy as np
import pytest

from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.transport import TransportOptions, prepare_transport, run_transport

REQUIRED = ("hand_tracking_error_m", "follower_error_max_m", "closed_chain_position_error_max_m", "frames_lost",
            "holds", "stops", "realtime_factor", "tick_latency_ms_p99")


def _run(source: str, path: Path) -> dict:
    """The transport diagram on one input, through the library, without Meshcat: the run's summary."""
    return run_transport(prepare_transport(TransportOptions(source=source, input=Path(path))))[0]


@pytest.fixture(scope="module")
def transport_run(tmp_path_factory):
    """The run itself: ``(run_transport's (summary, stages, result, replay), the synthetic sequence)``."""
    from drake_lfd.perception.synth import SynthConfig, write_synthetic

    d = tmp_path_factory.mktemp("transport")
    # 20 % of the frames dropped or partly occluded, plus a 1.2 s occlusion of both hands during the approach.
    out = write_synthetic(d, SynthConfig(duration=7.0, hold_start=3.5, long_occlusion=1.2, long_occlusion_at=1.0,
                                         drop_fraction=0.1, occlusion_fraction=0.1, seed=2), progress=None)
    return run_transport(prepare_transport(TransportOptions(source="video", input=Path(out.video)))), out


@pytest.fixture(scope="module")
def transport(transport_run):
    return transport_run[0][0], transport_run[1]


def test_the_palms_trajectory_made_when_asked_is_the_ticks_adaptation(transport_run):
    """The carry's trajectory port (its window mapped back only when a port asks) is the whole window the tick's
    adaptation gives, to the bit, and its command is the tick's."""
    from drake_lfd.systems.hands import FollowerState

    (_, stages, result, _), _ = transport_run
    ctx = result.context
    for r, f in stages.followers.items():
        fc = f.GetMyContextFromRoot(ctx)
        traj = f.GetOutputPort("trajectory").Eval(fc)
        st = FollowerState.from_vector(fc.get_discrete_state(0).get_value())
        phase = float(f.GetInputPort("phase").Eval(fc)[0])
        target = np.asarray(f.GetInputPort("target").Eval(fc), float)
        a = f.plan(st, None, target, phase, int(round(ctx.get_time() * 30)))
        assert a.mode == "carry"
        assert np.array_equal(traj.poses, a.trajectory) and np.array_equal(traj.t, ctx.get_time() + a.times)
        assert np.array_equal(f.GetOutputPort("command").Eval(fc), a.command)
        assert np.array_equal(traj.meta["command"], a.command)


def test_the_carry_command_is_the_windows_row_at_the_next_tick(transport_run):
    """The carry's command is the coupled via-point, on the last command's side of the quaternion sphere: the
    window conditioned on it (made when the history is read, not on the tick) passes through it there, to
    rounding, in every carry tick the limiter did not bind (none, here)."""
    (_, stages, _, _), _ = transport_run
    for r, f in stages.followers.items():
        carry = [a for a in f.history if a.mode == "carry"]
        assert len(carry) > 60 and not any(a.limited for a in carry)
        for a in carry:
            assert a.trajectory.shape == (3, 7) and np.array_equal(a.times, f._carry_times)
            assert np.abs(a.trajectory[f._carry_next] - a.command).max() < 1e-12
            # The window meets its rows: the positions, and the rotations (q or -q: the target's own sign is the
            # coupling's, the window's the last command's side)
            assert np.abs(a.trajectory[:, :3] - a.via_poses[:, :3]).max() < 1e-9
            assert np.min(np.abs(np.sum(a.trajectory[:, 3:] * a.via_poses[:, 3:], axis=1))) > 1 - 1e-12


def test_summary_has_the_issue_keys(transport):
    s, _ = transport
    assert all(k in s for k in REQUIRED)
    assert not s["stopped"] and s["frames"] == 210 and s["frames_lost"] >= 0.2 * 210


def test_no_via_point_jump_above_the_limits(transport):
    s, _ = transport
    assert s["via_point_speed_max_m_s"] <= s["via_point_speed_limit_m_s"] + 1e-9
    assert s["via_point_angular_speed_max_rad_s"] <= s["via_point_angular_speed_limit_rad_s"] + 1e-9


def test_the_fused_box_via_point_is_scored_against_the_true_box(transport):
    # The filter holds one box pose: scored against the hands it would read ~0.19 m (the grasp offsets).
    s, _ = transport
    assert s["via_point_vs_truth_error_mean_m"] < 0.01
    assert s["via_point_vs_truth_error_max_m"] < 0.03


def test_follower_on_its_coupled_targets_and_the_chain_closed(transport):
    s, _ = transport
    assert s["grasped_ticks"] > 60
    assert s["follower_error_max_m"] < 0.01
    assert s["closed_chain_position_error_max_m"] < 0.01
    assert not s["nonfinite_joint_commands"] and s["joint_limit_violations"] == 0


def test_stop_and_resume_around_the_long_occlusion(transport):
    s, _ = transport
    assert s["stops"] >= 1 and s["resumes"] >= 1 and s["speed_scale_min_after_start"] == 0.0
    assert s["hand_tracking_error_m"] < 0.005
    assert s["command_step_while_stopped_max_m"] == 0.0  # stopped means stopped: no creep


def test_every_tick_goes_through_the_pathwise_adapters_and_meets_their_via_points(transport):
    s, _ = transport
    assert s["adaptations_per_tick"] == 1.0
    for r in ("leader", "follower"):
        assert s[f"{r}_adaptations_approach"] > 60 and s[f"{r}_adaptations_carry"] > 30
        assert s[f"{r}_adapter_via_error_max_m"] < 1e-9 and s[f"{r}_adapter_via_error_max_rad"] < 1e-9
    assert s["follower_to_coupled_via_point_max_m"] < 0.01


def test_commands_never_step_faster_than_the_palm_limits(transport):
    s, _ = transport
    # The carry: the palms' limits the box's imply; the approach: twice that (the palm moves with the box
    # and along the demonstrated approach).
    assert s["command_speed_max_carry_m_s"] <= s["command_speed_limit_m_s"] + 1e-9
    assert s["command_angular_speed_max_carry_rad_s"] <= s["command_angular_speed_limit_rad_s"] + 1e-9
    assert s["command_speed_max_approach_m_s"] <= s["command_speed_limit_approach_m_s"] + 1e-9
    assert s["command_angular_speed_max_approach_rad_s"] <= s["command_angular_speed_limit_approach_rad_s"] + 1e-9
    # The command limiter is a net, not the mechanism: it does not bind on this sequence.
    assert s["leader_rate_limited_ticks"] + s["follower_rate_limited_ticks"] == 0


def test_the_commanded_chain_is_exact_at_every_tick_after_the_grasp(transport):
    s, _ = transport
    assert s["grasped_ticks"] > 60
    assert s["commanded_chain_position_error_max_m"] < 1e-9
    assert s["commanded_chain_rotation_error_max_rad"] < 1e-9
    # ... and executed within 3 mm and 1 degree by the IK.
    assert s["closed_chain_position_error_max_m"] < 0.003
    assert s["closed_chain_rotation_error_max_rad"] < np.deg2rad(1.0)
    assert s["fusion_modes"]["both"] > 100 and s["fusion_disagreement_stop_ticks"] == 0


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    """``synth-hands`` defaults (the person carries after 0.6 s): the box moves while the robot approaches."""
    from drake_lfd.perception.synth import SynthConfig, write_synthetic

    out = write_synthetic(tmp_path_factory.mktemp("moving"), SynthConfig(seed=7), progress=None)
    return _run("video", out.video), out


def test_a_moving_box_is_grasped_moving_with_it(moving):
    s, _ = moving
    assert s["grasp_time_s"] is not None
    # The palms' last full approach tick against the grasp targets' velocity (the box turns at about
    # 0.6 rad/s there; a standing palm would be off by all of it).  Measured: 0.02 m/s, 0.29 rad/s (the
    # demonstrated approach still turns the palm on its own in that tick).
    assert s["grasp_velocity_mismatch_m_s"] < 0.05
    assert s["grasp_velocity_mismatch_rad_s"] < 0.35
    assert s["commanded_chain_position_error_max_m"] < 1e-9
    assert s["closed_chain_position_error_max_m"] < 0.003
    assert s["closed_chain_rotation_error_max_rad"] < np.deg2rad(1.0)
    assert s["leader_rate_limited_ticks"] + s["follower_rate_limited_ticks"] == 0


def test_the_per_hand_pipeline_still_runs(moving):
    _, out = moving
    s = run_transport(prepare_transport(TransportOptions(source="video", input=Path(out.video), per_hand=True,
                                                         duration=2.0)))[0]
    assert "fusion_modes" not in s and not s["stopped"] and not s["nonfinite_joint_commands"]


def test_no_marker_ever_is_a_reported_stop_with_finite_commands(tmp_path):
    import cv2

    video = tmp_path / "empty.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for _ in range(30):
        w.write(np.full((480, 640, 3), 100, np.uint8))
    w.release()
    s = _run("video", video)
    assert s["stopped"] and s["frames_lost"] == 30 and s["grasped_ticks"] == 0
    assert not s["nonfinite_joint_commands"] and s["follower_error_max_any_m"] < 1e-4


def _keypoints_rows(out):
    import csv

    with open(out.keypoints, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def _write(path, head, data):
    import csv

    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([head] + data)
    return path


def test_one_hand_never_seen_is_a_reported_stop_never_an_opened_chain(transport, tmp_path):
    _, out = transport
    header, body = _keypoints_rows(out)
    c = header.index("kp10_conf")  # the right wrist
    path = _write(tmp_path / "left_only.csv", header, [[("0.0" if i == c else v) for i, v in enumerate(r)] for r in body])
    s = run_transport(prepare_transport(TransportOptions(source="keypoints", input=path, duration=2.5)))[0]
    assert s["stopped"] and s["fusion_never_started"] and s["grasped_ticks"] == 0
    assert any("needs both hands" in m for m in s["messages"])
    assert not s["nonfinite_joint_commands"] and s["follower_error_max_any_m"] < 1e-4


def test_hands_that_disagree_longer_than_the_gate_allows_stop(transport, tmp_path):
    _, out = transport
    header, body = _keypoints_rows(out)
    d = header.index("kp10_depth")
    # From 0.5 s on the right wrist's depth reads 25 cm too far: the wrists are 11 cm further apart than the
    # grasps, so the boxes they imply are (a smaller offset mostly tilts the wrists' axis, which this gate
    # does not see: docs/human_robot_transport.md, known limits).
    rows = [[(f"{float(v) + 0.25:.4f}" if i == d and k >= 15 and v != "nan" else v) for i, v in enumerate(r)]
            for k, r in enumerate(body)]
    s = run_transport(prepare_transport(TransportOptions(source="keypoints", input=_write(tmp_path / "bad.csv",
                                                                                          header, rows),
                                                         duration=4.0)))[0]
    assert s["fusion_disagreement_stop_ticks"] > 0 and s["stops"] >= 1
    assert any("a reported stop" in m and "disagree" in m for m in s["messages"])
    assert s["speed_scale_min_after_start"] == 0.0 and not s["nonfinite_joint_commands"]


def test_missing_input_is_a_clear_error(tmp_path):
    with pytest.raises(DrakeLfdError, match="does not exist"):
        _run("video", tmp_path / "none.avi")


def test_keypoint_source_end_to_end_and_its_bad_inputs(transport, tmp_path):
    import csv

    _, out = transport
    with open(out.keypoints, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]

    def write(name, head, data):
        with open(tmp_path / name, "w", newline="") as f:
            csv.writer(f).writerows([head] + data)

    s = _run("keypoints", out.keypoints)
    assert s["follower_error_max_m"] < 0.01 and s["closed_chain_position_error_max_m"] < 0.01
    assert s["command_speed_max_m_s"] <= s["command_speed_limit_m_s"] + 1e-9
    assert not s["nonfinite_joint_commands"]
    # Every wrist depth NaN: nothing is ever measured -- a reported stop, finite commands, no crash.
    depth = [i for i, c in enumerate(header) if c.endswith("_depth")]
    write("nan.csv", header, [[("nan" if i in depth else v) for i, v in enumerate(r)] for r in body])
    s = _run("keypoints", tmp_path / "nan.csv")
    assert s["stopped"] and s["grasped_ticks"] == 0 and not s["nonfinite_joint_commands"]
    assert s["follower_error_max_any_m"] < 1e-4
    # A wrong column and an out-of-range keypoint index: clear errors naming the file, before the run.
    write("cols.csv", [("wrist_x" if c == "kp9_x" else c) for c in header], body)
    write("idx.csv", [("kp17_x" if c == "kp16_x" else c) for c in header], body)
    for name, msg in (("cols.csv", "unknown column"), ("idx.csv", "out of range")):
        with pytest.raises(DrakeLfdError, match=msg) as err:
            _run("keypoints", tmp_path / name)
        assert name in str(err.value)
