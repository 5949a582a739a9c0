"""Serving a store: LeRobot's video queries answered from it (:class:`StoreServer`), items
assembled from numpy copies of the dataset's columns (:class:`LeRobotRows`), a whole batch
at a time: one gather per column, one store read and one uint8 -> float32 conversion per
camera for all the batch's frames the store holds."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator, Sequence

import numpy as np

from frameskip.framestore.decode import _Decoder, _reader_of, resize
from frameskip.framestore.format import (
    FrameStore,
    StoreMismatchError,
    _differences,
    fingerprint,
)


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
            fingerprint(
                base,
                cache,
                self.store.ratio,
                self.store.cameras,
                self.store.size,
                self.store.codec,
            ),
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
            return rows.items(positions, self)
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
                    frames = torch.from_numpy(self.store.frames(key, slots))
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

    def batch_videos(self, episodes: np.ndarray, stamps: dict[str, np.ndarray]) -> dict:
        """Every item's frames per camera: ``episodes`` (B,) int64 episode indices and, per
        camera, (B, k) float64 query timestamps -> ``{camera: [B tensors]}``, each what
        :meth:`_query_videos` gives that item (k frames, squeezed when k = 1). Frames the
        store holds for all of an item's k timestamps are read in one store call per
        camera and converted in one operation; the other items go through
        :meth:`_query_videos` one by one."""
        import torch

        out: dict[str, list] = {}
        for key, times in stamps.items():
            found = np.zeros(episodes.size, dtype=bool)
            slots = None
            if key in self.store.manifest["cameras"]:
                steps = np.rint(times * self.fps).astype(np.int64)
                slots, found = self.store.slots_many(episodes, steps, times)
            frames: list = [None] * episodes.size
            if found.any():
                assert slots is not None
                k = times.shape[1]
                held = torch.from_numpy(self._read(key, slots[found].ravel()))
                held = held.unflatten(0, (-1, k))
                if k == 1:
                    held = held.squeeze(1)
                for i, one in zip(np.flatnonzero(found).tolist(), held.unbind(0)):
                    frames[i] = one
            for i in np.flatnonzero(~found).tolist():
                one = {key: [float(t) for t in times[i]]}
                frames[i] = self._query_videos(one, int(episodes[i]))[key]
            out[key] = frames
        return out

    def _read(self, key: str, slots: np.ndarray) -> np.ndarray:
        """(S, C, H, W) frames of camera ``key`` at ``slots``, in the dataset's dtype: uint8,
        or float32 = uint8 / 255 computed in float32 (bit for bit LeRobot's conversion).
        Written into arrays reused from batch to batch (:class:`_Buffers`)."""
        import torch

        buffers = self.__dict__.get("_buffers")
        if buffers is None:
            buffers = self.__dict__["_buffers"] = _Buffers()
        store = self.store
        shape = (slots.size, *store.manifest["cameras"][key])
        frames = buffers.take(f"{key}/uint8", shape, np.uint8)
        if store.codec.encoded:
            channels, height, width = shape[1:]
            hwc = buffers.take(f"{key}/hwc", (slots.size, height, width, channels), np.uint8)
            frames[...] = store.decode(key, slots, out=hwc).transpose(0, 3, 1, 2)
        else:
            store.frames(key, slots, out=frames)
        if self.return_uint8:
            return frames
        out = buffers.take(f"{key}/float32", shape, np.float32)
        torch.from_numpy(out).copy_(torch.from_numpy(frames)).div_(255.0)
        return out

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
        state.pop("_buffers", None)
        state["_decode"] = None
        state["_rows"] = None  # rebuilt in each worker from the memory-mapped Arrow table
        return state


class _Buffers:
    """Arrays reused from batch to batch: :meth:`take` hands out the first ``n`` rows of a
    kept array when no array or tensor made from it is alive any more (its reference count
    says so: numpy views and ``torch.from_numpy`` tensors hold a reference to it), else a
    fresh array. Memory a process touches for the first time costs page faults, which for
    a batch of float32 frames cost more than converting them."""

    def __init__(self) -> None:
        self._arrays: dict[str, np.ndarray] = {}

    def take(self, name: str, shape: tuple, dtype) -> np.ndarray:
        array = self._arrays.get(name)
        free = array is not None and sys.getrefcount(array) == 3  # dict, local, argument
        if (
            not free
            or array is None
            or array.dtype != dtype
            or array.shape[1:] != tuple(shape[1:])
            or array.shape[0] < shape[0]
        ):
            array = np.empty(shape, dtype=dtype)
            self._arrays[name] = array
        return array[: shape[0]]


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
        top = max(self.bounds, default=-1) + 1
        self.episode_from = np.zeros(top, dtype=np.int64)
        self.episode_to = np.zeros(top, dtype=np.int64)
        for e, (a, b) in self.bounds.items():
            self.episode_from[e], self.episode_to[e] = a, b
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

    def items(self, positions: Sequence[int], server: StoreServer) -> list[dict]:
        """The items at ``positions`` (rows of the dataset's table), as :meth:`item` makes
        each, built for the whole batch at once: every column gathered once, the delta
        queries and their padding computed as arrays, the camera frames from
        ``server.batch_videos``; each item's tensors are rows of those batch tensors."""
        import torch

        rows = np.asarray(positions, dtype=np.int64)
        columns = self.columns
        batch = {name: torch.from_numpy(array[rows]) for name, array in columns.items()}
        n = rows.size
        per_item: list[dict] = [{} for _ in range(n)]
        episodes = columns["episode_index"][rows]
        absolute = columns["index"][rows]
        padding: dict[str, torch.Tensor] = {}
        stamps: dict[str, np.ndarray] = {}
        if self.delta is not None:
            start, end = self.episode_from[episodes], self.episode_to[episodes]
            for key, offsets in self.delta.items():
                wanted = absolute[:, None] + np.asarray(offsets, dtype=np.int64)[None, :]
                query = np.clip(wanted, start[:, None], end[:, None] - 1)
                outside = (wanted < start[:, None]) | (wanted >= end[:, None])
                padding[f"{key}_is_pad"] = torch.from_numpy(outside)
                if key in self.video_keys:
                    stamps[key] = columns["timestamp"][self.row_of[query]].astype(np.float64)
                elif key in columns:
                    batch[key] = torch.from_numpy(columns[key][self.row_of[query]])
        for key in self.video_keys:
            if key not in stamps:
                stamps[key] = columns["timestamp"][rows].astype(np.float64)[:, None]
        videos = server.batch_videos(episodes, stamps) if self.video_keys else {}
        transforms = self.reader._image_transforms  # noqa: SLF001
        rows_of = {name: tensor.unbind(0) for name, tensor in {**batch, **padding}.items()}
        names = [*columns, *padding]
        for i in range(n):
            item = {key: videos[key][i] for key in self.video_keys}
            for name in names:
                item[name] = rows_of[name][i]
            if transforms is not None:
                for key in self.camera_keys:
                    item[key] = transforms(item[key])
            item["task"] = self.tasks[int(item["task_index"])]
            per_item[i] = item
        return per_item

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
