import json
import os
import subprocess
import sys

import numpy as np
import pytest

from frameskip import fileio


def test_atomic_file_replaces_whole_or_not_at_all(tmp_path, monkeypatch):
    path = tmp_path / "sub" / "a.json"
    fileio.write_json_atomic(path, {"b": 1, "a": [1, 2]})
    assert json.loads(path.read_text()) == {"a": [1, 2], "b": 1}
    assert path.read_text().index('"a"') < path.read_text().index('"b"')  # keys sorted

    def crash(*args):
        raise OSError("disk full")

    monkeypatch.setattr(fileio.os, "replace", crash)
    with pytest.raises(OSError, match="disk full"):
        fileio.write_text_atomic(path, "new content")
    assert json.loads(path.read_text()) == {"a": [1, 2], "b": 1}  # the old content survives
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.json"]  # no temporary left


def test_atomic_directory(tmp_path):
    target = tmp_path / "store"
    with fileio.atomic_directory(target) as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".store.tmp-")
        fileio.save_npy(tmp / "x.npy", np.arange(5)[::2])
        assert not target.exists()  # not visible before it is complete
    np.testing.assert_array_equal(np.load(target / "x.npy"), [0, 2, 4])

    with pytest.raises(FileExistsError):
        with fileio.atomic_directory(target):
            pass
    with pytest.raises(RuntimeError, match="half way"):
        with fileio.atomic_directory(target, replace=True) as tmp:
            (tmp / "partial").write_text("x")
            raise RuntimeError("half way")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store"]  # untouched, no temporary
    with fileio.atomic_directory(target, replace=True) as tmp:
        (tmp / "new").write_text("y")
    assert sorted(p.name for p in target.iterdir()) == ["new"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["store"]


def test_make_read_only_drops_write_permission_of_files_not_folders(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "x.npy").write_bytes(b"x")
    (tmp_path / "a" / "b" / "y.json").write_text("{}")
    already = tmp_path / "a" / "z.bin"
    already.write_bytes(b"z")
    os.chmod(already, 0o444)
    before = already.stat().st_ctime_ns
    os.symlink(tmp_path / "a" / "x.npy", tmp_path / "a" / "link")
    fileio.make_read_only(tmp_path / "a")
    for name in ("x.npy", "b/y.json", "z.bin"):
        assert (tmp_path / "a" / name).stat().st_mode & 0o7777 == 0o444, name
    assert already.stat().st_ctime_ns == before  # left alone: a shared inode keeps its times
    assert (tmp_path / "a" / "b").stat().st_mode & 0o200  # folders stay writable
    if os.geteuid() != 0:  # a superuser writes anyway
        with pytest.raises(PermissionError):
            open(tmp_path / "a" / "x.npy", "r+b")


def test_remove_temporaries_only_touches_this_targets_leftovers(tmp_path):
    target = tmp_path / "store"
    stale_dir = fileio.temporary_sibling(target)
    stale_dir.mkdir()
    stale_file = fileio.temporary_sibling(target)
    stale_file.write_text("x")
    other = fileio.temporary_sibling(tmp_path / "other")
    other.write_text("keep")
    removed = fileio.remove_temporaries(target)
    assert sorted(removed) == sorted([stale_dir, stale_file])
    assert not stale_dir.exists() and not stale_file.exists() and other.exists()
    assert fileio.remove_temporaries(tmp_path / "missing" / "x") == []


@pytest.mark.slow
def test_lock_excludes_another_process(tmp_path):
    from filelock import Timeout

    code = (
        "import sys, time\n"
        "from frameskip.fileio import locked\n"
        "with locked(sys.argv[1]):\n"
        "    print('held', flush=True)\n"
        "    time.sleep(float(sys.argv[2]))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(tmp_path / "c"), "2"],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(Timeout):
            with fileio.locked(tmp_path / "c", timeout=0.2):
                pass
    finally:
        holder.wait(60)
    with fileio.locked(tmp_path / "c", timeout=5):  # free once the holder is gone
        assert (tmp_path / "c.lock").exists()
