"""A LeRobot checkpoint scored on held-out episodes: validation loss and action error.

For an A/B without an environment (real-robot data). Per held-out episode, up to
``frames`` evenly spaced frames are loaded with the policy's own ``delta_timestamps`` (its
action chunk), passed through the checkpoint's own preprocessor, and scored in eval mode:

* ``loss``: the policy's own ``forward`` loss (ACT: the L1 of its chunk, no KL in eval mode;
  Diffusion: its denoising loss under noise drawn from ``seed``, the same for every arm);
* ``action_error``: mean absolute error of ``predict_action_chunk`` against the recorded
  chunk in the normalised action space, padded steps excluded (None for a policy whose
  chunk does not line up with the recorded one).

Both are proxies for task success, not measures of it. Output: JSON with per-episode lists
``{"episodes", "loss", "action_error", "frames"}``.

``python -m frameskip.training.lerobot_heldout --checkpoint=DIR --dataset=REPO [--root=DIR]
--episodes=8,9 [--frames=32] [--seed=1000] --out=FILE``
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from frameskip.fileio import write_json_atomic


def _load(checkpoint: Path, dataset: str, root: str | None, episodes: list[int]):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    cfg = PreTrainedConfig.from_pretrained(checkpoint)
    cfg.pretrained_path = checkpoint
    meta = LeRobotDatasetMetadata(dataset, root=root)
    data = LeRobotDataset(
        dataset,
        root=root,
        episodes=episodes,
        delta_timestamps=resolve_delta_timestamps(cfg, meta),
    )
    policy = make_policy(cfg, ds_meta=meta)
    policy.eval()
    preprocessor, _ = make_pre_post_processors(cfg, pretrained_path=str(checkpoint))
    return data, policy, preprocessor


def frame_positions(lengths: Sequence[int], frames: int) -> list[np.ndarray]:
    """Per episode (dataset positions, episodes back to back), up to ``frames`` evenly
    spaced positions including the first frame."""
    if frames < 1:
        raise ValueError(f"frames per held-out episode must be >= 1, got {frames}")
    out, start = [], 0
    for n in lengths:
        k = min(int(n), frames)
        out.append(start + np.unique(np.linspace(0, int(n) - 1, k).round().astype(np.int64)))
        start += int(n)
    return out


def _action_error(policy, batch: dict) -> float | None:
    if not hasattr(policy, "predict_action_chunk"):
        return None
    predicted = policy.predict_action_chunk(batch)
    target = batch.get("action")
    if target is None or target.ndim != 3 or predicted.shape[0] != target.shape[0]:
        return None
    n = min(predicted.shape[1], target.shape[1])
    err = (predicted[:, :n] - target[:, :n]).abs()
    valid = ~batch["action_is_pad"][:, :n] if "action_is_pad" in batch else torch.ones_like(err)
    mask = valid.unsqueeze(-1).expand_as(err) if valid.ndim == 2 else valid
    return float(err[mask.bool()].mean())


def score(
    checkpoint: str | Path,
    dataset: str,
    episodes: Sequence[int],
    *,
    root: str | None = None,
    frames: int = 32,
    seed: int = 1000,
) -> dict:
    """Per held-out episode: the policy's loss and action error (module docstring)."""
    episodes = sorted({int(e) for e in episodes})
    if not episodes:
        raise ValueError("no held-out episodes given")
    data, policy, preprocessor = _load(Path(checkpoint), dataset, root, episodes)
    index = np.asarray(data.hf_dataset["episode_index"])
    lengths = [int(np.count_nonzero(index == e)) for e in episodes]
    losses, errors, counts = [], [], []
    torch.manual_seed(seed)
    for positions in frame_positions(lengths, frames):
        items = [data[int(i)] for i in positions]
        batch = torch.utils.data.default_collate(items)
        for key in data.meta.camera_keys:
            if key in batch and batch[key].dtype == torch.uint8:
                batch[key] = batch[key].to(torch.float32) / 255.0
        batch = preprocessor(batch)
        with torch.no_grad():
            loss, _ = policy.forward(batch)
            losses.append(float(loss))
            errors.append(_action_error(policy, batch))
        counts.append(len(positions))
    return {
        "episodes": episodes,
        "loss": losses,
        "action_error": None if any(e is None for e in errors) else errors,
        "frames": counts,
    }


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m frameskip.training.lerobot_heldout")
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--dataset", required=True)
    parser.add_argument("--root", default=None)
    parser.add_argument("--episodes", required=True, help="comma-separated episode ids")
    parser.add_argument("--frames", type=int, default=32)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    try:
        episodes = [int(e) for e in args.episodes.split(",") if e.strip()]
    except ValueError:
        parser.error(f"--episodes must be comma-separated integers, got {args.episodes!r}")
    result = score(
        args.checkpoint,
        args.dataset,
        episodes,
        root=args.root,
        frames=args.frames,
        seed=args.seed,
    )
    write_json_atomic(args.out, result)
    print(json.dumps({"episodes": len(episodes), "mean_loss": float(np.mean(result["loss"]))}))


if __name__ == "__main__":
    main()
