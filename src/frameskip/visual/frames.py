"""Decoding the sampled frames of an episode from a dataset's videos or image columns.

Supported: LeRobot v3.0 videos (episodes concatenated in one mp4: frame t of an episode is
decoded at the episode's ``from_timestamp + t / fps``), LeRobot v2.1 per-episode videos,
LeRobot image columns (PNG/JPEG bytes in the parquet), HDF5 image arrays
(``data/demo_N/obs/<camera>``) and RLDS images (encoded JPEG/PNG per step in the episode's
tfrecord, ``steps/observation/<camera>``). Videos are decoded with PyAV, images with Pillow.
"""

from __future__ import annotations

import abc
import io
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from frameskip.extras import require


class FrameError(Exception):
    """Frames of one episode could not be read; ``reason`` says why."""

    def __init__(self, episode: int, reason: str) -> None:
        super().__init__(f"episode {episode}: {reason}")
        self.episode = episode
        self.reason = reason


class FrameReader(abc.ABC):
    """Reads RGB frames (S, H, W, 3) uint8 of one camera for given episode timesteps."""

    camera: str

    @abc.abstractmethod
    def read(self, episode: int, frames: Sequence[int] | np.ndarray) -> np.ndarray:
        """Frames of ``episode`` at timesteps ``frames``; FrameError when unreadable."""


def open_frames(source, camera: str | None = None) -> FrameReader:
    """A reader for ``source``'s camera (default: its first camera key).

    Raises ValueError naming the dataset and its cameras when ``camera`` is unknown or the
    dataset has none.
    """
    cameras = tuple(source.camera_keys)
    if not cameras:
        raise ValueError(f"{source.name}: the dataset declares no camera (image or video key)")
    camera = camera or cameras[0]
    if source.format == "rlds" and camera not in cameras:  # a short name: "image"
        matches = [c for c in cameras if c.rsplit("/", 1)[-1] == camera]
        camera = matches[0] if len(matches) == 1 else camera
    if camera not in cameras:
        raise ValueError(
            f"{source.name}: no camera {camera!r}; the dataset has {', '.join(cameras)}"
        )
    if source.format.startswith("lerobot"):
        return LeRobotFrames(source, camera)
    if source.format.startswith("hdf5"):
        return HDF5Frames(source, camera)
    if source.format == "rlds":
        return RLDSFrames(source, camera)
    raise ValueError(f"{source.name}: format {source.format!r} has no frames to decode")


class LeRobotFrames(FrameReader):
    """Frames from a LeRobot v3.0 / v2.1 root: videos (PyAV) or image columns."""

    def __init__(self, source, camera: str) -> None:
        self.root = Path(source.root)
        self.camera = camera
        self.info = json.loads((self.root / "meta" / "info.json").read_text())
        self.fps = float(self.info["fps"])
        feature = self.info["features"][camera]
        self.is_video = feature.get("dtype") == "video"
        self.v3 = source.format == "lerobot-v3.0"
        self.source = source
        self._video_meta: dict[int, tuple[int, int, float]] = (
            self._load_video_meta() if self.is_video and self.v3 else {}
        )

    def _load_video_meta(self) -> dict[int, tuple[int, int, float]]:
        import pyarrow.parquet as pq

        prefix = f"videos/{self.camera}/"
        cols = [
            "episode_index",
            prefix + "chunk_index",
            prefix + "file_index",
            prefix + "from_timestamp",
        ]
        out = {}
        for path in sorted((self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
            table = pq.read_table(path, columns=cols)
            rows = zip(*(table.column(c).to_pylist() for c in cols))
            for ep, chunk, file, start in rows:
                out[int(ep)] = (int(chunk), int(file), float(start))
        return out

    def _video_path(self, episode: int) -> tuple[Path, float]:
        template = self.info.get("video_path")
        if self.v3:
            if episode not in self._video_meta:
                raise FrameError(episode, f"no video metadata for camera {self.camera!r}")
            chunk, file, start = self._video_meta[episode]
            template = (
                template or "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
            )
            rel = template.format(video_key=self.camera, chunk_index=chunk, file_index=file)
            return self.root / rel, start
        size = int(self.info.get("chunks_size", 1000))
        template = (
            template
            or "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        )
        rel = template.format(
            video_key=self.camera, episode_chunk=episode // size, episode_index=episode
        )
        return self.root / rel, 0.0

    def read(self, episode: int, frames: Sequence[int] | np.ndarray) -> np.ndarray:
        wanted = np.asarray(frames, dtype=np.int64)
        if self.is_video:
            path, start = self._video_path(episode)
            return decode_video(path, start + wanted / self.fps, self.fps, episode)
        return self._read_images(episode, wanted)

    def _read_images(self, episode: int, frames: np.ndarray) -> np.ndarray:
        import pyarrow.parquet as pq

        Image = require("PIL.Image", "vac", "decoding stored images")

        files = self._data_files(episode)
        table = pq.read_table(
            files,
            columns=[self.camera, "episode_index", "frame_index"],
            filters=[("episode_index", "=", episode)],
        )
        index = {int(f): i for i, f in enumerate(table.column("frame_index").to_pylist())}
        column = table.column(self.camera)
        out = []
        for t in frames.tolist():
            if t not in index:
                raise FrameError(episode, f"frame {t} of camera {self.camera!r} is missing")
            cell = column[index[t]].as_py()
            data = cell.get("bytes") if isinstance(cell, dict) else cell
            if data is None and isinstance(cell, dict) and cell.get("path"):
                data = (self.root / cell["path"]).read_bytes()
            if not isinstance(data, bytes):
                raise FrameError(episode, f"frame {t} of camera {self.camera!r} holds no image")
            try:
                out.append(np.asarray(Image.open(io.BytesIO(data)).convert("RGB")))
            except Exception as err:  # noqa: BLE001 - any decoder failure is a frame failure
                raise FrameError(episode, f"frame {t}: cannot decode the image ({err})") from None
        return np.stack(out)

    def _data_files(self, episode: int) -> list[Path]:
        path = self.source._episode_file(episode)  # noqa: SLF001 - the source knows its layout
        return [path] if path is not None else sorted((self.root / "data").rglob("*.parquet"))


class HDF5Frames(FrameReader):
    """Frames of ``data/demo_N/obs/<camera>`` (T, H, W, 3) uint8 arrays."""

    def __init__(self, source, camera: str) -> None:
        self.path = Path(source.root)
        self.camera = camera
        self.source = source

    def read(self, episode: int, frames: Sequence[int] | np.ndarray) -> np.ndarray:
        import h5py

        wanted = np.asarray(frames, dtype=np.int64)
        with h5py.File(self.path, "r") as f:
            group = f"data/demo_{episode}/obs/{self.camera}"
            if group not in f:
                raise FrameError(episode, f"no image array {group} in {self.path.name}")
            images = f[group]
            if wanted.size and wanted.max() >= images.shape[0]:
                raise FrameError(
                    episode, f"{group} has {images.shape[0]} frames, asked for {wanted.max()}"
                )
            return np.asarray(images[np.sort(wanted)])


class RLDSFrames(FrameReader):
    """Frames of an RLDS image key (``steps/observation/<camera>``): the episode's record is
    read at its byte offset in the shard and only the sampled steps are decoded."""

    def __init__(self, source, camera: str) -> None:
        self.source = source
        self.camera = camera

    def read(self, episode: int, frames: Sequence[int] | np.ndarray) -> np.ndarray:
        Image = require("PIL.Image", "vac", "decoding stored images")

        from frameskip.sources.base import SourceError

        steps = np.asarray(frames, dtype=np.int64)
        try:
            shard, _, offset = self.source.locate(episode)
            record = self.source.read_record(shard, offset, [self.camera])
        except (SourceError, OSError) as err:
            raise FrameError(episode, f"cannot read camera {self.camera!r}: {err}") from None
        except Exception as err:  # noqa: BLE001 - TensorFlow parse errors of a damaged record
            raise FrameError(
                episode, f"cannot parse the record of camera {self.camera!r} ({err})"
            ) from None
        encoded = record[self.camera]
        out = []
        for t in steps.tolist():
            if not 0 <= t < len(encoded):
                raise FrameError(
                    episode, f"{self.camera} has {len(encoded)} steps, asked for step {t}"
                )
            try:
                out.append(np.asarray(Image.open(io.BytesIO(encoded[t])).convert("RGB")))
            except Exception as err:  # noqa: BLE001 - any decoder failure is a frame failure
                raise FrameError(
                    episode, f"step {t} of {self.camera}: cannot decode the image ({err})"
                ) from None
        return np.stack(out)


def _take_frame(frame, targets: np.ndarray, i: int, tol: float, out: list, name: str, episode: int):
    """Store ``frame`` for every pending target it matches (within ``tol``); the next target."""
    while i < targets.size and frame.time >= targets[i] - tol:
        if frame.time > targets[i] + tol:
            raise FrameError(
                episode,
                f"{name}: no frame at {targets[i]:.3f} s (next one at {frame.time:.3f} s)",
            )
        out[i] = frame.to_ndarray(format="rgb24")
        i += 1
    return i


def decode_video(path: Path, timestamps: np.ndarray, fps: float, episode: int) -> np.ndarray:
    """RGB frames (S, H, W, 3) uint8 at ``timestamps`` (seconds, ascending) of a video file.

    Each timestamp takes the first decoded frame whose presentation time is within half a
    frame of it; decoding seeks to the nearest keyframe before a target that lies more than
    two seconds ahead. Raises FrameError for a missing, truncated or corrupt file.
    """
    av = require("av", "vac", "decoding video frames")

    if not path.is_file():
        raise FrameError(episode, f"video file {path} is missing")
    targets = np.asarray(timestamps, dtype=np.float64)
    tol = 0.5 / fps
    out: list[np.ndarray | None] = [None] * targets.size
    i = 0
    may_jump = True  # seeking ahead is abandoned once a seek fails to move forward
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            stream.thread_type = "AUTO"
            last = -np.inf
            while i < targets.size:
                container.seek(
                    int(max(targets[i] - tol, 0) / stream.time_base),
                    stream=stream,
                    backward=True,
                    any_frame=False,
                )
                jumped, first = False, True
                for frame in container.decode(stream):
                    if frame.time is None:
                        continue
                    if first and frame.time <= last:
                        may_jump = False  # the seek went back: decode straight on from here
                    first = False
                    last = max(last, frame.time)
                    i = _take_frame(frame, targets, i, tol, out, path.name, episode)
                    if may_jump and i < targets.size and targets[i] - frame.time > 2.0:
                        jumped = True
                        break
                if not jumped:
                    break
    except FrameError:
        raise
    except Exception as err:  # noqa: BLE001 - PyAV raises many types for broken files
        raise FrameError(
            episode, f"{path.name}: cannot decode ({type(err).__name__}: {err})"
        ) from None
    if i < targets.size:
        raise FrameError(
            episode, f"{path.name}: the video ends before {targets[i]:.3f} s (truncated?)"
        )
    return np.stack([f for f in out if f is not None])  # all filled: i == targets.size
