"""The goal stream, leader, swap and interactive flags refused before the fit, naming the flag (exit 2)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PICK = [sys.executable, str(ROOT / "diagrams" / "pick_and_place.py"), "--kinematic", "--no-meshcat"]


def _run(argv, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=cwd, env=env)


@pytest.mark.parametrize("extra, message", [
    (["--goal-stream", "missing.csv"], "--goal-stream: got 'missing.csv', expected an existing goal stream CSV"),
    (["--goal-stream", "bad.csv"], "--goal-stream bad.csv: row 3: quaternion"),
    (["--goal-stream", "bad.csv", "--goal", "low_back@0"], "--goal-stream: give either --goal or --goal-stream"),
    (["--leader", "both"], "--leader: got 'both', expected one of left, right"),
    (["--swap", "up@5"], "--swap: 'up@5': expected SIDE"),
    (["--interactive"], "--interactive: needs --realtime"),
])
def test_bad_stream_and_role_flags_exit_2_naming_the_flag(tmp_path, extra, message):
    (tmp_path / "bad.csv").write_text("time,x,y,z,qx,qy,qz,qw\n0,0.5,0.13,1.06,0,0,0,1\n1,0.5,0.13,1.06,0,0,1,1\n")
    r = _run(PICK + extra, tmp_path)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
