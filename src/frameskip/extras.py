"""Optional dependencies: import one, or say which extra installs it."""

from __future__ import annotations

import importlib
from types import ModuleType


def require(module: str, extra: str, purpose: str) -> ModuleType:
    """``importlib.import_module(module)``; ImportError naming ``pip install 'frameskip[extra]'``
    and what needs it (``purpose``, e.g. "reading HDF5 datasets") when it is missing."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        package = module.split(".", 1)[0]
        raise ImportError(f"{purpose} needs {package}: pip install 'frameskip[{extra}]'") from exc
