"""Building a cache: read the actions, score, prune every ratio, write a new generation.

Every writer holds the lock ``<cache>.lock`` (``frameskip.fileio.locked``). A build writes
the arrays and then the manifest into a temporary folder inside the cache, renames it to
``gen-<build id>``, atomically points ``CURRENT`` at it and removes the older generations
and any debris of killed builds. One internal path, :func:`write_from_scores`, writes every
cache: the single-process build and the distributed one (:mod:`frameskip.distributed`).
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from frameskip import __version__
from frameskip.annotations import Annotations
from frameskip.api import score_and_prune_batch
from frameskip.cache.format import (
    CACHE_FORMAT,
    GENERATION_RE,
    MANIFEST,
    POINTER,
    SCORE_FIELDS,
    CacheError,
    CacheMismatchError,
    array_dtype,
    describe_file,
    ratio_key,
    read_pointer,
)
from frameskip.cache.store import BuildTimings, Cache, mismatches
from frameskip.config import FrameSkipConfig, resolve_config
from frameskip.cues.avi import action_scale as compute_action_scale
from frameskip.cues.tpi import prior_from_config
from frameskip.fileio import (
    TMP_MARK,
    atomic_directory,
    locked,
    make_read_only,
    remove_temporaries,
    save_npy,
    write_json_atomic,
    write_text_atomic,
)
from frameskip.prune import RetainedView, prune_batch
from frameskip.scoring import FrameScores
from frameskip.segments import Segments, check_finite
from frameskip.sources.base import CHUNK_FRAMES, fingerprint_from_details
from frameskip.validation import check_ratio

logger = logging.getLogger(__name__)

DEFAULT_RATIOS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0)


def default_cache_dir() -> Path:
    """``$FRAMESKIP_CACHE_DIR``, else ``$XDG_CACHE_HOME/frameskip``, else ``~/.cache/frameskip``.

    A user cache directory, so datasets on read-only storage work unchanged.
    """
    env = os.environ.get("FRAMESKIP_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "frameskip"


def default_cache_path(source, config: FrameSkipConfig, vac=None) -> Path:
    """``<cache dir>/<dataset name>[-<split>]-<hash of its absolute path and split>/<config
    hash>[-episodes-<hash>][-vac-<hash>]``: a source with a ``split`` (RLDS) gets one cache
    per split, named by the dataset's name (``dataset_name``, not its version folder); a
    dataset in LeRobot's snapshot cache (``.../datasets--<ns>--<name>/snapshots/<commit>``)
    is named ``<ns>--<name>@<commit>``; a source opened on a selection of episodes gets one
    cache per selection."""
    if source.root is not None:
        root = Path(source.root).resolve()
        split = getattr(source, "split", None)
        where = str(root) if split is None else f"{root}\n{split}"
        base = getattr(source, "dataset_name", None) or _folder_label(root)
        name = base if split is None else f"{base}-{split}"
        label = f"{name}-{hashlib.sha256(where.encode()).hexdigest()[:8]}"
    else:
        label = f"{source.format}-{source.fingerprint()[:8]}"
    name = config.hash()
    selection = getattr(source, "selection", None)
    if selection is not None:
        ids = np.asarray(selection, dtype="<i8").tobytes()
        name += "-episodes-" + hashlib.sha256(ids).hexdigest()[:8]
    key = vac_key(vac_settings(vac))
    if key["encoder"] != "off":
        name += "-vac-" + hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:8]
    return default_cache_dir() / label / name


def _folder_label(root: Path) -> str:
    """``root``'s name; for a Hub snapshot folder, the repo and the commit's first 8 digits."""
    if root.parent.name == "snapshots" and root.parent.parent.name.startswith("datasets--"):
        return f"{root.parent.parent.name.removeprefix('datasets--')}@{root.name[:8]}"
    return root.name


# -- VAC settings as the manifest records them ----------------------------------------------------


def vac_settings(vac):
    """None, an encoder name or VACSettings -> VACSettings or None (VAC off)."""
    if vac is None or vac in ("off", "none", ""):
        return None
    from frameskip.visual.pipeline import VACSettings

    if isinstance(vac, VACSettings):
        return vac
    if isinstance(vac, str):
        settings = VACSettings(spec=vac)
        settings.key()  # validates the name
        return settings
    raise TypeError(f"vac must be an encoder name or VACSettings, got {type(vac).__name__}")


def vac_key(settings) -> dict:
    """The result-affecting VAC fields; compared when a cache is reused."""
    if settings is None:
        return {"encoder": "off", "column": None, "model": None, "cameras": []}
    return settings.key()


def vac_manifest(settings, result) -> dict:
    """The manifest's ``vac`` section from the settings and the VAC outcome."""
    if settings is None:
        return {"key": vac_key(None), "encoder": None, "label": "off: VAC is uniform"}
    info = dict(result.encoder) if result is not None else {}
    return {
        "key": vac_key(settings),
        "encoder": info.get("encoder", settings.key()["encoder"]),
        "label": info.get("label"),
        "details": info,
        "failed_episodes": 0 if result is None else len(result.failures),
        "frames_encoded": 0 if result is None else result.frames_encoded,
        "seconds": {} if result is None else result.seconds,
    }


@dataclass(frozen=True)
class ScoringInputs:
    """Dataset-wide inputs of scoring, identical on every rank of a distributed build."""

    config: FrameSkipConfig
    prior: Any
    gripper_dims: tuple[int, ...] | None
    action_scale: np.ndarray | None

    @classmethod
    def prepare(cls, source, cfg, table, annotations=None, gripper_dims=None) -> ScoringInputs:
        if table.num_episodes == 0:
            raise ValueError(f"{source.name}: the dataset has no episodes")
        _check_global_layout(table, source.name)
        if table.actions.size:  # a streaming build's layout has none (O(N) segments otherwise)
            check_finite(
                table.actions, Segments.from_lengths(table.lengths, table.episode_indices), "action"
            )
        dims = tuple(gripper_dims) if gripper_dims is not None else source.gripper_dims
        scale = compute_action_scale(table.actions, cfg.importance.action_scaling)
        return cls(cfg, _resolve_prior(cfg, annotations, table), dims, scale)

    def kwargs(self, table) -> dict:
        """Keyword arguments of :func:`frameskip.score_and_prune_batch` for ``table``."""
        return dict(
            gripper_dims=self.gripper_dims,
            config=self.config,
            tpi_prior=self.prior,
            episode_indices=table.episode_indices,
            action_scale=self.action_scale,
        )


@dataclass(frozen=True)
class BuildRequest:
    """What a build was asked for, resolved once: the source, config, ratios (1.0 added),
    VAC settings and output path; with ``read`` also the whole action table and its
    fingerprint details (a streaming build reads the actions chunk by chunk instead)."""

    source: Any
    config: FrameSkipConfig
    ratios: list[float]
    vac: Any
    path: Path
    table: Any = None
    details: dict | None = None

    @classmethod
    def resolve(cls, source, *, config=None, ratios=DEFAULT_RATIOS, vac=None, out=None, read=True):
        from frameskip.sources import open_source

        cfg = resolve_config(config)
        source = open_source(source)
        ratios = sorted({check_ratio(r) for r in ratios} | {1.0})
        vac = vac_settings(vac)
        path = Path(out) if out is not None else default_cache_path(source, cfg, vac)
        if not read:
            return cls(source, cfg, ratios, vac, path)
        table = source.read_actions()
        return cls(source, cfg, ratios, vac, path, table, source.fingerprint_details(table))

    @property
    def streams(self) -> bool:
        """Whether this build can run in bounded memory: no VAC and no dataset-wide action
        scaling, so every episode is scored from its own actions alone."""
        return self.vac is None and self.config.importance.action_scaling == "none"


def build_cache(
    source,
    *,
    config: FrameSkipConfig | str | None = None,
    ratios: Sequence[float] = DEFAULT_RATIOS,
    out: str | Path | None = None,
    force: bool = False,
    annotations: Annotations | None = None,
    gripper_dims: Sequence[int] | None = None,
    threads: int | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    vac=None,
    chunk_frames: int = CHUNK_FRAMES,
) -> Cache:
    """Score ``source`` and write the cache (or load it if a verified, matching one exists).

    Args:
        source: a :class:`frameskip.sources.TrajectorySource` or a dataset path.
        ratios: the superset of ratios to precompute (1.0 is always added).
        out: cache directory (default :func:`default_cache_path`).
        force: rebuild even if a matching cache exists.
        annotations: stage annotations; required when ``tpi_prior`` is ``gmm``.
        gripper_dims: override the source's gripper dimensions.
        threads: scoring threads (default: all cores).
        progress: ``progress(stage, done, total)`` callback (frames; stages ``vac``, ``score``).
        vac: VAC from the dataset's frames: an encoder name (``"dinov2"``, ``"pixels"``,
            ``"column:NAME"``) or a :class:`frameskip.visual.pipeline.VACSettings`; None
            leaves VAC uniform. Frames that cannot be decoded are recorded as failures (their
            episode's VAC is constant) unless the settings are strict.
        chunk_frames: frames read and scored at a time when the build streams (no VAC, no
            dataset-wide action scaling): peak memory is bounded by the chunk, not the
            dataset, and the arrays are identical to an in-memory build's.
    A matching cache that lacks some of ``ratios`` gets them from its stored scores.
    """
    start = time.perf_counter()
    cfg = resolve_config(config)
    streaming = vac_settings(vac) is None and cfg.importance.action_scaling == "none"
    req = BuildRequest.resolve(
        source, config=cfg, ratios=ratios, vac=vac, out=out, read=not streaming
    )
    timings = BuildTimings(read=time.perf_counter() - start)
    with locked(req.path):
        remove_debris(req.path)
        if not force and (req.path / POINTER).exists():
            details = req.details or req.source.fingerprint_details()  # streamed if needed
            existing = find_matching(req.path, req.config, details, req.ratios, vac_key(req.vac))
            if existing is not None:
                return existing
        if req.streams:
            from frameskip.cache.stream import stream_build

            return stream_build(
                req,
                annotations=annotations,
                gripper_dims=gripper_dims,
                threads=threads,
                progress=_stage(progress, "score", req.source.num_frames),
                chunk_frames=chunk_frames,
                timings=timings,
            )
        inputs = ScoringInputs.prepare(req.source, req.config, req.table, annotations, gripper_dims)
        vac_result = None
        start = time.perf_counter()
        if req.vac is not None:
            from frameskip.visual.pipeline import compute_vac

            vac_result = compute_vac(
                req.source,
                req.table,
                req.vac,
                req.config,
                action_scale=inputs.action_scale,
                progress=_stage(progress, "vac", req.table.num_frames),
            )
            timings.extra["vac"] = time.perf_counter() - start
            start = time.perf_counter()
        result = score_and_prune_batch(
            req.table.actions,
            req.table.lengths,
            req.ratios,
            **inputs.kwargs(req.table),
            vac=None if vac_result is None else vac_result.vac,
            threads=threads,
            progress=_stage(progress, "score", req.table.num_frames),
        )
        timings.score = time.perf_counter() - start
        return write_from_scores(req, inputs, result.scores, vac_result, timings, result.views)


def _stage(progress, stage: str, total: int):
    if progress is None:
        return None
    return lambda done: progress(stage, done, total)


def write_from_scores(
    req: BuildRequest,
    inputs: ScoringInputs,
    scores: FrameScores,
    vac_result,
    timings: BuildTimings,
    views: dict[float, RetainedView] | None = None,
) -> Cache:
    """Prune (unless ``views`` are given) and write a new generation; call under the lock.

    ``vac_result`` (a :class:`frameskip.visual.pipeline.VACResult` or None) supplies the
    manifest's VAC record and failures.
    """
    table, cfg = req.table, req.config
    start = time.perf_counter()
    if views is None:
        views = prune_batch(
            scores.combined,
            table.actions,
            scores.segments,
            req.ratios,
            gripper_dims=inputs.gripper_dims,
            config=cfg,
            action_scale_=inputs.action_scale,
            change=scores.action_change,
            transitions=scores.transitions if inputs.gripper_dims is not None else None,
        )
        timings.score += time.perf_counter() - start
        start = time.perf_counter()
    arrays = {
        "episodes": np.asarray(table.episode_indices, dtype=np.int64),
        "lengths": np.asarray(table.lengths, dtype=np.int64),
        "global_from": np.asarray(table.global_from, dtype=np.int64),
    }
    for name in SCORE_FIELDS:
        arrays[f"scores/{name}"] = np.asarray(
            getattr(scores, name), dtype=array_dtype(f"scores/{name}")
        )
    arrays.update(_ratio_arrays(views, arrays["global_from"]))
    details = req.details if req.details is not None else req.source.fingerprint_details(table)
    manifest = _manifest(req, inputs, details, _achieved_summary(views, table.num_frames))
    manifest["vac"] = vac_manifest(req.vac, vac_result)
    manifest["failures"] = [] if vac_result is None else list(vac_result.failures)
    manifest["timings"] = {"read_s": timings.read, "score_s": timings.score}
    write_generation(req.path, lambda tmp: (manifest, save_arrays(tmp, arrays)))
    timings.write = time.perf_counter() - start
    start = time.perf_counter()
    cache = Cache.load(req.path, verify="headers")
    timings.extra["load"] = time.perf_counter() - start
    cache.timings = timings
    return cache


def _ratio_arrays(views: dict[float, RetainedView], global_from: np.ndarray) -> dict:
    out = {}
    for ratio, view in views.items():
        key = ratio_key(ratio)
        frames = view.indices + np.repeat(global_from, np.diff(view.offsets))
        dtype = np.int32 if frames.size == 0 or frames.max() < 2**31 else np.int64
        out[f"ratios/{key}/frames"] = frames.astype(dtype)
        out[f"ratios/{key}/offsets"] = np.asarray(view.offsets, dtype=np.int64)
        out[f"ratios/{key}/achieved"] = np.asarray(view.achieved, dtype=np.float64)
    return out


# -- reuse and new ratios -------------------------------------------------------------------------


def find_matching(
    path: Path, cfg: FrameSkipConfig, details: dict, ratios, vac: dict | None = None
) -> Cache | None:
    """The verified cache at ``path`` for this dataset and config, with ``ratios`` added from
    its stored scores if missing; None if there is none or it fails verification (it will
    be rebuilt). Raises CacheMismatchError if a valid cache there was built for something
    else. Call under the cache lock."""
    if not (path / POINTER).exists():
        return None
    try:
        cache = Cache.load(path, verify="full")
    except CacheError as err:
        logger.warning("rebuilding %s: %s", path, err)
        return None
    problems = mismatches(cache.manifest, cfg, details, vac or vac_key(None))
    if problems:
        raise CacheMismatchError(
            f"cache {path} was built for something else: "
            + "; ".join(problems)
            + " (pass --force / force=True to rebuild it, or choose another --out)"
        )
    missing = [r for r in ratios if r not in cache.ratios]
    if missing:
        logger.info("cache %s: adding ratios %s from stored scores", path, missing)
        cache = _add_ratios_locked(cache, missing)
    return cache


def add_ratios(path: str | Path, ratios: Sequence[float]) -> Cache:
    """Persist views for ``ratios`` (pruned from stored scores) as a new generation."""
    path = Path(path)
    with locked(path):
        remove_debris(path)
        cache = Cache.load(path, verify="full")
        missing = [r for r in sorted({check_ratio(r) for r in ratios}) if r not in cache.ratios]
        return _add_ratios_locked(cache, missing) if missing else cache


def _add_ratios_locked(cache: Cache, ratios: Sequence[float]) -> Cache:
    views = cache.prune_stored(ratios)
    new_arrays = _ratio_arrays(views, np.asarray(cache.global_from))
    manifest = json.loads(json.dumps(cache.manifest))  # a deep copy of plain JSON
    manifest["ratios"] = sorted(set(manifest["ratios"]) | set(views))
    manifest["achieved"].update(_achieved_summary(views, cache.num_frames))

    def fill(tmp: Path) -> tuple[dict, dict]:
        files = link_files(cache.generation_path, tmp, cache.manifest["files"])
        return manifest, {**files, **save_arrays(tmp, new_arrays)}

    write_generation(cache.path, fill)
    return Cache.load(cache.path, verify="headers")


# -- writing a generation -------------------------------------------------------------------------


def write_generation(
    root: Path,
    fill: Callable[[Path], tuple[dict, dict]],
    prepare: Callable[[Path], None] | None = None,
) -> str:
    """Write a new generation of ``root``, point ``CURRENT`` at it, remove the others.

    ``fill(tmp)`` writes the arrays into the empty temporary folder ``tmp`` and returns the
    manifest (without ``files``) and the ``files`` entries (:func:`describe_file`). The
    manifest is written last, then every file is made read-only (0o444: a generation is
    never written again); nothing is visible to readers before the pointer moves. Call
    under the lock. ``prepare(root)`` creates ``root`` or checks what it holds (default:
    a cache's). Returns the generation's name.
    """
    created = not root.exists()
    (prepare or prepare_root)(root)
    build_id = uuid.uuid4().hex
    name = f"gen-{build_id}"
    try:
        with atomic_directory(root / name) as tmp:
            manifest, files = fill(tmp)
            manifest = {**manifest, "build_id": build_id, "complete": True, "files": files}
            write_json_atomic(tmp / MANIFEST, manifest)
            make_read_only(tmp)
    except BaseException:
        if created:  # a failed first build leaves no trace
            shutil.rmtree(root, ignore_errors=True)
        raise
    write_text_atomic(root / POINTER, name + "\n")
    _remove_other_generations(root, keep=name)
    return name


def save_arrays(tmp: Path, arrays: dict[str, np.ndarray]) -> dict[str, dict]:
    """Save ``arrays`` (names relative, without ``.npy``) under ``tmp``; their entries."""
    files = {}
    for rel, array in arrays.items():
        array = np.asarray(array)
        file = tmp / f"{rel}.npy"
        file.parent.mkdir(parents=True, exist_ok=True)
        save_npy(file, array)
        files[f"{rel}.npy"] = describe_file(file, array.dtype, array.shape)
    return files


def link_files(src: Path, tmp: Path, files: dict[str, dict]) -> dict[str, dict]:
    """Hard-link (or copy) the listed files of generation ``src`` into ``tmp``."""
    for rel in files:
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        _link_or_copy(src / rel, tmp / rel)
    return dict(files)


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def prepare_root(
    root: Path,
    old_format: str = "frameskip-cache/",
    error: type[ValueError] = CacheError,
    what: str = "FrameSkip cache",
) -> None:
    """Create ``root``, or check that it holds nothing but generations (and ``CURRENT``):
    the files of an older layout (a ``manifest.json`` whose format starts with
    ``old_format``) are cleared; anything else is refused (``error`` naming ``what``)."""
    if not root.exists():
        root.mkdir(parents=True)
        return
    if not root.is_dir():
        raise error(f"{root} exists and is not a directory; choose another --out")
    entries = [p for p in root.iterdir() if not p.name.startswith(".")]
    ours = {POINTER} | {p.name for p in entries if GENERATION_RE.match(p.name)}
    foreign = [p for p in entries if p.name not in ours]
    if not foreign:
        return
    if _is_old_format(root, old_format):
        for p in foreign:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        return
    raise error(
        f"{root} exists and is not a {what} (it holds "
        f"{sorted(p.name for p in foreign)[:5]}); choose another --out"
    )


def _is_old_format(root: Path, prefix: str) -> bool:
    try:
        manifest = json.loads((root / MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and str(manifest.get("format", "")).startswith(prefix)


def _remove_other_generations(root: Path, keep: str) -> None:
    """Delete every generation but ``keep`` and the debris of killed writers (under the
    lock). A reader still opening a deleted generation re-reads ``CURRENT``."""
    for p in root.iterdir():
        stale_tmp = p.name.startswith(".") and TMP_MARK in p.name
        if (GENERATION_RE.match(p.name) and p.name != keep) or stale_tmp:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
    remove_temporaries(root)


def remove_debris(root: Path) -> None:
    """Remove temporaries of killed builds and generations ``CURRENT`` does not name
    (call under the lock)."""
    if not root.is_dir():
        remove_temporaries(root)
        return
    try:
        keep = read_pointer(root)
    except CacheError:
        keep = ""
    _remove_other_generations(root, keep)


# -- the manifest ---------------------------------------------------------------------------------


def _check_global_layout(table, name: str) -> None:
    ends = table.global_from + table.lengths
    if np.any(table.global_from[1:] < ends[:-1]):
        i = int(np.argmax(table.global_from[1:] < ends[:-1]))
        raise ValueError(
            f"{name}: episode {int(table.episode_indices[i + 1])} starts at global index "
            f"{int(table.global_from[i + 1])}, inside episode {int(table.episode_indices[i])}; "
            "expected ascending, non-overlapping global index ranges"
        )


def _resolve_prior(cfg: FrameSkipConfig, annotations: Annotations | None, table):
    """The progress prior the config names, fitted to the annotations (checked against the
    dataset's episode lengths) where it needs data."""
    stages = None
    if annotations is not None:
        annotations.check_lengths(
            dict(zip(table.episode_indices.tolist(), table.lengths.tolist())), "the dataset"
        )
        stages = annotations.progress_values()
    return prior_from_config(cfg.importance, stages)


def _achieved_summary(views: dict[float, RetainedView], n_frames: int) -> dict[str, dict]:
    """Per ratio: kept frames, their share of all frames, and per-episode mean/min/max."""
    out = {}
    for ratio, view in views.items():
        a = np.asarray(view.achieved)
        kept = int(view.offsets[-1])
        out[ratio_key(ratio)] = {
            "ratio": ratio,
            "kept_frames": kept,
            "frame_weighted": kept / n_frames,
            "mean": float(a.mean()),
            "min": float(a.min()),
            "max": float(a.max()),
        }
    return out


def _origin_fields(source) -> dict:
    """How the dataset was named (LeRobot repo id, revision, the root given for it) and
    whether the cache holds a selection of its episodes, so that it can be found again."""
    origin = getattr(source, "origin", None)
    selection = getattr(source, "selection", None)
    return {
        "repo_id": None if origin is None else origin.repo_id,
        "revision": None if origin is None else origin.revision,
        "requested_root": None if origin is None or origin.root is None else str(origin.root),
        "subset": selection is not None,
    }


def _manifest(req: BuildRequest, inputs: ScoringInputs, details: dict, achieved: dict) -> dict:
    source, cfg = req.source, req.config
    dims, scale = inputs.gripper_dims, inputs.action_scale
    return {
        "format": CACHE_FORMAT,
        "library_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "config": cfg.to_dict(),
        "config_hash": cfg.hash(),
        "dataset": {
            "name": source.name,
            "format": source.format,
            "root": None if source.root is None else str(Path(source.root).resolve()),
            "split": getattr(source, "split", None),
            "episode_key": source.identity() if hasattr(source, "identity") else None,
            "action_key": source.action_key,
            "fingerprint": fingerprint_from_details(details),
            "details": details,
            "episodes": int(details["episodes"]),
            "frames": int(details["frames"]),
            "fps": None if source.fps is None else float(source.fps),
            "camera_keys": list(source.camera_keys),
            "action_names": None if source.action_names is None else list(source.action_names),
            **_origin_fields(source),
        },
        "gripper_dims": None if dims is None else [int(d) for d in dims],
        "action_scale": None if scale is None else [float(x) for x in scale],
        "tpi_prior": inputs.prior.to_dict(),
        "ratios": req.ratios,
        "achieved": achieved,
    }


__all__ = [
    "DEFAULT_RATIOS",
    "BuildRequest",
    "ScoringInputs",
    "add_ratios",
    "build_cache",
    "default_cache_dir",
    "default_cache_path",
    "find_matching",
    "prepare_root",
    "remove_debris",
    "vac_key",
    "vac_manifest",
    "vac_settings",
    "write_from_scores",
    "write_generation",
]
