"""Trim near-static frames out of a LeRobot dataset, written as a new LeRobot v3.0 dataset.

:func:`plan_trim` decides, per episode, which frames go (pure numpy, the near-static
definition of :mod:`frameskip.idle`, the one the ``idle-trim`` preset and the reports use):

- the *head* (a near-static run that starts at frame 0) and the *tail* (one that ends at
  the last frame) are cut whole;
- with ``internal=N``, every internal near-static run longer than N frames keeps N of its
  frames (its first ``N // 2`` and last ``N - N // 2``): the middle of a long pause goes;
- an episode that is near-static throughout is dropped (``dropped``), as it holds no motion.

Only contiguous runs of still frames are cut, so every moving frame keeps the actions that
follow it in the source up to the next cut, and the frames either side of an internal cut
are both still.

:func:`write_trimmed` writes the kept frames through LeRobot's own dataset writer
(``LeRobotDataset.create`` / ``add_frame`` / ``save_episode``: episode metadata, tasks,
re-encoded videos, per-episode and aggregated statistics), so ``LeRobotDataset(NEW)`` and
an unpatched ``lerobot-train`` read it as any other dataset. Timestamps are renumbered from
0 at the dataset's frame rate (LeRobot requires them in step with it); the source frame of
every kept frame is recorded in ``meta/frameskip_trim.json`` with the criterion and what was
cut per episode. The dataset is built in a temporary folder beside ``out`` and renamed into
place when complete, so an interrupted trim leaves nothing at ``out``; the next trim removes
the leftover folder.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.config import PruningConfig
from frameskip.idle import IdleFrames, idle_frames, mask_runs, motion_signal
from frameskip.segments import Segments

TRIM_FILE = "meta/frameskip_trim.json"
TRIM_FORMAT = "frameskip-trim/1"
_TEMP_PREFIX = ".frameskip-trim-"
_DEFAULT_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass(frozen=True)
class TrimPlan:
    """What a trim keeps.

    Attributes:
        segments: the source's episodes (lengths, episode indices).
        keep: (N,) bool, the frames kept.
        idle: the near-static frames the plan was made from.
        settings: the criterion (signal, threshold, min_run, internal limit).
    """

    segments: Segments
    keep: np.ndarray
    idle: IdleFrames
    settings: dict

    @property
    def kept_counts(self) -> np.ndarray:
        """(E,) frames kept per episode."""
        return self.segments.count(self.keep)

    @property
    def dropped(self) -> np.ndarray:
        """(E,) bool, episodes near-static throughout (not written)."""
        return self.kept_counts == 0

    def rows(self) -> list[dict]:
        """One row per episode: frames, kept, head / tail / internal frames cut, dropped."""
        kept = self.kept_counts
        seg = self.segments
        cut_internal = seg.lengths - kept - self.idle.head - self.idle.tail
        rows = []
        for i in range(seg.n_trajectories):
            dropped = bool(kept[i] == 0)
            rows.append(
                {
                    "episode_index": int(seg.episode_indices[i]),
                    "frames": int(seg.lengths[i]),
                    "kept": int(kept[i]),
                    "head": int(self.idle.head[i]),
                    "tail": 0 if dropped else int(self.idle.tail[i]),
                    "internal": 0 if dropped else int(cut_internal[i]),
                    "dropped": dropped,
                }
            )
        return rows

    def kept_ranges(self, i: int) -> list[list[int]]:
        """Episode ``i``'s kept source frames as ``[start, stop)`` ranges."""
        lo, hi = self.segments.offsets[i], self.segments.offsets[i + 1]
        mask = self.keep[lo:hi].astype(np.int8)
        edges = np.flatnonzero(np.diff(np.r_[0, mask, 0]))
        return [[int(a), int(b)] for a, b in zip(edges[::2], edges[1::2])]


def plan_trim(
    actions: np.ndarray,
    lengths: Sequence[int] | np.ndarray,
    episode_indices: Sequence[int] | np.ndarray | None = None,
    *,
    signal: str = "change",
    threshold: float | None = None,
    min_run: int | None = None,
    internal: int | None = None,
    gripper_dims: Sequence[int] | None = None,
) -> TrimPlan:
    """The frames a trim keeps (see the module docstring).

    Args:
        actions: (N, D) actions of every episode, concatenated in ``lengths`` order.
        signal, threshold, min_run: the near-static criterion (:mod:`frameskip.idle`;
            threshold and min_run default to the ``idle-trim`` preset's).
        internal: cut internal near-static runs longer than this many frames down to it
            (None: internal runs are kept whole).
        gripper_dims: the gripper's action dimensions (left out of ``magnitude``).
    """
    defaults = PruningConfig()
    threshold = defaults.idle_threshold if threshold is None else float(threshold)
    min_run = defaults.idle_min_run if min_run is None else int(min_run)
    if internal is not None and (int(internal) != internal or internal < 0):
        raise ValueError(f"internal must be a whole number of frames >= 0, got {internal}")
    segments = Segments.from_lengths(np.asarray(lengths), episode_indices)
    actions = np.asarray(actions, dtype=np.float64)
    if actions.ndim != 2 or actions.shape[0] != segments.n_frames:
        raise ValueError(
            f"actions must be (N, D) with N = {segments.n_frames} frames, got {actions.shape}"
        )
    motion = motion_signal(actions, segments, signal=signal, gripper_dims=gripper_dims)
    idle = idle_frames(motion, segments, threshold=threshold, min_run=min_run)
    keep = ~idle.mask
    # the internal runs are what is left of the idle mask once head and tail are taken off
    t, lengths_ = segments.t, segments.per_frame(segments.lengths)
    head = t < segments.per_frame(idle.head)
    tail = t >= lengths_ - segments.per_frame(idle.tail)
    inner = idle.mask & ~head & ~tail
    keep |= inner
    if internal is not None:
        keep &= ~_middle_of_long_runs(inner, segments, int(internal))
    return TrimPlan(
        segments=segments,
        keep=keep,
        idle=idle,
        settings={
            "signal": signal,
            "threshold": threshold,
            "min_run": min_run,
            "internal": internal,
            "percentile": 95.0,
        },
    )


def _middle_of_long_runs(mask: np.ndarray, segments: Segments, limit: int) -> np.ndarray:
    """(N,) bool: the frames of runs of ``mask`` longer than ``limit`` beyond their first
    ``limit // 2`` and last ``limit - limit // 2`` frames (runs never cross episodes)."""
    starts, run, length = mask_runs(mask, segments)
    if starts.size == 0:
        return np.zeros(mask.size, dtype=bool)
    run = np.maximum(run, 0)
    pos = np.arange(mask.size) - starts[run]
    run_len = length[run]
    lead = limit // 2
    return mask & (run_len > limit) & (pos >= lead) & (pos < run_len - (limit - lead))


# -- writing --------------------------------------------------------------------------------------


def temp_folders(out: Path) -> list[Path]:
    """Leftover temporary folders of interrupted trims into ``out``."""
    return sorted(out.parent.glob(f"{_TEMP_PREFIX}{out.name}-*"))


def check_output(src_root: Path, out: Path) -> None:
    """Refuse an output that exists or lies inside (or contains) the source dataset."""
    src, dst = src_root.resolve(), out.resolve()
    if dst == src or src in dst.parents or dst in src.parents:
        raise ValueError(f"{out}: the trimmed dataset must go outside its source {src_root}")
    if out.exists():
        raise FileExistsError(f"{out} already exists; choose a new folder for the trimmed dataset")


def write_trimmed(
    src_root: str | Path,
    plan: TrimPlan,
    out: str | Path,
    *,
    repo_id: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Write the frames ``plan`` keeps as a new LeRobot v3.0 dataset at ``out``.

    ``src_root`` is a LeRobot v3.0 dataset (its ``repo_id`` read from nowhere: LeRobot
    needs one, ``frameskip/<folder name>`` by default). ``progress(done, total)`` is called
    after each episode. Returns ``out``. Raises ``FileExistsError`` / ``ValueError`` before
    anything is written when ``out`` exists or overlaps the source.
    """
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src_root, out = Path(src_root), Path(out)
    check_output(src_root, out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for stale in temp_folders(out):
        shutil.rmtree(stale, ignore_errors=True)
    repo = repo_id or f"frameskip/{out.name}"
    source = LeRobotDataset(repo, root=src_root)
    _check_matches(source, plan)
    tmp = Path(tempfile.mkdtemp(prefix=f"{_TEMP_PREFIX}{out.name}-", dir=out.parent))
    try:
        target = tmp / "dataset"
        meta = source.meta
        features = {k: v for k, v in meta.features.items() if k not in _DEFAULT_COLUMNS}
        new = LeRobotDataset.create(
            repo_id=repo,
            fps=int(meta.fps),
            features=features,
            root=target,
            robot_type=meta.robot_type,
            use_videos=bool(meta.video_keys),
        )
        episodes_out: list[dict] = []
        try:
            for i in range(plan.segments.n_trajectories):
                if plan.kept_counts[i] == 0:
                    continue
                _write_episode(source, new, plan, i, features)
                episodes_out.append(
                    {
                        "episode_index": len(episodes_out),
                        "source_episode_index": int(plan.segments.episode_indices[i]),
                        "kept_source_frames": plan.kept_ranges(i),
                    }
                )
                if progress:
                    progress(i + 1, plan.segments.n_trajectories)
        finally:
            new.finalize()
        record = {
            "format": TRIM_FORMAT,
            "source": str(src_root.resolve()),
            "criterion": plan.settings,
            "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "frames": {"source": int(plan.segments.n_frames), "kept": int(plan.keep.sum())},
            "episodes": plan.rows(),
            "written": episodes_out,
        }
        (target / TRIM_FILE).write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")
        os.replace(target, out)  # complete: appears at out in one rename
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _check_matches(source: Any, plan: TrimPlan) -> None:
    """The plan was made from this dataset's episodes (lengths in episode order)."""
    lengths = np.asarray([int(ep["length"]) for ep in source.meta.episodes], dtype=np.int64)
    indices = np.asarray([int(ep["episode_index"]) for ep in source.meta.episodes])
    if not (
        np.array_equal(lengths, plan.segments.lengths)
        and np.array_equal(indices, plan.segments.episode_indices)
    ):
        raise ValueError(
            f"{source.root}: the trim plan was made for other episodes "
            f"({plan.segments.n_trajectories} episodes, {plan.segments.n_frames} frames; the "
            f"dataset has {len(lengths)} episodes, {int(lengths.sum())} frames)"
        )


def _write_episode(source: Any, new: Any, plan: TrimPlan, i: int, features: dict) -> None:
    """Add episode ``i``'s kept frames to ``new`` and save it as one episode."""
    from lerobot.datasets.video_utils import decode_video_frames

    meta = source.meta
    ep = meta.episodes[i]
    lo = int(ep["dataset_from_index"])
    kept = np.flatnonzero(plan.keep[plan.segments.offsets[i] : plan.segments.offsets[i + 1]])
    rows = source.hf_dataset.with_format("numpy").select((lo + kept).tolist())[:]
    columns = [k for k in features if features[k]["dtype"] not in ("video",)]
    videos = {}
    for key in meta.video_keys:
        shift = float(ep[f"videos/{key}/from_timestamp"])
        stamps = [shift + float(s) for s in rows["timestamp"]]
        frames = decode_video_frames(
            source.root / meta.get_video_file_path(int(ep["episode_index"]), key),
            stamps,
            source.tolerance_s,
            backend=getattr(source, "_video_backend", None),
            return_uint8=True,
        )
        videos[key] = frames.permute(0, 2, 3, 1).numpy()  # (K, H, W, C) uint8
    tasks = meta.tasks.index.tolist() if hasattr(meta.tasks, "index") else list(meta.tasks)
    by_index = {int(idx): name for name, idx in zip(tasks, meta.tasks["task_index"])}
    for j in range(kept.size):
        frame = {k: _value(rows[k][j], features[k]) for k in columns}
        for key, frames in videos.items():
            frame[key] = frames[j]
        frame["task"] = by_index[int(rows["task_index"][j])]
        new.add_frame(frame)
    new.save_episode()


def _value(value: Any, feature: dict) -> Any:
    """A stored value in the form ``add_frame`` takes (images as HWC uint8 arrays)."""
    if feature["dtype"] == "image":
        arr = np.asarray(value)
        if arr.ndim == 3 and arr.shape[0] in (1, 3) and arr.shape[-1] not in (1, 3):
            arr = np.transpose(arr, (1, 2, 0))
        if arr.dtype != np.uint8:
            arr = np.clip(np.round(arr * 255.0), 0, 255).astype(np.uint8)
        return arr
    if feature["dtype"] == "string":
        return str(value)
    arr = np.asarray(value, dtype=feature["dtype"])
    return (
        arr.reshape(tuple(feature["shape"])) if arr.size == int(np.prod(feature["shape"])) else arr
    )
