"""One bad input of each class, to each entry point, as a subprocess: exit status 2, the flag named, no traceback.

Validation runs before the fit and the simulation, so every case answers in
seconds.  The full table (80+ cases) is ``benchmarks/bad_inputs.py``.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PICK = [sys.executable, str(ROOT / "diagrams" / "pick_and_place.py"), "--kinematic"]
TRANSPORT = [sys.executable, str(ROOT / "diagrams" / "human_robot_transport.py")]
CLI = [sys.executable, "-m", "drake_lfd.cli"]


def run(argv, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(argv, capture_output=True, text=True, timeout=120, cwd=cwd, env=env)


@pytest.fixture
def files(tmp_path):
    (tmp_path / "binary.yaml").write_bytes(bytes(range(256)))
    (tmp_path / "afile").write_text("x")
    (tmp_path / "dummy.avi").write_bytes(b"RIFF")
    rows = ["x,y,z,qx,qy,qz,qw,time"] + [f"{k},{k},0,0,0,0,1,{0.1 * k}" for k in range(20)]
    rows[4] = "3,abc,0,0,0,0,1,0.3"
    (tmp_path / "badcell.csv").write_text("\n".join(rows) + "\n")
    return tmp_path


CASES = {
    # class: (argv, what the message must name)
    "number": (PICK + ["--duration", "nan"], "--duration: got nan, expected a finite number > 0"),
    "huge number": (PICK + ["--duration", "1e12"], "--duration: got 1000000000000.0"),
    "seed": (PICK + ["--seed", "-1"], "--seed: got -1, expected an integer >= 0"),
    "goal time": (PICK + ["--goal", "high_front@abc"], "--goal: got 'high_front@abc'"),
    "goal order": (PICK + ["--goal", "low_back@4,high_front@2"], "expected the items in time order"),
    "binary file": (PICK + ["--scenario", "{d}/binary.yaml"], "--scenario: got '{d}/binary.yaml', expected a text"),
    "output path": (PICK + ["--html", "/proc/x.html"], "--html: got '/proc/x.html', expected a writable location"),
    "output parent is a file": (PICK + ["--summary", "{d}/afile/s.json", "--no-meshcat"], "is not a directory"),
    "output without viewer": (PICK + ["--html", "{d}/r.html", "--no-meshcat"], "--html: got '{d}/r.html' with --no"),
    "host": (PICK + ["--host", "0.0.0.0"], "--host: got '0.0.0.0' (every network interface)"),
    "host unresolvable": (PICK + ["--host", "no-such-host.invalid"], "--host: got 'no-such-host.invalid'"),
    "goal stream file": (PICK + ["--goal-stream", "{d}/binary.yaml"], "--goal-stream: got '{d}/binary.yaml'"),
    "leader": (PICK + ["--leader", "middle"], "--leader: got 'middle', expected one of left, right"),
    "transport number": (TRANSPORT + ["--source", "video", "--input", "{d}/dummy.avi", "--max-speed", "0"],
                         "--max-speed: got 0.0"),
    "demo cell": (CLI + ["demo", "--demo", "{d}/badcell.csv", "--out", "{d}/o"], "line 5, column 'y': got 'abc'"),
    "compare-2d output": (CLI + ["compare-2d", "--out", "/proc/c2d"], "--out: got '/proc/c2d'"),
    "synth-hands number": (CLI + ["synth-hands", "--out", "{d}/s", "--fps", "nan"], "--fps: got nan"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_refused_before_the_work(name, files):
    argv, needle = CASES[name]
    p = run([a.replace("{d}", str(files)) for a in argv], files)
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr
    assert needle.replace("{d}", str(files)) in p.stderr
    assert "learning from" not in p.stderr and "simulating" not in p.stderr  # refused before the fit and the run
    for out in ("o", "s", "r.html"):  # and no output (nor an empty output directory) left behind
        assert not (files / out).exists()
