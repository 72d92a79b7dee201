"""companion.atomic: the one way files are replaced (temp, fsync, rename, fsync of the directory)."""

from __future__ import annotations

import os

import pytest

from companion.atomic import atomic_writer, write_atomic


def test_replaces_the_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "state.json"
    path.write_text("old")
    write_atomic(path, "new ü")
    assert path.read_bytes() == "new ü".encode()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]


def test_a_failing_writer_keeps_the_old_file(tmp_path):
    path = tmp_path / "plot.png"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="renderer failed"), atomic_writer(path, "wb") as handle:
        handle.write(b"half a pic")
        raise RuntimeError("renderer failed")
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


def test_syncs_the_file_before_the_rename_and_the_directory_after(tmp_path, monkeypatch):
    path = tmp_path / "theta.json"
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        events.append("fsync dir" if os.path.isdir(f"/proc/self/fd/{fd}") else "fsync file")
        real_fsync(fd)

    def replace(src, dst):
        events.append("rename")
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    write_atomic(path, "{}")
    assert events == ["fsync file", "rename", "fsync dir"]


def test_refuses_modes_that_are_not_a_whole_write(tmp_path):
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb', found 'a'"), atomic_writer(tmp_path / "x", "a"):
        pass
