import os
import pickle
import time

import pytest

from frameskip.fileid import FileIdentity, OpenFiles


def next_tick() -> None:
    """Let the file-system clock move on: timestamps may be as coarse as a kernel tick."""
    time.sleep(0.05)


def test_an_in_place_write_changes_the_modification_time(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"0123456789")
    before = FileIdentity.of(path.stat())
    next_tick()
    with open(path, "r+b") as fh:
        fh.write(b"9876543210")  # same size, same inode
    now = FileIdentity.of(path.stat())
    assert before.content_may_differ(now) and not before.status_only(now)
    (what,) = [d for d in before.differences(now) if "modified" in d]
    assert "modification time" in what and "Z ->" in what


def test_setting_the_modification_time_back_leaves_the_change_time_moved(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"0123456789")
    st = path.stat()
    before = FileIdentity.of(st)
    next_tick()
    path.write_bytes(b"9876543210")
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    now = FileIdentity.of(path.stat())
    assert not before.content_may_differ(now)  # size, inode and mtime say nothing...
    assert not before.same(now) and not before.status_only(now)  # ...the change time does
    assert any("status changed" in d for d in before.differences(now))


def test_a_hard_link_moves_only_the_change_time_and_the_link_count(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"x" * 10)
    before = FileIdentity.of(path.stat())
    next_tick()
    os.link(path, tmp_path / "b.bin")
    now = FileIdentity.of(path.stat())
    assert now.links == 2 and before.status_only(now) and not before.same(now)


def test_a_replacement_is_another_inode(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"x" * 10)
    before = FileIdentity.of(path.stat())
    keep = tmp_path / "old.bin"
    os.rename(path, keep)  # the old inode stays alive under another name
    path.write_bytes(b"y" * 10)
    now = FileIdentity.of(path.stat())
    assert before.content_may_differ(now)
    assert "replaced by another file" in before.differences(now)[0]


def test_open_files_compare_the_inode_they_hold_even_after_the_path_is_gone(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"x" * 10)
    files = OpenFiles()
    with open(path, "rb") as fh:
        recorded = files.add("a.bin", fh.fileno())
    assert files.identities() == {"a.bin": recorded} and files.changed() == []
    other = tmp_path / "a-link.bin"
    os.link(path, other)
    path.unlink()  # the path is gone; the inode lives on as other
    next_tick()
    with open(other, "r+b") as fh:
        fh.write(b"y")
    ((name, was, now),) = files.changed()
    assert name == "a.bin" and was == recorded and was.content_may_differ(now)
    files.accept("a.bin", now)
    assert files.changed() == []
    with pytest.raises(TypeError, match="not picklable"):
        pickle.dumps(files)


def test_open_files_close_their_descriptors_when_collected(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"x")
    files = OpenFiles()
    with open(path, "rb") as fh:
        files.add("a.bin", fh.fileno())
    fd = files.fd("a.bin")
    os.fstat(fd)
    del files
    with pytest.raises(OSError):
        os.fstat(fd)
