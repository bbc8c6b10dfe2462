"""Atomic output writes: the whole file or the old one, never a truncated one, and no temporary left behind."""

import os

import pytest

from drake_lfd.files import write_atomic


def test_writes_text_and_bytes_and_creates_the_directory(tmp_path):
    path = write_atomic(tmp_path / "a" / "b" / "out.json", '{"x": 1}')
    assert path.read_text() == '{"x": 1}'
    write_atomic(path, b"\x89PNG")
    assert path.read_bytes() == b"\x89PNG"
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.json"]


def test_new_files_get_the_umask_permissions_not_the_temporary_files(tmp_path):
    old = os.umask(0o022)
    try:
        path = write_atomic(tmp_path / "out.html", "<html></html>")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = write_atomic(tmp_path / "out.txt", "old")

    class Boom(str):
        def encode(self, *args):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        write_atomic(path, Boom("new"))
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]
