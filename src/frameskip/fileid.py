"""Whether a file verified once is still the file that was verified, without reading it.

A memory-mapped file serves whatever its inode holds *now*: an in-place rewrite after
verification (a foreign tool, a copy over the folder) changes what the map returns. The
identity of a file -- device, inode, size, modification and status-change times -- tells
without reading a byte whether that can have happened: a write moves the modification time,
restoring it (``touch -r``, ``rsync --times``) moves the status-change time, which no user
can set back, and a replacement is another inode.

:class:`OpenFiles` keeps a descriptor of every mapped file beside its identity at
verification, so that the inode actually mapped is what gets compared, also in a forked
DataLoader worker and after the path was unlinked or replaced.
"""

from __future__ import annotations

import logging
import os
import time
import weakref
from dataclasses import dataclass

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FileIdentity:
    """``stat`` fields that change when a file's bytes can have changed (times in ns).

    ``links`` (the hard-link count) is not part of the identity: linking or unlinking a
    file (a new generation sharing it, a rebuild deleting its folder) moves only the
    status-change time and the link count, and :meth:`status_only` tells it apart.
    """

    device: int
    inode: int
    size: int
    mtime_ns: int
    ctime_ns: int
    links: int = 1

    @classmethod
    def of(cls, st: os.stat_result) -> FileIdentity:
        return cls(st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_nlink)

    @classmethod
    def of_fd(cls, fd: int) -> FileIdentity:
        return cls.of(os.fstat(fd))

    def same(self, now: FileIdentity) -> bool:
        """Every identity field equal (the link count aside)."""
        return self.differences(now) == []

    def content_may_differ(self, now: FileIdentity) -> bool:
        """Another file, another size or another modification time."""
        return (self.device, self.inode, self.size, self.mtime_ns) != (
            now.device,
            now.inode,
            now.size,
            now.mtime_ns,
        )

    def status_only(self, now: FileIdentity) -> bool:
        """Only the status-change time moved, with the link count: a hard link was added
        or removed (the bytes were not written through this change)."""
        return (
            not self.content_may_differ(now)
            and self.ctime_ns != now.ctime_ns
            and self.links != now.links
        )

    def differences(self, now: FileIdentity) -> list[str]:
        """What changed from ``self`` (recorded) to ``now``, in words; empty when same."""
        out = []
        if (self.device, self.inode) != (now.device, now.inode):
            out.append(
                f"it was replaced by another file (device {self.device} inode {self.inode} -> "
                f"device {now.device} inode {now.inode})"
            )
        if self.size != now.size:
            out.append(f"its size changed ({self.size} -> {now.size} bytes)")
        if self.mtime_ns != now.mtime_ns:
            out.append(
                f"it was modified (modification time {_when(self.mtime_ns)} -> "
                f"{_when(now.mtime_ns)})"
            )
        if self.ctime_ns != now.ctime_ns and not out:  # a write moves both times
            links = f", links {self.links} -> {now.links}" if self.links != now.links else ""
            out.append(
                f"its status changed (change time {_when(self.ctime_ns)} -> "
                f"{_when(now.ctime_ns)}{links})"
            )
        return out

    def to_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


def _when(ns: int) -> str:
    """A nanosecond timestamp as UTC ISO 8601 with nanoseconds."""
    seconds, rest = divmod(ns, 1_000_000_000)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(seconds)) + f".{rest:09d}Z"


def fd_checksum(fd: int, chunk: int = 1 << 20) -> str:
    """xxh3-128 hex digest of the bytes of the open file ``fd`` (read from offset 0 with
    ``pread``: the descriptor's position is left alone; about 7 GB/s on one core)."""
    import xxhash

    h = xxhash.xxh3_128()
    offset = 0
    while block := os.pread(fd, chunk, offset):
        h.update(block)
        offset += len(block)
    return h.hexdigest()


class OpenFiles:
    """Descriptors of verified files by name, each with its identity at verification.

    The descriptors are private duplicates, closed when this object is garbage-collected
    (they survive a fork: a forked worker compares the very inodes its parent mapped).
    Not picklable: a process that reopens the files by path records their identities
    anew and compares them with the ones it was sent (:meth:`identities`).
    """

    def __init__(self) -> None:
        self._fds: dict[str, int] = {}
        self._identities: dict[str, FileIdentity] = {}
        self._close = weakref.finalize(self, _close_all, self._fds)

    def add(self, name: str, fd: int) -> FileIdentity:
        """Keep a duplicate of ``fd`` as ``name``; its identity now."""
        dup = os.dup(fd)
        self._fds[name] = dup
        self._identities[name] = FileIdentity.of_fd(dup)
        return self._identities[name]

    def identities(self) -> dict[str, FileIdentity]:
        """The identities recorded at verification (or accepted since), by name."""
        return dict(self._identities)

    def fd(self, name: str) -> int:
        return self._fds[name]

    def changed(self) -> list[tuple[str, FileIdentity, FileIdentity]]:
        """``(name, recorded, now)`` for every file whose identity differs now."""
        out = []
        for name, fd in self._fds.items():
            now = FileIdentity.of_fd(fd)
            recorded = self._identities[name]
            if not recorded.same(now):
                out.append((name, recorded, now))
        return out

    def accept(self, name: str, identity: FileIdentity) -> None:
        """Record ``identity`` for ``name`` (its content was found unchanged)."""
        self._identities[name] = identity

    def unexplained(
        self, name: str, recorded: FileIdentity, now: FileIdentity, expected: str, label: str
    ) -> str | None:
        """Why ``name``, verified as ``recorded`` and found as ``now``, may not hold the
        verified bytes, in words; None when it does. A link added or removed is accepted;
        another inode, size or modification time is refused; a change of the status-change
        time alone (permissions changed, or a rewrite with its modification time set back)
        is accepted when the file's xxh3-128 is still ``expected`` (logged under ``label``)."""
        if recorded.status_only(now):
            return None
        what = "; ".join(recorded.differences(now))
        if recorded.content_may_differ(now):
            return what
        digest = fd_checksum(self.fd(name))
        if digest != expected:
            return f"{what}, and its xxh3-128 is now {digest}, the manifest records {expected}"
        logger.info("%s: %s; its checksum still matches", label, what)
        return None

    def settle(self) -> list[tuple[str, str]]:
        """Accept the changes that are a link added or removed (:meth:`FileIdentity.status_only`);
        ``(name, what changed)`` for every other changed file (empty: none changed)."""
        out = []
        for name, recorded, now in self.changed():
            if recorded.status_only(now):
                self.accept(name, now)
            else:
                out.append((name, "; ".join(recorded.differences(now))))
        return out

    def __reduce__(self):
        raise TypeError("OpenFiles holds descriptors and is not picklable")


def _close_all(fds: dict[str, int]) -> None:
    for fd in fds.values():
        try:
            os.close(fd)
        except OSError:
            pass
    fds.clear()


__all__ = ["FileIdentity", "OpenFiles", "fd_checksum"]
