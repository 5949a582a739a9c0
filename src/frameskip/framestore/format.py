"""The store on disk: its paths, which frames it holds, its fingerprint, its checksums,
and the loaded, read-only :class:`FrameStore`."""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.cache.format import (
    MANIFEST,
    POINTER,
    fd_checksum,
    follow_pointer,
    parse_pointer,
)
from frameskip.fileid import OpenFiles
from frameskip.framestore.codec import Codec, CodecError

STORE_FORMAT = "frameskip-frames/3"
INDEX_ARRAYS = ("episodes", "global_from", "positions", "timestamps")
VERIFY_LEVELS = ("full", "index", "headers")
"""What :meth:`FrameStore.load` checks; at every level each frame read is checked against
its checksum (the xxh3-64 of its stored bytes) before it is served.

* ``headers`` (O(1): nothing but the manifest is read): the pointer, the manifest schema,
  every file of the layout a regular file (no links) of the size the manifest records, the
  ``.npy`` headers. For a store already verified by another process (a DataLoader worker
  reopening its parent's store, refused unless every file is the very file its parent
  verified, unchanged).
* ``index`` (the default; adds O(N) over the small files): the xxh3-128 checksum of every
  file but the frames' own (the index arrays, the byte offsets of encoded frames, the
  per-frame checksums), and their invariants (positions strictly ascending, offsets
  growing and spanning their data file). A damaged frame is refused when it is read.
* ``full`` (adds O(bytes of the store)): the checksum of every file, frames included; a
  file that fails names its first damaged frame. What ``frameskip verify STORE`` runs.
"""
DEFAULT_VERIFY = "index"


class StoreError(ValueError):
    """A frame store is missing, incomplete or malformed."""


class StoreMismatchError(StoreError):
    """A frame store was built for another dataset, cache or decoder."""


def default_store_path(cache, ratio: float, codec: Codec | None = None) -> Path:
    """``<cache>.frames-r<ratio>`` beside the cache directory for raw frames, with the
    codec's label appended otherwise (``...frames-r0.2-jpeg-q90``, ``...frames-r0.2-png``),
    so stores of several codecs can sit side by side."""
    suffix = "" if codec is None or not codec.encoded else f"-{codec.label}"
    return Path(cache.path).parent / f"{Path(cache.path).name}.frames-r{ratio:g}{suffix}"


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


def fingerprint(
    dataset,
    cache,
    ratio: float,
    cameras: Sequence[str],
    size: int | None,
    codec: Codec | None = None,
) -> dict:
    """What a store depends on, for ``dataset`` (a LeRobotDataset) and ``cache``, holding
    frames in ``codec`` (default raw). The cache is named by its build (a rebuild, also
    with ``--force`` and the same settings, or a ratio added, is another generation), its
    config and the frames it retains at ``ratio``."""
    meta = dataset.meta
    videos = {}
    for key in cameras:
        files = sorted(
            {str(meta.get_video_file_path(int(ep), key)) for ep in range(meta.total_episodes)}
        )
        videos[key] = [[f, (Path(dataset.root) / f).stat().st_size] for f in files]
    return {
        "dataset": {"fingerprint": cache.fingerprint, "fps": float(meta.fps), "videos": videos},
        "cache": {
            "build_id": cache.build_id,
            "config_hash": cache.config_hash,
            "retained": _retained_hash(cache, ratio),
        },
        "decoder": {
            "backend": dataset._video_backend,  # noqa: SLF001 - LeRobot keeps it private
            "tolerance_s": float(dataset.tolerance_s),
            "size": size,
            "versions": _versions(),
        },
        "codec": (codec or Codec()).record(),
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


# -- checksums of frames --------------------------------------------------------------------------


def frame_checksums(frames) -> np.ndarray:
    """(S,) uint64: the xxh3-64 of each of ``frames`` (buffers: C-contiguous array rows or
    byte slices), what a store records per frame and checks whenever it reads one."""
    import xxhash

    digest = xxhash.xxh3_64_intdigest
    return np.fromiter((digest(f) for f in frames), dtype=np.uint64, count=len(frames))


def layout(manifest: dict) -> tuple[list[str], list[str]]:
    """(index files, frame files) of a store's generation, paths relative to it: the four
    index arrays and, per camera, its per-frame checksums (``<key>.xxh3.npy``) and either
    its raw array (``<key>.npy``) or its encoded parts (``.bin``) with their offsets."""
    index = [f"{name}.npy" for name in INDEX_ARRAYS]
    data = []
    encoded = manifest["codec"]["name"] != "raw"
    for key in manifest["cameras"]:
        index.append(f"cameras/{key}.xxh3.npy")
        if not encoded:
            data.append(f"cameras/{key}.npy")
            continue
        for part in range(len(manifest["parts"]) - 1):
            base = f"cameras/{key}.part-{part:05d}"
            index.append(f"{base}.offsets.npy")
            data.append(f"{base}.bin")
    return index, data


# -- the store ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Camera:
    """One camera as mapped: per-frame checksums, and either the raw (N, C, H, W) array or
    the encoded parts as (file, (n + 1,) int64 offsets, uint8 bytes) triples."""

    sums: np.ndarray
    raw: np.ndarray | None = None
    parts: tuple = ()


@dataclass(repr=False)
class FrameStore:
    """A loaded store: one generation of the store directory ``path``, its files
    memory-mapped read-only (workers share pages). Use :meth:`load`.

    A store never serves a frame it cannot vouch for: each frame read (:meth:`frames`,
    :meth:`decode`) is checked against the checksum recorded when it was written, and a
    frame that fails is refused naming the file and the frame. Every file's identity
    (device, inode, size, modification and change times) is recorded when it is verified;
    :meth:`check_unchanged` compares it again (the training dataset does before a process
    serves its first item). Pickles by path with those identities, so DataLoader workers
    map the files again and refuse them unless they are the very files the sending
    process verified, unchanged; a store that cannot be reopened unpickles as a *refused*
    store whose every use raises the StoreError saying why.
    """

    path: Path
    generation: str
    manifest: dict
    episodes: np.ndarray
    global_from: np.ndarray
    positions: np.ndarray
    timestamps: np.ndarray
    _cameras: dict[str, _Camera] = field(default_factory=dict, compare=False)
    _files: OpenFiles = field(default_factory=OpenFiles, compare=False)

    @classmethod
    def load(cls, path: str | Path, *, verify: str = DEFAULT_VERIFY) -> FrameStore:
        """Open the generation ``path/CURRENT`` names and check it at ``verify`` (see
        :data:`VERIFY_LEVELS`); StoreError naming the file (and frame) when it is missing,
        malformed or damaged. A rebuild that switches generations meanwhile is followed:
        what is returned is one whole build, never files of two."""
        if verify not in VERIFY_LEVELS:
            raise ValueError(f"verify must be one of {list(VERIFY_LEVELS)}, got {verify!r}")
        root = Path(path)
        return follow_pointer(
            root,
            lambda generation: _open_generation(root, generation, verify),
            read=_read_pointer,
            error=StoreError,
        )

    @property
    def generation_path(self) -> Path:
        return self.path / self.generation

    @cached_property
    def codec(self) -> Codec:
        """How the frames are kept (raw, png or jpeg with its quality)."""
        return Codec.from_record(self.manifest["codec"])

    @property
    def ratio(self) -> float:
        return float(self.manifest["ratio"])

    @property
    def cameras(self) -> list[str]:
        return list(self.manifest["cameras"])

    @property
    def size(self) -> int | None:
        return self.manifest.get("size")

    @property
    def build_id(self) -> str:
        return self.manifest["build_id"]

    def frames(self, key: str, slots, out: np.ndarray | None = None) -> np.ndarray:
        """(S, C, H, W) uint8: the stored frames at ``slots`` (rows of :attr:`positions`) of
        camera ``key`` (written into ``out`` when given), decoded for an encoded store.
        StoreError naming the file and frame when one fails its checksum or does not decode
        to the recorded shape; IndexError for a slot outside the store."""
        slots = self._checked_slots(slots)
        shape = (slots.size, *self.manifest["cameras"][key])
        out = np.empty(shape, dtype=np.uint8) if out is None else out
        if not self.codec.encoded:
            np.take(self.camera(key), slots, axis=0, out=out, mode="clip")
            self._check_sums(key, slots, out, f"cameras/{key}.npy")
            return out
        out[...] = self.decode(key, slots).transpose(0, 3, 1, 2)
        return out

    def decode(self, key: str, slots, out: np.ndarray | None = None) -> np.ndarray:
        """(S, H, W, C) uint8: the encoded frames at ``slots`` decoded as the images hold
        them (channels last; :meth:`frames` gives LeRobot's (C, H, W)), into ``out`` when
        given. StoreError naming the file and frame when one fails its checksum or does
        not decode to the recorded shape."""
        slots = self._checked_slots(slots)
        channels, height, width = self.manifest["cameras"][key]
        parts = self._camera(key).parts
        if out is None:
            out = np.empty((slots.size, height, width, channels), dtype=np.uint8)
        firsts = np.asarray(self.manifest["parts"][:-1], dtype=np.int64)
        which = np.searchsorted(firsts, slots, side="right") - 1
        codec = self.codec
        spans = []
        for slot, part in zip(slots.tolist(), which.tolist()):
            name, offsets, data = parts[part]
            local = slot - int(firsts[part])
            spans.append((name, int(offsets[local]), int(offsets[local + 1]), data))
        self._check_sums(key, slots, [data[a:b] for _, a, b, data in spans], spans)
        for i, (slot, (name, begin, end, data)) in enumerate(zip(slots.tolist(), spans)):
            target = out[i, ..., 0] if channels == 1 else out[i]
            try:
                codec.decode_into(data[begin:end], target)
            except (ValueError, RuntimeError) as err:
                raise StoreError(
                    f"{self.generation_path / name}: frame {slot} (bytes {begin}-{end}) does "
                    f"not decode to a {channels}x{height}x{width} {codec.name} image ({err})"
                ) from None
        return out

    def _check_sums(self, key: str, slots: np.ndarray, frames, where) -> None:
        """StoreError naming the file and the first of ``slots`` whose ``frames`` (buffers)
        fail their recorded checksums; ``where`` is the file, or each frame's (name,
        begin, end, data) span of an encoded store."""
        sums = self._camera(key).sums
        bad = np.flatnonzero(frame_checksums(frames) != sums[slots])
        if bad.size:
            i = int(bad[0])
            name = where if isinstance(where, str) else where[i][0]
            span = "" if isinstance(where, str) else f", bytes {where[i][1]}-{where[i][2]}"
            raise self._damaged(name, int(slots[i]), span)

    def _damaged(self, name: str, slot: int, span: str = "") -> StoreError:
        row = int(np.searchsorted(self.global_from, self.positions[slot], side="right")) - 1
        episode = int(self.episodes[row])
        step = int(self.positions[slot]) - int(self.global_from[row])
        return StoreError(
            f"{self.generation_path / name}: frame {slot} (episode {episode}, timestep "
            f"{step}{span}) fails its checksum: the stored bytes are not the bytes that were "
            "written; rebuild the store with `frameskip materialize --force`"
        )

    def _checked_slots(self, slots) -> np.ndarray:
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        n = self.positions.size
        if slots.size and (int(slots.min()) < 0 or int(slots.max()) >= n):
            raise IndexError(f"frame store {self.path} holds {n} frames; asked for slots {slots}")
        return slots

    def _camera(self, key: str) -> _Camera:
        if key not in self._cameras:
            raise KeyError(f"camera {key!r} is not in the store {self.path} ({self.cameras})")
        return self._cameras[key]

    def camera(self, key: str) -> np.ndarray:
        """(N, C, H, W) uint8 of a raw store, memory-mapped (a plain ndarray view of the map:
        indexing it skips ``np.memmap``'s per-call Python overhead). What it serves is not
        checked frame by frame; :meth:`frames` reads any store, checked."""
        raw = self._camera(key).raw
        if raw is None:
            raise StoreError(
                f"{self.path} holds {self.codec.label} frames, not a raw array; use frames()"
            )
        return raw

    def bytes(self) -> int:
        """Bytes on disk (the files of the loaded generation, manifest aside)."""
        return sum(int(entry["bytes"]) for entry in self.manifest["files"].values())

    def verify(self, level: str = "full") -> None:
        """Check this store again at ``level`` (see :data:`VERIFY_LEVELS`) and that its
        files are the ones it verified before (:meth:`check_unchanged`); StoreError."""
        if level not in VERIFY_LEVELS:
            raise ValueError(f"verify must be one of {list(VERIFY_LEVELS)}, got {level!r}")
        self.check_unchanged()
        _verify(self, level)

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

    def slots_many(
        self, episodes: np.ndarray, timesteps: np.ndarray, timestamps: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`slots` for a batch: (B,) episodes, (B, k) timesteps and timestamps ->
        ((B, k) int64 slots, (B,) bool: whether item b's k frames are all stored; the slots
        of an item that is not are meaningless)."""
        episodes = np.asarray(episodes, dtype=np.int64)
        timesteps = np.asarray(timesteps, dtype=np.int64)
        shape = timesteps.shape
        if self.positions.size == 0 or self.episodes.size == 0:
            return np.zeros(shape, dtype=np.int64), np.zeros(shape[0], dtype=bool)
        rows = np.minimum(np.searchsorted(self.episodes, episodes), self.episodes.size - 1)
        known = self.episodes[rows] == episodes
        wanted = self.global_from[rows][:, None] + timesteps
        slots = np.minimum(np.searchsorted(self.positions, wanted), self.positions.size - 1)
        hit = (self.positions[slots] == wanted) & (
            self.timestamps[slots] == np.asarray(timestamps, dtype=np.float64)
        )
        return slots, known & hit.all(axis=1)

    def check_unchanged(self) -> None:
        """Raise :class:`StoreError` if a file this store maps is not the file it verified,
        unchanged: same device and inode, size, modification and change times. O(files)
        ``fstat`` calls on the descriptors kept beside the maps. A change time moved with
        the link count alone is a link added or removed, accepted; with the link count
        unchanged (permissions changed, or a rewrite with its modification time set back)
        the file's checksum is compared again. Also raises the refusal of a refused store."""
        self._raise_refusal()
        for name, recorded, now in self._files.changed():
            self._judge(name, recorded, now, "it was verified")
            self._files.accept(name, now)

    def _judge(self, name: str, recorded, now, since: str) -> None:
        expected = self.manifest["files"][name]["xxh3_128"]
        label = f"frame store {self.path}: {self.generation}/{name}"
        problem = self._files.unexplained(name, recorded, now, expected, label)
        if problem is not None:
            raise StoreError(
                f"frame store {self.path} changed since {since}: {self.generation}/{name}: "
                f"{problem}; a memory map of it would not serve the frames that were "
                "verified; load it again, or rebuild it with `frameskip materialize --force`"
            )

    def _raise_refusal(self) -> None:
        refusal = self.__dict__.get("_refusal")
        if refusal is not None:
            raise StoreError(refusal)

    def __repr__(self) -> str:
        if "_refusal" in self.__dict__:
            return f"<FrameStore {str(self.path)!r} refused: {self.__dict__['_refusal']}>"
        return f"<FrameStore {str(self.path)!r} ratio={self.ratio:g} frames={self.positions.size}>"

    def __getattr__(self, name: str):
        if not name.startswith("__"):  # protocol probes (copy, numpy) stay probes
            self._raise_refusal()
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __getstate__(self) -> dict:
        if "_refusal" in self.__dict__:
            return self.__dict__["_state"]
        return {
            "path": str(self.path),
            "build_id": self.build_id,
            "files": self._files.identities(),
        }

    def __setstate__(self, state: dict) -> None:
        try:
            loaded = FrameStore.load(state["path"], verify="headers")
            if loaded.build_id != state["build_id"]:
                raise StoreError(
                    f"frame store {state['path']} was rebuilt since it was pickled (build "
                    f"{state['build_id']}, now {loaded.build_id}); load it again"
                )
            now = loaded._files.identities()
            for name, sent in state.get("files", {}).items():
                if name not in now:
                    raise StoreError(f"frame store {state['path']}: {name} is missing")
                if not sent.same(now[name]):
                    loaded._judge(name, sent, now[name], "the process that pickled it loaded it")
        except (StoreError, OSError) as err:
            self.__dict__.update(path=Path(state["path"]), _state=state, _refusal=str(err))
            return
        self.__dict__.update(loaded.__dict__)


def is_store(path: Path) -> bool:
    """Whether ``path`` holds a frame store (of this layout or an older one), loadable or
    not: the manifest of the generation its ``CURRENT`` names, or its own manifest, has a
    ``frameskip-frames/`` format."""
    manifest = path / MANIFEST
    try:
        pointer = parse_pointer((path / POINTER).read_bytes()[:256])
        if pointer is not None:
            manifest = path / pointer / MANIFEST
        found = json.loads(manifest.read_text()).get("format")
    except (OSError, ValueError, AttributeError):
        return False
    return isinstance(found, str) and found.startswith("frameskip-frames/")


# -- opening a generation -------------------------------------------------------------------------


def _read_pointer(root: Path) -> str:
    """The generation ``root/CURRENT`` names; StoreError when ``root`` is no store."""
    file = root / POINTER
    if not os.path.lexists(file):
        older = root / MANIFEST
        if older.is_file():
            try:
                found = json.loads(older.read_text()).get("format")
            except (OSError, ValueError, AttributeError):
                found = None
            raise StoreError(
                f"{older}: not a {STORE_FORMAT} store"
                + (f" ({found}, written by an older version" if found else " (unreadable")
                + ": rebuild it with `frameskip materialize --force`)"
            )
        raise StoreError(f"{root} is not a frame store (no {POINTER}; see `frameskip materialize`)")
    fd = _open_regular(file)
    with os.fdopen(fd, "rb") as fh:
        raw = fh.read(256)
    name = parse_pointer(raw)
    if name is None:
        raise StoreError(f"{file}: holds {raw[:80]!r}, not gen-<32 hex> (a damaged store)")
    return name


def _open_generation(root: Path, generation: str, verify: str) -> FrameStore:
    """Map one generation of the store ``root`` and check it at ``verify``."""
    gen = root / generation
    if gen.is_symlink() or not gen.is_dir():
        raise StoreError(f"{gen} is missing or not a directory (a damaged store)")
    manifest = _read_manifest(gen)
    folder = gen / "cameras"
    if folder.is_symlink() or not folder.is_dir():
        raise StoreError(
            f"{folder} is a symbolic link or not a directory; a store must not point outside itself"
        )
    files = OpenFiles()
    entries = manifest["files"]
    arrays = {name: _load_array(gen, f"{name}.npy", files, entries) for name in INDEX_ARRAYS}
    n = int(manifest["frames"])
    for name, dtype, shape in (
        ("positions", "<i8", (n,)),
        ("timestamps", "<f8", (n,)),
        ("episodes", "<i8", None),
        ("global_from", "<i8", arrays["episodes"].shape),
    ):
        _check_array(gen / f"{name}.npy", arrays[name], dtype, shape)
    codec = Codec.from_record(manifest["codec"])
    cameras = {}
    for key, shape in manifest["cameras"].items():
        sums = _load_array(gen, f"cameras/{key}.xxh3.npy", files, entries)
        _check_array(gen / f"cameras/{key}.xxh3.npy", sums, "<u8", (n,))
        if codec.encoded:
            cameras[key] = _Camera(sums, parts=_map_parts(gen, key, manifest, files))
            continue
        raw = _load_array(gen, f"cameras/{key}.npy", files, entries)
        _check_array(gen / f"cameras/{key}.npy", raw, "|u1", (n, *shape))
        cameras[key] = _Camera(sums, raw=raw.view(np.ndarray))
    store = FrameStore(
        path=root,
        generation=generation,
        manifest=manifest,
        **arrays,
        _cameras=cameras,
        _files=files,
    )
    _verify(store, verify)
    return store


def _verify(store: FrameStore, level: str) -> None:
    """The checks of ``level`` beyond the headers, through the descriptors of the mapped
    files (the bytes checked are the bytes served), then that no file changed meanwhile."""
    if level == "headers":
        return
    gen, entries = store.generation_path, store.manifest["files"]
    index, data = layout(store.manifest)
    for name in index + (data if level == "full" else []):
        digest = fd_checksum(store._files.fd(name))
        if digest != entries[name]["xxh3_128"]:
            if name in data:
                _first_damaged(store, name)
            raise StoreError(
                f"{gen / name}: fails its checksum (xxh3-128 {digest}, the manifest records "
                f"{entries[name]['xxh3_128']}): a damaged store; rebuild it with "
                "`frameskip materialize --force`"
            )
    positions = np.asarray(store.positions)
    if positions.size > 1 and not np.all(np.diff(positions) > 0):
        raise StoreError(f"{gen / 'positions.npy'}: not strictly ascending")
    _check_offsets(store)
    for name, what in store._files.settle():
        raise StoreError(f"{gen / name} changed while it was verified: {what}")


def _first_damaged(store: FrameStore, name: str, block: int = 256) -> None:
    """Raise the StoreError of the first frame of the data file ``name`` that fails its
    checksum (none may: the damage can lie outside every frame, e.g. a header's padding)."""
    key = name.split("/", 1)[1].split(".part-")[0].removesuffix(".npy")
    n = store.positions.size
    if name.endswith(".npy"):
        for lo in range(0, n, block):
            slots = np.arange(lo, min(lo + block, n))
            store._check_sums(key, slots, store.camera(key)[lo : lo + slots.size], name)
        return
    part = int(name.rsplit(".part-", 1)[1].split(".")[0])
    first, last = store.manifest["parts"][part], store.manifest["parts"][part + 1]
    for lo in range(first, last, block):
        store.decode(key, np.arange(lo, min(lo + block, last)))


def _map_parts(gen: Path, key: str, manifest: dict, files: OpenFiles) -> tuple:
    """(file name, (n + 1,) int64 byte offsets, uint8 bytes) of every part of an encoded
    camera, mapped (their values are checked by :func:`_check_offsets`)."""
    firsts, entries = manifest["parts"], manifest["files"]
    parts = []
    for p in range(len(firsts) - 1):
        base = f"cameras/{key}.part-{p:05d}"
        offsets = _load_array(gen, f"{base}.offsets.npy", files, entries)
        n = int(firsts[p + 1] - firsts[p])
        _check_array(gen / f"{base}.offsets.npy", offsets, "<i8", (n + 1,))
        data = _load_bytes(gen, f"{base}.bin", files, entries)
        parts.append((f"{base}.bin", offsets.view(np.ndarray), data))
    return tuple(parts)


def _check_offsets(store: FrameStore) -> None:
    """Every encoded part's offsets start at 0, grow strictly (no frame is empty) and end
    at its data file's size."""
    gen = store.generation_path
    for camera in store._cameras.values():
        for name, offsets, data in camera.parts:
            base = name.removesuffix(".bin")
            if int(offsets[0]) != 0 or int(offsets[-1]) != data.size:
                raise StoreError(
                    f"{gen / base}.offsets.npy: offsets span bytes {int(offsets[0])}-"
                    f"{int(offsets[-1])}, but {name} holds {data.size}"
                )
            steps = np.diff(offsets)
            if steps.size and not np.all(steps > 0):
                bad = int(np.argmax(steps <= 0))
                raise StoreError(
                    f"{gen / base}.offsets.npy: offsets do not grow at frame {bad} "
                    f"({int(offsets[bad])} -> {int(offsets[bad + 1])})"
                )


def _check_array(path: Path, array: np.ndarray, dtype: str, shape: tuple | None) -> None:
    if array.dtype.str != dtype or (shape is not None and array.shape != tuple(shape)):
        want = f"{np.dtype(dtype).name}{list(shape) if shape is not None else '[...]'}"
        raise StoreError(f"{path}: holds {array.dtype}{list(array.shape)}, expected {want}")
    if shape is None and array.ndim != 1:
        raise StoreError(f"{path}: holds {array.dtype}{list(array.shape)}, expected one axis")


def _open_regular(path: Path) -> int:
    """A read-only descriptor of the regular file ``path`` (symbolic links not followed);
    StoreError naming the file when it is missing, unreadable or not a regular file."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except FileNotFoundError:
        raise StoreError(f"{path} is missing (an incomplete frame store?)") from None
    except OSError as err:
        raise StoreError(f"{path}: unreadable ({err})") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise StoreError(f"{path} is not a regular file")
    return fd


def _open_recorded(root: Path, name: str, files: OpenFiles, entries: dict) -> int:
    """:func:`_open_regular` of ``root / name``, kept in ``files``, of the size recorded."""
    fd = _open_regular(root / name)
    identity = files.add(name, fd)
    if identity.size != entries[name]["bytes"]:
        os.close(fd)
        raise StoreError(
            f"{root / name}: {identity.size} bytes, the manifest records "
            f"{entries[name]['bytes']} (truncated, extended or replaced)"
        )
    return fd


def _load_array(root: Path, name: str, files: OpenFiles, entries: dict) -> np.ndarray:
    """Memory-map ``root / name`` read-only (a regular ``.npy`` file of the recorded size,
    C order, no pickled objects); its descriptor and identity go to ``files``."""
    path = root / name
    fd = _open_recorded(root, name, files, entries)
    with os.fdopen(fd, "rb") as fh:
        fmt = np.lib.format
        try:
            version = fmt.read_magic(fh)
            reader = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
            shape, fortran, dtype = reader(fh)
        except Exception as err:  # numpy's header parser raises many kinds on garbage
            raise StoreError(f"{path}: unreadable ({err})") from None
        offset = fh.tell()
        size = os.fstat(fd).st_size
        if fortran or dtype.hasobject:
            raise StoreError(f"{path}: unreadable (Fortran order or objects)")
        if offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize != size:
            raise StoreError(f"{path}: unreadable (truncated or has trailing bytes)")
        if int(np.prod(shape, dtype=np.int64)) == 0:
            empty = np.empty(shape, dtype=dtype)
            empty.flags.writeable = False
            return empty
        return np.memmap(fh, dtype=dtype, mode="r", offset=offset, shape=tuple(shape))


def _load_bytes(root: Path, name: str, files: OpenFiles, entries: dict) -> np.ndarray:
    """Memory-map the regular file ``root / name`` (of the recorded size) read-only as
    (size,) uint8 (a plain ndarray view: slicing it costs no ``np.memmap`` bookkeeping);
    its descriptor and identity go to ``files``."""
    fd = _open_recorded(root, name, files, entries)
    with os.fdopen(fd, "rb") as fh:
        size = os.fstat(fd).st_size
        if size == 0:
            empty = np.empty(0, dtype=np.uint8)
            empty.flags.writeable = False
            return empty
        return np.memmap(fh, dtype=np.uint8, mode="r", shape=(size,)).view(np.ndarray)


def _read_manifest(gen: Path) -> dict:
    """A generation's manifest, checked (:func:`_check_manifest`); StoreError naming the
    file when it is missing, unreadable, of another format or malformed."""
    manifest_path = gen / MANIFEST
    fd = _open_regular(manifest_path)
    with os.fdopen(fd, "rb") as fh:
        raw = fh.read()
    try:
        manifest = json.loads(raw)
    except ValueError as err:
        raise StoreError(f"{manifest_path}: unreadable manifest ({err})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != STORE_FORMAT:
        found = manifest.get("format") if isinstance(manifest, dict) else None
        older = isinstance(found, str) and found.startswith("frameskip-frames/")
        raise StoreError(
            f"{manifest_path}: not a {STORE_FORMAT} manifest"
            + (
                f" ({found}, written by another version: rebuild it with "
                "`frameskip materialize --force`)"
                if older
                else ""
            )
        )
    for key in (
        "ratio",
        "cameras",
        "frames",
        "fingerprint",
        "delta_indices",
        "codec",
        "build_id",
        "complete",
        "files",
    ):
        if key not in manifest:
            raise StoreError(f"{manifest_path}: the manifest has no {key!r}")
    _check_manifest(manifest, manifest_path)
    return manifest


def _check_manifest(manifest: dict, where: Path) -> None:
    """StoreError naming ``where`` unless the manifest's frame count, cameras (names that
    are plain file names, (C, H, W) shapes), codec and parts are well formed."""

    def bad(what: str) -> StoreError:
        return StoreError(f"{where}: {what}")

    n = manifest["frames"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        raise bad(f"frames is {n!r}, not a count")
    cameras = manifest["cameras"]
    if not isinstance(cameras, dict):
        raise bad("cameras is not a mapping of camera keys to frame shapes")
    for key, shape in cameras.items():
        if not key or "/" in key or "\\" in key or key.startswith(".") or "\0" in key:
            raise bad(f"camera key {key!r} is not a plain file name")
        if (
            not isinstance(shape, list)
            or len(shape) != 3
            or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in shape)
        ):
            raise bad(f"camera {key!r} has shape {shape!r}, not [channels, height, width]")
    try:
        codec = Codec.from_record(manifest["codec"])
    except CodecError as err:
        raise bad(f"codec: {err}") from None
    if manifest["complete"] is not True:
        raise bad("complete is not true (an unfinished build)")
    if not isinstance(manifest["build_id"], str) or not re.fullmatch(
        r"[0-9a-f]{32}", manifest["build_id"]
    ):
        raise bad(f"build_id is {manifest['build_id']!r}, not 32 hex digits")
    if codec.encoded:
        parts = manifest.get("parts")
        if (
            not isinstance(parts, list)
            or len(parts) < 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in parts)
            or parts[0] != 0
            or parts[-1] != n
            or any(b < a for a, b in zip(parts, parts[1:]))
        ):
            raise bad(f"parts is {parts!r}, not ascending frame boundaries from 0 to {n}")
    _check_files(manifest, bad)


def _check_files(manifest: dict, bad) -> None:
    """The manifest's ``files``: exactly the layout's files, each with its size in bytes
    and its xxh3-128 checksum."""
    files = manifest["files"]
    if not isinstance(files, dict):
        raise bad("files is not a mapping of file names to sizes and checksums")
    index, data = layout(manifest)
    expected = set(index) | set(data)
    if set(files) != expected:
        extra, missing = sorted(set(files) - expected), sorted(expected - set(files))
        raise bad(f"files does not list the layout's files (unexpected {extra}, missing {missing})")
    for name, entry in files.items():
        size = entry.get("bytes") if isinstance(entry, dict) else None
        digest = entry.get("xxh3_128") if isinstance(entry, dict) else None
        if isinstance(size, bool) or not isinstance(size, int) or size < 0:
            raise bad(f"files.{name}.bytes is {size!r}, not a size in bytes")
        if not isinstance(digest, str) or not re.fullmatch(r"[0-9a-f]{32}", digest):
            raise bad(f"files.{name}.xxh3_128 is {digest!r}, not 32 hex digits")


def describe(path: Path) -> str:
    """One line for ``frameskip info``: ratio, codec (quality), cameras, frames held, bytes on
    disk and, for JPEG, the error against the video-decoded frames (or why not loadable)."""
    from frameskip.framestore.codec import describe_error

    try:
        store = FrameStore.load(path)
    except StoreError as err:
        return f"{path.name}: not loadable ({err})"
    m = store.manifest
    held, total = int(m["frames"]), max(int(m.get("total_frames") or 0), 1)
    shapes = ", ".join(f"{k} {'x'.join(map(str, v))}" for k, v in m["cameras"].items())
    codec = store.codec
    quality = f" quality {codec.quality}" if codec.quality is not None else ""
    errors = m.get("errors") or {}
    error = "; ".join(f"{k}: {describe_error(v)}" for k, v in errors.items() if not codec.exact)
    return (
        f"{path.name}: r={store.ratio:g}, codec {codec.name}{quality}, {held:,} of {total:,} "
        f"frames held ({held / total:.0%}), offsets {m['delta_indices']}, "
        f"{store.bytes() / 2**20:,.1f} MiB on disk; {shapes}" + (f"; {error}" if error else "")
    )
