"""The retained-frame store: the camera frames pruned batches can load, decoded once.

A pruned batch (ratio r < 1) only ever loads retained frames, plus the frames their camera
``delta_timestamps`` reach. :func:`build_store` decodes exactly those frames, once, with
LeRobot's own video decoder (``lerobot.datasets.video_utils``, the dataset's backend,
uint8 output), into one memory-mapped uint8 array per camera. ``FrameSkipDataset(...,
frames=STORE)`` then answers the video queries of pruned items from the store
(:class:`StoreServer`); everything else in the item (actions, padding, transforms, task)
is still LeRobot's own code, so items are equal to the base's.

One module: the on-disk format, the build and the lookup are small and change together.
Building and serving need ``lerobot`` (and torch); ``import frameskip`` does not load it.

A store directory (default ``<cache>.frames-r<ratio>`` beside the cache) is written into a
temporary sibling under a lock and renamed into place (``frameskip.fileio``), so a killed
build leaves only a temporary that never loads and the next build removes::

    manifest.json        format, ratio, delta indices, size, cameras and shapes, fingerprint
    episodes.npy         (E,) int64 episode indices, ascending; global_from.npy (E,) int64
    positions.npy        (N,) int64 cache-global index of each stored frame, ascending
    timestamps.npy       (N,) float64 the dataset's ``timestamp`` value of each stored frame
    cameras/<key>.npy    (N, C, H, W) uint8: what LeRobot's decoder returns with
                         ``return_uint8=True`` (resized, shorter side ``size``, if given)

The fingerprint names the dataset (the cache's action fingerprint and every video file's
size), the cache (config hash and a hash of the retained frames at the ratio) and the
decoder (backend, tolerance, library versions, size); a dataset that differs is refused
with the differing entries.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.fileio import (
    atomic_directory,
    locked,
    remove_temporaries,
    save_npy,
    write_json_atomic,
)

STORE_FORMAT = "frameskip-frames/1"
DEFAULT_CHUNK = 64  # frames decoded per call (bounds the decoder's memory)


class StoreError(ValueError):
    """A frame store is missing, incomplete or malformed."""


class StoreMismatchError(StoreError):
    """A frame store was built for another dataset, cache or decoder."""


def default_store_path(cache, ratio: float) -> Path:
    """``<cache>.frames-r<ratio>`` beside the cache directory."""
    return Path(cache.path).parent / f"{Path(cache.path).name}.frames-r{ratio:g}"


def stores_of(cache) -> list[Path]:
    """Store directories beside ``cache`` (loadable or not), sorted."""
    path = Path(cache.path)
    return sorted(p for p in path.parent.glob(f"{path.name}.frames-*") if p.is_dir())


# -- which frames -------------------------------------------------------------------------------


def needed_frames(retained: np.ndarray, length: int, delta_indices: Sequence[int]) -> np.ndarray:
    """Timesteps a pruned item can load: ``clip(k + d, 0, length - 1)`` for every retained k
    and offset d (LeRobot clamps delta queries to the episode), sorted, unique."""
    kept = np.asarray(retained, dtype=np.int64)
    offsets = np.asarray(list(delta_indices), dtype=np.int64)
    return np.unique(np.clip(kept[:, None] + offsets[None, :], 0, length - 1))


def delta_indices_of(delta_timestamps: dict | None, camera: str, fps: float) -> list[int]:
    """The frame offsets a LeRobot ``delta_timestamps`` entry gives ``camera`` ([0] if none)."""
    if not delta_timestamps or camera not in delta_timestamps:
        return [0]
    return sorted({round(d * fps) for d in delta_timestamps[camera]})


# -- fingerprint ----------------------------------------------------------------------------------


def _retained_hash(cache, ratio: float) -> str:
    view = cache.view(ratio)
    digest = hashlib.sha256(np.ascontiguousarray(view.indices, dtype=np.int64).tobytes())
    digest.update(np.ascontiguousarray(view.offsets, dtype=np.int64).tobytes())
    return digest.hexdigest()[:16]


def _versions() -> dict[str, str | None]:
    from importlib.metadata import PackageNotFoundError, version

    out: dict[str, str | None] = {}
    for name in ("lerobot", "torchcodec", "av"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = None
    return out


def fingerprint(dataset, cache, ratio: float, cameras: Sequence[str], size: int | None) -> dict:
    """What a store depends on, for ``dataset`` (a LeRobotDataset) and ``cache``."""
    meta = dataset.meta
    videos = {}
    for key in cameras:
        files = sorted(
            {str(meta.get_video_file_path(int(ep), key)) for ep in range(meta.total_episodes)}
        )
        videos[key] = [[f, (Path(dataset.root) / f).stat().st_size] for f in files]
    return {
        "dataset": {"fingerprint": cache.fingerprint, "fps": float(meta.fps), "videos": videos},
        "cache": {"config_hash": cache.config_hash, "retained": _retained_hash(cache, ratio)},
        "decoder": {
            "backend": dataset._video_backend,  # noqa: SLF001 - LeRobot keeps it private
            "tolerance_s": float(dataset.tolerance_s),
            "size": size,
            "versions": _versions(),
        },
    }


def _differences(stored: Any, current: Any, where: str = "") -> list[str]:
    if isinstance(stored, dict) and isinstance(current, dict):
        out = []
        for key in sorted(set(stored) | set(current)):
            out += _differences(stored.get(key), current.get(key), f"{where}{key}.")
        return out
    if stored != current:
        shown = [
            json.dumps(v) if not isinstance(v, list) or len(v) < 4 else "..."
            for v in (stored, current)
        ]
        return [f"{where.rstrip('.')}: store {shown[0]}, now {shown[1]}"]
    return []


# -- the store ------------------------------------------------------------------------------------


@dataclass
class FrameStore:
    """A loaded store; camera arrays are memory-mapped read-only (workers share pages).

    Pickles by path, so DataLoader workers map the files again.
    """

    path: Path
    manifest: dict
    episodes: np.ndarray
    global_from: np.ndarray
    positions: np.ndarray
    timestamps: np.ndarray

    @classmethod
    def load(cls, path: str | Path) -> FrameStore:
        """Open a store; StoreError naming the file when it is missing or malformed."""
        path = Path(path)
        manifest_path = path / "manifest.json"
        if not manifest_path.is_file():
            raise StoreError(
                f"{path} is not a frame store (no manifest.json; see `frameskip materialize`)"
            )
        try:
            manifest = json.loads(manifest_path.read_text())
        except (OSError, ValueError) as err:
            raise StoreError(f"{manifest_path}: unreadable manifest ({err})") from None
        if not isinstance(manifest, dict) or manifest.get("format") != STORE_FORMAT:
            raise StoreError(f"{manifest_path}: not a {STORE_FORMAT} manifest")
        for key in ("ratio", "cameras", "frames", "fingerprint", "delta_indices"):
            if key not in manifest:
                raise StoreError(f"{manifest_path}: the manifest has no {key!r}")
        arrays = {}
        for name in ("episodes", "global_from", "positions", "timestamps"):
            arrays[name] = _load_array(path / f"{name}.npy")
        n = int(manifest["frames"])
        if arrays["positions"].shape != (n,) or arrays["timestamps"].shape != (n,):
            raise StoreError(f"{path}: positions/timestamps do not hold {n} frames")
        if arrays["episodes"].shape != arrays["global_from"].shape:
            raise StoreError(f"{path}: episodes.npy and global_from.npy differ in length")
        if n > 1 and not np.all(np.diff(arrays["positions"]) > 0):
            raise StoreError(f"{path}/positions.npy: not strictly ascending")
        store = cls(path=path, manifest=manifest, **arrays)
        for key, shape in manifest["cameras"].items():
            array = store.camera(key)
            if array.dtype != np.uint8 or list(array.shape) != [n, *shape]:
                raise StoreError(
                    f"{path}: camera {key!r} holds {array.dtype}{list(array.shape)}, "
                    f"the manifest says uint8{[n, *shape]}"
                )
        return store

    @property
    def ratio(self) -> float:
        return float(self.manifest["ratio"])

    @property
    def cameras(self) -> list[str]:
        return list(self.manifest["cameras"])

    @property
    def size(self) -> int | None:
        return self.manifest.get("size")

    def camera(self, key: str) -> np.ndarray:
        """(N, C, H, W) uint8, memory-mapped (a plain ndarray view of the map: indexing it
        skips ``np.memmap``'s per-call Python overhead)."""
        cache = self.__dict__.setdefault("_arrays", {})
        if key not in cache:
            if key not in self.manifest["cameras"]:
                raise KeyError(f"camera {key!r} is not in the store {self.path} ({self.cameras})")
            cache[key] = _load_array(self.path / "cameras" / f"{key}.npy").view(np.ndarray)
        return cache[key]

    def bytes(self) -> int:
        """Bytes on disk."""
        return sum(f.stat().st_size for f in self.path.rglob("*") if f.is_file())

    def slots(
        self, episode: int, timesteps: np.ndarray, timestamps: Sequence[float]
    ) -> np.ndarray | None:
        """Rows of ``episode``'s frames at ``timesteps`` (whose dataset timestamps must be
        ``timestamps``), or None when any of them is not stored."""
        row = int(np.searchsorted(self.episodes, episode))
        if row >= self.episodes.size or self.episodes[row] != episode:
            return None
        wanted = int(self.global_from[row]) + np.asarray(timesteps, dtype=np.int64)
        slots = np.searchsorted(self.positions, wanted)
        if np.any(slots >= self.positions.size):
            return None
        if not np.array_equal(self.positions[slots], wanted):
            return None
        if not np.array_equal(self.timestamps[slots], np.asarray(timestamps, dtype=np.float64)):
            return None
        return slots

    def __getstate__(self) -> dict:
        return {"path": str(self.path), "build_id": self.manifest.get("build_id")}

    def __setstate__(self, state: dict) -> None:
        loaded = FrameStore.load(state["path"])
        if loaded.manifest.get("build_id") != state["build_id"]:
            raise StoreError(f"frame store {state['path']} was rebuilt since it was pickled")
        self.__dict__.update(loaded.__dict__)


def _load_array(path: Path) -> np.ndarray:
    if not path.is_file():
        raise StoreError(f"{path} is missing (an incomplete frame store?)")
    try:
        return np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError) as err:
        raise StoreError(f"{path}: unreadable ({err})") from None


# -- decoding ------------------------------------------------------------------------------------


def resize(frames, size: int):
    """(S, C, H, W) uint8 -> uint8 with the shorter side ``size`` (bilinear, antialiased)."""
    import torch

    h, w = frames.shape[-2:]
    if min(h, w) == size:
        return frames
    scale = size / min(h, w)
    shape = (max(1, round(h * scale)), max(1, round(w * scale)))
    out = torch.nn.functional.interpolate(
        frames.float(), size=shape, mode="bilinear", antialias=True, align_corners=False
    )
    return out.round_().clamp_(0, 255).to(torch.uint8)


class _Decoder:
    """LeRobot's decoder for one dataset, with its own torchcodec decoder cache (the
    module-wide one must not be opened in a process that later forks workers)."""

    def __init__(self, dataset) -> None:
        from lerobot.datasets import video_utils

        self.video_utils = video_utils
        self.dataset = dataset
        self.backend = dataset._video_backend  # noqa: SLF001
        self.cache = video_utils.VideoDecoderCache() if self.backend == "torchcodec" else None

    def __call__(
        self, episode: int, key: str, timestamps: Sequence[float], return_uint8: bool = True
    ):
        """(S, C, H, W) frames at episode-relative ``timestamps``, as the base decodes them
        (``from_timestamp`` + timestamp, the dataset's tolerance): uint8, or float32 in
        [0, 1] with ``return_uint8=False``."""
        meta, vu = self.dataset.meta, self.video_utils
        start = meta.episodes[episode][f"videos/{key}/from_timestamp"]
        shifted = [start + ts for ts in timestamps]
        path = Path(self.dataset.root) / meta.get_video_file_path(episode, key)
        tol = self.dataset.tolerance_s
        if self.cache is not None:
            return vu.decode_video_frames_torchcodec(
                path, shifted, tol, decoder_cache=self.cache, return_uint8=return_uint8
            )
        return vu.decode_video_frames(path, shifted, tol, self.backend, return_uint8=return_uint8)

    def close(self) -> None:
        if self.cache is not None:
            self.cache.clear()


# -- build ----------------------------------------------------------------------------------------


@dataclass
class BuildReport:
    """What :func:`build_store` did: frames held of all, bytes on disk, seconds (0 if an
    up-to-date store was kept), and the bytes all frames of its cameras would take decoded."""

    path: Path
    frames: int
    total_frames: int
    bytes: int
    seconds: float
    rebuilt: bool
    cameras: list[str]
    full_bytes: int

    @classmethod
    def of(cls, store: FrameStore, seconds: float, rebuilt: bool) -> BuildReport:
        m = store.manifest
        total = int(m["total_frames"])
        per_frame = sum(int(np.prod(shape)) for shape in m["cameras"].values())
        return cls(
            store.path,
            int(m["frames"]),
            total,
            store.bytes(),
            seconds,
            rebuilt,
            store.cameras,
            total * per_frame,
        )


def build_store(
    cache,
    ratio: float,
    *,
    dataset=None,
    cameras: Sequence[str] | None = None,
    delta_indices: Sequence[int] = (0,),
    size: int | None = None,
    out: str | Path | None = None,
    force: bool = False,
    chunk: int = DEFAULT_CHUNK,
    progress=None,
) -> BuildReport:
    """Decode the frames pruned batches at ``ratio`` can load into a store.

    Args:
        cache: the :class:`frameskip.Cache` (its ratio ``ratio`` must be cached).
        dataset: a LeRobotDataset of the cache's dataset (default: opened from the cache's
            recorded root); its video backend and tolerance are the decoder settings.
        cameras: video keys (default: every video key of the dataset).
        delta_indices: frame offsets the cameras' ``delta_timestamps`` reach (e.g. [-1, 0]).
        size: store frames resized (shorter side, pixels); None keeps the decoded size.
        out: the store directory (default :func:`default_store_path`).
        force: rebuild even if an up-to-date store exists (one that differs is always
            refused unless ``force``).
        progress: called with (episodes done, episodes) after every episode.

    Returns a :class:`BuildReport`; an existing store matching every setting is kept.
    """
    ratio = cache.resolve_ratio(ratio)  # within 1e-6; KeyError naming the cached ratios
    if size is not None and (isinstance(size, bool) or int(size) < 1):
        raise ValueError(f"size must be a positive number of pixels, got {size!r}")
    offsets = sorted({int(d) for d in delta_indices})
    if not offsets:
        raise ValueError("delta_indices must hold at least one offset (0: the frame itself)")
    dataset = dataset if dataset is not None else open_lerobot(cache)
    videos = list(dataset.meta.video_keys)
    cameras = list(cameras) if cameras else videos
    for key in cameras:
        if key not in videos:
            raise ValueError(
                f"{dataset.root}: {key!r} is not a video key of the dataset "
                f"(video keys: {', '.join(videos) or 'none'})"
            )
    out = Path(out) if out is not None else default_store_path(cache, ratio)
    settings = {
        "ratio": ratio,
        "delta_indices": offsets,
        "fingerprint": fingerprint(dataset, cache, ratio, cameras, size),
    }
    start = time.perf_counter()
    with _world() as (rank, world_size):
        if rank == 0:
            built = _build_rank0(
                cache, dataset, out, settings, cameras, size, force, chunk, progress, world_size
            )
        else:
            action, payload = _share(None, world_size)
            if action == "refuse":
                raise StoreMismatchError(payload)
            built = action == "build"
            if built:
                tmp = Path(payload[0])
                plan = _plan(cache, dataset, ratio, offsets)
                decode = _Decoder(dataset)
                try:
                    error = _decode_share(
                        tmp, cameras, plan, decode, size, chunk, progress, rank, world_size
                    )
                finally:
                    decode.close()
                _agree(error, world_size)
                _share(None, world_size, barrier=True)  # rank 0 has renamed the store
        seconds = time.perf_counter() - start if built else 0.0
        return BuildReport.of(FrameStore.load(out), seconds, built)


def _build_rank0(
    cache, dataset, out, settings, cameras, size, force, chunk, progress, world_size
) -> bool:
    """Rank 0 (or the only process): decide, allocate, decode its share, write the index and
    manifest, rename. Every other rank hears the decision first. Returns whether it built."""
    with locked(out):
        remove_temporaries(out)
        problems = _existing_problems(out, settings, cameras) if out.exists() else None
        if problems is not None and not force:
            if not problems:
                _share(("keep", None), world_size)
                return False
            message = (
                f"{out} holds another store ({'; '.join(problems)}); pass force=True "
                "(`--force`) to replace it"
            )
            _share(("refuse", message), world_size)
            raise StoreMismatchError(message)
        with atomic_directory(out, replace=True) as tmp:
            decode = _Decoder(dataset)
            try:
                try:
                    plan = _plan(cache, dataset, settings["ratio"], settings["delta_indices"])
                    shapes = _allocate(tmp, cameras, plan, decode, size)
                except BaseException as err:
                    _share(("refuse", f"rank 0 could not start the build: {err}"), world_size)
                    raise
                _share(("build", (str(tmp), shapes)), world_size)
                error = _decode_share(
                    tmp, cameras, plan, decode, size, chunk, progress, 0, world_size
                )
            finally:
                decode.close()
            _agree(error, world_size)
            for name in ("episodes", "global_from", "positions", "timestamps"):
                save_npy(tmp / f"{name}.npy", plan[name])
            manifest = {
                "format": STORE_FORMAT,
                "build_id": hashlib.sha256(f"{time.time_ns()}{out}".encode()).hexdigest()[:16],
                "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "cache": str(cache.path),
                "dataset_root": str(dataset.root),
                "frames": int(plan["positions"].size),
                "total_frames": int(cache.num_frames),
                "cameras": shapes,
                "size": size,
                "ranks": world_size,
                **settings,
            }
            write_json_atomic(tmp / "manifest.json", manifest)  # last: it marks a whole store
    _share(None, world_size, barrier=True)
    return True


def _existing_problems(out: Path, settings: dict, cameras: Sequence[str]) -> list[str]:
    try:
        store = FrameStore.load(out)
    except StoreError as err:
        return [str(err)]
    stored = {k: store.manifest.get(k) for k in settings}
    problems = _differences(stored, settings)
    if sorted(store.cameras) != sorted(cameras):
        problems.append(f"cameras: store {store.cameras}, now {list(cameras)}")
    return problems


def open_lerobot(cache):
    """The cache's LeRobot dataset, from the root the cache recorded."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    info = cache.manifest["dataset"]
    root = info.get("root")
    if not root or not str(info.get("format", "")).startswith("lerobot"):
        raise ValueError(
            f"cache {cache.path} was not built from a LeRobot dataset on disk "
            f"(format {info.get('format')!r}); frame stores need one"
        )
    if not Path(root).is_dir():
        raise FileNotFoundError(f"the cache's dataset {root} is missing (moved?); pass dataset=")
    return LeRobotDataset(f"frameskip/{Path(root).name}", root=root)


def _plan(cache, dataset, ratio: float, offsets: Sequence[int]) -> dict[str, np.ndarray]:
    """Frames to store: cache-global positions, the dataset's timestamps, per episode."""
    table = dataset.hf_dataset.data
    index = table.column("index").to_numpy().astype(np.int64)
    stamps = table.column("timestamp").to_numpy().astype(np.float64)
    row_of = np.full(int(index.max()) + 1, -1, dtype=np.int64)
    row_of[index] = np.arange(index.size)
    view = cache.view(ratio)
    positions, per_episode = [], []
    for row, episode in enumerate(cache.episodes.tolist()):
        kept = view.indices[view.offsets[row] : view.offsets[row + 1]]
        frames = needed_frames(kept, int(cache.lengths[row]), offsets)
        positions.append(int(cache.global_from[row]) + frames)
        per_episode.append((episode, row, frames))
    positions = np.concatenate(positions).astype(np.int64)
    if positions.max() >= row_of.size or np.any(row_of[positions] < 0):
        raise StoreMismatchError(
            f"cache {cache.path} names frames the dataset {dataset.root} does not have"
        )
    return {
        "episodes": np.asarray(cache.episodes, dtype=np.int64),
        "global_from": np.asarray(cache.global_from, dtype=np.int64),
        "positions": positions,
        "timestamps": stamps[row_of[positions]],
        "per_episode": per_episode,
    }


def _allocate(tmp: Path, cameras, plan: dict, decode, size) -> dict[str, list[int]]:
    """Create every camera's (N, C, H, W) uint8 file (shape from its first frame)."""
    from numpy.lib.format import open_memmap

    (tmp / "cameras").mkdir()
    n = int(plan["positions"].size)
    episode = plan["per_episode"][0][0]
    shapes = {}
    for key in cameras:
        first = decode(episode, key, plan["timestamps"][:1].tolist())
        if size is not None:
            first = resize(first, int(size))
        shapes[key] = list(first.shape[1:])
        target = open_memmap(
            _camera_file(tmp, key), mode="w+", dtype=np.uint8, shape=(n, *shapes[key])
        )
        del target
    return shapes


def _camera_file(root: Path, key: str) -> Path:
    return root / "cameras" / f"{key}.npy"


def _decode_share(tmp, cameras, plan, decode, size, chunk, progress, rank, world_size):
    """Decode this rank's share of the episodes (contiguous, balanced by stored frames) into
    the cameras' files; every rank writes its own slots of the same files. Alone it raises;
    in a group it returns the error (or None) for :func:`_agree`."""
    try:
        _decode_episodes(tmp, cameras, plan, decode, size, chunk, progress, rank, world_size)
    except Exception as err:  # noqa: BLE001 - reported to every rank by _agree
        if world_size <= 1:
            raise
        return f"{type(err).__name__}: {err}"
    return None


def _decode_episodes(tmp, cameras, plan, decode, size, chunk, progress, rank, world_size) -> None:
    episodes = plan["per_episode"]
    counts = np.array([frames.size for _, _, frames in episodes], dtype=np.int64)
    first_slot = np.concatenate([[0], np.cumsum(counts)])
    bounds = np.searchsorted(first_slot, np.linspace(0, first_slot[-1], world_size + 1))
    lo, hi = int(bounds[rank]), int(bounds[rank + 1]) if rank + 1 < world_size else len(episodes)
    for key in cameras:
        target = np.load(_camera_file(tmp, key), mmap_mode="r+")
        for done, e in enumerate(range(lo, hi), start=1):
            episode, _row, frames = episodes[e]
            slot = int(first_slot[e])
            stamps = plan["timestamps"][slot : slot + frames.size].tolist()
            for start in range(0, frames.size, chunk):
                block = decode(episode, key, stamps[start : start + chunk])
                if size is not None:
                    block = resize(block, int(size))
                block = block.numpy()
                if block.shape[1:] != target.shape[1:]:
                    raise StoreError(
                        f"episode {episode}, camera {key!r}: frames of {list(block.shape[1:])}, "
                        f"others {list(target.shape[1:])} (one store holds one frame size)"
                    )
                target[slot + start : slot + start + block.shape[0]] = block
            if progress is not None:
                progress(done, hi - lo)
        target.flush()
        del target
        with open(_camera_file(tmp, key), "rb+") as fh:
            os.fsync(fh.fileno())


@contextlib.contextmanager
def _world() -> Iterator[tuple[int, int]]:
    """(rank, world size): a torch.distributed group if one is running or torchrun's
    environment asks for one (gloo; created and destroyed here), else (0, 1)."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        import sys

        running = sys.modules.get("torch.distributed")
        if running is None or not running.is_available() or not running.is_initialized():
            yield 0, 1
            return
    import torch.distributed as dist

    created = not dist.is_initialized()
    if created:
        dist.init_process_group("gloo")
    try:
        yield dist.get_rank(), dist.get_world_size()
    finally:
        if created:
            dist.destroy_process_group()


def _agree(error: str | None, world_size: int) -> None:
    """Raise on every rank if any rank's share failed (a collective)."""
    if world_size <= 1:
        return
    import torch.distributed as dist

    errors: list = [None] * world_size
    dist.all_gather_object(errors, error)
    failed = [f"rank {r}: {e}" for r, e in enumerate(errors) if e is not None]
    if failed:
        raise StoreError("the distributed store build failed: " + "; ".join(failed))


def _share(value, world_size: int, *, barrier: bool = False):
    """Rank 0's ``value`` on every rank (a collective); with ``barrier`` also wait until
    every rank got here. A no-op for one process."""
    if world_size <= 1:
        return value
    import torch.distributed as dist

    if barrier:
        dist.barrier()
        return None
    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]


# -- serving ---------------------------------------------------------------------------------------


class StoreServer:
    """Answers a LeRobotDataset's video queries from a store while :meth:`serving`.

    LeRobot's reader decodes an item's camera frames in ``DatasetReader._query_videos``
    (query timestamps per camera -> tensors); inside :meth:`serving` that call is answered
    from the store for every camera whose frames it holds, converted exactly as LeRobot's
    decoder converts (float32 / 255 unless the dataset returns uint8), and passed on to
    LeRobot's own decoding for the rest. With a resized store every decoded frame is
    resized the same way, so all batches have one image size.
    """

    def __init__(self, frames, base, cache, *, fast: bool = True) -> None:
        self.store = frames if isinstance(frames, FrameStore) else FrameStore.load(frames)
        reader = _reader_of(base)
        self.base = base
        self.fps = float(base.meta.fps)
        problems = _differences(
            self.store.manifest["fingerprint"],
            fingerprint(base, cache, self.store.ratio, self.store.cameras, self.store.size),
        )
        if problems:
            raise StoreMismatchError(
                f"frame store {self.store.path} does not match this dataset/cache: "
                + "; ".join(problems)
                + " (rebuild it with `frameskip materialize --force`)"
            )
        self.return_uint8 = bool(getattr(reader, "_return_uint8", False))
        self.depth = set(getattr(base.meta, "depth_keys", []) or [])
        self.fast = fast
        self._decode: _Decoder | None = None
        self._rows: LeRobotRows | bool | None = None  # False: the columns do not allow it

    def items(self, positions: Sequence[int]) -> list:
        """The base's items at ``positions``: through :class:`LeRobotRows` when the
        dataset's columns allow it (and ``fast``), else LeRobot's own ``__getitem__``.
        An item's camera frames come from the store when it holds all of them, else from
        LeRobot's decoder as before (resized alike for a resized store): a pruned batch
        finds every frame in the store, a full-frame batch the retained ones (the same
        tensors the decoder gives, so which path served a frame never shows)."""
        if self.fast and self._rows is None:
            self._rows = LeRobotRows.of(self.base)
        rows = self._rows if isinstance(self._rows, LeRobotRows) else None
        if rows:
            return [rows.item(int(p), self._query_videos) for p in positions]
        with self.serving():
            return [self.base[int(p)] for p in positions]

    @property
    def resizes(self) -> bool:
        """Whether every decoded frame must be resized (a store built with ``size``)."""
        return self.store.size is not None

    @contextlib.contextmanager
    def serving(self) -> Iterator[None]:
        reader = _reader_of(self.base)
        reader.__dict__["_query_videos"] = self._query_videos
        try:
            yield
        finally:
            reader.__dict__.pop("_query_videos", None)

    def _query_videos(self, query_timestamps: dict[str, list[float]], ep_idx: int) -> dict:
        import torch

        reader = _reader_of(self.base)
        found, rest = {}, {}
        for key, stamps in query_timestamps.items():
            frames = None
            if key in self.store.manifest["cameras"]:
                steps = np.rint(np.asarray(stamps, dtype=np.float64) * self.fps).astype(np.int64)
                slots = self.store.slots(ep_idx, steps, stamps)
                if slots is not None:
                    frames = torch.from_numpy(self.store.camera(key)[slots])
            if frames is None and self.resizes and key not in self.depth:
                if self._decode is None:
                    self._decode = _Decoder(self.base)
                assert self.store.size is not None  # ``resizes`` means a resized store
                frames = resize(self._decode(ep_idx, key, stamps), self.store.size)
            if frames is None:
                rest[key] = stamps
                continue
            if not self.return_uint8:  # LeRobot's (frames / 255.0) in float32, bit for bit
                frames = frames.to(torch.float32).div_(255.0)
            found[key] = frames.squeeze(0)
        if rest:
            found.update(self._decode_rest(reader, rest, ep_idx))
        return {key: found[key] for key in query_timestamps}

    def _decode_rest(self, reader, query_timestamps: dict[str, list[float]], ep_idx: int) -> dict:
        """What LeRobot 0.6's ``DatasetReader._query_videos`` returns for these cameras: the
        same decode per camera (LeRobot's functions, path, timestamps and tolerance), one
        camera after the other instead of in a thread pool made for every item (in
        DataLoader workers the workers already use the cores; the pool's start and shutdown
        cost more than decoding small frames), and with this server's own torchcodec
        decoder cache, which is not pickled: decoders opened in a parent process never
        reach its forked workers. Depth cameras go to LeRobot's own method."""
        if self.depth & set(query_timestamps):
            return type(reader)._query_videos(reader, query_timestamps, ep_idx)  # noqa: SLF001
        if self._decode is None:
            self._decode = _Decoder(self.base)
        return {
            key: self._decode(ep_idx, key, stamps, return_uint8=self.return_uint8).squeeze(0)
            for key, stamps in query_timestamps.items()
        }

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_decode"] = None
        state["_rows"] = None  # rebuilt in each worker from the memory-mapped Arrow table
        return state


class LeRobotRows:
    """LeRobot 0.6's ``DatasetReader.get_item`` over numpy copies of the numeric columns.

    The same item, key for key and tensor for tensor (the tests hold it to the real
    ``LeRobotDataset``), without the per-access cost of the Hugging Face ``datasets``
    formatting (features copies, per-row Python conversion), which dominates an item
    once its frames come from the store. Columns convert as LeRobot's
    ``hf_transform_to_torch`` does through ``torch.tensor``: floats to float32, integers
    to int64, booleans to bool. Video queries go to the given callable (the store, then
    LeRobot's decoding). :meth:`of` returns False for datasets it does not cover (image
    or language columns, depth cameras, non-numeric columns): those use LeRobot's own
    ``__getitem__``.
    """

    def __init__(self, reader, columns: dict[str, np.ndarray], row_of: np.ndarray) -> None:
        meta = reader._meta  # noqa: SLF001 - LeRobot's reader keeps it private
        self.reader = reader
        self.columns = columns
        self.row_of = row_of
        self.video_keys = list(meta.video_keys)
        self.camera_keys = [k for k in meta.camera_keys if k not in set(meta.depth_keys)]
        self.delta = reader.delta_indices
        episodes = meta.episodes
        self.bounds = {
            int(e): (int(a), int(b))
            for e, a, b in zip(
                episodes["episode_index"],
                episodes["dataset_from_index"],
                episodes["dataset_to_index"],
            )
        }
        self.tasks = list(meta.tasks.index)

    @classmethod
    def of(cls, base) -> LeRobotRows | bool:
        import pyarrow as pa

        reader = _reader_of(base)
        meta = reader._meta  # noqa: SLF001
        if meta.depth_keys or meta.image_keys or not hasattr(reader, "delta_indices"):
            return False
        table = base.hf_dataset.data
        columns = {}
        for name in table.column_names:
            column = pa.concat_arrays(table.column(name).chunks) if table.num_rows else None
            array = _numeric(column)
            if array is None:
                return False
            columns[name] = array
        index = columns["index"]
        row_of = np.full(int(index.max()) + 1, -1, dtype=np.int64)
        row_of[index] = np.arange(index.size)
        return cls(reader, columns, row_of)

    def item(self, position: int, query_videos) -> dict:
        import torch

        columns = self.columns
        item = {
            name: torch.from_numpy(np.array(array[position])) for name, array in columns.items()
        }
        ep_idx = int(columns["episode_index"][position])
        abs_idx = int(columns["index"][position])
        query = None
        if self.delta is not None:
            start, end = self.bounds[ep_idx]
            query, padding = {}, {}
            for key, offsets in self.delta.items():
                wanted = [abs_idx + d for d in offsets]
                query[key] = [max(start, min(end - 1, w)) for w in wanted]
                padding[f"{key}_is_pad"] = torch.BoolTensor([w < start or w >= end for w in wanted])
            item = {**item, **padding}
            for key, indices in query.items():
                if key in self.video_keys or key not in columns:
                    continue
                item[key] = torch.from_numpy(columns[key][self.row_of[indices]])
        if self.video_keys:
            stamps = {}
            for key in self.video_keys:
                if query is not None and key in query:
                    rows = self.row_of[query[key]]
                    stamps[key] = [float(x) for x in columns["timestamp"][rows]]
                else:
                    stamps[key] = [float(columns["timestamp"][position])]
            item = {**query_videos(stamps, ep_idx), **item}
        transforms = self.reader._image_transforms  # noqa: SLF001
        if transforms is not None:
            for key in self.camera_keys:
                item[key] = transforms(item[key])
        item["task"] = self.tasks[int(item["task_index"])]
        return item


def _numeric(column) -> np.ndarray | None:
    """A pyarrow column as numpy in the dtype ``torch.tensor`` gives its Python values
    (float32, int64, bool), rows first; None for any other column type."""
    import pyarrow as pa

    if column is None:
        return None
    shape = []
    while pa.types.is_fixed_size_list(column.type):
        shape.append(column.type.list_size)
        column = column.flatten()
    kind = column.type
    if column.null_count:
        return None
    dtype: type[np.generic]
    if pa.types.is_floating(kind):
        dtype = np.float32
    elif pa.types.is_integer(kind):
        dtype = np.int64
    elif pa.types.is_boolean(kind):
        dtype = np.bool_
    else:
        return None
    values = column.to_numpy(zero_copy_only=False).astype(dtype, copy=False)
    rows = len(values) // int(np.prod(shape)) if shape else len(values)
    return values.reshape(rows, *shape)


def _reader_of(base):
    reader = getattr(base, "reader", None)
    if reader is None and hasattr(base, "_ensure_reader"):
        reader = base._ensure_reader()  # noqa: SLF001
    if reader is None or not callable(getattr(type(reader), "_query_videos", None)):
        raise TypeError(
            "frames= serves a lerobot LeRobotDataset (0.5 or later: its DatasetReader "
            f"decodes in _query_videos); got {type(base).__name__}"
        )
    return reader


def describe(path: Path) -> str:
    """One line for ``frameskip info``: ratio, cameras, frames held, bytes (or why not)."""
    try:
        store = FrameStore.load(path)
    except StoreError as err:
        return f"{path.name}: not loadable ({err})"
    m = store.manifest
    held, total = int(m["frames"]), max(int(m.get("total_frames") or 0), 1)
    shapes = ", ".join(f"{k} {'x'.join(map(str, v))}" for k, v in m["cameras"].items())
    return (
        f"{path.name}: r={store.ratio:g}, {held:,} of {total:,} frames ({held / total:.0%}), "
        f"offsets {m['delta_indices']}, {store.bytes() / 2**20:,.1f} MiB; {shapes}"
    )
