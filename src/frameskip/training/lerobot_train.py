"""LeRobot's own training script (``lerobot-train``) with FrameSkip.

The script has no hook for a sampler or a dataset wrapper, so :func:`install` replaces two
names in its module before it runs: ``make_train_eval_datasets`` (the training dataset is
wrapped in :class:`FrameSkipDataset`) and ``EpisodeAwareSampler`` (LeRobot's sampler is
wrapped so that each element carries its batch's ratio; the DataLoader's own batching of
``cfg.batch_size`` re-forms exactly those batches). LeRobot's resume (``--resume``) keeps
working: its sampler state maps to the same batch count, hence the same ratios. What the
run logs about FrameSkip (the start summary; the view and the share of distinct frames seen
in LeRobot's periodic line and W&B) is :mod:`frameskip.training.lerobot_log`'s.

Without ``--frameskip.cache`` the training dataset itself is scored: the one LeRobot
builds from ``--dataset.repo_id`` / ``--dataset.root`` / ``--dataset.revision``, restricted
to the episodes it selects (``--dataset.episodes``, less those ``--dataset.eval_split``
holds out), into its default cache (:func:`training_cache`), or a matching cache there is
reused. LeRobot builds the datasets on its main process first while the other processes
wait at its barrier, then on the others; the cache's file lock makes a process that finds
a build under way wait for it and load it (so ranks that do not share the main process's
cache folder, e.g. on another node, build the same cache themselves).

Command line (the ``--frameskip.*`` flags are ours, everything else goes to lerobot-train)::

    frameskip-lerobot-train [--frameskip.cache=CACHE | --frameskip.preset=full]
        [--frameskip.ratio=0.2] [--frameskip.warmup_steps=5000]
        [--frameskip.pruned_batches=5] [--frameskip.full_batches=1] [--frameskip.force=true]
        --dataset.repo_id=... --policy.type=act ...

``--frameskip.ratio`` is the schedule's ``pruned_ratio`` (either name may be used).
"""

from __future__ import annotations

import logging
import math
import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

from frameskip.cache import DEFAULT_RATIOS, Cache
from frameskip.cliutils import USER_ERRORS, error_message
from frameskip.extras import missing_extra
from frameskip.training.schedule import RatioSchedule

FLAG = "--frameskip."
PROGRAM = "frameskip-lerobot-train"

logger = logging.getLogger(__name__)


def training_cache(
    dataset: Any,
    schedule: RatioSchedule,
    *,
    preset: str = "full",
    requested_root: str | os.PathLike | None = None,
    force: bool = False,
) -> Cache:
    """The cache of a ``LeRobotDataset`` as it will be trained on: its folder (``dataset.root``,
    where LeRobot found or fetched it) read for the episodes it selects
    (``dataset.episodes``; None: all), scored with ``preset`` for the default ratios and the
    schedule's, into the default cache location (``frameskip score`` uses the same one for
    the whole dataset). A matching cache there is reused (a ratio it lacks is pruned from its
    stored scores); one built for other data is refused unless ``force``. The manifest
    records ``dataset.repo_id``, its revision and ``requested_root`` (``--dataset.root``)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frameskip.sources import DatasetOrigin, open_source

    if not isinstance(dataset, LeRobotDataset):
        raise ValueError(
            f"{PROGRAM} scores a map-style LeRobotDataset, got {type(dataset).__name__} "
            "(streaming datasets are not supported; score a local copy and pass "
            "--frameskip.cache)"
        )
    episodes = None if dataset.episodes is None else sorted({int(e) for e in dataset.episodes})
    source = open_source(Path(dataset.root), episodes=episodes)
    source.origin = DatasetOrigin(
        dataset.repo_id,
        dataset.revision,
        None if requested_root is None else Path(requested_root),
    )
    ratios = sorted({*DEFAULT_RATIOS, *schedule.ratios})
    selected = "all" if episodes is None else f"{len(episodes)} selected"
    logger.info(
        "FrameSkip: scoring %s (%s episodes, %d frames) with preset %s, or reusing its cache",
        dataset.repo_id,
        selected,
        source.num_frames,
        preset,
    )
    cache = Cache.build(source, config=preset, ratios=ratios, force=force)
    logger.info("FrameSkip: cache %s (%s)", cache.path, cache.generation)
    return cache


def _is_main_process() -> bool:
    """Rank 0 of the process group (accelerate starts one for several processes), else
    ``$RANK`` == 0."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank() == 0
    return int(os.environ.get("RANK", "0")) == 0


def _is_mismatch(err: BaseException) -> bool:
    from frameskip.cache import CacheMismatchError

    return isinstance(err, CacheMismatchError)


def install(
    cache: Cache | str | os.PathLike | None,
    schedule: RatioSchedule,
    *,
    preset: str = "full",
    force: bool = False,
) -> None:
    """Patch ``lerobot.scripts.lerobot_train`` so its next ``train()`` runs through FrameSkip.

    ``cache``: the cache to train with; None scores the training dataset when LeRobot has
    built it (:func:`training_cache` with ``preset`` and ``force``)."""
    import lerobot.scripts.lerobot_train as train_module
    from lerobot.datasets.sampler import EpisodeAwareSampler

    # torch, imported here so that a missing extra is one line, not an import-time traceback
    from frameskip.training.dataset import FrameSkipDataset
    from frameskip.training.lerobot_log import announcing, progress_for, tracker_class
    from frameskip.training.sampler import FrameSkipBatchSampler

    if cache is not None and not isinstance(cache, Cache):
        cache = Cache.load(Path(cache))
    make_datasets = train_module.make_train_eval_datasets
    settings: dict = {}
    processes = int(os.environ.get("WORLD_SIZE", "1"))

    def make_train_eval_datasets(cfg):
        dataset, eval_dataset = make_datasets(cfg)
        settings["batch_size"] = cfg.batch_size
        if cache is not None:
            return FrameSkipDataset(dataset, cache, schedule=schedule), eval_dataset
        try:
            built = training_cache(
                dataset,
                schedule,
                preset=preset,
                requested_root=cfg.dataset.root,
                force=force and _is_main_process(),  # rebuilt once, then reused by the others
            )
        except USER_ERRORS as err:  # our own input errors: one line, as from the flags
            hint = " (--frameskip.force=true rebuilds it)" if _is_mismatch(err) else ""
            print(f"Error: {error_message(err)}{hint}", file=sys.stderr)
            raise SystemExit(1) from None
        # Built (or reused after its fingerprint matched) from this very dataset's files.
        wrapped = FrameSkipDataset(dataset, built, schedule=schedule, verify=False)
        return wrapped, eval_dataset

    class FrameSkipEpisodeSampler:
        """``EpisodeAwareSampler``'s constructor; yields ``(index, ratio)`` elements."""

        def __init__(self, *args, **kwargs) -> None:
            self.inner = EpisodeAwareSampler(*args, **kwargs)
            self.batch_size = settings["batch_size"]
            # accelerate hands consecutive batches of this stream to different ranks.
            self.batches = FrameSkipBatchSampler(
                self.inner, self.batch_size, schedule, batches_per_step=processes
            )
            self.progress = settings["progress"] = progress_for(
                settings["dataset"], schedule, processes
            )

        def __iter__(self) -> Iterator[tuple[int, float]]:
            for batch in self.batches:
                self.progress.record(self.batches._batches - 1, batch)  # noqa: SLF001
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
            self.progress.replay(self.inner, self.batch_size, done)

    train_module.make_train_eval_datasets = announcing(
        make_train_eval_datasets, settings, schedule, processes, _is_main_process
    )
    train_module.EpisodeAwareSampler = FrameSkipEpisodeSampler
    train_module.MetricsTracker = tracker_class(
        train_module.MetricsTracker, lambda: settings.get("progress")
    )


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


_SCHEDULE_FLAGS = {
    "warmup_steps": int,
    "pruned_ratio": float,
    "pruned_batches": int,
    "full_batches": int,
}
_BUILD_FLAGS = ("preset", "force")


def _flag_bool(name: str, value: str) -> bool:
    text = value.strip().lower()
    if text in ("true", "1", "yes"):
        return True
    if text in ("false", "0", "no"):
        return False
    raise ValueError(f"--frameskip.{name} must be true or false, got {value!r}")


def parse_flags(ours: dict[str, str]) -> tuple[str | None, RatioSchedule, dict]:
    """``--frameskip.*`` values -> (cache path or None, schedule, :func:`install` keywords).
    SystemExit for an unknown or contradictory flag, ValueError for a bad value."""
    valid = ("cache", "ratio", *_SCHEDULE_FLAGS, *_BUILD_FLAGS)
    unknown = sorted(set(ours) - set(valid))
    if unknown:
        raise SystemExit(
            f"unknown flags {unknown}; valid: " + ", ".join(f"--frameskip.{k}" for k in valid)
        )
    values = dict(ours)
    if "ratio" in values:
        ratio = values.pop("ratio")
        if "pruned_ratio" in values and float(values["pruned_ratio"]) != float(ratio):
            raise SystemExit(
                "--frameskip.ratio and --frameskip.pruned_ratio name the same value; give one"
            )
        values["pruned_ratio"] = ratio
    cache = values.get("cache")
    given = [k for k in _BUILD_FLAGS if k in values]
    if cache is not None and given:
        raise SystemExit(
            f"--frameskip.{given[0]} applies when the training dataset is scored, i.e. "
            "without --frameskip.cache"
        )
    schedule = RatioSchedule(
        **{k: cast(values[k]) for k, cast in _SCHEDULE_FLAGS.items() if k in values}
    )
    build: dict = {}
    if "preset" in values:
        from frameskip.config import preset

        preset(values["preset"])  # an unknown name: ValueError listing the presets
        build["preset"] = values["preset"]
    if "force" in values:
        build["force"] = _flag_bool("force", values["force"])
    return cache, schedule, build


FLAG_HELP = (
    ("--frameskip.cache=DIR", "train with this cache (scored before with `frameskip score`)"),
    ("--frameskip.preset=NAME", "scoring preset when the cache is built here (default full)"),
    ("--frameskip.ratio=R", "the schedule's pruned ratio (also --frameskip.pruned_ratio; 0.2)"),
    ("--frameskip.warmup_steps=N", "full-frame steps before pruning starts (5000)"),
    ("--frameskip.pruned_batches=N", "pruned batches per cycle after the warmup (5)"),
    ("--frameskip.full_batches=N", "full-frame batches per cycle after the warmup (1)"),
    ("--frameskip.force=true", "rebuild a default cache that was made for other data"),
)
"""Our flags and what each does, as ``--help`` lists them (before LeRobot's)."""


def usage() -> str:
    """The ``--help`` text of our own flags (no import of torch or LeRobot)."""
    width = max(len(flag) for flag, _ in FLAG_HELP)
    lines = [
        f"usage: {PROGRAM} [--frameskip.* flags] [lerobot-train flags]",
        "",
        "LeRobot's training script, through FrameSkip: every batch follows the ratio schedule",
        "(full-frame warmup, then pruned and full-frame batches). Without --frameskip.cache",
        "the training dataset is scored first (or its default cache reused).",
        "",
        "FrameSkip flags:",
        *(f"  {flag:<{width}}  {meaning}" for flag, meaning in FLAG_HELP),
        "",
        "Offline, add --policy.pretrained_backbone_weights=null to ACT, Diffusion and VQ-BeT",
        "(their default ResNet-18 weights download from download.pytorch.org).",
    ]
    return "\n".join(lines)


def _lerobot_value(rest: Sequence[str], key: str) -> str | None:
    """The value of ``--KEY=V`` or ``--KEY V`` among lerobot-train's arguments (the last)."""
    value = None
    for i, arg in enumerate(rest):
        if arg.startswith(f"--{key}="):
            value = arg.split("=", 1)[1]
        elif arg == f"--{key}" and i + 1 < len(rest):
            value = rest[i + 1]
    return value


def precheck(rest: Sequence[str]) -> None:
    """What can be refused before torch and LeRobot are imported (seconds, not a minute):
    a missing ``lerobot`` extra (:class:`~frameskip.extras.MissingExtra`) and a
    ``--dataset.repo_id`` that is neither on disk nor fetchable
    (:class:`~frameskip.sources.DatasetNotFoundError`, one line: a misspelt name, an
    unreachable or offline Hub). A list of repo ids is left to LeRobot."""
    import importlib.util

    from frameskip.extras import MissingExtra

    for module in ("lerobot", "accelerate"):
        if importlib.util.find_spec(module) is None:
            raise MissingExtra(module, f"`{PROGRAM}`", "lerobot")
    repo_id = _lerobot_value(rest, "dataset.repo_id")
    if repo_id is None or repo_id.startswith("["):
        return
    from frameskip.sources.hub import check_fetchable

    check_fetchable(repo_id, root=_lerobot_value(rest, "dataset.root"), need="videos")


def _weights_download(err: BaseException) -> str | None:
    """The URL when ``err`` is torch.hub failing to download pretrained weights (the
    torchvision backbone of ACT, Diffusion, VQ-BeT), else None."""
    if not isinstance(err, OSError):
        return None
    tb = err.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        if frame.f_code.co_name == "load_state_dict_from_url":
            return str(frame.f_locals.get("url", "?"))
        tb = tb.tb_next
    return None


def _fail(message: str, status: int) -> NoReturn:
    print(f"Error: {message}", file=sys.stderr)
    raise SystemExit(status)


def main(argv: Sequence[str] | None = None) -> None:
    """``frameskip-lerobot-train``: our flags and LeRobot's checked first (see
    :func:`precheck`), then LeRobot's ``lerobot-train`` patched by :func:`install`.
    ``--help`` prints our flags, then LeRobot's."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ours, rest = split_argv(argv)
    helping = "--help" in rest or "-h" in rest
    if helping:
        print(usage() + "\n\nlerobot-train flags (LeRobot's own):\n", flush=True)
    try:
        cache, schedule, build = parse_flags(ours)
        precheck(rest)
        if not helping:
            loaded = None if cache is None else Cache.load(Path(cache))
            install(loaded, schedule, **build)
        import lerobot.scripts.lerobot_train as train_module
    except ImportError as err:  # a missing extra: one line, exit status 2 (as `frameskip`)
        missing = missing_extra(err, f"`{PROGRAM}`")
        if missing is None:
            raise
        if helping:  # ours are listed; LeRobot's cannot be
            print(f"(not listed: {missing})")
            raise SystemExit(0) from None
        _fail(str(missing), 2)
    except USER_ERRORS as err:  # a bad flag value, cache or dataset: one line, exit status 1
        _fail(error_message(err), 1)
    sys.argv = [sys.argv[0], *rest]
    try:
        train_module.main()
    except OSError as err:
        url = _weights_download(err)
        if url is None:
            raise
        _fail(
            f"the policy's pretrained backbone weights could not be downloaded from {url} "
            f"({error_message(err)}); offline, pass --policy.pretrained_backbone_weights=null "
            "(the backbone then trains from scratch)",
            1,
        )


if __name__ == "__main__":
    main()
