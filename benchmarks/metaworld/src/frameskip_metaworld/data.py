"""Training data: the collected LeRobot dataset's arrays as tensors, served through FrameSkip.

The state, action, episode and task columns are read once from the dataset's parquet files
(pyarrow) into tensors; the camera video is decoded (PyAV) only for the image policy.
:class:`ChunkDataset` is a map-style dataset of (state, task id, action chunk) that reports
its episodes through the ``frameskip_episodes()`` protocol, and
:class:`BatchedFrameSkipDataset` is :class:`frameskip.training.FrameSkipDataset` with a
batched fetch (``__getitems__``): each mini-batch from ``FrameSkipBatchSampler`` is remapped
with the wrapper's own vectorised :meth:`~frameskip.training.FrameSkipDataset.remap_index`
and gathered in one indexing operation instead of one ``base[i]`` call per frame. Its items
are identical to the element-wise path (tested).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frameskip_metaworld.sim import task_text


@dataclass(frozen=True)
class DemoArrays:
    """All frames of a dataset, in global-index order.

    Attributes:
        states: (N, S) float32 observations.
        actions: (N, D) float32 actions.
        task_ids: (N,) int64 index into ``tasks``.
        episode_ids, starts, lengths: (E,) int64 episode index, first row, frame count.
        tasks: the harness's task names, in task-id order.
        images: (N, H, W, 3) uint8 camera frames (image policy), or None.
    """

    states: np.ndarray
    actions: np.ndarray
    task_ids: np.ndarray
    episode_ids: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    tasks: tuple[str, ...]
    images: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.states.shape[0])


def decode_video_frames(root: str | Path, key: str, expected: int) -> np.ndarray:
    """Every frame of a LeRobot v3.0 dataset's video ``key``, in global-index order.

    v3.0 appends episodes to ``videos/<key>/chunk-*/file-*.mp4`` in episode order, so the
    files' frames, read in (chunk, file) order, are the dataset's frames. Returns
    (expected, H, W, 3) uint8; raises ValueError when the count differs.
    """
    import av

    root = Path(root)
    files = sorted((root / "videos" / key).glob("chunk-*/file-*.mp4"))
    if not files:
        raise FileNotFoundError(f"{root}: no videos/{key}/chunk-*/file-*.mp4 files")
    frames: list[np.ndarray] = []
    for path in files:
        with av.open(str(path)) as container:
            for frame in container.decode(video=0):
                frames.append(frame.to_ndarray(format="rgb24"))
    if len(frames) != expected:
        raise ValueError(
            f"{root}: video {key!r} has {len(frames)} frames, the dataset {expected} rows"
        )
    return np.stack(frames)


def load_arrays(root: str | Path, tasks: Sequence[str], camera: str | None = None) -> DemoArrays:
    """Read ``observation.state``, ``action``, ``episode_index``, ``frame_index`` and
    ``task_index`` of a LeRobot v3.0 dataset; map its task strings to ``tasks``. With
    ``camera`` (a video key) also decode its frames into ``images``."""
    import pyarrow.dataset as pads
    import pyarrow.parquet as pq

    root = Path(root)
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root}: no data/chunk-*/file-*.parquet files")
    columns = ["observation.state", "action", "episode_index", "frame_index", "index"]
    table = pads.dataset([str(f) for f in files], format="parquet").to_table(
        columns=[*columns, "task_index"]
    )
    order = np.argsort(table.column("index").to_numpy(), kind="stable")

    def matrix(name: str) -> np.ndarray:
        col = table.column(name).combine_chunks()
        width = col.type.list_size
        return col.flatten().to_numpy().reshape(-1, width).astype(np.float32)[order]

    states, actions = matrix("observation.state"), matrix("action")
    episodes = table.column("episode_index").to_numpy().astype(np.int64)[order]
    frames = table.column("frame_index").to_numpy().astype(np.int64)[order]
    task_index = table.column("task_index").to_numpy().astype(np.int64)[order]

    task_table = pq.read_table(root / "meta" / "tasks.parquet").to_pandas()
    text_of = {int(i): str(t) for t, i in zip(task_table.index, task_table["task_index"])}
    by_text = {task_text(name): k for k, name in enumerate(tasks)}
    lookup = np.full(max(text_of) + 1, -1, dtype=np.int64)
    for idx, text in text_of.items():
        if text not in by_text:
            raise ValueError(f"{root}: task {text!r} is not one of {list(tasks)}")
        lookup[idx] = by_text[text]
    task_ids = lookup[task_index]

    cut = np.flatnonzero(np.diff(episodes) != 0) + 1
    starts = np.concatenate([[0], cut]).astype(np.int64)
    lengths = np.diff(np.concatenate([starts, [episodes.size]])).astype(np.int64)
    if not np.array_equal(frames, np.arange(episodes.size) - np.repeat(starts, lengths)):
        raise ValueError(f"{root}: frame_index is not 0..T-1 within each episode")
    return DemoArrays(
        states=states,
        actions=actions,
        task_ids=task_ids,
        episode_ids=episodes[starts],
        starts=starts,
        lengths=lengths,
        tasks=tuple(tasks),
        images=decode_video_frames(root, camera, episodes.size) if camera else None,
    )


def chunk_indices(starts: np.ndarray, lengths: np.ndarray, chunk: int):
    """Row indices of each frame's action chunk, padded with the episode's last action.

    Returns ``(index, pad)``: (N, chunk) int64 rows ``min(p + k, last)`` and (N, chunk)
    bool, True where ``p + k`` lies past the episode's last frame.
    """
    n = int(starts[-1] + lengths[-1]) if starts.size else 0
    last = np.repeat(starts + lengths - 1, lengths)
    raw = np.arange(n)[:, None] + np.arange(chunk)[None, :]
    return np.minimum(raw, last[:, None]), raw > last[:, None]


class ChunkDataset:
    """Map-style dataset of (state, task, action chunk) tensors with the episode protocol.

    Item ``i``: ``{"state": (S,) float32, "task": () int64, "actions": (H, D) float32,
    "action_pad": (H,) bool}`` (and ``"image": (H, W, 3) uint8`` when frames are loaded);
    :meth:`batch` gives the same keys stacked for many rows.
    """

    def __init__(self, arrays: DemoArrays, chunk: int) -> None:
        import torch

        self.arrays = arrays
        self.chunk = int(chunk)
        index, pad = chunk_indices(arrays.starts, arrays.lengths, self.chunk)
        self.states = torch.from_numpy(arrays.states)
        self.tasks = torch.from_numpy(arrays.task_ids)
        self.chunks = torch.from_numpy(arrays.actions[index])  # (N, H, D)
        self.pad = torch.from_numpy(pad)
        self.images = None if arrays.images is None else torch.from_numpy(arrays.images)

    def __len__(self) -> int:
        return self.arrays.num_frames

    def frameskip_episodes(self):
        from frameskip.training import EpisodeLayout

        a = self.arrays
        return EpisodeLayout.of((a.episode_ids, a.starts, a.lengths))

    def __getitem__(self, i: int) -> dict:
        i = int(i)
        item = {
            "state": self.states[i],
            "task": self.tasks[i],
            "actions": self.chunks[i],
            "action_pad": self.pad[i],
        }
        if self.images is not None:
            item["image"] = self.images[i]
        return item

    def batch(self, rows) -> dict:
        import torch

        rows = torch.as_tensor(np.asarray(rows, dtype=np.int64))
        out = {
            "state": self.states[rows],
            "task": self.tasks[rows],
            "actions": self.chunks[rows],
            "action_pad": self.pad[rows],
        }
        if self.images is not None:
            out["image"] = self.images[rows]
        return out


def passthrough(batch):
    """DataLoader ``collate_fn`` for batches that :meth:`BatchedFrameSkipDataset.__getitems__`
    already collated."""
    return batch


def _batched_class():
    from frameskip.training import FrameSkipDataset
    from frameskip.training.dataset import (
        INDEX_KEY,
        RATIO_KEY,
        REMAPPED_INDEX_KEY,
        REMAPPED_TIMESTEP_KEY,
        TIMESTEP_KEY,
    )

    class BatchedFrameSkipDataset(FrameSkipDataset):
        """FrameSkipDataset whose mini-batches are remapped and gathered in one call.

        ``__getitems__([(index, ratio), ...])`` (what a DataLoader calls with a batch
        sampler) remaps every index with :meth:`remap_index` (the same binary search
        ``__getitem__`` uses), loads the rows with ``base.batch`` and adds the FrameSkip
        metadata as (B,) tensors. Use ``collate_fn=passthrough``.
        """

        def __getitems__(self, items) -> dict:
            import torch

            pairs = [it if isinstance(it, tuple) else (it, self.default_ratio) for it in items]
            index = np.array([p[0] for p in pairs], dtype=np.int64)
            index = np.where(index < 0, index + len(self), index)
            ratios = np.array([self.resolve_ratio(p[1]) for p in pairs])
            remapped = np.empty_like(index)
            for ratio in np.unique(ratios):
                sel = ratios == ratio
                remapped[sel] = self.remap_index(index[sel], float(ratio))
            batch = self.base.batch(remapped)
            episode = np.searchsorted(self.layout.starts, index, side="right") - 1
            start = self.layout.starts[episode]
            batch[RATIO_KEY] = torch.as_tensor(ratios)
            batch[TIMESTEP_KEY] = torch.as_tensor(index - start)
            batch[REMAPPED_TIMESTEP_KEY] = torch.as_tensor(remapped - start)
            batch[INDEX_KEY] = torch.as_tensor(index)
            batch[REMAPPED_INDEX_KEY] = torch.as_tensor(remapped)
            return batch

    return BatchedFrameSkipDataset


_BATCHED = None


def batched_frameskip_dataset(base, cache, **kwargs):
    """A :class:`BatchedFrameSkipDataset` (FrameSkipDataset subclass) over ``base``."""
    global _BATCHED
    if _BATCHED is None:
        _BATCHED = _batched_class()
    return _BATCHED(base, cache, **kwargs)
