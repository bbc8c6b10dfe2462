"""Writes the example goal streams of ``models/goal_streams/`` (``python models/goal_streams/make_goal_streams.py``,
which calls :func:`main`; ``--check`` compares).

* ``slide_turn.csv`` (30 Hz): the box's goal is on the lower board, 4.5 cm nearer than the
  ``low_front`` slot, until 4.5 s, then slides 10 cm deeper into the rack and turns 15
  degrees (anticlockwise seen from above) over 3 s, smoothly (a quintic in time), while the
  box is being carried; then it stays.
* ``wander.csv`` (50 Hz: a stream need not run at the 30 Hz tick): the goal starts at
  ``low_back``, wanders from 4.0 s to 7.5 s (up to 3 cm deeper or nearer, 2 cm sideways,
  8 degrees of turn, on a Lissajous path) and comes back to where it started.

Both are plain ``time,x,y,z,qx,qy,qz,qw`` files (drake_lfd.goal_stream); the slot
positions are the default scenario's (models/scenarios/box_shelf.yaml).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from drake_lfd.files import models_dir
from drake_lfd.goal_stream import format_goal_stream

LOW_FRONT = np.array([0.465, 0.13, 1.06])
LOW_BACK = np.array([0.505, 0.13, 1.06])


def _yaw_quaternion(yaw):
    yaw = np.asarray(yaw, float)
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)


def _quintic(s):
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s ** 2)


def slide_turn(rate=30.0, end=12.0):
    t = np.arange(0.0, end + 1e-9, 1.0 / rate)
    s = _quintic((t - 4.5) / 3.0)
    p = LOW_FRONT + np.array([-0.045, 0.0, 0.0]) + s[:, None] * np.array([0.10, 0.0, 0.0])
    return t, np.hstack([p, _yaw_quaternion(np.deg2rad(15.0) * s)])


def wander(rate=50.0, end=12.0):
    t = np.arange(0.0, end + 1e-9, 1.0 / rate)
    u = np.clip((t - 4.0) / 3.5, 0.0, 1.0)
    env = np.sin(np.pi * u) ** 2  # zero at both ends: it leaves and comes back smoothly
    p = LOW_BACK + env[:, None] * np.stack([0.03 * np.sin(2 * np.pi * u), 0.02 * np.sin(4 * np.pi * u),
                                            np.zeros_like(u)], axis=1)
    return t, np.hstack([p, _yaw_quaternion(np.deg2rad(-8.0) * env * np.sin(2 * np.pi * u + 0.5))])


STREAMS = {"slide_turn.csv": slide_turn, "wander.csv": wander}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a file differs from what this script writes")
    args = ap.parse_args(argv)
    stale = []
    for name, make in STREAMS.items():
        text = format_goal_stream(*make())
        path = models_dir() / "goal_streams" / name
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(name)
        else:
            path.write_text(text)
    if stale:
        print(f"stale: {', '.join(stale)} (run models/goal_streams/make_goal_streams.py)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
