"""VAC for many episodes: decode sampled frames in threads while batches are encoded.

Decoding (PyAV) and encoding (numpy / torch) both release the GIL, so worker threads
decode the next episodes while the calling thread encodes full batches of frames taken
across episodes. An episode whose frames cannot be read is recorded as a failure and gets
a constant VAC (no preference); ``strict`` turns the first failure into an error.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from frameskip.config import FrameSkipConfig
from frameskip.cues.vac import sample_frames
from frameskip.scoring import vac_for_trajectory
from frameskip.visual.encoders import Encoder, make_encoder, parse_spec
from frameskip.visual.frames import FrameError, open_frames

logger = logging.getLogger(__name__)


@dataclass
class VACResult:
    """Raw VAC per frame (N,) for the table's episodes, failures and costs."""

    vac: np.ndarray
    failures: list[dict] = field(default_factory=list)
    encoder: dict = field(default_factory=dict)
    frames_encoded: int = 0
    seconds: dict = field(default_factory=dict)


@dataclass(frozen=True)
class VACSettings:
    """What VAC is computed from: ``spec`` dinov2 | pixels | column:NAME, the model id or
    directory, the cameras (several are averaged; default the first camera), the encoder
    batch size, decoding threads and strictness."""

    spec: str = "pixels"
    model: str | None = None
    cameras: tuple[str, ...] = ()
    batch_size: int = 64
    decode_workers: int = 4
    strict: bool = False
    device: str | None = None

    def key(self) -> dict:
        """The fields that change results (stored in the manifest, compared on reuse)."""
        kind, column = parse_spec(self.spec)
        return {
            "encoder": kind,
            "column": column,
            "model": self.model,
            "cameras": list(self.cameras),
        }


def compute_vac(
    source,
    table,
    settings: VACSettings,
    config: FrameSkipConfig,
    *,
    action_scale: np.ndarray | None = None,
    lo: int = 0,
    hi: int | None = None,
    encoder: Encoder | None = None,
    progress=None,
) -> VACResult:
    """Raw VAC for episodes ``lo:hi`` (positions in ``table``), flat over their frames."""
    hi = table.num_episodes if hi is None else hi
    offsets = table.offsets
    base = int(offsets[lo])
    out = np.zeros(int(offsets[hi]) - base)
    kind, column = parse_spec(settings.spec)
    result = VACResult(vac=out)
    if hi <= lo:
        return result
    start = time.perf_counter()
    if kind == "column":
        _column_vac(source, table, column, config, action_scale, lo, hi, result)
        result.encoder = {"encoder": "column", "column": column, "label": f"column {column}"}
        result.seconds["total"] = time.perf_counter() - start
        return result
    encoder = encoder or make_encoder(settings.spec, settings.model, settings.device)
    result.encoder = encoder.describe()
    cameras = settings.cameras or (None,)
    per_camera = []
    for camera in cameras:
        reader = open_frames(source, camera)
        part = VACResult(vac=np.zeros_like(out))
        _image_vac(reader, encoder, table, settings, config, action_scale, lo, hi, part, progress)
        per_camera.append(part.vac)
        for f in part.failures:
            f["camera"] = reader.camera
        result.failures += part.failures
        result.frames_encoded += part.frames_encoded
        for k, v in part.seconds.items():
            result.seconds[k] = result.seconds.get(k, 0.0) + v
    result.vac[:] = np.mean(per_camera, axis=0)
    failed = {f["episode"] for f in result.failures}
    for e in range(lo, hi):  # one failing camera makes the episode's VAC constant
        if int(table.episode_indices[e]) in failed:
            result.vac[int(offsets[e]) - base : int(offsets[e + 1]) - base] = 0.0
    result.seconds["total"] = time.perf_counter() - start
    return result


def _image_vac(reader, encoder, table, settings, config, scale, lo, hi, result, progress) -> None:
    offsets, base = table.offsets, int(table.offsets[lo])
    max_frames = config.importance.vac_max_frames
    pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # (episode pos, frames, prepared)
    filled = 0
    decode_time = [0.0]

    def decode(e: int):
        ep = int(table.episode_indices[e])
        frames = sample_frames(int(table.lengths[e]), max_frames)
        t0 = time.perf_counter()
        try:
            images = reader.read(ep, frames)
            if images.ndim != 4 or images.shape[0] != frames.size:
                raise FrameError(ep, f"decoded {images.shape} for {frames.size} frames")
            return e, frames, encoder.prepare(images), None
        except FrameError as err:
            return e, frames, None, err.reason
        finally:
            decode_time[0] += time.perf_counter() - t0

    def flush() -> None:
        nonlocal pending, filled
        if not pending:
            return
        t0 = time.perf_counter()
        feats = encoder.encode_prepared(np.concatenate([p[2] for p in pending]))
        result.seconds["encode"] = result.seconds.get("encode", 0.0) + time.perf_counter() - t0
        result.frames_encoded += len(feats)
        cut = 0
        for e, frames, images in pending:
            f = feats[cut : cut + len(images)]
            cut += len(images)
            a, b = int(offsets[e]), int(offsets[e + 1])
            result.vac[a - base : b - base] = vac_for_trajectory(
                f,
                table.actions[a:b],
                frames=frames,
                config=config,
                action_scale_=scale,
                episode_index=int(table.episode_indices[e]),
            )
        pending, filled = [], 0

    done = 0
    for e, frames, images, reason in _ordered(decode, range(lo, hi), settings.decode_workers):
        ep = int(table.episode_indices[e])
        if reason is not None:
            if settings.strict:
                raise ValueError(f"episode {ep}: frames could not be read: {reason}")
            logger.warning("episode %d: VAC off (%s)", ep, reason)
            result.failures.append({"episode": ep, "reason": reason})
        else:
            pending.append((e, frames, images))
            filled += len(images)
            if filled >= settings.batch_size:
                flush()
        done += int(table.lengths[e])
        if progress is not None:
            progress(done)
    flush()
    result.seconds["decode"] = result.seconds.get("decode", 0.0) + decode_time[0]


def _ordered(fn, items: Sequence[int], workers: int) -> Iterator:
    """``map(fn, items)`` in order on ``workers`` threads, at most 2 x workers in flight."""
    if workers <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(workers) as pool:
        window: deque = deque()
        for item in items:
            window.append(pool.submit(fn, item))
            if len(window) >= 2 * workers:
                yield window.popleft().result()
        while window:
            yield window.popleft().result()


def _column_vac(source, table, column, config, scale, lo, hi, result) -> None:
    offsets, base = table.offsets, int(table.offsets[lo])
    episodes = table.episode_indices[lo:hi].tolist()
    trajectories = {t.info.episode_index: t for t in source.iter_trajectories(episodes, [column])}
    for e in range(lo, hi):
        ep = int(table.episode_indices[e])
        feats = trajectories[ep].states[column]
        a, b = int(offsets[e]), int(offsets[e + 1])
        result.vac[a - base : b - base] = vac_for_trajectory(
            feats, table.actions[a:b], config=config, action_scale_=scale, episode_index=ep
        )
        result.frames_encoded += min(b - a, config.importance.vac_max_frames)
