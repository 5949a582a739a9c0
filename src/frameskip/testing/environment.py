"""The process environment for tests and benchmarks: offline Hugging Face caches, and
subprocesses in which chosen packages look uninstalled."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable, Iterator, Mapping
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


_BLOCKER = """# Written by frameskip.testing.environment: these modules look uninstalled.
import sys

for _name in {names!r}:
    sys.modules[_name] = None  # import raises ModuleNotFoundError; find_spec gives None
"""


def without_modules_env(
    base: Path, modules: Iterable[str], env: Mapping[str, str] | None = None
) -> dict[str, str]:
    """Environment variables for a Python subprocess in which ``modules`` (top-level names,
    e.g. ``torch``) are not importable, as in an installation without them.

    Writes ``base/sitecustomize.py`` (run by every interpreter at start-up) and puts
    ``base`` first on ``PYTHONPATH``; ``env`` (default ``os.environ``) gives the rest.
    ``import torch`` then raises ``ModuleNotFoundError`` (``name == "torch"``) and
    ``importlib.util.find_spec("torch")`` returns None, so optional imports behave exactly
    as when the package is missing.
    """
    names = sorted({str(m).split(".", 1)[0] for m in modules})
    base = Path(base)
    base.mkdir(parents=True, exist_ok=True)
    (base / "sitecustomize.py").write_text(_BLOCKER.format(names=names), encoding="utf-8")
    out = dict(os.environ if env is None else env)
    out["PYTHONPATH"] = os.pathsep.join(p for p in (str(base), out.get("PYTHONPATH")) if p)
    return out
