"""The multi-ratio cache of compressed views: build once, load memory-mapped, validate.

On disk a cache is one directory (no pickle; plain ``.npy`` arrays and a JSON manifest)::

    manifest.json           format, config (+ hash), dataset fingerprint (+ details),
                            library version, ratios, achieved-ratio summary, failures,
                            TPI prior, VAC source, timings
    episodes.npy            (E,) int64 episode ids, ascending
    lengths.npy             (E,) int64 frames per episode
    global_from.npy         (E,) int64 global index of each episode's frame 0
    scores/<name>.npy       (N,) per-frame combined, action_change (float64), avi, vac, tpi,
                            gripper (float32) and transitions (bool), episodes concatenated
    ratios/<r>/frames.npy   (M,) retained frames as *global* indices, ascending (int32 when
                            every index fits, else int64)
    ratios/<r>/offsets.npy  (E + 1,) int64 delimiting each episode's frames
    ratios/<r>/achieved.npy (E,) float64 achieved ratio |kept| / T

A build writes into a temporary sibling directory and renames it into place (the
manifest is written last), under an exclusive ``flock`` on ``<cache>.lock``: a killed
build leaves no directory that loads, and a second concurrent builder waits, then loads
the finished cache instead of building it again.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frameskip import __version__
from frameskip.annotations import Annotations
from frameskip.api import BatchResult, score_and_prune_batch
from frameskip.config import FrameSkipConfig, resolve_config
from frameskip.cues.avi import action_scale as compute_action_scale
from frameskip.cues.tpi import GaussianPrior, GMMPrior
from frameskip.prune import RetainedView, check_ratio, prune_batch
from frameskip.scoring import FrameScores
from frameskip.segments import Segments, check_finite
from frameskip.sources.base import diff_fingerprint_details, fingerprint_from_details

logger = logging.getLogger(__name__)

CACHE_FORMAT = "frameskip-cache/1"
DEFAULT_RATIOS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0)
SCORE_FIELDS = ("avi", "vac", "tpi", "combined", "action_change", "gripper", "transitions")
DISPLAY_FIELDS = ("avi", "vac", "tpi", "gripper")
"""Stored as float32; ``combined`` and ``action_change`` stay float64, since re-pruning a new
ratio from them must reproduce a fresh build exactly."""


class CacheError(ValueError):
    """A cache is missing, incomplete or corrupt."""


class CacheMismatchError(CacheError):
    """A cache was built for another dataset or another result-affecting configuration."""


def ratio_key(ratio: float) -> str:
    """Directory name of a ratio: ``0.2`` -> ``r0.2``; round-trips through ``float``."""
    return f"r{float(ratio)!r}"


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
    """``<cache dir>/<dataset name>-<hash of its absolute path>/<config hash>[-vac-<hash>]``."""
    if source.root is not None:
        root = Path(source.root).resolve()
        label = f"{root.name}-{hashlib.sha256(str(root).encode()).hexdigest()[:8]}"
    else:
        label = f"{source.format}-{source.fingerprint()[:8]}"
    name = config.hash()
    key = vac_key(vac_settings(vac))
    if key["encoder"] != "off":
        name += "-vac-" + hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:8]
    return default_cache_dir() / label / name


@dataclass
class BuildTimings:
    """Seconds spent per stage of a build."""

    read: float = 0.0
    score: float = 0.0
    write: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def total(self) -> float:
        return self.read + self.score + self.write + sum(self.extra.values())


class Cache:
    """A loaded cache. Arrays are memory-mapped read-only, so DataLoader workers share pages.

    Use :meth:`build` or :meth:`load`; do not construct directly.
    """

    def __init__(self, path: Path, manifest: dict, arrays: dict[str, np.ndarray]):
        self.path = Path(path)
        self.manifest = manifest
        self.episodes: np.ndarray = arrays["episodes"]
        self.lengths: np.ndarray = arrays["lengths"]
        self.global_from: np.ndarray = arrays["global_from"]
        self._scores = {f: arrays[f"scores/{f}"] for f in SCORE_FIELDS}
        # Per ratio: retained frames as global indices (memory-mapped), their per-episode
        # offsets and achieved ratios. Within-episode views are derived only on demand.
        self._frames: dict[float, np.ndarray] = {}
        self._frame_offsets: dict[float, np.ndarray] = {}
        self._achieved: dict[float, np.ndarray] = {}
        self._views: dict[float, RetainedView] = {}
        for ratio in manifest["ratios"]:
            key = ratio_key(ratio)
            self._frames[ratio] = arrays[f"ratios/{key}/frames"]
            self._frame_offsets[ratio] = arrays[f"ratios/{key}/offsets"]
            self._achieved[ratio] = arrays[f"ratios/{key}/achieved"]
        self._offsets = np.zeros(self.lengths.size + 1, dtype=np.int64)
        np.cumsum(self.lengths, out=self._offsets[1:])

    def __getstate__(self) -> dict:
        # Pickle by path: a spawned DataLoader worker maps the files again instead of
        # receiving copies of every array.
        return {"path": str(self.path), "manifest": self.manifest}

    def __setstate__(self, state: dict) -> None:
        loaded = Cache.load(state["path"])
        if loaded.manifest.get("build_id") != state["manifest"].get("build_id"):
            raise CacheError(f"cache {state['path']} was rebuilt since this object was pickled")
        self.__dict__.update(loaded.__dict__)

    # -- facts --------------------------------------------------------------------------------
    @property
    def ratios(self) -> list[float]:
        """Ratios with precomputed views (ascending); others via :meth:`with_ratios`."""
        return sorted(self._frames)

    @property
    def config(self) -> FrameSkipConfig:
        return FrameSkipConfig.from_dict(self.manifest["config"])

    @property
    def config_hash(self) -> str:
        return self.manifest["config_hash"]

    @property
    def fingerprint(self) -> str:
        return self.manifest["dataset"]["fingerprint"]

    @property
    def num_frames(self) -> int:
        return int(self._offsets[-1])

    @property
    def failures(self) -> list[dict]:
        return list(self.manifest.get("failures", []))

    def __repr__(self) -> str:
        return (
            f"<Cache {str(self.path)!r} episodes={self.episodes.size} frames={self.num_frames} "
            f"ratios={self.ratios} config={self.config_hash}>"
        )

    # -- lookups ------------------------------------------------------------------------------
    def position(self, episode_index: int) -> int:
        """Row of ``episode_index`` in the cache; KeyError if the cache does not hold it."""
        pos = int(np.searchsorted(self.episodes, episode_index))
        if pos >= self.episodes.size or self.episodes[pos] != episode_index:
            raise KeyError(f"episode {episode_index} is not in the cache {self.path}")
        return pos

    def view(self, ratio: float) -> RetainedView:
        """The view at ``ratio`` with within-episode indices (built on first use, (M,) int64);
        KeyError naming the cached ratios."""
        ratio = self._check_cached(ratio)
        if ratio not in self._views:
            offsets = np.asarray(self._frame_offsets[ratio])
            local = np.asarray(self._frames[ratio], dtype=np.int64) - np.repeat(
                np.asarray(self.global_from), np.diff(offsets)
            )
            self._views[ratio] = RetainedView(
                ratio=ratio, indices=local, offsets=offsets, achieved=self._achieved[ratio]
            )
        return self._views[ratio]

    def _check_cached(self, ratio: float) -> float:
        ratio = check_ratio(ratio)
        if ratio not in self._frames:
            raise KeyError(
                f"ratio {ratio} is not in the cache {self.path}; cached ratios: {self.ratios} "
                "(use Cache.with_ratios or `frameskip score --ratios` to add it)"
            )
        return ratio

    def retained(self, episode_index: int, ratio: float) -> np.ndarray:
        """Sorted retained timesteps (within the episode) at ``ratio``: (K,) int64."""
        ratio = self._check_cached(ratio)
        pos = self.position(episode_index)
        offsets = self._frame_offsets[ratio]
        frames = self._frames[ratio][int(offsets[pos]) : int(offsets[pos + 1])]
        return np.asarray(frames, dtype=np.int64) - int(self.global_from[pos])

    def scores(self, episode_index: int) -> FrameScores:
        """Stored per-frame scores of one episode (arrays of length T)."""
        pos = self.position(episode_index)
        lo, hi = int(self._offsets[pos]), int(self._offsets[pos + 1])
        one = Segments.from_lengths([hi - lo], [episode_index])
        return FrameScores(segments=one, **{f: self._scores[f][lo:hi] for f in SCORE_FIELDS})

    def all_scores(self) -> dict[str, np.ndarray]:
        """The flat per-frame score arrays (memory-mapped), episodes concatenated."""
        return dict(self._scores)

    def remap_global(self, global_index, ratio: float):
        """Map dataset global indices to the global index of the frame the view trains on.

        The first retained frame of the same episode at or after the index, else that
        episode's last retained frame. Vectorised over arrays; raises IndexError for an
        index outside every episode.
        """
        ratio = self._check_cached(ratio)
        g = np.asarray(global_index, dtype=np.int64)
        pos = np.searchsorted(self.global_from, g, side="right") - 1
        valid = (pos >= 0) & (
            g < self.global_from[np.maximum(pos, 0)] + self.lengths[np.maximum(pos, 0)]
        )
        if not np.all(valid):
            bad = int(np.ravel(g)[np.argmin(np.ravel(valid))])
            raise IndexError(f"global index {bad} is not in any episode of the cache {self.path}")
        if ratio == 1.0:
            return int(g) if g.ndim == 0 else g.copy()
        frames = self._frames[ratio]
        ends = self._frame_offsets[ratio][pos + 1] - 1
        # Same dtype as the (memory-mapped) frames, or searchsorted converts them all.
        query = g if frames.dtype == g.dtype else g.astype(frames.dtype)
        hit = np.minimum(np.searchsorted(frames, query, side="left"), ends)
        out = np.asarray(frames[hit], dtype=np.int64)
        return int(out) if out.ndim == 0 else out

    # -- more ratios from stored scores -------------------------------------------------------
    def with_ratios(self, ratios: Sequence[float], *, persist: bool = False) -> Cache:
        """Add views for ``ratios`` by pruning the stored scores (no cue is recomputed).

        With ``persist`` the new views are written into the cache directory atomically.
        """
        new = sorted({check_ratio(r) for r in ratios} - set(self._frames))
        if not new:
            return self
        if persist:
            with _locked(self.path):
                _add_ratios_locked(self, new)
            return Cache.load(self.path)
        for ratio, view in _prune_stored(self, new).items():
            self._views[ratio] = view
            self._frames[ratio] = view.indices + np.repeat(self.global_from, np.diff(view.offsets))
            self._frame_offsets[ratio] = view.offsets
            self._achieved[ratio] = view.achieved
        self.manifest = {**self.manifest, "ratios": self.ratios}
        return self

    # -- compatibility ------------------------------------------------------------------------
    def check_compatible(self, source=None, config: FrameSkipConfig | None = None) -> None:
        """Raise CacheMismatchError naming what differs from ``source`` / ``config``."""
        details = source.fingerprint_details() if source is not None else None
        problems = _mismatches(self.manifest, config, details)
        if problems:
            raise CacheMismatchError(
                f"cache {self.path} does not match: "
                + "; ".join(problems)
                + " (rebuild with `frameskip score --force`)"
            )

    # -- entry points -------------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        path: str | Path,
        *,
        source=None,
        config: FrameSkipConfig | str | None = None,
        ratios: Sequence[float] | None = None,
    ) -> Cache:
        """Open a cache (memory-mapped). With ``source`` / ``config`` it must match them;
        with ``ratios`` each must be cached (KeyError otherwise)."""
        path = Path(path)
        manifest = _read_manifest(path)
        arrays = {}
        names = ["episodes", "lengths", "global_from"] + [f"scores/{f}" for f in SCORE_FIELDS]
        for ratio in manifest["ratios"]:
            names += [f"ratios/{ratio_key(ratio)}/{n}" for n in ("frames", "offsets", "achieved")]
        for name in names:
            file = path / f"{name}.npy"
            try:
                arrays[name] = np.load(file, mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError) as err:
                raise CacheError(
                    f"cache {path} is corrupt: cannot read {file.name} ({err})"
                ) from None
        n_eps, n_frames = manifest["dataset"]["episodes"], manifest["dataset"]["frames"]
        for name, arr in arrays.items():
            expect = n_frames if name.startswith("scores/") else n_eps
            if name.startswith("ratios/"):
                expect = {"offsets": n_eps + 1, "achieved": n_eps}.get(
                    name.rsplit("/", 1)[1], arr.shape[0]
                )
            if arr.ndim != 1 or arr.shape[0] != expect:
                raise CacheError(
                    f"cache {path} is corrupt: {name}.npy has shape {arr.shape}, "
                    f"expected ({expect},)"
                )
        cache = cls(path, manifest, arrays)
        if source is not None or config is not None:
            cache.check_compatible(source, None if config is None else resolve_config(config))
        for ratio in ratios or ():
            cache.view(ratio)
        return cache

    @classmethod
    def build(
        cls,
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
        table=None,
        scores: FrameScores | None = None,
        vac_result=None,
    ) -> Cache:
        """Score ``source`` and write the cache (or load it if an up-to-date one exists).

        Args:
            source: a :class:`frameskip.sources.TrajectorySource` or a dataset path.
            ratios: the superset of ratios to precompute (1.0 is always added).
            out: cache directory (default :func:`default_cache_path`).
            force: rebuild even if a matching cache exists.
            annotations: stage annotations; required when ``tpi_prior`` is ``gmm``.
            gripper_dims: override the source's gripper dimensions.
            progress: ``progress(stage, done, total)`` callback (frames; stages ``vac``,
                ``score``).
            vac: VAC from the dataset's frames: an encoder name (``"dinov2"``, ``"pixels"``,
                ``"column:NAME"``) or a :class:`frameskip.visual.pipeline.VACSettings`;
                None leaves VAC uniform. Frames that cannot be decoded are recorded as
                failures (their episode's VAC is constant) unless the settings are strict.
            table, scores, vac_result: the source's action table, its scores and the VAC
                outcome when already computed (the distributed build passes merged shards).
        A matching cache that lacks some of ``ratios`` gets them from its stored scores.
        """
        from frameskip.sources import open_source

        cfg = resolve_config(config)
        source = open_source(source)
        ratios = sorted({check_ratio(r) for r in ratios} | {1.0})
        vac = vac_settings(vac)
        path = Path(out) if out is not None else default_cache_path(source, cfg, vac)
        timings = BuildTimings()

        start = time.perf_counter()
        if table is None:
            table = source.read_actions()
        details = source.fingerprint_details(table)
        timings.read = time.perf_counter() - start

        with _locked(path):
            if not force:
                existing = find_matching(path, cfg, details, ratios, vac_key(vac))
                if existing is not None:
                    return existing
            _remove_stale_temporaries(path)
            start = time.perf_counter()
            inputs = ScoringInputs.prepare(source, cfg, table, annotations, gripper_dims)
            timings.extra["prepare"] = time.perf_counter() - start

            start = time.perf_counter()
            if scores is None and vac is not None and vac_result is None:
                from frameskip.visual.pipeline import compute_vac

                report = None
                if progress:
                    report = lambda done: progress("vac", done, table.num_frames)  # noqa: E731
                vac_result = compute_vac(
                    source, table, vac, cfg, action_scale=inputs.action_scale, progress=report
                )
                timings.extra["vac"] = time.perf_counter() - start
                start = time.perf_counter()
            if scores is None:
                report = None
                if progress:
                    report = lambda done: progress("score", done, table.num_frames)  # noqa: E731
                result = score_and_prune_batch(
                    table.actions,
                    table.lengths,
                    ratios,
                    **inputs.kwargs(table),
                    vac=None if vac_result is None else vac_result.vac,
                    threads=threads,
                    progress=report,
                )
            else:
                views = prune_batch(
                    scores.combined,
                    table.actions,
                    scores.segments,
                    ratios,
                    gripper_dims=inputs.gripper_dims,
                    config=cfg,
                    action_scale_=inputs.action_scale,
                    change=scores.action_change,
                    transitions=scores.transitions if inputs.gripper_dims is not None else None,
                )
                result = BatchResult(scores=scores, views=views)
            timings.score = time.perf_counter() - start

            start = time.perf_counter()
            manifest = _manifest(source, cfg, details, table, ratios, result, inputs)
            manifest["vac"] = vac_manifest(vac, vac_result)
            manifest["failures"] = [] if vac_result is None else list(vac_result.failures)
            _write_cache(path, table, result, manifest, timings)
            timings.write = time.perf_counter() - start
        start = time.perf_counter()
        cache = cls.load(path)
        timings.extra["load"] = time.perf_counter() - start
        cache.timings = timings
        return cache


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


def find_matching(
    path: Path, cfg: FrameSkipConfig, details: dict, ratios, vac: dict | None = None
) -> Cache | None:
    """The valid cache at ``path`` for this dataset and config, with ``ratios`` added from
    its stored scores if missing; None if there is none (or it is unreadable). Raises
    CacheMismatchError if a valid cache there was built for something else. Call under
    the cache lock."""
    if not (path / "manifest.json").exists():
        return None
    existing = _try_load_matching(path, cfg, details, vac or vac_key(None))
    if existing is None:
        return None
    missing = sorted(set(ratios) - set(existing.ratios))
    if missing:
        logger.info("cache %s: adding ratios %s from stored scores", path, missing)
        _add_ratios_locked(existing, missing)
        existing = Cache.load(path)
    return existing


# -- building blocks ------------------------------------------------------------------------------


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
    if cfg.importance.tpi_prior == "gmm":
        if annotations is None:
            raise ValueError(
                "importance.tpi_prior is 'gmm' but no stage annotations were given "
                "(--annotations FILE; `frameskip annotate` proposes them)"
            )
        annotations.check_lengths(
            dict(zip(table.episode_indices.tolist(), table.lengths.tolist())), "the dataset"
        )
        return annotations.fit_prior(cfg.importance.gmm_components, cfg.importance.gmm_seed)
    return GaussianPrior(sigma2=cfg.importance.tpi_sigma2)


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


def _manifest(source, cfg, details, table, ratios, result, inputs: ScoringInputs) -> dict:
    prior, dims, scale = inputs.prior, inputs.gripper_dims, inputs.action_scale
    summary = _achieved_summary(result.views, table.num_frames)
    return {
        "format": CACHE_FORMAT,
        "complete": True,
        "library_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "build_id": uuid.uuid4().hex,
        "config": cfg.to_dict(),
        "config_hash": cfg.hash(),
        "dataset": {
            "name": source.name,
            "format": source.format,
            "root": None if source.root is None else str(source.root),
            "action_key": source.action_key,
            "fingerprint": fingerprint_from_details(details),
            "details": details,
            "episodes": table.num_episodes,
            "frames": table.num_frames,
            "fps": source.fps,
            "camera_keys": list(source.camera_keys),
            "action_names": None if source.action_names is None else list(source.action_names),
        },
        "gripper_dims": None if dims is None else [int(d) for d in dims],
        "action_scale": None if scale is None else [float(x) for x in scale],
        "tpi_prior": prior.to_dict(),
        "ratios": ratios,
        "achieved": summary,
    }


def _write_cache(path: Path, table, result, manifest: dict, timings: BuildTimings) -> None:
    """Write into a temporary sibling, then rename into place (replacing an old cache)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        _save(tmp / "episodes.npy", table.episode_indices.astype(np.int64))
        _save(tmp / "lengths.npy", table.lengths.astype(np.int64))
        _save(tmp / "global_from.npy", table.global_from.astype(np.int64))
        (tmp / "scores").mkdir()
        for name in SCORE_FIELDS:
            values = getattr(result.scores, name)
            if name in DISPLAY_FIELDS:  # for reports only: float32 halves their size
                values = np.asarray(values, dtype=np.float32)
            _save(tmp / "scores" / f"{name}.npy", values)
        _add_ratio_dirs(tmp, result.views, table.global_from)
        manifest = {**manifest, "timings": {"read_s": timings.read, "score_s": timings.score}}
        _write_json_atomic(tmp / "manifest.json", manifest)
        _fsync_dir(tmp)
        if path.exists():
            old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
            os.rename(path, old)
            os.rename(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, path)
        _fsync_dir(path.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _add_ratio_dirs(root: Path, views, global_from) -> None:
    for ratio, view in views.items():
        d = root / "ratios" / ratio_key(ratio)
        tmp = d.parent / f".{d.name}.tmp-{uuid.uuid4().hex[:8]}"
        tmp.mkdir(parents=True)
        frames = view.indices + np.repeat(np.asarray(global_from), np.diff(view.offsets))
        dtype = np.int32 if frames.size == 0 or frames.max() < 2**31 else np.int64
        _save(tmp / "frames.npy", frames.astype(dtype))
        _save(tmp / "offsets.npy", np.asarray(view.offsets, dtype=np.int64))
        _save(tmp / "achieved.npy", np.asarray(view.achieved, dtype=np.float64))
        if d.exists():
            shutil.rmtree(d)
        os.rename(tmp, d)


def _prune_stored(cache: Cache, ratios: Sequence[float]) -> dict[float, RetainedView]:
    """Views for ``ratios`` from the cache's stored scores (no cue is recomputed)."""
    return prune_batch(
        np.asarray(cache._scores["combined"]),
        None,
        Segments.from_lengths(cache.lengths, cache.episodes),
        ratios,
        config=cache.config,
        change=np.asarray(cache._scores["action_change"]),
        transitions=np.asarray(cache._scores["transitions"]),
    )


def _add_ratios_locked(cache: Cache, ratios: Sequence[float]) -> None:
    """Write views for ``ratios`` into the cache directory (call under the cache lock)."""
    views = _prune_stored(cache, ratios)
    _add_ratio_dirs(cache.path, views, cache.global_from)
    manifest = json.loads((cache.path / "manifest.json").read_text())
    manifest["ratios"] = sorted(set(manifest["ratios"]) | set(ratios))
    manifest["achieved"].update(_achieved_summary(views, cache.num_frames))
    _write_json_atomic(cache.path / "manifest.json", manifest)


def _save(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as fh:
        np.save(fh, np.ascontiguousarray(array), allow_pickle=False)
        fh.flush()
        os.fsync(fh.fileno())


def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    with open(tmp, "w") as fh:
        json.dump(data, fh, indent=2, sort_keys=True)
        fh.write("\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _remove_stale_temporaries(path: Path) -> None:
    """Called under the lock: any temporary sibling belongs to a build that died."""
    if not path.parent.exists():
        return
    for stale in path.parent.glob(f".{path.name}.tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    for stale in path.parent.glob(f".{path.name}.old-*"):
        shutil.rmtree(stale, ignore_errors=True)


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """Exclusive advisory lock on ``<path>.lock``; the kernel releases it if we die."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = path.parent / f"{path.name}.lock"
    with open(lock, "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def _read_manifest(path: Path) -> dict:
    file = path / "manifest.json"
    if not path.is_dir():
        raise CacheError(
            f"no cache at {path} (build it with `frameskip score DATASET --out {path}`)"
        )
    if not file.is_file():
        raise CacheError(f"cache {path} is incomplete: manifest.json is missing")
    try:
        manifest = json.loads(file.read_text())
    except json.JSONDecodeError as err:
        raise CacheError(f"cache {path} is corrupt: manifest.json is not JSON ({err})") from None
    if manifest.get("format") != CACHE_FORMAT or not manifest.get("complete"):
        raise CacheError(
            f"cache {path} has format {manifest.get('format')!r}; expected {CACHE_FORMAT!r}"
        )
    return manifest


def _try_load_matching(path: Path, cfg: FrameSkipConfig, details: dict, vac: dict) -> Cache | None:
    """Load the cache at ``path`` if it is valid and matches; raise if it is valid but for
    another dataset or config; None if it is unreadable (it will be rebuilt)."""
    try:
        cache = Cache.load(path)
    except CacheError as err:
        logger.warning("rebuilding %s: %s", path, err)
        return None
    problems = _mismatches(cache.manifest, cfg, details, vac)
    if problems:
        raise CacheMismatchError(
            f"cache {path} was built for something else: "
            + "; ".join(problems)
            + " (pass --force / force=True to rebuild it, or choose another --out)"
        )
    return cache


def _mismatches(manifest: dict, cfg=None, details: dict | None = None, vac=None) -> list[str]:
    """What differs between a cache's manifest and a config, dataset details and VAC key
    (each checked only when given)."""
    problems = [] if cfg is None else _config_differences(manifest["config"], cfg)
    if vac is not None:
        stored = manifest.get("vac", {}).get("key", vac_key(None))
        if stored != vac:
            problems.append(f"VAC source: cache has {stored}, asked {vac}")
    if (
        details is not None
        and fingerprint_from_details(details) != manifest["dataset"]["fingerprint"]
    ):
        diffs = diff_fingerprint_details(manifest["dataset"]["details"], details)
        problems += [f"dataset: {d}" for d in diffs] or ["dataset fingerprint differs"]
    return problems


def _config_differences(stored: dict, cfg: FrameSkipConfig) -> list[str]:
    old = FrameSkipConfig.from_dict(stored)
    if old.hash() == cfg.hash():
        return []
    out = []
    for section in ("importance", "pruning"):
        a, b = getattr(old, section), getattr(cfg, section)
        for name in a.__dataclass_fields__:
            if getattr(a, name) != getattr(b, name):
                out.append(
                    f"config {section}.{name}: cache has {getattr(a, name)!r}, "
                    f"asked {getattr(b, name)!r}"
                )
    return out or [f"config hash {old.hash()} != {cfg.hash()}"]


def describe(manifest: dict[str, Any]) -> dict[str, Any]:
    """A compact summary of a manifest for display."""
    return {
        "dataset": manifest["dataset"]["name"],
        "episodes": manifest["dataset"]["episodes"],
        "frames": manifest["dataset"]["frames"],
        "preset": manifest["config"]["preset"],
        "config_hash": manifest["config_hash"],
        "ratios": manifest["ratios"],
        "failures": len(manifest.get("failures", [])),
    }


__all__ = [
    "CACHE_FORMAT",
    "DEFAULT_RATIOS",
    "Cache",
    "CacheError",
    "CacheMismatchError",
    "GMMPrior",
    "default_cache_dir",
    "default_cache_path",
    "describe",
]
