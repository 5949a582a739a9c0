"""Reading the actions of an RLDS dataset: FrameSkip's reader against TFDS's own iteration.

Writes (once, reused) an RLDS dataset with the real TFDS writer: ``--episodes`` scripted
pick-and-place episodes with two 64x64 cameras (JPEG and PNG), in 4 shards. Then, in one
run, the median of ``--repeats``:

- reference: ``builder.as_dataset`` with the images' decoding skipped, each episode's steps
  iterated one by one (the plain TFDS way to get the actions);
- reference, batched: the same with each episode's steps batched in the graph;
- TFDS's TensorFlow example parser over the action and step-flag keys only, one record per
  tf.data map call (images never decoded);
- ``RLDSSource.read_actions``: records read in Python with both checksums verified,
  parsed with TFDS's ``tf.train.Example`` protobuf, the needed keys converted with numpy.

    python benchmarks/bench_rlds.py [--episodes 300] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import tensorflow_datasets as tfds  # noqa: E402

from frameskip.sources import RLDSSource  # noqa: E402
from frameskip.testing import make_pick_place_trajectories, render_top_down  # noqa: E402
from frameskip.testing.rlds import write_rlds_dataset  # noqa: E402


def dataset(root: Path, episodes: int) -> Path:
    done = sorted(root.glob("frameskip_rlds/*/dataset_info.json"))
    if done:
        return done[0].parent
    trajs = make_pick_place_trajectories(episodes, seed=1)
    for traj in trajs:
        image = render_top_down(traj, 64)
        traj["images"] = {"image": image, "wrist_image": image[:, ::-1].copy()}
    return write_rlds_dataset(
        root, trajs, num_shards=4, image_formats={"image": "jpeg", "wrist_image": "png"}
    )


def tfds_steps(path: Path) -> int:
    builder = tfds.builder_from_directory(str(path))
    skip = {"observation": {k: tfds.decode.SkipDecoding() for k in ("image", "wrist_image")}}
    ds = builder.as_dataset(split="train", shuffle_files=False, decoders={"steps": skip})
    return sum(len([s["action"] for s in ep["steps"]]) for ep in tfds.as_numpy(ds))


def tfds_batched(path: Path) -> int:
    builder = tfds.builder_from_directory(str(path))
    skip = {"observation": {k: tfds.decode.SkipDecoding() for k in ("image", "wrist_image")}}
    ds = builder.as_dataset(split="train", shuffle_files=False, decoders={"steps": skip})
    ds = ds.map(lambda ep: ep["steps"].batch(1 << 30).get_single_element()["action"])
    return sum(a.shape[0] for a in ds.as_numpy_iterator())


def frameskip(path: Path) -> int:
    return RLDSSource(path).read_actions().num_frames


def tf_parser(path: Path) -> int:
    """TFDS's TensorFlow parser over the action and step-flag keys, one record per map call."""
    import tensorflow as tf
    from tensorflow_datasets.core import example_parser

    builder = tfds.builder_from_directory(str(path))
    info = builder.info.features.get_serialized_info()["steps"]
    keys = ("action", "is_first", "is_last", "is_terminal")
    parser = example_parser.ExampleParser({"steps": {k: info[k] for k in keys}})
    files = [str(p) for p in builder.info.splits["train"].filepaths]
    ds = tf.data.TFRecordDataset(files).map(parser.parse_example)
    return sum(len(ex["steps"]["action"]) for ex in ds.as_numpy_iterator())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "bench-rlds")
    args = parser.parse_args()
    path = dataset(args.data / str(args.episodes), args.episodes)
    size = sum(p.stat().st_size for p in path.glob("*.tfrecord-*"))
    print(f"dataset: {path} ({size / 2**20:.0f} MiB)  load: {os.getloadavg()[0]:.2f}")
    results = {}
    for fn in (tfds_steps, tfds_batched, tf_parser, frameskip):
        times, frames = [], 0
        for _ in range(args.repeats):
            start = time.perf_counter()
            frames = fn(path)
            times.append(time.perf_counter() - start)
        results[fn.__name__] = (frames, statistics.median(times))
    ref = results["tfds_steps"][1]
    for name, (frames, seconds) in results.items():
        print(
            f"{name:13s} {frames:8d} steps  {seconds:7.3f} s  {frames / seconds / 1e3:7.1f} k "
            f"steps/s  {ref / seconds:5.1f}x the per-step TFDS iteration"
        )
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
