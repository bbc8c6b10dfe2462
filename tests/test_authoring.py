"""The model files' writers (drake_lfd.authoring): pure numpy, the committed files up to date, and the
models directory found or refused naming where it looked."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from drake_lfd.authoring import goal_streams, shelf_sdf
from drake_lfd.errors import DrakeLfdError
from drake_lfd.files import MODELS_ENV_VAR, models_dir

REPO = Path(__file__).resolve().parents[1]


def test_the_writers_and_the_models_directory_do_not_import_pydrake():
    code = ("import sys; import drake_lfd.files, drake_lfd.authoring.adam_urdf, drake_lfd.authoring.shelf_sdf, "
            "drake_lfd.authoring.goal_streams; print(any(m.split('.')[0] == 'pydrake' for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(os.environ, PYTHONPATH=str(REPO)))
    assert out.stdout.strip() == "False"


def test_the_committed_goal_streams_are_what_the_writer_makes(capsys):
    assert goal_streams.main(["--check"]) == 0


def test_a_stale_file_is_reported_with_the_command_that_rewrites_it(tmp_path, capsys):
    stale = tmp_path / "shelf.sdf"
    stale.write_text("<sdf/>\n")
    assert shelf_sdf.main(["--check", "--output", str(stale)]) == 1
    assert "models/scene/generate_shelf_sdf.py" in capsys.readouterr().out
    assert stale.read_text() == "<sdf/>\n"  # --check writes nothing


def test_models_dir_is_the_source_trees_unless_the_environment_says_otherwise(tmp_path, monkeypatch):
    monkeypatch.delenv(MODELS_ENV_VAR, raising=False)
    assert models_dir() == REPO / "models" and (models_dir() / "package.xml").is_file()
    monkeypatch.setenv(MODELS_ENV_VAR, str(tmp_path))
    with pytest.raises(DrakeLfdError, match=MODELS_ENV_VAR):
        models_dir()  # no package.xml there
