"""The store on disk: its paths, which frames it holds, its fingerprint, and the loaded,
read-only :class:`FrameStore`."""

from __future__ import annotations

import hashlib
import json
import os
import stat
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.fileid import OpenFiles
from frameskip.framestore.codec import Codec, CodecError

STORE_FORMAT = "frameskip-frames/2"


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
    frames in ``codec`` (default raw)."""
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


# -- the store ------------------------------------------------------------------------------------


@dataclass(repr=False)
class FrameStore:
    """A loaded store; camera arrays are memory-mapped read-only (workers share pages).

    Every file's identity (device, inode, size, modification and change times) is recorded
    when it is mapped; :meth:`check_unchanged` compares it again (the training dataset does
    before a process serves its first item). Pickles by path with those identities, so
    DataLoader workers map the files again and refuse them unless they are the very files
    the sending process loaded, unchanged; a store that cannot be reopened unpickles as a
    *refused* store whose every use raises the StoreError saying why.
    """

    path: Path
    manifest: dict
    episodes: np.ndarray
    global_from: np.ndarray
    positions: np.ndarray
    timestamps: np.ndarray
    _files: OpenFiles = field(default_factory=OpenFiles, compare=False)

    @classmethod
    def load(cls, path: str | Path) -> FrameStore:
        """Open a store; StoreError naming the file when it is missing or malformed."""
        path = Path(path)
        manifest = _read_manifest(path)
        arrays = {}
        files = OpenFiles()
        for name in ("episodes", "global_from", "positions", "timestamps"):
            arrays[name] = _load_array(path, f"{name}.npy", files)
        n = int(manifest["frames"])
        if arrays["positions"].shape != (n,) or arrays["timestamps"].shape != (n,):
            raise StoreError(f"{path}: positions/timestamps do not hold {n} frames")
        if arrays["episodes"].shape != arrays["global_from"].shape:
            raise StoreError(f"{path}: episodes.npy and global_from.npy differ in length")
        if n > 1 and not np.all(np.diff(arrays["positions"]) > 0):
            raise StoreError(f"{path}/positions.npy: not strictly ascending")
        store = cls(path=path, manifest=manifest, **arrays, _files=files)
        for key, shape in manifest["cameras"].items():
            if store.codec.encoded:
                store._parts(key)  # maps and bounds-checks every part and offsets table
                continue
            array = store.camera(key)
            if array.dtype != np.uint8 or list(array.shape) != [n, *shape]:
                raise StoreError(
                    f"{path}: camera {key!r} holds {array.dtype}{list(array.shape)}, "
                    f"the manifest says uint8{[n, *shape]}"
                )
        return store

    @property
    def codec(self) -> Codec:
        """How the frames are kept (raw, png or jpeg with its quality)."""
        codec = self.__dict__.get("_codec")
        if codec is None:
            codec = self.__dict__["_codec"] = Codec.from_record(self.manifest["codec"])
        return codec

    @property
    def ratio(self) -> float:
        return float(self.manifest["ratio"])

    @property
    def cameras(self) -> list[str]:
        return list(self.manifest["cameras"])

    @property
    def size(self) -> int | None:
        return self.manifest.get("size")

    def frames(self, key: str, slots, out: np.ndarray | None = None) -> np.ndarray:
        """(S, C, H, W) uint8: the stored frames at ``slots`` (rows of :attr:`positions`) of
        camera ``key`` (written into ``out`` when given), decoded for an encoded store.
        StoreError naming the file and frame when one does not decode to the recorded
        shape; IndexError for a slot outside the store."""
        slots = self._checked_slots(slots)
        shape = (slots.size, *self.manifest["cameras"][key])
        out = np.empty(shape, dtype=np.uint8) if out is None else out
        if not self.codec.encoded:
            return np.take(self.camera(key), slots, axis=0, out=out, mode="clip")
        out[...] = self.decode(key, slots).transpose(0, 3, 1, 2)
        return out

    def decode(self, key: str, slots, out: np.ndarray | None = None) -> np.ndarray:
        """(S, H, W, C) uint8: the encoded frames at ``slots`` decoded as the images hold
        them (channels last; :meth:`frames` gives LeRobot's (C, H, W)), into ``out`` when
        given. StoreError naming the file and frame when one does not decode to the
        recorded shape."""
        slots = self._checked_slots(slots)
        channels, height, width = self.manifest["cameras"][key]
        parts = self._parts(key)
        if out is None:
            out = np.empty((slots.size, height, width, channels), dtype=np.uint8)
        firsts = self.__dict__["_part_firsts"]
        which = np.searchsorted(firsts, slots, side="right") - 1
        codec = self.codec
        for i, (slot, part) in enumerate(zip(slots.tolist(), which.tolist())):
            name, offsets, data = parts[part]
            local = slot - int(firsts[part])
            begin, end = int(offsets[local]), int(offsets[local + 1])
            target = out[i, ..., 0] if channels == 1 else out[i]
            try:
                codec.decode_into(data[begin:end], target)
            except (ValueError, RuntimeError) as err:
                raise StoreError(
                    f"{self.path / name}: frame {slot} (bytes {begin}-{end}) does not decode "
                    f"to a {channels}x{height}x{width} {codec.name} image ({err})"
                ) from None
        return out

    def _checked_slots(self, slots) -> np.ndarray:
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        n = self.positions.size
        if slots.size and (int(slots.min()) < 0 or int(slots.max()) >= n):
            raise IndexError(f"frame store {self.path} holds {n} frames; asked for slots {slots}")
        return slots

    def _parts(self, key: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """(file name, (n + 1,) int64 byte offsets, uint8 bytes) of every part of an encoded
        camera, mapped and bounds-checked once: offsets start at 0, grow strictly (no frame
        is empty) and end at the data file's size."""
        cache = self.__dict__.setdefault("_encoded", {})
        if key in cache:
            return cache[key]
        if key not in self.manifest["cameras"]:
            raise KeyError(f"camera {key!r} is not in the store {self.path} ({self.cameras})")
        firsts = np.asarray(self.manifest["parts"], dtype=np.int64)
        self.__dict__["_part_firsts"] = firsts[:-1]
        parts = []
        for p in range(firsts.size - 1):
            base = f"cameras/{key}.part-{p:05d}"
            offsets = _load_array(self.path, f"{base}.offsets.npy", self._files)
            n = int(firsts[p + 1] - firsts[p])
            if offsets.dtype != np.int64 or offsets.shape != (n + 1,):
                raise StoreError(
                    f"{self.path / base}.offsets.npy: {offsets.dtype}{list(offsets.shape)}, "
                    f"expected int64[{n + 1}] (the byte offsets of {n} frames)"
                )
            offsets = offsets.view(np.ndarray)
            data = _load_bytes(self.path, f"{base}.bin", self._files)
            if int(offsets[0]) != 0 or int(offsets[-1]) != data.size:
                raise StoreError(
                    f"{self.path / base}.offsets.npy: offsets span bytes {int(offsets[0])}-"
                    f"{int(offsets[-1])}, but {base}.bin holds {data.size}"
                )
            if n and not np.all(np.diff(offsets) > 0):
                bad = int(np.argmax(np.diff(offsets) <= 0))
                raise StoreError(
                    f"{self.path / base}.offsets.npy: offsets do not grow at frame {bad} "
                    f"({int(offsets[bad])} -> {int(offsets[bad + 1])})"
                )
            parts.append((f"{base}.bin", offsets, data))
        cache[key] = parts
        return parts

    def camera(self, key: str) -> np.ndarray:
        """(N, C, H, W) uint8 of a raw store, memory-mapped (a plain ndarray view of the map:
        indexing it skips ``np.memmap``'s per-call Python overhead); :meth:`frames` reads
        any store."""
        cache = self.__dict__.setdefault("_arrays", {})
        if key not in cache:
            if key not in self.manifest["cameras"]:
                raise KeyError(f"camera {key!r} is not in the store {self.path} ({self.cameras})")
            if self.codec.encoded:
                raise StoreError(
                    f"{self.path} holds {self.codec.label} frames, not a raw array; use frames()"
                )
            array = _load_array(self.path, f"cameras/{key}.npy", self._files)
            cache[key] = array.view(np.ndarray)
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
        """Raise :class:`StoreError` if a file this store maps is not the file it loaded,
        unchanged (same device and inode, size, modification and change times; a change
        time moved with the link count alone is a link added or removed, accepted).
        O(files) ``fstat`` calls on the descriptors kept beside the maps. Also raises the
        refusal of a refused store."""
        self._raise_refusal()
        for name, recorded, now in self._files.changed():
            self._judge(name, recorded, now, "it was loaded")
            self._files.accept(name, now)

    def _judge(self, name: str, recorded, now, since: str) -> None:
        if recorded.status_only(now):
            return
        raise StoreError(
            f"frame store {self.path} changed since {since}: {name}: "
            + "; ".join(recorded.differences(now))
            + "; a memory map of it would not serve the frames that were stored; load it "
            "again, or rebuild it with `frameskip materialize --force`"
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
            "build_id": self.manifest.get("build_id"),
            "files": self._files.identities(),
        }

    def __setstate__(self, state: dict) -> None:
        try:
            loaded = FrameStore.load(state["path"])
            if loaded.manifest.get("build_id") != state["build_id"]:
                raise StoreError(
                    f"frame store {state['path']} was rebuilt since it was pickled (build "
                    f"{state['build_id']}, now {loaded.manifest.get('build_id')}); load it again"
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


def _load_array(root: Path, name: str, files: OpenFiles) -> np.ndarray:
    """Memory-map ``root / name`` read-only (a regular ``.npy`` file, C order, no
    pickled objects); its descriptor and identity go to ``files``."""
    path = root / name
    fd = _open_regular(path)
    with os.fdopen(fd, "rb") as fh:
        files.add(name, fd)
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


def _read_manifest(path: Path) -> dict:
    """The store's manifest, checked (:func:`_check_manifest`); StoreError naming the
    file when it is missing, unreadable, of another format or malformed."""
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
        found = manifest.get("format") if isinstance(manifest, dict) else None
        older = isinstance(found, str) and found.startswith("frameskip-frames/")
        raise StoreError(
            f"{manifest_path}: not a {STORE_FORMAT} manifest"
            + (
                f" ({found}, written by an older version: rebuild it with "
                "`frameskip materialize --force`)"
                if older
                else ""
            )
        )
    for key in ("ratio", "cameras", "frames", "fingerprint", "delta_indices", "codec"):
        if key not in manifest:
            raise StoreError(f"{manifest_path}: the manifest has no {key!r}")
    _check_manifest(manifest, manifest_path)
    return manifest


def _load_bytes(root: Path, name: str, files: OpenFiles) -> np.ndarray:
    """Memory-map the regular file ``root / name`` read-only as (size,) uint8 (a plain
    ndarray view: slicing it costs no ``np.memmap`` bookkeeping); its descriptor and
    identity go to ``files``."""
    path = root / name
    fd = _open_regular(path)
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fd)
        files.add(name, fd)
        if st.st_size == 0:
            empty = np.empty(0, dtype=np.uint8)
            empty.flags.writeable = False
            return empty
        return np.memmap(fh, dtype=np.uint8, mode="r", shape=(st.st_size,)).view(np.ndarray)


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
