"""LeRobot's own training script (``lerobot-train``) with FrameSkip.

The script has no hook for a sampler or a dataset wrapper, so :func:`install` replaces two
names in its module before it runs: ``make_train_eval_datasets`` (the training dataset is
wrapped in :class:`FrameSkipDataset`) and ``EpisodeAwareSampler`` (LeRobot's sampler is
wrapped so that each element carries its batch's ratio; the DataLoader's own batching of
``cfg.batch_size`` re-forms exactly those batches). LeRobot's resume (``--resume``) keeps
working: its sampler state maps to the same batch count, hence the same ratios.

Command line (the ``--frameskip.*`` flags are ours, everything else goes to lerobot-train)::

    frameskip-lerobot-train --frameskip.cache=CACHE [--frameskip.warmup_steps=5000]
        [--frameskip.pruned_ratio=0.2] [--frameskip.pruned_batches=5]
        [--frameskip.full_batches=1] --dataset.repo_id=... --policy.type=act ...
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Iterator, Sequence

from frameskip.cache import Cache
from frameskip.training.dataset import FrameSkipDataset
from frameskip.training.sampler import FrameSkipBatchSampler
from frameskip.training.schedule import RatioSchedule

FLAG = "--frameskip."


def install(cache: Cache | str, schedule: RatioSchedule) -> None:
    """Patch ``lerobot.scripts.lerobot_train`` so its next ``train()`` runs through FrameSkip."""
    import lerobot.scripts.lerobot_train as train_module
    from lerobot.datasets.sampler import EpisodeAwareSampler

    cache = cache if isinstance(cache, Cache) else Cache.load(cache)
    make_datasets = train_module.make_train_eval_datasets
    settings: dict = {}

    def make_train_eval_datasets(cfg):
        dataset, eval_dataset = make_datasets(cfg)
        settings["batch_size"] = cfg.batch_size
        return FrameSkipDataset(dataset, cache, schedule=schedule), eval_dataset

    class FrameSkipEpisodeSampler:
        """``EpisodeAwareSampler``'s constructor; yields ``(index, ratio)`` elements."""

        def __init__(self, *args, **kwargs) -> None:
            self.inner = EpisodeAwareSampler(*args, **kwargs)
            self.batch_size = settings["batch_size"]
            # accelerate hands consecutive batches of this stream to different ranks.
            processes = int(os.environ.get("WORLD_SIZE", "1"))
            self.batches = FrameSkipBatchSampler(
                self.inner, self.batch_size, schedule, batches_per_step=processes
            )

        def __iter__(self) -> Iterator[tuple[int, float]]:
            for batch in self.batches:
                yield from batch

        def __len__(self) -> int:
            return len(self.inner)

        def set_epoch(self, epoch: int) -> None:
            self.inner.set_epoch(epoch)

        def state_dict(self) -> dict:
            return self.inner.state_dict()

        def load_state_dict(self, state: dict) -> None:
            """LeRobot's ``{"epoch", "start_index"}``: continue at that batch of the stream."""
            self.inner.load_state_dict(state)
            per_epoch = math.ceil(len(self.inner) / self.batch_size)
            done = state["epoch"] * per_epoch + state["start_index"] // self.batch_size
            self.batches._batches = done  # noqa: SLF001 - the counter the ratios follow

    train_module.make_train_eval_datasets = make_train_eval_datasets
    train_module.EpisodeAwareSampler = FrameSkipEpisodeSampler


def split_argv(argv: Sequence[str]) -> tuple[dict[str, str], list[str]]:
    """Our ``--frameskip.key=value`` flags and the rest (for lerobot-train)."""
    ours, rest = {}, []
    for arg in argv:
        if arg.startswith(FLAG):
            key, sep, value = arg[len(FLAG) :].partition("=")
            if not sep:
                raise SystemExit(f"{arg}: write --frameskip.{key}=VALUE")
            ours[key] = value
        else:
            rest.append(arg)
    return ours, rest


def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, rest = split_argv(argv)
    if "cache" not in ours:
        raise SystemExit("give the FrameSkip cache: --frameskip.cache=PATH (see `frameskip score`)")
    fields = {
        "warmup_steps": int,
        "pruned_ratio": float,
        "pruned_batches": int,
        "full_batches": int,
    }
    unknown = sorted(set(ours) - {"cache", *fields})
    if unknown:
        raise SystemExit(
            f"unknown flags {unknown}; valid: --frameskip.cache, "
            + ", ".join(f"--frameskip.{k}" for k in fields)
        )
    schedule = RatioSchedule(**{k: cast(ours[k]) for k, cast in fields.items() if k in ours})
    install(ours["cache"], schedule)
    import lerobot.scripts.lerobot_train as train_module

    sys.argv = [sys.argv[0], *rest]
    train_module.main()


if __name__ == "__main__":
    main()
