"""LeRobot datasets named by repo id: found where LeRobot keeps them, fetched as LeRobot does.

Every LeRobot tool names a dataset by its Hugging Face repo id (``lerobot/pusht``) and an
optional ``root``. :func:`resolve_dataset` turns such a name, or a path, into a folder:

* an existing path stays a path (``root`` must then be None and ``revision`` too). When the
  same string is also a repo id whose dataset exists under ``HF_LEROBOT_HOME``, the path is
  used and :attr:`ResolvedDataset.note` says so;
* a repo id (``namespace/name``) is looked up as ``LeRobotDatasetMetadata`` looks it up:
  ``root`` when given, else ``$HF_LEROBOT_HOME/<repo id>`` (:func:`lerobot_home`). A dataset
  found there with every file the caller needs is used as it is, without importing
  ``lerobot``; otherwise LeRobot's own download path fetches it: ``LeRobotDatasetMetadata``
  (which resolves ``revision`` against the Hub's version tags and downloads ``meta/``, into
  ``root`` or LeRobot's revision-safe snapshot cache ``$HF_LEROBOT_HOME/hub``), then the
  snapshot download ``LeRobotDataset`` makes for the data files (videos only when needed).

Before ``lerobot`` (and with it torch) is imported, the Hub is asked for the repo's refs
(what LeRobot's download asks first): a name the Hub does not know, an unreachable Hub or
offline mode (``HF_HUB_OFFLINE=1``) is one :class:`~frameskip.sources.base.DatasetNotFoundError`
line naming the repo id, where it looked and why it cannot be fetched, in about a second
(:func:`check_fetchable`). So is a failed download; folders the attempt created and left
empty are removed again. Without ``huggingface_hub`` (the bare install) a repo id that is not
on disk is refused in one line that says so first, then that fetching needs ``lerobot``.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from frameskip.extras import install_command, require

from .base import DatasetNotFoundError

logger = logging.getLogger(__name__)

__all__ = [
    "NEEDS",
    "DatasetOrigin",
    "check_fetchable",
    "ResolvedDataset",
    "is_repo_id",
    "lerobot_home",
    "resolve_dataset",
    "resolve_recorded",
    "resolve_repo_id",
]

NEEDS = ("meta", "data", "videos")
"""What a caller needs on disk: ``meta`` (``meta/`` alone: episodes, features), ``data``
(also every parquet data file), ``videos`` (also every video file)."""

_NAME = re.compile(r"[\w.-]{1,96}", re.ASCII)


def is_repo_id(text: str) -> bool:
    """Whether ``text`` has the form of a Hub dataset repo id as LeRobot names them:
    ``namespace/name``, each part of ``A-Z a-z 0-9 - _ .``, not starting or ending with ``-``
    or ``.``, at most 96 characters, no ``--`` or ``..``, not ending in ``.git`` (the Hub's
    rules, as ``huggingface_hub.utils.validate_repo_id`` checks them)."""
    if not isinstance(text, str) or text.count("/") != 1:
        return False
    if "--" in text or ".." in text or text.endswith(".git"):
        return False
    return all(
        _NAME.fullmatch(part) and part[0] not in "-." and part[-1] not in "-."
        for part in text.split("/")
    )


def lerobot_home() -> Path:
    """Where LeRobot keeps datasets: ``lerobot.utils.constants.HF_LEROBOT_HOME``.

    Read from that module when it is already imported (its value is fixed when it is
    imported, as LeRobot sees it); else computed by the same rule, since importing it loads
    torch: ``$HF_LEROBOT_HOME``, else ``<HF_HOME>/lerobot`` with ``huggingface_hub``'s
    ``HF_HOME`` (``$HF_HOME``, else ``$XDG_CACHE_HOME/huggingface``, else
    ``~/.cache/huggingface``), ``~`` expanded.
    """
    constants = sys.modules.get("lerobot.utils.constants")
    if constants is not None and hasattr(constants, "HF_LEROBOT_HOME"):
        return Path(constants.HF_LEROBOT_HOME)
    env = os.environ.get("HF_LEROBOT_HOME")
    if env:
        return Path(env).expanduser()
    try:
        from huggingface_hub.constants import HF_HOME
    except ImportError:
        xdg = os.environ.get("XDG_CACHE_HOME", os.path.join("~", ".cache"))
        HF_HOME = os.environ.get("HF_HOME", os.path.join(xdg, "huggingface"))  # noqa: N806
    return (Path(HF_HOME).expanduser() / "lerobot").expanduser()


@dataclass(frozen=True)
class DatasetOrigin:
    """How a dataset was named: its ``repo_id``, the ``revision`` (as given, or the Hub
    version tag LeRobot resolved when it downloaded; None: LeRobot's default, its codebase
    version) and the ``root`` given for it (None: LeRobot's default place)."""

    repo_id: str
    revision: str | None = None
    root: Path | None = None


@dataclass(frozen=True)
class ResolvedDataset:
    """A dataset found on disk: ``path`` (the folder or file to read), its ``origin`` when it
    was named by repo id, a ``note`` for the user (e.g. a name that is both a path and a
    repo id) and whether anything was ``downloaded``."""

    path: Path
    origin: DatasetOrigin | None = None
    note: str | None = None
    downloaded: bool = False


def resolve_dataset(
    spec: str | os.PathLike,
    *,
    root: str | os.PathLike | None = None,
    revision: str | None = None,
    need: str = "data",
) -> ResolvedDataset:
    """A path or a LeRobot repo id -> the dataset on disk (see the module docstring).

    ``root`` (the dataset's own folder, as ``--dataset.root`` of ``lerobot-train``) makes
    ``spec`` a repo id. ``need`` is one of :data:`NEEDS`. A string that is neither an
    existing path nor a repo id comes back unchanged as ``path`` (opening it then says it
    does not exist). Raises ValueError for ``root`` / ``revision`` given with a path,
    :class:`DatasetNotFoundError` for a repo id that is not on disk and cannot be fetched.
    """
    if need not in NEEDS:
        raise ValueError(f"need must be one of {NEEDS}, got {need!r}")
    text = os.fspath(spec)
    path = Path(text).expanduser()
    if root is None and path.exists():
        if revision is not None:
            raise ValueError(
                f"--revision applies to a LeRobot repo id, but {text!r} is an existing path "
                "(give --root DIR to name the folder of a repo id)"
            )
        return ResolvedDataset(path, note=_both_note(text, path))
    if not is_repo_id(text):
        if root is not None:
            raise ValueError(
                f"--root names the folder of a LeRobot repo id (namespace/name), but {text!r} "
                "is not one"
            )
        if revision is not None:
            raise ValueError(f"--revision applies to a LeRobot repo id; {text!r} is not one")
        return ResolvedDataset(path)
    resolved = resolve_repo_id(text, root=root, revision=revision, need=need)
    if root is not None and path.exists():
        note = f"{text!r} is also a path here; --root makes it the repo id {text} at {root}"
        return ResolvedDataset(resolved.path, resolved.origin, note, resolved.downloaded)
    return resolved


def _both_note(text: str, path: Path) -> str | None:
    """The note for a string that is an existing path and also names a dataset under
    ``HF_LEROBOT_HOME`` (another folder)."""
    if not is_repo_id(text):
        return None
    other = lerobot_home() / text
    if not (other / "meta" / "info.json").is_file():
        return None
    try:
        if other.resolve() == path.resolve():
            return None
    except OSError:
        return None
    return (
        f"{text!r} is both a path here and a LeRobot repo id ({other}): reading the path "
        f"{path.resolve()}; pass --root {other} to read the repo id's dataset"
    )


def resolve_repo_id(
    repo_id: str,
    *,
    root: str | os.PathLike | None = None,
    revision: str | None = None,
    need: str = "data",
) -> ResolvedDataset:
    """The LeRobot dataset ``repo_id`` on disk, fetched through LeRobot when it (or a file
    ``need`` calls for) is missing. See :func:`resolve_dataset`."""
    requested, local, lacking = _on_disk(repo_id, root, need)
    if lacking is None and _usable_local(local, requested):
        return ResolvedDataset(local, DatasetOrigin(repo_id, revision, requested))
    return _fetch(repo_id, requested, revision, need, local, lacking)


def check_fetchable(
    repo_id: str, *, root: str | os.PathLike | None = None, need: str = "data"
) -> None:
    """Refuse, before LeRobot is imported, a repo id that is neither on disk (with what
    ``need`` calls for) nor fetchable: :class:`DatasetNotFoundError` in one line when the Hub
    has no such dataset, cannot be reached or is offline (a snapshot in LeRobot's Hub cache
    counts as on disk: LeRobot may serve it offline). Returns None when LeRobot can go on;
    ValueError for a name that is not a repo id."""
    requested, local, lacking = _on_disk(repo_id, root, need)
    if lacking is None and _usable_local(local, requested):
        return
    refusal = _hub_refusal(repo_id, requested)
    if refusal is not None:
        raise DatasetNotFoundError(_unavailable(repo_id, local, requested, refusal, lacking))


def _on_disk(
    repo_id: str, root: str | os.PathLike | None, need: str
) -> tuple[Path | None, Path, Path | None]:
    """``(requested root or None, the folder LeRobot reads, the first file it lacks)``; the
    last is None both when the folder is complete and when it is not usable at all (check
    :func:`_usable_local`). ValueError for a bad ``repo_id`` or ``need``."""
    if not is_repo_id(repo_id):
        raise ValueError(f"{repo_id!r} is not a LeRobot repo id (namespace/name)")
    if need not in NEEDS:
        raise ValueError(f"need must be one of {NEEDS}, got {need!r}")
    requested = Path(root).expanduser() if root is not None else None
    local = requested if requested is not None else lerobot_home() / repo_id
    if not _usable_local(local, requested):
        return requested, local, None
    missing = _missing(local, need)
    if missing == []:
        return requested, local, None
    return requested, local, local / "meta" if missing is None else missing[0]


def resolve_recorded(dataset: dict, need: str = "data") -> ResolvedDataset | None:
    """The dataset a cache manifest's ``dataset`` section names, for reopening it from the
    cache alone: the recorded root when it still holds what ``need`` calls for, else (for a
    dataset named by repo id) the repo id resolved again (fetched when missing), else the
    recorded root as it is (when it still exists), else None. Raises
    :class:`DatasetNotFoundError` only for a repo id that cannot be fetched while no
    recorded root exists."""
    recorded = dataset.get("root")
    root = Path(recorded) if recorded else None
    repo_id = dataset.get("repo_id")
    origin = None
    if repo_id:
        requested = dataset.get("requested_root")
        origin = DatasetOrigin(
            repo_id, dataset.get("revision"), Path(requested) if requested else None
        )
    if root is not None and root.exists():
        if origin is None or not root.is_dir() or _missing(root, need) == []:
            return ResolvedDataset(root, origin)
    if origin is None:
        return None
    try:
        return resolve_repo_id(
            origin.repo_id, root=origin.root, revision=origin.revision, need=need
        )
    except DatasetNotFoundError as err:
        if root is not None and root.exists():  # what is there still serves
            return ResolvedDataset(root, origin, note=f"{err}; using {root} as it is")
        raise


# -- what is on disk ----------------------------------------------------------------------------


def _usable_local(local: Path, requested: Path | None) -> bool:
    """Whether LeRobot would read ``local`` without going to the Hub: its ``meta/info.json``
    exists, and (without an explicit root) it is not a mirror left by an older LeRobot's
    ``snapshot_download(local_dir=...)`` (``.cache/huggingface/download``), which LeRobot
    re-fetches through its snapshot cache instead (``has_legacy_hub_download_metadata``)."""
    if not (local / "meta" / "info.json").is_file():
        return False
    return requested is not None or not (local / ".cache" / "huggingface" / "download").exists()


def _missing(root: Path, need: str) -> list[Path] | None:
    """Files ``need`` calls for that ``root`` lacks ([] when complete); None when even its
    episode metadata cannot be opened (not downloaded yet)."""
    from .lerobot import open_lerobot

    try:
        source = open_lerobot(root)
    except DatasetNotFoundError:
        return None
    if need == "meta":
        return []
    try:
        files = source.data_files()
        if need == "videos":
            files = files + source.video_files()
    except DatasetNotFoundError as err:
        logger.debug("%s: %s", root, err)
        return [root / "data"]
    return [f for f in files if not f.is_file()]


# -- fetching through LeRobot -------------------------------------------------------------------


def _snapshot_cached(repo_id: str) -> bool:
    """Whether LeRobot's Hub cache (``$HF_LEROBOT_HOME/hub``) holds a snapshot of ``repo_id``."""
    folder = lerobot_home() / "hub" / f"datasets--{repo_id.replace('/', '--')}" / "snapshots"
    return any((snap / "meta" / "info.json").is_file() for snap in folder.glob("*"))


def _hub_refusal(repo_id: str, requested: Path | None) -> BaseException | None:
    """The error of asking the Hub for ``repo_id``'s refs (the first request of LeRobot's
    download), or None: the Hub lists them, a snapshot is cached (``requested`` None), or
    ``huggingface_hub`` is not installed (the bare install; :func:`_fetch` says so)."""
    if requested is None and _snapshot_cached(repo_id):
        return None
    try:
        from huggingface_hub import HfApi
    except ImportError:
        return None
    try:
        HfApi().list_repo_refs(repo_id, repo_type="dataset")
    except Exception as err:  # noqa: BLE001 - any failure: the download would fail the same way
        return err
    return None


def _fetch(
    repo_id: str,
    requested: Path | None,
    revision: str | None,
    need: str,
    local: Path,
    lacking: Path | None = None,
) -> ResolvedDataset:
    refusal = _hub_refusal(repo_id, requested)
    if refusal is not None:
        raise DatasetNotFoundError(_unavailable(repo_id, local, requested, refusal, lacking))
    if importlib.util.find_spec("lerobot") is None:  # the bare install: the name comes first
        raise DatasetNotFoundError(
            f"LeRobot dataset {repo_id} {_state(repo_id, local, requested, lacking)}: check the "
            "name (or give the dataset's folder as a path); fetching it from the Hub needs "
            f"lerobot: {install_command('lerobot', 'lerobot')}"
        )
    module = require(
        "lerobot.datasets.dataset_metadata",
        "lerobot",
        f"downloading the LeRobot dataset {repo_id} (it is not under {local})",
    )
    created = _absent_dirs([local / "meta", lerobot_home() / "hub"])
    try:
        meta = module.LeRobotDatasetMetadata(repo_id, root=requested, revision=revision)
        path = Path(meta.root)
        missing = [] if need == "meta" else _missing(path, need)
        if missing != []:
            _download(meta, videos=need == "videos")
            path = Path(meta.root)
    except Exception as err:  # noqa: BLE001 - any failure of the download path: not available
        _remove_empty(created)
        raise DatasetNotFoundError(_unavailable(repo_id, local, requested, err, lacking)) from None
    missing = _missing(path, need)
    if missing != []:
        what = "its episode metadata" if missing is None else str(missing[0])
        raise DatasetNotFoundError(
            f"LeRobot dataset {repo_id}: downloaded into {path}, but {what} is still missing"
        )
    logger.info("LeRobot dataset %s: fetched into %s (revision %s)", repo_id, path, meta.revision)
    return ResolvedDataset(path, DatasetOrigin(repo_id, meta.revision, requested), downloaded=True)


def _download(meta: Any, videos: bool) -> None:
    """Fetch the dataset's files as ``LeRobotDataset`` does when its data is not on disk:
    the Hub version tag for ``meta.revision`` (``get_safe_version``), then one snapshot
    download into ``meta.root`` or LeRobot's snapshot cache (videos left out unless
    ``videos``)."""
    from lerobot.datasets.utils import get_safe_version, is_valid_version

    if is_valid_version(meta.revision):
        meta.revision = get_safe_version(meta.repo_id, meta.revision)
    meta._pull_from_repo(ignore_patterns=None if videos else "videos/")  # noqa: SLF001


def _state(repo_id: str, local: Path, requested: Path | None, lacking: Path | None) -> str:
    """``is not on disk at PATH (HF_LEROBOT_HOME/REPO_ID)`` or ``at PATH lacks data/...``."""
    where = f"at {local}" if requested is not None else f"at {local} (HF_LEROBOT_HOME/{repo_id})"
    if lacking is None:
        return f"is not on disk {where}"
    return f"{where} lacks {lacking.relative_to(local)}"


def _unavailable(
    repo_id: str, local: Path, requested: Path | None, err: BaseException, lacking: Path | None
) -> str:
    state = _state(repo_id, local, requested, lacking)
    if _offline(err):
        why = "the Hugging Face Hub is offline (HF_HUB_OFFLINE=1)"
    elif _not_on_hub(err):
        why = (
            f"the Hub has no dataset {repo_id} (check the name; a private dataset needs a "
            "token: hf auth login)"
        )
    elif _unreachable(err):
        text = " ".join(str(err).split())
        why = f"the Hugging Face Hub cannot be reached ({type(err).__name__}: {text[:200]})"
    else:
        text = " ".join(str(err).split())
        why = f"downloading it failed: {type(err).__name__}: {text[:300]}"
    return f"LeRobot dataset {repo_id} {state} and cannot be fetched: {why}"


def _offline(err: BaseException) -> bool:
    """Whether ``err`` is huggingface_hub refusing to go online (``HF_HUB_OFFLINE``): a
    request refused, or a snapshot not in the local cache."""
    try:
        from huggingface_hub import constants
        from huggingface_hub.errors import LocalEntryNotFoundError, OfflineModeIsEnabled
    except ImportError:
        return False
    if isinstance(err, OfflineModeIsEnabled):
        return True
    return isinstance(err, LocalEntryNotFoundError) and bool(constants.HF_HUB_OFFLINE)


def _not_on_hub(err: BaseException) -> bool:
    """Whether ``err`` is the Hub answering that no such repo exists (or it is private)."""
    try:
        from huggingface_hub.errors import RepositoryNotFoundError
    except ImportError:
        return False
    return isinstance(err, RepositoryNotFoundError)


def _unreachable(err: BaseException) -> bool:
    """Whether ``err`` is a connection that could not be made (no network, no DNS, a
    timeout): a transport error of ``httpx`` or ``requests``, or a ``ConnectionError``."""
    names = {cls.__name__ for cls in type(err).__mro__}
    return bool(names & {"ConnectError", "ConnectTimeout", "TransportError", "ConnectionError"})


def _absent_dirs(paths: list[Path]) -> list[Path]:
    """The folders on the way to each of ``paths`` (included) that do not exist yet."""
    out: list[Path] = []
    for path in paths:
        p = Path(path).absolute()
        while not p.exists() and p != p.parent:
            out.append(p)
            p = p.parent
    return out


def _remove_empty(dirs: list[Path]) -> None:
    """Remove those of ``dirs`` that exist and are empty, deepest first."""
    for d in sorted(set(dirs), key=lambda p: len(p.parts), reverse=True):
        try:
            d.rmdir()
        except OSError:
            pass
