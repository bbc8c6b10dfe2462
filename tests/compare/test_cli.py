import csv

import numpy as np
import pytest

from drake_lfd.cli import main
from drake_lfd.compare.environments import CASE_NAMES, make_environment
from drake_lfd.compare.frames import Frame2D
from drake_lfd.compare.methods import ALL_NAMES
from drake_lfd.compare.runner import COLUMNS, SLOW_ADAPT, BenchmarkConfig, run_unit
from drake_lfd.compare.tp_gmm import TPGMM
from drake_lfd.errors import DrakeLfdError

FAST = ["--set", "syn-tp-gmm.n_candidates=2", "--set", "syn-tp-gmm.n_eval=1",
        "--set", "syn-tp-gmm-adapt.n_candidates=1", "--set", "syn-tp-gmm-adapt.n_eval=1", "--syn-adapt-envs", "1"]


def test_smoke_run_writes_files_and_columns(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["compare-2d", "--envs", "2", "--seed", "0", "--out", str(out),
                 "--shapes", "Angle", "UPeg", "--no-progress", *FAST])
    assert code == 0
    with (out / "results.csv").open() as fh:
        reader = csv.DictReader(fh)
        assert tuple(reader.fieldnames) == COLUMNS
        rows = list(reader)
    # one row per method x case x environment x shape (syn-tp-gmm-adapt: its first environment only)
    full = [m for m in ALL_NAMES if m not in SLOW_ADAPT]
    assert len(rows) == len(full) * len(CASE_NAMES) * 2 * 2 + len(SLOW_ADAPT) * len(CASE_NAMES) * 1 * 2
    assert {r["method"] for r in rows} == set(ALL_NAMES)
    keys = {(r["method"], r["case"], r["env"], r["shape"]) for r in rows}
    assert len(keys) == len(rows)
    assert all(np.isfinite(float(r["shape_err"])) and np.isfinite(float(r["cos_g_20"])) for r in rows
               if r["status"] == "ok")
    ok = [r for r in rows if r["status"] == "ok"]
    assert ok and all(np.isfinite(float(r["adapt_time_s"])) for r in ok)
    # environments are identical across methods
    for case in CASE_NAMES:
        frames = {tuple(r[c] for c in ("start_x", "start_y", "start_theta", "goal_x", "goal_y", "goal_theta"))
                  for r in rows if r["case"] == case and r["env"] == "1" and r["shape"] == "Angle"}
        assert len(frames) == 1
    table = (out / "table.md").read_text()
    for case in CASE_NAMES:
        assert f"## {case}" in table
        assert (out / f"fig_{case}.png").stat().st_size > 10_000
    assert (out / "fig_cos_vs_k.png").stat().st_size > 10_000
    assert "paper cos_s" in table and "time / ours" in table
    assert "Frame blend (reference)" in table and "both ways" in table and "against the targets" in table
    assert "## both-near" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--methods", "dmp"], "unknown method"),
    (["--shapes", "Circle"], "unknown shape"),
    (["--cases", "middle-near"], "unknown case"),
    (["--envs", "0"], "envs"),
    (["--set", "tp-gmm.n_componentz=3"], "bad hyperparameter"),
    (["--set", "nonsense"], "METHOD.PARAM=VALUE"),
])
def test_bad_input_fails_before_work(tmp_path, capsys, argv, message):
    code = main(["compare-2d", "--envs", "2", "--out", str(tmp_path / "x"), "--no-progress", *argv])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_config_validate_raises_project_error():
    with pytest.raises(DrakeLfdError):
        BenchmarkConfig(envs=2, shapes=("Nope",)).validate()


def test_environments_are_seeded_and_within_ranges():
    start, goal = Frame2D(0, 0, 0), Frame2D(1, 0, 0)
    a = make_environment("both-far", 3, start, goal, seed=7)
    b = make_environment("both-far", 3, start, goal, seed=7)
    assert a == b
    assert make_environment("both-far", 3, start, goal, seed=8) != a
    near = make_environment("final-near", 5, start, goal, seed=0)
    assert near.start == start
    d = np.linalg.norm(near.goal.origin - goal.origin)
    assert 0.05 <= d <= 0.25 and np.radians(5) <= abs(near.goal.theta - goal.theta) <= np.radians(30)


def test_numerical_failure_is_recorded_not_raised(monkeypatch, arc_demo):
    t, demo = arc_demo
    start, goal = Frame2D(*demo[0], 0.0), Frame2D(*demo[-1], 0.0)
    envs = {"final-near": [make_environment("final-near", i, start, goal, 0) for i in range(3)]}
    original = TPGMM.adapt_with_cov

    def flaky(self, s, g):
        if g == envs["final-near"][1].goal:
            raise np.linalg.LinAlgError("Singular matrix")
        return original(self, s, g)

    monkeypatch.setattr(TPGMM, "adapt_with_cov", flaky)
    rows, _, _ = run_unit("tp-gmm", "arc", t, demo, envs, 0, 0)
    assert [r["status"] for r in rows] == ["ok", "failed", "ok"]
    assert "LinAlgError" in rows[1]["message"] and np.isnan(rows[1]["D"])
