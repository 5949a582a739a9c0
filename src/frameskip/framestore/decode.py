"""LeRobot's video decoding as the store uses it: one dataset's decoder with its own
torchcodec decoder cache, the resize of a resized store, and the dataset's reader."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path


def resize(frames, size: int):
    """(S, C, H, W) uint8 -> uint8 with the shorter side ``size`` (bilinear, antialiased)."""
    import torch

    h, w = frames.shape[-2:]
    if min(h, w) == size:
        return frames
    scale = size / min(h, w)
    shape = (max(1, round(h * scale)), max(1, round(w * scale)))
    out = torch.nn.functional.interpolate(
        frames.float(), size=shape, mode="bilinear", antialias=True, align_corners=False
    )
    return out.round_().clamp_(0, 255).to(torch.uint8)


class _Decoder:
    """LeRobot's decoder for one dataset, with its own torchcodec decoder cache (the
    module-wide one must not be opened in a process that later forks workers)."""

    def __init__(self, dataset) -> None:
        from lerobot.datasets import video_utils

        self.video_utils = video_utils
        self.dataset = dataset
        self.backend = dataset._video_backend  # noqa: SLF001
        self.cache = video_utils.VideoDecoderCache() if self.backend == "torchcodec" else None

    def __call__(
        self, episode: int, key: str, timestamps: Sequence[float], return_uint8: bool = True
    ):
        """(S, C, H, W) frames at episode-relative ``timestamps``, as the base decodes them
        (``from_timestamp`` + timestamp, the dataset's tolerance): uint8, or float32 in
        [0, 1] with ``return_uint8=False``."""
        meta, vu = self.dataset.meta, self.video_utils
        start = meta.episodes[episode][f"videos/{key}/from_timestamp"]
        shifted = [start + ts for ts in timestamps]
        path = Path(self.dataset.root) / meta.get_video_file_path(episode, key)
        tol = self.dataset.tolerance_s
        if self.cache is not None:
            return vu.decode_video_frames_torchcodec(
                path, shifted, tol, decoder_cache=self.cache, return_uint8=return_uint8
            )
        return vu.decode_video_frames(path, shifted, tol, self.backend, return_uint8=return_uint8)

    def close(self) -> None:
        if self.cache is not None:
            self.cache.clear()


def _reader_of(base):
    reader = getattr(base, "reader", None)
    if reader is None and hasattr(base, "_ensure_reader"):
        reader = base._ensure_reader()  # noqa: SLF001
    if reader is None or not callable(getattr(type(reader), "_query_videos", None)):
        raise TypeError(
            "frames= serves a lerobot LeRobotDataset (0.5 or later: its DatasetReader "
            f"decodes in _query_videos); got {type(base).__name__}"
        )
    return reader
