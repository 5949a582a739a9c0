"""The streaming build: a dataset of any size scored in bounded memory.

Episodes are read in chunks of at most ``chunk_frames`` frames (consecutive episode ids;
a source reads a chunk record batch by record batch, so a chunk may end inside a data
file), each chunk is checked, fingerprinted, scored and pruned for every ratio, and its
results are written straight into the new generation: scores into ``.npy`` files sized for
the whole dataset up front, retained frames appended per ratio and given their ``.npy``
header at the end. The next chunk is read and the current one hashed while it is scored.
Peak memory follows the chunk, not the dataset nor its files; the arrays are byte-identical
to an in-memory build's (every cue is computed within its episode). Used when VAC is off
and actions are not scaled dataset-wide (the defaults).
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from frameskip.api import score_and_prune_batch
from frameskip.cache.build import (
    BuildRequest,
    ScoringInputs,
    _achieved_summary,
    _manifest,
    save_arrays,
    vac_manifest,
    write_generation,
)
from frameskip.cache.format import SCORE_FIELDS, array_dtype, describe_file, ratio_key
from frameskip.cache.store import BuildTimings, Cache
from frameskip.prune import RetainedView
from frameskip.scoring import empty_scores
from frameskip.sources.base import CHUNK_FRAMES, ActionDigest, ActionTable


def stream_build(
    req: BuildRequest,
    *,
    annotations=None,
    gripper_dims=None,
    threads: int | None = None,
    progress: Callable[[int], None] | None = None,
    chunk_frames: int = CHUNK_FRAMES,
    timings: BuildTimings | None = None,
) -> Cache:
    """Build the cache of ``req`` chunk by chunk; call under the cache lock."""
    timings = timings or BuildTimings()
    source = req.source
    layout = _layout(source)
    inputs = ScoringInputs.prepare(source, req.config, layout, annotations, gripper_dims)
    digest = ActionDigest(source, layout.num_frames)
    manifest: dict = {}

    def fill(tmp: Path) -> tuple[dict, dict]:
        writer = _StreamWriter(tmp, layout, req.ratios)
        done = 0
        # While chunk k is scored, the fingerprint hashes it and chunk k + 1 is read. Two
        # alternating buffers suffice: chunk k + 1 goes into chunk k - 1's, which is hashed,
        # scored and written by then.
        with ThreadPoolExecutor(1) as hasher, ThreadPoolExecutor(1) as reader:
            pending = None
            chunks = source.iter_action_chunks(chunk_frames, reuse_buffers=True)
            ahead = reader.submit(next, chunks, None)
            while True:
                start = time.perf_counter()
                chunk = ahead.result()
                timings.read += time.perf_counter() - start  # reading not hidden by scoring
                if chunk is None:
                    break
                start = time.perf_counter()
                _check_chunk(chunk, layout, writer.episode_pos, source.name)
                if pending is not None:
                    pending.result()
                pending = hasher.submit(digest.update, chunk)
                ahead = reader.submit(next, chunks, None)
                result = score_and_prune_batch(
                    chunk.actions,
                    chunk.lengths,
                    req.ratios,
                    **inputs.kwargs(chunk),
                    threads=threads,
                    scores_out=writer.score_buffers(chunk.num_frames),
                )
                writer.add(chunk, result)
                del result  # its retained frames are written: not held while reading the next
                timings.score += time.perf_counter() - start
                done += chunk.num_frames
                if progress is not None:
                    progress(done)
            if pending is not None:
                pending.result()
        start = time.perf_counter()
        details = digest.details()
        source._fingerprint_cache = details
        files, views = writer.finish()
        manifest.update(_manifest(req, inputs, details, _achieved_summary(views, done)))
        manifest["vac"] = vac_manifest(None, None)
        manifest["failures"] = []
        manifest["timings"] = {"read_s": timings.read, "score_s": timings.score}
        timings.write += time.perf_counter() - start
        return manifest, files

    write_generation(req.path, fill)
    start = time.perf_counter()
    cache = Cache.load(req.path, verify="headers")
    timings.extra["load"] = time.perf_counter() - start
    cache.timings = timings
    return cache


def _layout(source) -> ActionTable:
    """The dataset's episode table from metadata, without actions ((N, 0) array)."""
    infos = source.episodes()
    lengths = np.asarray([e.length for e in infos], dtype=np.int64)
    return ActionTable(
        actions=np.empty((int(lengths.sum()), 0)),
        lengths=lengths,
        episode_indices=np.asarray([e.episode_index for e in infos], dtype=np.int64),
        global_from=np.asarray([e.global_from for e in infos], dtype=np.int64),
    )


def _check_chunk(chunk: ActionTable, layout: ActionTable, pos: int, name: str) -> None:
    """A chunk holds the next episodes of the layout (its actions are checked finite by the
    scoring, which names the episode and frame)."""
    n = chunk.num_episodes
    ids, lengths = layout.episode_indices[pos : pos + n], layout.lengths[pos : pos + n]
    if not (np.array_equal(chunk.episode_indices, ids) and np.array_equal(chunk.lengths, lengths)):
        raise ValueError(
            f"{name}: the episodes read ({chunk.episode_indices[:3].tolist()}...) disagree with "
            "the dataset's episode metadata (ids or lengths); expected consecutive episodes "
            f"{ids[:3].tolist()}..."
        )


_WRITE_BLOCK = 1 << 18
"""Elements converted per write step of :class:`_StreamWriter`."""


class _StreamWriter:
    """Writes a generation's arrays chunk by chunk into ``tmp``."""

    def __init__(self, tmp: Path, layout: ActionTable, ratios: list[float]):
        self.tmp, self.layout, self.ratios = tmp, layout, ratios
        n, e = layout.num_frames, layout.num_episodes
        ends = layout.global_from + layout.lengths
        self.frames_dtype = np.int32 if e == 0 or int(ends.max()) - 1 < 2**31 else np.int64
        (tmp / "scores").mkdir(parents=True)
        # Chunks arrive in order, so every file is written sequentially (no memory map:
        # dirty mapped pages would count against the process's memory).
        self.scores = {}
        for name in SCORE_FIELDS:
            fh = open(tmp / "scores" / f"{name}.npy", "wb")  # noqa: SIM115 - closed in finish
            _write_header(fh, array_dtype(f"scores/{name}"), n)
            self.scores[name] = fh
        self.counts = {r: np.zeros(e, dtype=np.int64) for r in ratios}
        self.achieved = {r: np.zeros(e, dtype=np.float64) for r in ratios}
        self.raw = {}
        for r in ratios:
            folder = tmp / "ratios" / ratio_key(r)
            folder.mkdir(parents=True)
            self.raw[r] = open(folder / "frames.raw", "wb")  # noqa: SIM115 - closed in finish
        self.episode_pos = 0
        self.frame_pos = 0
        self._buffer: np.ndarray | None = None
        self._scores_out: dict[str, np.ndarray] | None = None

    def add(self, chunk: ActionTable, result) -> None:
        b = self.frame_pos + chunk.num_frames
        p, q = self.episode_pos, self.episode_pos + chunk.num_episodes
        for name, fh in self.scores.items():
            self._write(fh, getattr(result.scores, name), array_dtype(f"scores/{name}"))
        for r in self.ratios:
            view = result.views[r]
            counts = np.diff(view.offsets)
            frames = view.indices + np.repeat(chunk.global_from, counts)
            self._write(self.raw[r], frames, np.dtype(self.frames_dtype))
            self.counts[r][p:q] = counts
            self.achieved[r][p:q] = view.achieved
        self.frame_pos, self.episode_pos = b, q

    def score_buffers(self, n: int) -> dict[str, np.ndarray]:
        """Arrays of at least ``n`` entries for the next chunk's scores, reused from chunk to
        chunk (each chunk's scores are written out before the next is scored)."""
        if self._scores_out is None or self._scores_out["combined"].shape[0] < n:
            self._scores_out = empty_scores(n)
        return self._scores_out

    def _write(self, fh, values: np.ndarray, dtype: np.dtype) -> None:
        """Append ``values`` as ``dtype`` to ``fh``: as they are when the dtype matches, else
        converted block by block through one reused buffer (no chunk-sized copy)."""
        if values.dtype == dtype and values.flags.c_contiguous:
            fh.write(values.data)
            return
        if self._buffer is None or self._buffer.dtype != dtype:
            self._buffer = np.empty(_WRITE_BLOCK, dtype=dtype)
        for lo in range(0, values.shape[0], _WRITE_BLOCK):
            part = values[lo : lo + _WRITE_BLOCK]
            block = self._buffer[: part.shape[0]]
            np.copyto(block, part, casting="same_kind")
            fh.write(block.data)

    def finish(self) -> tuple[dict[str, dict], dict[float, RetainedView]]:
        """Flush and close everything; the ``files`` entries and per-ratio views (offsets
        and achieved only) for the manifest's summary."""
        if self.episode_pos != self.layout.num_episodes:
            raise ValueError(
                f"read {self.episode_pos} of the dataset's {self.layout.num_episodes} episodes"
            )
        files = {}
        for name, fh in self.scores.items():
            _close_durably(fh)
            file = Path(fh.name)
            dtype = array_dtype(f"scores/{name}")
            expected = _header_size(dtype, self.layout.num_frames) + self.frame_pos * dtype.itemsize
            if file.stat().st_size != expected:
                raise ValueError(
                    f"{file}: {file.stat().st_size} bytes written, expected {expected}"
                )
            files[f"scores/{name}.npy"] = describe_file(file, dtype, (self.layout.num_frames,))
        self.scores.clear()
        views = {}
        tables = {
            "episodes": self.layout.episode_indices,
            "lengths": self.layout.lengths,
            "global_from": self.layout.global_from,
        }
        for r in self.ratios:
            folder = self.tmp / "ratios" / ratio_key(r)
            self.raw[r].close()
            offsets = np.zeros(self.layout.num_episodes + 1, dtype=np.int64)
            np.cumsum(self.counts[r], out=offsets[1:])
            files[f"ratios/{ratio_key(r)}/frames.npy"] = _raw_to_npy(
                folder / "frames.raw", folder / "frames.npy", self.frames_dtype, int(offsets[-1])
            )
            tables[f"ratios/{ratio_key(r)}/offsets"] = offsets
            tables[f"ratios/{ratio_key(r)}/achieved"] = self.achieved[r]
            views[r] = RetainedView(
                ratio=r, indices=np.empty(0, np.int64), offsets=offsets, achieved=self.achieved[r]
            )
        files.update(save_arrays(self.tmp, tables))
        return files, views


def _write_header(fh, dtype: np.dtype, count: int) -> None:
    """The ``.npy`` header of a 1-D array of ``count`` values of ``dtype`` (as np.save)."""
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False}
    np.lib.format.write_array_header_1_0(fh, {**header, "shape": (count,)})


def _header_size(dtype: np.dtype, count: int) -> int:
    import io

    buffer = io.BytesIO()
    _write_header(buffer, dtype, count)
    return buffer.tell()


def _close_durably(fh) -> None:
    fh.flush()
    os.fsync(fh.fileno())
    fh.close()


def _raw_to_npy(raw: Path, npy: Path, dtype, count: int) -> dict:
    """Give the appended raw values of ``raw`` an ``.npy`` header; the file's entry."""
    dtype = np.dtype(dtype)
    if raw.stat().st_size != count * dtype.itemsize:
        raise ValueError(f"{raw}: {raw.stat().st_size} bytes written, expected {count} values")
    with open(npy, "wb") as out, open(raw, "rb") as src:
        _write_header(out, dtype, count)
        shutil.copyfileobj(src, out, 1 << 20)
        out.flush()
        os.fsync(out.fileno())
    raw.unlink()
    return describe_file(npy, dtype, (count,))
