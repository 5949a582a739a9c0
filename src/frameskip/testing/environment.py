"""The process environment for tests and benchmarks that must never reach the network."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


def offline_hub_env(base: Path) -> dict[str, str]:
    """Environment variables that keep every Hugging Face / LeRobot cache under ``base`` and
    the hub offline (set them before ``datasets`` / ``lerobot`` are imported)."""
    base = Path(base)
    return {
        "HF_HUB_OFFLINE": "1",
        "HF_DATASETS_OFFLINE": "1",
        "HF_HOME": str(base / "home"),
        "HF_DATASETS_CACHE": str(base / "datasets"),
        "HF_LEROBOT_HOME": str(base / "lerobot"),
    }


@contextlib.contextmanager
def offline_hub(base: Path) -> Iterator[Path]:
    """Set :func:`offline_hub_env` of ``base`` for the block, then restore what was there."""
    saved = {name: os.environ.get(name) for name in offline_hub_env(base)}
    os.environ.update(offline_hub_env(base))
    try:
        yield Path(base)
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
