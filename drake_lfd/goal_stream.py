"""Goal streams: the carried object's goal pose as a time series, loaded from CSV.

A goal stream is what a moving target looks like to the task: the box's goal
pose in the world (``x, y, z`` in metres, unit quaternion ``qx, qy, qz, qw``)
at any rate, or a slot named instead (``slot``: ``NAME[+yawDEG][+dxM][+dyM][+dzM]``,
resolved against a scenario by the Drake layer).  The file has a header and one
row per sample::

    time,x,y,z,qx,qy,qz,qw
    0.0,0.62,0.19,0.78,0,0,0,1
    2.5,0.62,0.21,0.78,0,0,0.0436,0.9990

or ``time,slot`` (or both, a row's ``slot`` winning where it is not empty).
The stream is a sample-and-hold signal: at clock time ``t`` the goal is the
last row whose time is ``<= t`` (the first row's before it, so a run always
has a goal from its start).  Sampled on a tick grid it becomes the ticks
whose goal changed (:meth:`GoalStream.changes`), which is what the
re-adaptation keys on: a stream recorded at 100 Hz that stands still costs
nothing.

Bad rows are refused when the file is loaded, naming the row (the file's
line number) and what was expected.  Pure numpy: no pydrake.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from drake_lfd.errors import DrakeLfdError

#: the pose columns of a goal stream, in order
POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")
#: every column a goal stream may have
COLUMNS = ("time",) + POSE_COLUMNS + ("slot",)
#: how far a quaternion's norm may be from 1 (a hand-written file rounds); beyond it the row is refused
UNIT_TOLERANCE = 1e-3


@dataclass(frozen=True)
class GoalStream:
    """A loaded goal stream.

    Attributes
    ----------
    times : ndarray (K,)
        Non-decreasing sample times, s (strictly increasing: equal times are refused).
    poses : ndarray (K, 7)
        Goal poses ``x, y, z, qx, qy, qz, qw`` (unit quaternions); NaN on rows that name a slot.
    slots : tuple of str (K,)
        The slot a row names, ``""`` where it gives a pose.
    source : str
        Where it came from (a path, for messages).
    """

    times: np.ndarray
    poses: np.ndarray
    slots: tuple
    source: str = "goal stream"

    def __len__(self) -> int:
        return int(self.times.size)

    def row_at(self, t) -> np.ndarray:
        """Index of the row in effect at clock times ``t`` (sample and hold; the first row before it)."""
        idx = np.searchsorted(self.times, np.asarray(t, float) + 1e-9, side="right") - 1
        return np.clip(idx, 0, len(self) - 1)

    def same(self, i: int, j: int) -> bool:
        """Whether rows ``i`` and ``j`` give the same goal."""
        if self.slots[i] or self.slots[j]:
            return self.slots[i] == self.slots[j]
        return bool(np.array_equal(self.poses[i], self.poses[j]))

    def changes(self, tick_times) -> list[tuple[float, int]]:
        """``[(tick time, row), ...]``: the first tick, then every tick whose goal differs from the tick before."""
        tick_times = np.asarray(tick_times, float)
        if tick_times.ndim != 1 or tick_times.size == 0:
            raise DrakeLfdError(f"tick_times: expected a non-empty 1-D array, got shape {tick_times.shape}")
        rows = self.row_at(tick_times)
        out = [(float(tick_times[0]), int(rows[0]))]
        for t, r in zip(tick_times[1:], rows[1:]):
            if r != out[-1][1] and not self.same(int(r), out[-1][1]):
                out.append((float(t), int(r)))
        return out


def _field(text: str, line: int, column: str, source: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise DrakeLfdError(f"{source}: row {line}: column {column!r} is {text!r}, expected a number") from None
    if not np.isfinite(v):
        raise DrakeLfdError(f"{source}: row {line}: column {column!r} is {text!r} (NaN or inf), expected a finite "
                            "number")
    return v


def parse_goal_stream(text: str, source: str = "goal stream") -> GoalStream:
    """A :class:`GoalStream` from CSV text (see the module docstring); ``source`` names it in messages."""
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if not rows:
        raise DrakeLfdError(f"{source}: empty, expected a header {','.join(COLUMNS[:-1])}[,slot] and rows")
    header = [c.strip().lower() for c in rows[0]]
    unknown = [c for c in header if c not in COLUMNS]
    if unknown:
        raise DrakeLfdError(f"{source}: header has unknown columns {unknown}; expected time,x,y,z,qx,qy,qz,qw "
                            "and/or slot")
    if len(set(header)) != len(header):
        raise DrakeLfdError(f"{source}: header repeats a column: {header}")
    has_pose = all(c in header for c in POSE_COLUMNS)
    if "time" not in header or not (has_pose or "slot" in header):
        missing = [c for c in ("time",) + POSE_COLUMNS if c not in header]
        raise DrakeLfdError(f"{source}: header {header} lacks {missing}: expected time,x,y,z,qx,qy,qz,qw "
                            "(or time,slot)")
    if any(c in header for c in POSE_COLUMNS) and not has_pose:
        missing = [c for c in POSE_COLUMNS if c not in header]
        raise DrakeLfdError(f"{source}: header {header} has some pose columns but lacks {missing}")
    col = {c: header.index(c) for c in header}
    if len(rows) < 2:
        raise DrakeLfdError(f"{source}: no rows after the header")
    times, poses, slots = [], [], []
    # Line numbers as a text editor shows them (the header is line 1; blank lines count).
    lines = [i + 1 for i, r in enumerate(csv.reader(io.StringIO(text))) if r and any(c.strip() for c in r)]
    for line, r in zip(lines[1:], rows[1:]):
        if len(r) < len(header):
            raise DrakeLfdError(f"{source}: row {line}: {len(r)} columns, expected {len(header)} ({','.join(header)})")
        if len(r) > len(header):
            raise DrakeLfdError(f"{source}: row {line}: {len(r)} columns, more than the header's {len(header)}")
        t = _field(r[col["time"]], line, "time", source)
        if times and t < times[-1]:
            raise DrakeLfdError(f"{source}: row {line}: time {t:g} s goes backwards (the row before is at "
                                f"{times[-1]:g} s); times must increase")
        if times and t == times[-1]:
            raise DrakeLfdError(f"{source}: row {line}: time {t:g} s repeats the row before; times must increase")
        slot = r[col["slot"]].strip() if "slot" in col else ""
        if slot:
            pose = np.full(7, np.nan)
        else:
            if not has_pose:
                raise DrakeLfdError(f"{source}: row {line}: empty slot and no pose columns: expected a slot name")
            pose = np.array([_field(r[col[c]], line, c, source) for c in POSE_COLUMNS])
            n = float(np.linalg.norm(pose[3:]))
            if abs(n - 1.0) > UNIT_TOLERANCE:
                raise DrakeLfdError(f"{source}: row {line}: quaternion qx,qy,qz,qw = {pose[3:].tolist()} has norm "
                                    f"{n:.6g}, expected a unit quaternion (within {UNIT_TOLERANCE:g})")
            pose[3:] /= n
            # One hemisphere (qw >= 0): a stream that flips sign between rows names the same orientation.
            if pose[6] < 0:
                pose[3:] *= -1
        times.append(t)
        poses.append(pose)
        slots.append(slot)
    return GoalStream(np.array(times), np.array(poses), tuple(slots), source)


def load_goal_stream(path) -> GoalStream:
    """Load a goal stream CSV (see the module docstring); errors name the file and the row."""
    path = Path(path)
    if not path.is_file():
        raise DrakeLfdError(f"--goal-stream: {path} is not a file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DrakeLfdError(f"--goal-stream: {path} cannot be read: {e}") from None
    return parse_goal_stream(text, f"--goal-stream {path.name}")


def format_goal_stream(times, poses) -> str:
    """CSV text of a pose goal stream (``times`` (K,), ``poses`` (K, 7)), the format :func:`parse_goal_stream` reads."""
    times, poses = np.asarray(times, float), np.asarray(poses, float)
    if times.ndim != 1 or poses.shape != (times.size, 7):
        raise DrakeLfdError(f"poses: expected shape ({times.size}, 7) for {times.size} times, got {poses.shape}")
    lines = [",".join(COLUMNS[:-1])]
    lines += [",".join([f"{t:.4f}"] + [f"{v:.6f}" for v in p]) for t, p in zip(times, poses)]
    return "\n".join(lines) + "\n"
