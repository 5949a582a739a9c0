"""RLDS datasets: FrameSkip's action reader against TFDS's, and FrameSkip in tf.data.

Part ``reader``: writes (once, reused) an RLDS dataset with the real TFDS writer:
``--episodes`` scripted pick-and-place episodes with two 64x64 cameras (JPEG and PNG), in 4
shards. Then, in one run, the median of ``--repeats``:

- reference: ``builder.as_dataset`` with the images' decoding skipped, each episode's steps
  iterated one by one (the plain TFDS way to get the actions);
- reference, batched: the same with each episode's steps batched in the graph;
- TFDS's TensorFlow example parser over the action and step-flag keys only, one record per
  tf.data map call (images never decoded);
- ``RLDSSource.read_actions``: records read in Python with both checksums verified,
  parsed with TFDS's ``tf.train.Example`` protobuf, the needed keys converted with numpy.

Part ``tfdata``: a dataset of ``--tf-episodes`` episodes with one ``--image`` px JPEG camera,
read with the images encoded (``SkipDecoding``), actions chunked per trajectory, flattened,
shuffled (``--buffer`` frames) and batched (``--batch``); an image is decoded and resized
to ``--resize`` px (as OpenVLA's loader does: decoding dominates). Each
pipeline runs in its own process (so its peak memory is its own), is warmed up for two 5:1
cycles and timed over ``--batches`` batches; a counting decoder gives the images decoded:

- plain: the pipeline without FrameSkip, images decoded per trajectory (before the shuffle);
- plain, Octo-style: images decoded per frame after the shuffle (small buffer, no sharing);
- pruned phase: ``TrajectoryRemap(cache, 0.2, decode=...)`` (each distinct step decoded once);
- cycle: ``frameskip_batches`` with the 5:1 schedule from one reader (the default);
- cycle, two readers: ``frameskip_batches(..., one_reader=False)``.

Printed: images decoded per sample, samples/s and peak memory (RSS above the process's
before the pipeline was built), each against the plain pipeline, with the targets
(pruned phase <= 1.3 r of plain's decodes; samples/s >= 2x plain).

    python benchmarks/bench_rlds.py [--part reader|tfdata|all] [--episodes 300] [--repeats 3]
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


def reader_part(args) -> None:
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


# -- FrameSkip in tf.data -------------------------------------------------------------------

PIPELINES = {
    "plain": "plain (no FrameSkip), decoded per trajectory",
    "plain-octo": "plain, Octo-style: decoded per frame after the shuffle",
    "pruned": "pruned phase: TrajectoryRemap(r=0.2, decode=...)",
    "cycle": "5:1 cycle, one reader (frameskip_batches)",
    "cycle-two": "5:1 cycle, two readers (one_reader=False)",
}
CHUNK = 4
RATIO = 0.2


def tf_dataset(root: Path, episodes: int, size: int) -> Path:
    done = sorted(root.glob("frameskip_rlds/*/dataset_info.json"))
    if done:
        return done[0].parent
    trajs = make_pick_place_trajectories(episodes, seed=2)
    for traj in trajs:
        traj["images"] = {"image": render_top_down(traj, size)}
    return write_rlds_dataset(root, trajs, num_shards=4, image_formats={"image": "jpeg"})


def _rss_kib() -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def child(args) -> None:
    """Run one pipeline (``args.child``) and print its figures as JSON."""
    import json
    import resource

    import tensorflow as tf

    from frameskip import Cache
    from frameskip.training import RatioSchedule
    from frameskip.training.tfdata import TrajectoryRemap, frameskip_batches, load_trajectories

    source = RLDSSource(args.root)
    cache = Cache.load(args.cache)
    count = tf.Variable(0, dtype=tf.int64)

    def decode(encoded):  # as OpenVLA's loader: decode, resize to the model's input size
        count.assign_add(1)
        image = tf.image.resize(tf.io.decode_jpeg(encoded, channels=3), (args.resize, args.resize))
        return tf.cast(tf.round(image), tf.uint8)

    def chunk(traj):
        actions = traj["action"]
        n = tf.shape(actions)[0]
        index = tf.minimum(tf.range(n)[:, None] + tf.range(CHUNK)[None, :], n - 1)
        return {
            "image": traj["observation"]["image"],
            "state": traj["observation"]["state"],
            "action": tf.gather(actions, index),
            "tfds_id": traj["tfds_id"],
        }

    def per_step(traj):
        return {k: v for k, v in traj.items() if k != "tfds_id"}

    def build(transform, frame_decode=False):
        ds = load_trajectories(source, decode_images=False).repeat().map(chunk)
        ds = ds.map(transform, num_parallel_calls=tf.data.AUTOTUNE).map(per_step)
        ds = ds.flat_map(tf.data.Dataset.from_tensor_slices).shuffle(args.buffer, seed=0)
        if frame_decode:
            ds = ds.map(lambda f: {**f, "image": decode(f["image"])}, tf.data.AUTOTUNE)
        return ds.batch(args.batch).prefetch(2)

    def decode_all(traj):
        images = tf.map_fn(decode, traj["image"], fn_output_signature=tf.uint8)
        return {**traj, "image": images}

    base = _rss_kib()
    schedule = RatioSchedule(warmup_steps=0, pruned_ratio=RATIO)
    if args.child == "plain":
        ds = build(decode_all)
    elif args.child == "plain-octo":
        ds = build(lambda t: t, frame_decode=True)
    elif args.child == "pruned":
        ds = build(TrajectoryRemap(cache, RATIO, decode={"image": decode}))
    else:
        one = args.child == "cycle"
        ds = frameskip_batches(build, cache, schedule, one_reader=one, decode={"image": decode})
    batches = iter(ds)
    for _ in range(12):  # two 5:1 cycles: every buffer filled
        next(batches)
    before, start = int(count.numpy()), time.perf_counter()
    for _ in range(args.batches):
        next(batches)
    seconds = time.perf_counter() - start
    decoded = int(count.numpy()) - before
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    samples = args.batches * args.batch
    print(
        "RESULT "
        + json.dumps(
            {
                "decoded_per_sample": decoded / samples,
                "samples_per_s": samples / seconds,
                "peak_mib": (peak - base) / 1024,
            }
        )
    )


def tfdata_part(args) -> None:
    import json
    import subprocess
    import sys

    from frameskip import Cache

    root = tf_dataset(
        args.data / f"tf-{args.tf_episodes}-{args.image}", args.tf_episodes, args.image
    )
    source = RLDSSource(root)
    cache_dir = root.parent.parent / "cache"
    cache = Cache.build(source, ratios=[RATIO, 1.0], out=cache_dir)
    achieved = cache.manifest["achieved"][f"r{RATIO!r}"]["frame_weighted"]
    size = sum(p.stat().st_size for p in root.glob("*.tfrecord-*"))
    print(
        f"dataset: {root} ({source.num_episodes} episodes, {source.num_frames:,} frames, "
        f"{args.image} px JPEG resized to {args.resize}, {size / 2**20:.0f} MiB); "
        f"r = {RATIO} keeps {achieved:.3f}; "
        f"batch {args.batch}, shuffle buffer {args.buffer:,} frames, {args.batches} batches timed; "
        f"median of {args.repeats}"
    )
    runs: dict[str, list[dict]] = {name: [] for name in PIPELINES}
    for _ in range(args.repeats):  # round-robin: a burst of load hits every pipeline alike
        for name in PIPELINES:
            cmd = [sys.executable, __file__, "--child", name, "--root", str(root)]
            cmd += ["--cache", str(cache_dir), "--batch", str(args.batch)]
            cmd += ["--batches", str(args.batches), "--buffer", str(args.buffer)]
            cmd += ["--resize", str(args.resize)]
            done = subprocess.run(cmd, capture_output=True, text=True, check=False)
            line = [x for x in done.stdout.splitlines() if x.startswith("RESULT ")]
            if done.returncode or not line:
                raise SystemExit(f"{name} failed:\n{done.stdout[-2000:]}{done.stderr[-3000:]}")
            runs[name].append(json.loads(line[-1][len("RESULT ") :]))
    results = {
        name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in runs.items()
    }
    plain = results["plain"]
    print(f"{'pipeline':58s} {'decoded/sample':>15s} {'samples/s':>14s} {'peak memory':>18s}")
    for name, label in PIPELINES.items():
        r = results[name]
        rel = {k: r[k] / plain[k] for k in r}
        print(
            f"{label:58s} {r['decoded_per_sample']:6.3f} ({rel['decoded_per_sample']:4.2f}x)"
            f" {r['samples_per_s']:7.0f} ({rel['samples_per_s']:4.2f}x)"
            f" {r['peak_mib']:7.0f} MiB ({rel['peak_mib']:4.2f}x)"
        )
    pruned = results["pruned"]
    decode_ratio = pruned["decoded_per_sample"] / (RATIO * plain["decoded_per_sample"])
    print(
        f"targets: pruned phase decodes {decode_ratio:.2f} r of plain's (<= 1.3); samples/s "
        f"{pruned['samples_per_s'] / plain['samples_per_s']:.2f}x plain in the pruned phase, "
        f"{results['cycle']['samples_per_s'] / plain['samples_per_s']:.2f}x over the cycle "
        "(>= 2x); cycle memory "
        f"{results['cycle']['peak_mib'] / plain['peak_mib']:.2f}x plain (one reader) vs "
        f"{results['cycle-two']['peak_mib'] / plain['peak_mib']:.2f}x (two readers)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=("reader", "tfdata", "all"), default="all")
    parser.add_argument("--episodes", type=int, default=300)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--data", type=Path, default=Path(tempfile.gettempdir()) / "bench-rlds")
    parser.add_argument("--tf-episodes", type=int, default=64)
    parser.add_argument("--image", type=int, default=256, help="Camera size (px) of part tfdata.")
    parser.add_argument("--resize", type=int, default=224, help="Decoded images resized to this.")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--batches", type=int, default=120)
    parser.add_argument("--buffer", type=int, default=5000)
    parser.add_argument("--child", choices=tuple(PIPELINES), help=argparse.SUPPRESS)
    parser.add_argument("--root", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--cache", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    print(f"load: {os.getloadavg()[0]:.2f}")
    if args.part in ("reader", "all"):
        reader_part(args)
    if args.part in ("tfdata", "all"):
        tfdata_part(args)
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
