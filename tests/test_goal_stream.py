"""The goal stream loader (math layer): what a file means, and every bad file refused naming its row."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drake_lfd.errors import DrakeLfdError
from drake_lfd.goal_stream import format_goal_stream, load_goal_stream, parse_goal_stream

HEADER = "time,x,y,z,qx,qy,qz,qw"


def _text(*rows, header=HEADER):
    return "\n".join([header, *rows]) + "\n"


def test_a_pose_stream_is_sample_and_hold_from_its_first_row():
    s = parse_goal_stream(_text("0.5,0.5,0.1,1.0,0,0,0,1", "1.0,0.5,0.2,1.0,0,0,0.2588190,0.9659258"))
    assert len(s) == 2 and s.slots == ("", "")
    np.testing.assert_array_equal(s.row_at([0.0, 0.49, 0.5, 0.99, 1.0, 7.0]), [0, 0, 0, 0, 1, 1])
    # Quaternions are made exactly unit on load.
    assert abs(np.linalg.norm(s.poses[1, 3:]) - 1.0) < 1e-15


def test_slot_rows_and_pose_rows_mix_and_the_slot_wins():
    s = parse_goal_stream(_text("0,,,,,,,,low_back", "2,0.5,0.1,1.0,0,0,0,1,", header=HEADER + ",slot"))
    assert s.slots == ("low_back", "")
    assert np.isnan(s.poses[0]).all() and np.isfinite(s.poses[1]).all()
    only_slots = parse_goal_stream("time,slot\n0,low_back\n3,low_back+yaw12\n")
    assert only_slots.slots == ("low_back", "low_back+yaw12")


def test_a_sign_flipped_quaternion_is_the_same_goal():
    s = parse_goal_stream(_text("0,0.5,0.1,1.0,0,0,0.2588190,0.9659258", "1,0.5,0.1,1.0,0,0,-0.2588190,-0.9659258"))
    assert s.same(0, 1)
    assert len(s.changes(np.arange(0, 2, 1 / 30))) == 1


@pytest.mark.parametrize("rows, header, expected", [
    (["0,0.5,0.1,1.0,0,0,0,1", "0.1,0.5,nan,1.0,0,0,0,1"], HEADER, r"row 3: column 'y' is 'nan'"),
    (["0,0.5,0.1,1.0,0,0,0,1", "0.1,0.5,0.1,1.0,0,0,0,2"], HEADER, r"row 3: quaternion .* norm 2"),
    (["0,0.5,0.1,1.0,0,0,0,1", "0.1,0.5,0.1,1.0,0,0,0"], HEADER, r"row 3: 7 columns, expected 8"),
    (["0,0.5,0.1,1.0,0,0,0,1", "1,0.5,0.1,1.0,0,0,0,1", "0.5,0.5,0.1,1.0,0,0,0,1"], HEADER,
     r"row 4: time 0.5 s goes backwards"),
    (["0,0.5,0.1,1.0,0,0,0,1", "0,0.5,0.2,1.0,0,0,0,1"], HEADER, r"row 3: time 0 s repeats"),
    (["0,0.5,0.1,1.0,0,0,0,1"], "time,x,y,z,qx,qy,qz,qw,speed", r"unknown columns \['speed'\]"),
    (["0,0.5,0.1,1.0"], "time,x,y,z", r"header .* lacks \['qx', 'qy', 'qz', 'qw'\]"),
    (["0,0.5,0.1,abc,0,0,0,1"], HEADER, r"row 2: column 'z' is 'abc', expected a number"),
    ([], HEADER, r"no rows after the header"),
])
def test_bad_streams_are_refused_naming_the_row(rows, header, expected):
    with pytest.raises(DrakeLfdError, match=expected):
        parse_goal_stream(_text(*rows, header=header))


def test_blank_lines_count_in_the_row_numbers_and_the_file_is_named(tmp_path):
    p = tmp_path / "moving.csv"
    p.write_text(HEADER + "\n0,0.5,0.1,1.0,0,0,0,1\n\n1,0.5,0.1,1.0,0,0,0,3\n")
    with pytest.raises(DrakeLfdError, match=r"--goal-stream moving.csv: row 4: quaternion"):
        load_goal_stream(p)
    with pytest.raises(DrakeLfdError, match=r"--goal-stream: .*missing.csv is not a file"):
        load_goal_stream(tmp_path / "missing.csv")


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.001, 0.5), st.integers(0, 3)), min_size=1, max_size=40),
       st.sampled_from([10.0, 30.0, 50.0, 100.0]))
def test_changes_are_the_ticks_whose_held_goal_differs(steps, rate):
    # A random stream: random gaps, each row one of four goals (so rows often repeat the one before).
    goals = np.array([[0.5, 0.1, 1.0, 0, 0, 0, 1], [0.52, 0.1, 1.0, 0, 0, 0, 1],
                      [0.5, 0.12, 1.0, 0, 0, 0.0871557, 0.9961947], [0.48, 0.1, 1.02, 0, 0, 0, 1]])
    times = np.cumsum([0.0] + [dt for dt, _ in steps[:-1]])
    times = np.round(times, 4)
    keep = np.r_[True, np.diff(times) > 0]
    times, which = times[keep], np.array([g for _, g in steps])[keep]
    s = parse_goal_stream(format_goal_stream(times, goals[which]))
    ticks = np.arange(0.0, times[-1] + 1.0, 1.0 / rate)
    got = s.changes(ticks)
    # Brute force: the goal held at each tick, and where it differs from the tick before.
    held = [which[np.flatnonzero(times <= t + 1e-9)[-1]] for t in ticks]
    want = [0] + [k for k in range(1, len(ticks)) if held[k] != held[k - 1]]
    assert [t for t, _ in got] == [float(ticks[k]) for k in want]
    assert all(which[r] == held[k] for (_, r), k in zip(got, want))
