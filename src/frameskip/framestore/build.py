"""Building a store: which frames, decoded once (sharded across ``torchrun`` ranks), written
under a lock into a temporary folder and renamed into place."""

from __future__ import annotations

import contextlib
import hashlib
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frameskip.fileio import (
    atomic_directory,
    locked,
    remove_temporaries,
    save_npy,
    write_json_atomic,
)
from frameskip.framestore.decode import _Decoder, resize
from frameskip.framestore.format import (
    STORE_FORMAT,
    FrameStore,
    StoreError,
    StoreMismatchError,
    _differences,
    default_store_path,
    fingerprint,
    needed_frames,
)

DEFAULT_CHUNK = 64  # frames decoded per call (bounds the decoder's memory)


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
