"""VAC preprocessing throughput: decoding, encoding, and the overlapped pipeline.

Creates a LeRobot v3.0 dataset with one AV1 video camera (the real ``lerobot`` writer),
then measures in one run, in frames per second of sampled frames (16 per episode):

- decode alone: PyAV decoding of every episode's sampled frames (``--decode-workers``);
- encode alone, for a tiny DINOv2 config and the dinov2-small architecture (both
  ``transformers`` ``Dinov2Model`` with random weights: no weights can be downloaded
  here), batched (``--batch-size``) and one frame at a time;
- the whole pipeline (``compute_vac``: decoding threads overlap batched encoding).

Prints the pipeline's share of min(decode, encode) (target >= 0.8) and the speed-up of
batched over one-at-a-time encoding. Runs on ``cuda`` when available.

    python benchmarks/bench_vac.py [--episodes 24] [--image-size 96] [--models tiny,small]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from frameskip.config import FrameSkipConfig
from frameskip.cues.vac import sample_frames
from frameskip.sources import open_source
from frameskip.visual.encoders import DinoV2Encoder
from frameskip.visual.frames import open_frames
from frameskip.visual.pipeline import VACSettings, _ordered, compute_vac

ARCHS = {
    "tiny": dict(
        hidden_size=64,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=128,
        image_size=112,
    ),
    "small": dict(
        hidden_size=384,
        num_hidden_layers=12,
        num_attention_heads=6,
        intermediate_size=1536,
        image_size=224,
    ),
}


def save_random_dinov2(path: Path, arch: str) -> Path:
    import transformers

    spec = ARCHS[arch]
    config = transformers.Dinov2Config(patch_size=14, **spec)
    transformers.Dinov2Model(config).save_pretrained(path)
    side = spec["image_size"]
    transformers.BitImageProcessor(
        size={"shortest_edge": side},
        crop_size={"height": side, "width": side},
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
    ).save_pretrained(path)
    return path


@contextlib.contextmanager
def quiet_stderr():
    saved = os.dup(2)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def timed(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=24)
    parser.add_argument("--image-size", type=int, default=96)
    parser.add_argument("--models", default="tiny,small")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--decode-workers", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--single-frames",
        type=int,
        default=32,
        help="frames encoded one at a time for the batching speed-up",
    )
    args = parser.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import torch

    from frameskip.testing import make_lerobot_demo_dataset

    cfg = FrameSkipConfig()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("HF_DATASETS_CACHE", str(Path(tmp) / "hf"))
        with quiet_stderr():
            root = make_lerobot_demo_dataset(
                Path(tmp) / "ds", n_episodes=args.episodes, image_size=args.image_size
            )
        source = open_source(root)
        table = source.read_actions()
        reader = open_frames(source)
        n_frames = sum(len(sample_frames(int(n), 16)) for n in table.lengths)

        def decode_all():
            def one(e):
                ep = int(table.episode_indices[e])
                return reader.read(ep, sample_frames(int(table.lengths[e]), 16))

            return list(_ordered(one, range(table.num_episodes), args.decode_workers))

        decode_s, images = timed(decode_all, args.repeats)
        frames = np.concatenate(images)
        decode_fps = n_frames / decode_s
        device = "cuda" if torch.cuda.is_available() else "cpu"
        print(
            f"dataset: {args.episodes} episodes, {table.num_frames} frames, "
            f"{args.image_size}px AV1; {n_frames} sampled frames; device {device}; "
            f"{torch.get_num_threads()} torch threads"
        )
        print(f"decode alone       : {decode_fps:8.1f} frames/s ({args.decode_workers} threads)")
        for arch in args.models.split(","):
            model_dir = save_random_dinov2(Path(tmp) / f"dinov2-{arch}", arch)
            enc = DinoV2Encoder(str(model_dir), device=device)
            enc.encode(frames[:2])  # warm-up

            def encode_all(enc=enc):
                for i in range(0, len(frames), args.batch_size):
                    enc.encode(frames[i : i + args.batch_size])

            encode_s, _ = timed(encode_all, args.repeats)
            encode_fps = n_frames / encode_s
            k = min(args.single_frames, len(frames))
            single_s, _ = timed(
                lambda enc=enc, k=k: [enc.encode(frames[i : i + 1]) for i in range(k)], 1
            )
            single_fps = k / single_s
            settings = VACSettings(
                spec="dinov2",
                model=str(model_dir),
                batch_size=args.batch_size,
                decode_workers=args.decode_workers,
                device=device,
            )
            pipe_s, result = timed(
                lambda enc=enc, settings=settings: compute_vac(
                    source, table, settings, cfg, encoder=enc
                ),
                args.repeats,
            )
            pipe_fps = result.frames_encoded / pipe_s
            bound = min(decode_fps, encode_fps)
            rows.append((arch, encode_fps, single_fps, pipe_fps, bound))
            print(
                f"[{arch:5s}] encode alone : {encode_fps:8.1f} frames/s batched "
                f"(batch {args.batch_size}), {single_fps:8.1f} frames/s one at a time "
                f"-> batching {encode_fps / single_fps:5.2f}x"
            )
            print(
                f"[{arch:5s}] pipeline     : {pipe_fps:8.1f} frames/s = "
                f"{pipe_fps / bound:5.2f} of min(decode, encode) (target >= 0.80)"
            )
            per_100k = 100_000 / 16 * 16 / pipe_fps  # 16 sampled frames per episode
            print(f"[{arch:5s}] cost         : {per_100k / 60:8.1f} min per 100k sampled frames")


if __name__ == "__main__":
    main()
