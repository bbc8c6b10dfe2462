"""A physical run shorter than the grasp: its summary is strict JSON, the hold's metrics null with the reason, and
the box neither dropped nor placed (it was never held)."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_run_ended_before_the_grasp_writes_strict_json_with_reasons(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, str(ROOT / "diagrams" / "pick_and_place.py"), "--duration", "1",
                        "--no-meshcat", "--summary", str(tmp_path / "s.json")],
                       capture_output=True, text=True, timeout=900, env=env)
    assert "Traceback" not in p.stderr
    assert p.returncode == 3, p.stderr  # a target missed: the box is not at the goal

    def refuse(name):
        raise AssertionError(f"{name} in the summary")

    s = json.loads((tmp_path / "s.json").read_text(), parse_constant=refuse)
    assert s["box_held"] is False and s["box_dropped"] is False and s["box_placed"] is False
    assert s["box_slip_max_m"] is None and "never held" in s["undefined"]["box_slip_max_m"]
    assert set(s["undefined"]) >= {"box_slip_max_m", "squeeze_force_n_mean"}
    assert "box dropped" not in s["targets_missed"]
