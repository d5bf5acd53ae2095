"""desim.atomic.replacing: a file replaced whole or not at all."""

from __future__ import annotations

import os

import pytest

from desim.atomic import replacing


def test_the_target_is_replaced_only_when_the_block_ends(tmp_path):
    target = tmp_path / "table.csv"
    target.write_text("old\n")
    with replacing(target) as fh:
        fh.write("new\n")
        assert target.read_text() == "old\n"  # not yet: a reader sees the old file
    assert target.read_text() == "new\n"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]


def test_an_error_leaves_the_old_file_and_no_temporary_one(tmp_path):
    target = tmp_path / "table.csv"
    target.write_text("old\n")
    with pytest.raises(RuntimeError), replacing(target, fsync=True) as fh:
        fh.write("half")
        raise RuntimeError("the writer failed")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["table.csv"]


def test_binary_files_and_the_permissions_of_open(tmp_path):
    old = os.umask(0o022)
    try:
        with replacing(tmp_path / "w.bin", "wb") as fh:
            fh.write(b"\x00\x01")
    finally:
        os.umask(old)
    path = tmp_path / "w.bin"
    assert path.read_bytes() == b"\x00\x01"
    assert path.stat().st_mode & 0o777 == 0o644  # not mkstemp's 0o600
