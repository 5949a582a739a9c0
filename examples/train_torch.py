"""Train a plain PyTorch policy through FrameSkip on a robomimic / LIBERO-style HDF5 file.

No LeRobot here: the dataset is an ordinary map-style ``torch.utils.data.Dataset`` that
reports its episode boundaries through ``frameskip_episodes()``, the model a small MLP
from the end-effector state to an action chunk. The HDF5 file is created (a scripted
pick-and-place) unless --hdf5 points at one.

    python examples/train_torch.py [--steps 300] [--hdf5 FILE] [--out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import h5py
import numpy as np
import torch
from torch import nn

from frameskip import Cache
from frameskip.testing import make_pick_place_trajectories, write_robomimic_hdf5
from frameskip.training import (
    EpisodeLayout,
    FrameSkipBatchSampler,
    FrameSkipDataset,
    RatioSchedule,
)

CHUNK = 8


class ChunkDataset(torch.utils.data.Dataset):
    """(state, next CHUNK actions) per frame of every demo; pads the chunk at the end."""

    def __init__(self, path: Path, state_key: str = "robot0_eef_pos") -> None:
        with h5py.File(path, "r") as f:
            demos = sorted(f["data"], key=lambda name: int(name.split("_")[1]))
            self.states = [np.asarray(f["data"][d]["obs"][state_key], np.float32) for d in demos]
            self.actions = [np.asarray(f["data"][d]["actions"], np.float32) for d in demos]
            self.ids = np.array([int(d.split("_")[1]) for d in demos])
        self.lengths = np.array([len(a) for a in self.actions])
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])

    def frameskip_episodes(self) -> EpisodeLayout:
        return EpisodeLayout.of((self.ids, self.starts, self.lengths))

    def __len__(self) -> int:
        return int(self.lengths.sum())

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(f"index {i} out of range")
        e = int(np.searchsorted(self.starts, i, side="right") - 1)
        t = i - int(self.starts[e])
        window = self.actions[e][t : t + CHUNK]
        pad = CHUNK - len(window)
        window = np.concatenate([window, np.repeat(window[-1:], pad, axis=0)])
        return {"state": torch.from_numpy(self.states[e][t]), "actions": torch.from_numpy(window)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--warmup", type=int, default=50)
    parser.add_argument("--hdf5", type=Path)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    torch.manual_seed(0)
    work = args.out or Path(tempfile.mkdtemp(prefix="frameskip-example-"))
    path = args.hdf5 or write_robomimic_hdf5(work / "demo.hdf5", make_pick_place_trajectories(12))

    cache = Cache.build(path, ratios=[0.2, 1.0], out=work / "cache")
    schedule = RatioSchedule(warmup_steps=args.warmup, pruned_ratio=0.2)
    data = ChunkDataset(path)
    dataset = FrameSkipDataset(data, cache, schedule=schedule)
    loader = torch.utils.data.DataLoader(
        dataset,
        batch_sampler=FrameSkipBatchSampler(
            torch.utils.data.RandomSampler(dataset), 32, schedule, dataset=dataset
        ),
    )
    d_state, d_action = data.states[0].shape[1], data.actions[0].shape[1]
    model = nn.Sequential(
        nn.Linear(d_state, 128),
        nn.ReLU(),
        nn.Linear(128, 128),
        nn.ReLU(),
        nn.Linear(128, CHUNK * d_action),
    )
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    everything = torch.utils.data.default_collate([data[i] for i in range(len(data))])

    def full_loss() -> float:
        with torch.no_grad():
            pred = model(everything["state"]).view(-1, CHUNK, d_action)
            return float(nn.functional.mse_loss(pred, everything["actions"]))

    before, step = full_loss(), 0
    while step < args.steps:
        for batch in loader:
            pred = model(batch["state"]).view(-1, CHUNK, d_action)
            loss = nn.functional.mse_loss(pred, batch["actions"])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if step % 50 == 0:
                print(
                    f"step {step:4d}  ratio {loader.batch_sampler.ratio_of_batch(step):.1f}  "
                    f"loss {loss.item():.4f}"
                )
            step += 1
            if step >= args.steps:
                break
    after = full_loss()
    print(f"loss over every frame: {before:.4f} -> {after:.4f}")
    if not after < before:
        raise SystemExit("the loss did not go down")


if __name__ == "__main__":
    main()
