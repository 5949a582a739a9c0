import os

import numpy as np

from frameskip.testing.files import rewrite_array_in_place


def test_rewrite_keeps_the_inode_and_size_and_changes_values_and_mtime(tmp_path):
    path = tmp_path / "a.npy"
    np.save(path, np.arange(10, dtype=np.int64))
    os.chmod(path, 0o444)
    before = path.stat()
    rewrite_array_in_place(path, lambda v: v[::-1])
    after = path.stat()
    assert (after.st_ino, after.st_size) == (before.st_ino, before.st_size)
    assert after.st_mtime_ns > before.st_mtime_ns
    np.testing.assert_array_equal(np.load(path), np.arange(10)[::-1])
