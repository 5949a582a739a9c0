"""Optional dependencies: import one, or say which extra installs it.

``pip install frameskip`` brings numpy, scikit-learn, pyarrow and the command line: enough to
score LeRobot v3.0 / v2.1 datasets, verify caches and annotate. Everything else is an extra
(:data:`EXTRA_OF` maps each optional top-level module to the extra that installs it).
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Mapping, Sequence
from types import ModuleType

EXTRA_OF: dict[str, str | None] = {
    # None: a core dependency (``pip install frameskip`` brings it).
    "pyarrow": None,
    "h5py": "data",
    "lerobot": "lerobot",
    "accelerate": "lerobot",
    "datasets": "lerobot",
    "huggingface_hub": "lerobot",
    "torchcodec": "lerobot",
    "transformers": "vac",
    "av": "vac",
    "PIL": "vac",
    "torch": "torch",
    "matplotlib": "report",
    "jinja2": "report",
    "tensorflow": "rlds",
    "tensorflow_datasets": "rlds",
    "google_crc32c": "rlds",
}
"""Top-level module -> the extra whose ``pip install 'frameskip[EXTRA]'`` installs it."""

# Distribution names where they differ from the module's (what ``pip install`` takes).
_DISTRIBUTION = {"PIL": "pillow", "google_crc32c": "google-crc32c"}


class MissingExtra(ImportError):
    """An optional dependency is not installed.

    ``str(err)`` is one line: what needs the module, and the ``pip install`` that brings it
    (``pip install 'frameskip[EXTRA]'``, or the package itself for a core dependency).
    ``err.name`` is the missing top-level module, ``err.extra`` its extra (None: core).
    """

    def __init__(
        self, module: str, purpose: str, extra: str | None = None, *, broken: str | None = None
    ) -> None:
        package = module.split(".", 1)[0]
        if extra is None and EXTRA_OF.get(package) is not None:
            extra = EXTRA_OF[package]
        self.extra = extra
        self.purpose = purpose
        self.broken = broken
        why = f" (installed, but {broken})" if broken else ""
        super().__init__(f"{purpose} needs {package}{why}: {install_command(package, extra)}")
        self.name = package

    def __reduce__(self):  # picklable (a worker process may raise it)
        return (_rebuild, (self.name, self.purpose, self.extra, self.broken))


def _rebuild(module: str, purpose: str, extra: str | None, broken: str | None) -> MissingExtra:
    return MissingExtra(module, purpose, extra, broken=broken)


def install_command(package: str, extra: str | None) -> str:
    """``pip install 'frameskip[EXTRA]'``; for a core dependency (``extra`` None) the
    package itself, which a complete ``pip install frameskip`` would have brought."""
    if extra is None:
        return f"pip install {_DISTRIBUTION.get(package, package)} (a frameskip dependency)"
    return f"pip install 'frameskip[{extra}]'"


def require(module: str, extra: str | None, purpose: str) -> ModuleType:
    """``importlib.import_module(module)``, or :class:`MissingExtra` (an ImportError) naming
    what needs it (``purpose``, e.g. "reading HDF5 datasets") and ``pip install
    'frameskip[extra]'`` (``extra`` None: a core dependency) when it is missing."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        broken = None if isinstance(exc, ModuleNotFoundError) else _one_line(exc)
        raise MissingExtra(module, purpose, extra, broken=broken) from exc


def absent(modules: Sequence[str]) -> list[str]:
    """Those of ``modules`` (top-level names) that are not installed, in order; found with
    ``importlib.util.find_spec``, so nothing is imported."""
    return [m for m in modules if importlib.util.find_spec(m) is None]


def missing_all(
    modules: Sequence[str], purpose: str, extra_of: Mapping[str, str] | None = None
) -> str | None:
    """One line naming every one of ``modules`` (optional top-level modules, keys of
    :data:`EXTRA_OF`) that is not installed and one install that brings them all, e.g.
    ``PURPOSE needs matplotlib, av: pip install 'frameskip[report,vac]'``; None when all
    are installed. ``extra_of`` overrides :data:`EXTRA_OF` where the purpose has its own
    extra (``{"torch": "vac"}``). Nothing is imported (:func:`absent`)."""
    names = absent(modules)
    if not names:
        return None
    extra = {**EXTRA_OF, **(extra_of or {})}
    extras = list(dict.fromkeys(str(extra[m]) for m in names))
    return f"{purpose} needs {', '.join(names)}: {install_command(names[0], ','.join(extras))}"


def missing_extra(err: BaseException, purpose: str) -> MissingExtra | None:
    """``err`` as a :class:`MissingExtra` when it is an ImportError of an optional module
    (one in :data:`EXTRA_OF`), with ``purpose`` saying what needed it; else None (an
    ImportError of anything else is a broken installation, not a missing extra). An
    optional module that is installed but fails to import (``cannot import name ...``: a
    version the extra does not pin) is named as such."""
    if isinstance(err, MissingExtra):
        return err
    if not isinstance(err, ImportError):
        return None
    package = (err.name or "").split(".", 1)[0]
    if package not in EXTRA_OF:
        return None
    broken = None if isinstance(err, ModuleNotFoundError) else _one_line(err)
    return MissingExtra(package, purpose, EXTRA_OF[package], broken=broken)


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__
