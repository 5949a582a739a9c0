"""Building a store: which frames, decoded once (sharded across ``torchrun`` ranks), written
under a lock as a new generation of the store directory, as a cache's generations are
written (:func:`frameskip.cache.build.write_generation`): a temporary folder renamed to
``gen-<build id>``, then the ``CURRENT`` pointer replaced atomically and the older
generations removed."""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.cache.build import prepare_root, remove_debris, write_generation
from frameskip.cache.format import GENERATION_RE, MANIFEST, POINTER, file_checksum
from frameskip.fileio import locked, remove_temporaries, save_npy
from frameskip.framestore.codec import Codec, ErrorStats, describe_error
from frameskip.framestore.decode import _Decoder, resize
from frameskip.framestore.format import (
    INDEX_ARRAYS,
    STORE_FORMAT,
    FrameStore,
    StoreError,
    StoreMismatchError,
    _differences,
    default_store_path,
    fingerprint,
    frame_checksums,
    layout,
    needed_frames,
)

DEFAULT_CHUNK = 64  # frames decoded per call (bounds the decoder's and the writer's memory)

logger = logging.getLogger(__name__)


@dataclass
class BuildReport:
    """What :func:`build_store` did: frames held of all, bytes on disk, seconds (0 if an
    up-to-date store was kept), the bytes all frames of its cameras would take decoded, the
    codec's label (``raw``, ``png``, ``jpeg-q90``) and, per camera, the error of the stored
    frames against the video-decoded ones (:meth:`ErrorStats.record`; zero for raw)."""

    path: Path
    frames: int
    total_frames: int
    bytes: int
    seconds: float
    rebuilt: bool
    cameras: list[str]
    full_bytes: int
    codec: str = "raw"
    errors: dict = field(default_factory=dict)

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
            store.codec.label,
            dict(m.get("errors") or {}),
        )


def build_store(
    cache,
    ratio: float,
    *,
    dataset=None,
    cameras: Sequence[str] | None = None,
    delta_indices: Sequence[int] = (0,),
    size: int | None = None,
    codec: str | Codec = "raw",
    quality: int | None = None,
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
        codec: ``raw`` (uint8 arrays), ``png`` (exact, ~4x smaller on camera footage) or
            ``jpeg`` (lossy; ``quality`` 1-100, default 90); see :mod:`.codec`.
        out: the store directory (default :func:`default_store_path`, which names the
            codec for png and jpeg).
        force: rebuild even if an up-to-date store exists (one that differs, e.g. in its
            codec or quality, is always refused unless ``force``).
        chunk: frames decoded, encoded and written per block: memory is bounded by one
            block of decoded frames, whatever the dataset size.
        progress: called with (episodes done, episodes) after every episode.

    Returns a :class:`BuildReport`; an existing store matching every setting is kept.
    """
    ratio = cache.resolve_ratio(ratio)  # within 1e-6; KeyError naming the cached ratios
    codec = codec if isinstance(codec, Codec) else Codec.of(codec, quality)
    if size is not None and (isinstance(size, bool) or int(size) < 1):
        raise ValueError(f"size must be a positive number of pixels, got {size!r}")
    if isinstance(chunk, bool) or int(chunk) < 1:
        raise ValueError(f"chunk must be a positive number of frames, got {chunk!r}")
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
    out = Path(out) if out is not None else default_store_path(cache, ratio, codec)
    settings = {
        "ratio": ratio,
        "delta_indices": offsets,
        "fingerprint": fingerprint(dataset, cache, ratio, cameras, size, codec),
    }
    job = _Job(cache, dataset, cameras, size, codec, int(chunk), progress)
    start = time.perf_counter()
    with _world() as (rank, world_size):
        if rank == 0:
            built = _build_rank0(job, out, settings, force, world_size)
        else:
            action, payload = _share(None, world_size)
            if action == "refuse":
                raise StoreMismatchError(payload)
            built = action == "build"
            if built:
                tmp, shapes = Path(payload[0]), payload[1]
                plan = _plan(cache, dataset, ratio, offsets)
                decode = _Decoder(dataset)
                try:
                    outcome = _decode_share(job, tmp, plan, decode, shapes, rank, world_size)
                finally:
                    decode.close()
                _agree(outcome, world_size)
                status, message = _share(None, world_size)  # rank 0 wrote the generation
                if status != "done":
                    raise StoreError(message)
        seconds = time.perf_counter() - start if built else 0.0
        return BuildReport.of(FrameStore.load(out), seconds, built)


@dataclass
class _Job:
    """What every rank needs to decode and write its share."""

    cache: Any  # a frameskip Cache
    dataset: Any  # a LeRobotDataset
    cameras: list[str]
    size: int | None
    codec: Codec
    chunk: int
    progress: Any  # None or a callable (episodes done, episodes)


def _build_rank0(job: _Job, out: Path, settings: dict, force: bool, world_size: int) -> bool:
    """Rank 0 (or the only process): decide, allocate, decode its share, write the index,
    checksums and manifest as a new generation of ``out``. Every other rank hears the
    decision first. Returns whether it built."""
    with locked(out):
        _remove_debris(out)
        problems = _existing_problems(out, settings, job.cameras)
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

        errors: dict = {}
        agreed = []  # set once every rank's share is written: the others then wait for rank 0

        def fill(tmp: Path) -> tuple[dict, dict]:
            decode = _Decoder(job.dataset)
            try:
                try:
                    ratio, offsets = settings["ratio"], settings["delta_indices"]
                    plan = _plan(job.cache, job.dataset, ratio, offsets)
                    shapes = _allocate(job, tmp, plan, decode)
                except BaseException as err:
                    _share(("refuse", f"rank 0 could not start the build: {err}"), world_size)
                    raise
                _share(("build", (str(tmp), shapes)), world_size)
                outcome = _decode_share(job, tmp, plan, decode, shapes, 0, world_size)
            finally:
                decode.close()
            stats, sums = _agree(outcome, world_size)
            agreed.append(True)
            for name in INDEX_ARRAYS:
                save_npy(tmp / f"{name}.npy", plan[name])
            for key in job.cameras:
                save_npy(tmp / f"cameras/{key}.xxh3.npy", sums[key])
            errors.update({k: stats[k].record() for k in job.cameras if job.codec.encoded})
            manifest = {
                "format": STORE_FORMAT,
                "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                "cache": str(job.cache.path),
                "dataset_root": str(job.dataset.root),
                "frames": int(plan["positions"].size),
                "total_frames": int(job.cache.num_frames),
                "cameras": shapes,
                "size": job.size,
                "ranks": world_size,
                "codec": {**job.codec.record(), "library": job.codec.library()},
                "errors": errors,
                **settings,
            }
            if job.codec.encoded:
                manifest["parts"] = [int(v) for v in _shares(plan, world_size)[1]]
            index, data = layout(manifest)
            files = {name: _describe(tmp / name) for name in index + data}
            return manifest, files

        try:
            write_generation(out, fill, prepare=_prepare)
        except BaseException as err:
            if agreed:
                _share(("failed", f"rank 0 could not finish the build: {err}"), world_size)
            raise
    for key in job.cameras:
        if not job.codec.exact:
            logger.info("%s %s: %s", out.name, key, describe_error(errors[key]))
    _share(("done", None), world_size)
    return True


def _describe(path: Path) -> dict:
    """A manifest ``files`` entry: the file's size in bytes and xxh3-128 checksum."""
    return {"bytes": path.stat().st_size, "xxh3_128": file_checksum(path)}


def _prepare(root: Path) -> None:
    """Create the store directory, or check it holds only generations (the files of an
    older, single-folder store are cleared; anything else is refused)."""
    prepare_root(root, "frameskip-frames/", StoreError, "FrameSkip frame store")


def _remove_debris(out: Path) -> None:
    """Under the lock: remove what killed builds left (temporaries beside and inside the
    store, generations ``CURRENT`` does not name); inside a folder only when it holds
    nothing else (a folder that is no store is left alone, and refused later)."""
    if not out.is_dir():
        remove_temporaries(out)
        return
    names = [p.name for p in out.iterdir() if not p.name.startswith(".")]
    if all(name == POINTER or GENERATION_RE.match(name) for name in names):
        remove_debris(out)
    else:
        remove_temporaries(out)


def _existing_problems(out: Path, settings: dict, cameras: Sequence[str]) -> list[str] | None:
    """What differs between the store at ``out`` and these settings (empty: it is up to
    date), after checking all of it (``full``); None when there is no loadable store (a
    damaged or older one is rebuilt, as a cache is)."""
    if not out.exists():
        return None
    try:
        store = FrameStore.load(out, verify="full")
    except StoreError as err:
        if (out / POINTER).exists() or (out / MANIFEST).exists():
            logger.warning("rebuilding %s: %s", out, err)
        return None
    stored = {k: store.manifest.get(k) for k in settings}
    problems = _differences(stored, settings)
    if sorted(store.cameras) != sorted(cameras):
        problems.append(f"cameras: store {store.cameras}, now {list(cameras)}")
    return problems


def open_lerobot(cache):
    """The cache's LeRobot dataset: from the root the cache recorded, or (named by repo id)
    found again and fetched with its videos as LeRobot does (``resolve_recorded``)."""
    from frameskip.sources.hub import resolve_recorded

    info = cache.manifest["dataset"]
    root = info.get("root")
    if not root or not str(info.get("format", "")).startswith("lerobot"):
        raise ValueError(
            f"cache {cache.path} was not built from a LeRobot dataset on disk "
            f"(format {info.get('format')!r}); frame stores need one"
        )
    resolved = resolve_recorded(info, need="videos")
    if resolved is None or not resolved.path.is_dir():
        raise FileNotFoundError(f"the cache's dataset {root} is missing (moved?); pass dataset=")
    if resolved.note:
        logger.warning("%s", resolved.note)
    return lerobot_dataset(resolved)


def lerobot_dataset(resolved):
    """``LeRobotDataset`` of a :class:`frameskip.sources.ResolvedDataset` (its repo id and
    revision when it was named by one, read from the folder it was found in)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    origin = resolved.origin
    if origin is None:
        return LeRobotDataset(f"frameskip/{Path(resolved.path).name}", root=resolved.path)
    return LeRobotDataset(origin.repo_id, root=resolved.path, revision=origin.revision)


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


def _allocate(job: _Job, tmp: Path, plan: dict, decode) -> dict[str, list[int]]:
    """Every camera's frame shape (from its first stored frame), checked against the codec;
    for raw frames also each camera's (N, C, H, W) uint8 ``.npy`` file, created sparse
    (ranks write their rows into it)."""
    from numpy.lib.format import open_memmap

    (tmp / "cameras").mkdir()
    n = int(plan["positions"].size)
    episode = plan["per_episode"][0][0]
    shapes = {}
    for key in job.cameras:
        first = decode(episode, key, plan["timestamps"][:1].tolist())
        if job.size is not None:
            first = resize(first, int(job.size))
        shapes[key] = [int(v) for v in first.shape[1:]]
        job.codec.check_shape(shapes[key])
        if not job.codec.encoded:
            target = open_memmap(
                _camera_file(tmp, key), mode="w+", dtype=np.uint8, shape=(n, *shapes[key])
            )
            del target
    return shapes


def _camera_file(root: Path, key: str) -> Path:
    return root / "cameras" / f"{key}.npy"


def _part_base(root: Path, key: str, part: int) -> Path:
    return root / "cameras" / f"{key}.part-{part:05d}"


def _shares(plan: dict, world_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Each rank's contiguous run of episodes, balanced by stored frames: (world + 1,)
    episode boundaries and (world + 1,) slot boundaries (the encoded parts' first frames)."""
    counts = np.array([frames.size for _, _, frames in plan["per_episode"]], dtype=np.int64)
    first_slot = np.concatenate([[0], np.cumsum(counts)])
    bounds = np.searchsorted(first_slot, np.linspace(0, first_slot[-1], world_size + 1))
    bounds[0], bounds[-1] = 0, len(counts)
    return bounds, first_slot[bounds]


def _decode_share(job: _Job, tmp, plan, decode, shapes, rank, world_size):
    """Decode this rank's share of the episodes into the cameras' files (raw: its rows of
    the shared arrays; encoded: its own part of each camera). Returns ``(error or None,
    ({camera: ErrorStats}, {camera: (n,) uint64 checksums of its frames}))``; alone it
    raises instead of returning an error."""
    try:
        share = _decode_episodes(job, tmp, plan, decode, shapes, rank, world_size)
    except Exception as err:  # noqa: BLE001 - reported to every rank by _agree
        if world_size <= 1:
            raise
        return f"{type(err).__name__}: {err}", None
    return None, share


def _decode_episodes(job: _Job, tmp, plan, decode, shapes, rank, world_size) -> tuple:
    episodes = plan["per_episode"]
    bounds, _slot_bounds = _shares(plan, world_size)
    lo, hi = int(bounds[rank]), int(bounds[rank + 1])
    counts = np.array([frames.size for _, _, frames in episodes], dtype=np.int64)
    first_slot = np.concatenate([[0], np.cumsum(counts)])
    stats = {key: ErrorStats() for key in job.cameras}
    sums = {}
    for key in job.cameras:
        shape = tuple(shapes[key])
        writer = (
            _PartWriter(_part_base(tmp, key, rank), job.codec, stats[key])
            if job.codec.encoded
            else _RawWriter(_camera_file(tmp, key), shape)
        )
        with writer:
            for done, e in enumerate(range(lo, hi), start=1):
                episode, _row, frames = episodes[e]
                slot = int(first_slot[e])
                stamps = plan["timestamps"][slot : slot + frames.size].tolist()
                for start in range(0, frames.size, job.chunk):
                    block = decode(episode, key, stamps[start : start + job.chunk])
                    if job.size is not None:
                        block = resize(block, int(job.size))
                    block = block.numpy()
                    if block.shape[1:] != shape:
                        raise StoreError(
                            f"episode {episode}, camera {key!r}: frames of "
                            f"{list(block.shape[1:])}, others {list(shape)} (one store holds "
                            "one frame size)"
                        )
                    writer.write(block, slot + start)
                if job.progress is not None:
                    job.progress(done, hi - lo)
        sums[key] = np.asarray(writer.sums, dtype=np.uint64)
    return stats, sums


class _RawWriter:
    """Writes blocks of (S, C, H, W) uint8 rows into a ``.npy`` file at their slots with
    ``pwrite`` (no memory map: dirty mapped pages would count as resident memory), and
    keeps each row's checksum (``sums``, in the order written)."""

    def __init__(self, path: Path, shape: tuple) -> None:
        fmt = np.lib.format
        self.path, self.frame_bytes = path, int(np.prod(shape))
        with open(path, "rb") as fh:  # the header open_memmap wrote
            version = fmt.read_magic(fh)
            (fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0)(fh)
            self.data_offset = fh.tell()
        self.fd = os.open(path, os.O_WRONLY)
        self.sums: list[int] = []

    def write(self, block: np.ndarray, slot: int) -> None:
        data = np.ascontiguousarray(block)
        self.sums.extend(frame_checksums(data).tolist())
        view, at = data.reshape(-1).data, self.data_offset + slot * self.frame_bytes
        while view:
            written = os.pwrite(self.fd, view, at)
            view, at = view[written:], at + written

    def __enter__(self) -> _RawWriter:
        return self

    def __exit__(self, kind, *_exc) -> None:
        try:
            if kind is None:
                os.fsync(self.fd)
        finally:
            os.close(self.fd)


class _PartWriter:
    """Appends encoded frames to one part (``<key>.part-<rank>.bin``) and, when closed, its
    (n + 1,) int64 byte offsets (``.offsets.npy``); keeps each frame's checksum (``sums``).
    Every frame is decoded again and compared with the frame it was made from (``stats``);
    PNG must give it back exactly."""

    def __init__(self, base: Path, codec: Codec, stats: ErrorStats) -> None:
        self.base, self.codec, self.stats = base, codec, stats
        self.data = open(f"{base}.bin", "wb")  # noqa: SIM115 - closed in __exit__
        self.lengths: list[int] = []
        self.sums: list[int] = []

    def write(self, block: np.ndarray, slot: int) -> None:
        channels, height, width = block.shape[1:]
        back = np.empty((block.shape[0], height, width, channels), dtype=np.uint8)
        encoded = [self.codec.encode(frame) for frame in block]
        self.sums.extend(frame_checksums(encoded).tolist())
        for i, image in enumerate(encoded):
            self.data.write(image)
            self.lengths.append(len(image))
            self.codec.decode_into(image, back[i, ..., 0] if channels == 1 else back[i])
        stored = back.transpose(0, 3, 1, 2)
        if self.codec.exact and not np.array_equal(stored, block):
            raise StoreError(
                f"{self.base}.bin: a {self.codec.name} frame near slot {slot} did not decode "
                "to the frame it was made from"
            )
        self.stats.add(stored, block)

    def __enter__(self) -> _PartWriter:
        return self

    def __exit__(self, kind, *_exc) -> None:
        try:
            if kind is None:
                self.data.flush()
                os.fsync(self.data.fileno())
                offsets = np.concatenate([[0], np.cumsum(self.lengths, dtype=np.int64)])
                save_npy(Path(f"{self.base}.offsets.npy"), offsets.astype(np.int64))
        finally:
            self.data.close()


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


def _agree(outcome: tuple[str | None, tuple | None], world_size: int) -> tuple[dict, dict]:
    """Raise on every rank if any rank's share failed (a collective); else the ranks'
    error statistics merged per camera, and per camera the (N,) uint64 checksums of every
    frame (the ranks' shares are consecutive runs of slots, in rank order)."""
    error, share = outcome
    if world_size <= 1:
        assert share is not None  # alone, a failed share raised
        return share
    import torch.distributed as dist

    outcomes: list = [None] * world_size
    dist.all_gather_object(outcomes, (error, share))
    failed = [f"rank {r}: {e}" for r, (e, _s) in enumerate(outcomes) if e is not None]
    if failed:
        raise StoreError("the distributed store build failed: " + "; ".join(failed))
    merged: dict[str, ErrorStats] = {}
    for _e, (per_camera, _sums) in outcomes:
        for key, value in per_camera.items():
            merged.setdefault(key, ErrorStats()).merge(value)
    keys = outcomes[0][1][1]
    sums = {key: np.concatenate([s[key] for _e, (_st, s) in outcomes]) for key in keys}
    return merged, sums


def _share(value, world_size: int):
    """Rank 0's ``value`` on every rank (a collective); a no-op for one process."""
    if world_size <= 1:
        return value
    import torch.distributed as dist

    box = [value]
    dist.broadcast_object_list(box, src=0)
    return box[0]
