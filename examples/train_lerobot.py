"""Train a real LeRobot policy (ACT, untrained ResNet-18 backbone) through FrameSkip, on a CPU.

Creates a small LeRobot v3.0 pick-and-place dataset with a camera (unless --root points at
one), builds the FrameSkip cache, and trains ACT for a few optimiser steps with
``FrameSkipDataset`` + ``FrameSkipBatchSampler`` (full-frame warmup, then 5 pruned
mini-batches per full-frame one). The model, loss and preprocessing are LeRobot's own.
Progress is judged on a fixed batch in eval mode (ACT's training loss starts dominated
by its KL term).

    python examples/train_lerobot.py [--steps 40] [--root DATASET] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402
from lerobot.datasets.factory import resolve_delta_timestamps  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.policies.factory import (  # noqa: E402
    make_policy,
    make_policy_config,
    make_pre_post_processors,
)

from frameskip import Cache  # noqa: E402
from frameskip.testing import make_lerobot_demo_dataset  # noqa: E402
from frameskip.training import (  # noqa: E402
    FrameSkipBatchSampler,
    FrameSkipDataset,
    RatioSchedule,
    unpack_metadata,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--warmup", type=int, default=6)
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--root", type=Path, help="an existing LeRobot dataset (else a demo one)")
    parser.add_argument("--out", type=Path, help="working directory (default: a temporary one)")
    parser.add_argument("--workers", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(1)
    work = args.out or Path(tempfile.mkdtemp(prefix="frameskip-example-"))
    root = args.root or make_lerobot_demo_dataset(work / "pick_place", n_episodes=8)

    cache = Cache.build(root, ratios=[0.2, 1.0], out=work / "cache")
    policy_cfg = make_policy_config(
        "act",
        device="cpu",
        pretrained_backbone_weights=None,
        chunk_size=8,
        n_action_steps=8,
        dim_model=64,
        n_heads=2,
        dim_feedforward=128,
        n_encoder_layers=1,
        n_decoder_layers=1,
        n_vae_encoder_layers=1,
        latent_dim=8,
        push_to_hub=False,
        optimizer_lr=3e-4,
    )
    meta = LeRobotDataset(repo_id="demo/pick_place", root=root).meta
    base = LeRobotDataset(
        repo_id="demo/pick_place",
        root=root,
        delta_timestamps=resolve_delta_timestamps(policy_cfg, meta),
    )
    schedule = RatioSchedule(warmup_steps=args.warmup, pruned_ratio=0.2)
    dataset = FrameSkipDataset(base, cache, schedule=schedule, metadata=True)
    sampler = FrameSkipBatchSampler(
        torch.utils.data.RandomSampler(dataset), args.batch_size, schedule, dataset=dataset
    )
    loader = torch.utils.data.DataLoader(dataset, batch_sampler=sampler, num_workers=args.workers)

    policy = make_policy(policy_cfg, ds_meta=meta)
    preprocess, _ = make_pre_post_processors(policy_cfg, dataset_stats=meta.stats)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=3e-4)

    fixed = preprocess(next(iter(torch.utils.data.DataLoader(base, batch_size=16, shuffle=False))))

    def fixed_loss() -> float:
        policy.eval()
        with torch.no_grad():
            loss, _ = policy.forward(fixed)
        policy.train()
        return float(loss)

    before = fixed_loss()
    step = 0
    while step < args.steps:
        for batch in loader:
            info = unpack_metadata(batch.pop("frameskip"))  # the preprocessor drops unknown keys
            loss, _ = policy.forward(preprocess(batch))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if step % 5 == 0 or step == args.steps - 1:
                ratio = float(info["frameskip.ratio"][0])
                moved = (info["frameskip.timestep"] != info["frameskip.remapped_timestep"]).float()
                print(
                    f"step {step:3d}  ratio {ratio:.1f}  remapped {moved.mean():.0%} of samples  "
                    f"train loss {loss.item():.3f}"
                )
            step += 1
            if step >= args.steps:
                break
    after = fixed_loss()
    print(f"fixed-batch loss (eval mode): {before:.3f} -> {after:.3f}")
    if not after < before:
        raise SystemExit("the loss did not go down")


if __name__ == "__main__":
    main()
