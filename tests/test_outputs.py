"""caustics.outputs: every file and folder the project writes is swapped in whole, or not at all."""
from __future__ import annotations

import os

import pytest

from caustics.outputs import atomic_dir, atomic_path, atomic_write_text


def test_atomic_dir_replaces_the_folder_whole(tmp_path):
    out = tmp_path / "report"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("first")
        assert not out.exists(), "nothing appears before the swap"
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]
    with atomic_dir(out) as tmp:
        (tmp / "b.txt").write_text("second")
        assert (out / "a.txt").read_text() == "first", "the old folder stays until the swap"
    assert sorted(p.name for p in out.iterdir()) == ["b.txt"], "the old contents do not mix in"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"], "no temporary or old folder is left"
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~umask


def test_a_failed_atomic_dir_leaves_the_old_folder(tmp_path):
    out = tmp_path / "report"
    out.mkdir()
    (out / "a.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_dir(out) as tmp:
            (tmp / "half.txt").write_text("half")
            raise RuntimeError("interrupted")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"] and (out / "a.txt").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_a_failed_atomic_path_leaves_the_old_file(tmp_path):
    out = tmp_path / "row.json"
    atomic_write_text(out, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(out) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["row.json"]
