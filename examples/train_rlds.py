"""Train a small TensorFlow policy through FrameSkip on an RLDS dataset with tf.data.

The pipeline has the shape of an Octo-style loader: episodes are read from the RLDS
builder directory as trajectories, the actions are chunked per trajectory, FrameSkip
gathers the steps at the remapped timesteps (matching each trajectory to its cached
episode by its TFDS id), the trajectories are flattened into frames, shuffled and batched;
``frameskip_batches`` serves the ratio schedule (warmup, then 5 pruned : 1 full) from one
reader. The model is
an MLP from the state to an action chunk. The RLDS dataset (a scripted pick-and-place,
written by the TFDS writer) is created unless --rlds points at a builder directory.

    python examples/train_rlds.py [--steps 300] [--rlds DIR] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

from frameskip import Cache  # noqa: E402
from frameskip.sources import open_source  # noqa: E402
from frameskip.testing import make_pick_place_trajectories  # noqa: E402
from frameskip.testing.rlds import write_rlds_dataset  # noqa: E402
from frameskip.training.schedule import RatioSchedule  # noqa: E402
from frameskip.training.tfdata import frameskip_batches, load_trajectories  # noqa: E402

CHUNK = 8


def chunk(traj: dict) -> dict:
    """Per trajectory: each step's next CHUNK actions (the last one repeated at the end)."""
    actions = traj["action"]
    n = tf.shape(actions)[0]
    index = tf.minimum(tf.range(n)[:, None] + tf.range(CHUNK)[None, :], n - 1)
    return {
        "state": traj["observation"]["state"],
        "actions": tf.gather(actions, index),
        "tfds_id": traj["tfds_id"],  # what FrameSkip matches the episode by
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--rlds", type=Path, help="An RLDS / TFDS builder directory.")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    tf.random.set_seed(0)
    work = args.out or Path(tempfile.mkdtemp(prefix="frameskip-example-"))
    root = args.rlds
    if root is None:
        trajs = make_pick_place_trajectories(12)
        root = write_rlds_dataset(work / "rlds", trajs, num_shards=3)
    source = open_source(root)
    cache = Cache.build(source, ratios=[0.2, 1.0], out=work / "cache")
    schedule = RatioSchedule(warmup_steps=args.warmup, pruned_ratio=0.2)
    trajectories = load_trajectories(source).map(chunk).cache()

    def build(remap):
        frames = trajectories.map(remap).map(
            lambda t: {k: v for k, v in t.items() if k != "tfds_id"}
        )
        frames = frames.flat_map(tf.data.Dataset.from_tensor_slices)
        return frames.repeat().shuffle(2048, seed=0).batch(args.batch_size).prefetch(2)

    batches = frameskip_batches(build, cache, schedule)

    table = source.read_actions()
    d_action = table.actions.shape[1]
    everything = next(
        iter(
            trajectories.map(lambda t: {k: t[k] for k in ("state", "actions")})
            .unbatch()
            .batch(table.num_frames)
        )
    )
    d_state = int(everything["state"].shape[1])
    model = tf.keras.Sequential(
        [
            tf.keras.Input((d_state,)),
            tf.keras.layers.Dense(128, activation="relu"),
            tf.keras.layers.Dense(128, activation="relu"),
            tf.keras.layers.Dense(CHUNK * d_action),
        ]
    )
    optimizer = tf.keras.optimizers.Adam(1e-3)

    def loss_of(state, actions):
        pred = tf.reshape(model(state), (-1, CHUNK, d_action))
        return tf.reduce_mean(tf.square(pred - tf.cast(actions, tf.float32)))

    @tf.function
    def train_step(batch):
        with tf.GradientTape() as tape:
            loss = loss_of(batch["state"], batch["actions"])
        grads = tape.gradient(loss, model.trainable_variables)
        optimizer.apply_gradients(zip(grads, model.trainable_variables, strict=True))
        return loss

    def full_loss() -> float:
        return float(loss_of(everything["state"], everything["actions"]))

    before = full_loss()
    for step, batch in enumerate(batches.take(args.steps)):
        loss = train_step(batch)
        if step % 50 == 0 or step == args.warmup:
            ratio = float(batch["frameskip"]["ratio"][0])
            print(f"step {step:4d}  ratio {ratio:.1f}  loss {float(loss):.4f}")
    after = full_loss()
    kept = int(np.sum([cache.retained(int(e), 0.2).size for e in cache.episodes]))
    print(f"cache: {cache.path} ({kept} of {cache.num_frames} frames retained at r = 0.2)")
    print(f"loss over every frame: {before:.4f} -> {after:.4f}")
    if not after < before:
        raise SystemExit("the loss did not go down")


if __name__ == "__main__":
    main()
