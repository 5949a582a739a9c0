"""The store on disk: its paths, which frames it holds, its fingerprint, and the loaded,
read-only :class:`FrameStore`."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

STORE_FORMAT = "frameskip-frames/1"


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
