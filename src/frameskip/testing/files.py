"""Damaging files the way a foreign tool does, for tests of what a loaded cache or store
refuses."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

CLOCK_TICK_S = 0.05
"""A wait long enough for the file-system clock to move on, however coarse its tick."""


def rewrite_array_in_place(file: str | Path, transform: Callable[[np.ndarray], np.ndarray]) -> None:
    """Overwrite the values of the ``.npy`` array ``file`` with ``transform(values)`` (same
    dtype and size) through the same inode, after one clock tick, so only its times (and
    checksum) can tell. The file is made writable first (builds leave them read-only)."""
    file = Path(file)
    time.sleep(CLOCK_TICK_S)
    values = np.load(file)
    header = file.stat().st_size - values.nbytes
    os.chmod(file, 0o644)
    with open(file, "r+b") as fh:
        fh.seek(header)
        fh.write(np.ascontiguousarray(transform(values)).tobytes())
