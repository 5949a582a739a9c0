"""The ``frameskip`` command."""

from __future__ import annotations

import contextlib
import math
import os
import time
from pathlib import Path

import click
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from frameskip import __version__
from frameskip.ab_cli import ab as ab_command
from frameskip.cache import DEFAULT_RATIOS
from frameskip.cliutils import GRIPPER_DIMS, INTS, RATIOS, FriendlyGroup, MissingExtraError
from frameskip.config import PRESETS, FrameSkipConfig, preset
from frameskip.cues.tpi import PRIORS
from frameskip.visual.encoders import ENCODERS

console = Console()


def _load_config(preset_name: str, config_file: str | None, tpi: str | None = None):
    cfg = preset(preset_name) if config_file is None else FrameSkipConfig.load(config_file)
    if tpi is not None and tpi != cfg.importance.tpi_prior:
        data = cfg.to_dict()
        data["importance"]["tpi_prior"] = tpi
        cfg = FrameSkipConfig.from_dict(data)
    return cfg


HARNESS_INSTALL = "pip install -e benchmarks/metaworld"


def _load_harness() -> click.Command:
    """The Meta-World harness's ``bench`` group (a separate package, imported on use)."""
    try:
        from frameskip_metaworld.cli import bench
    except ImportError as err:
        from frameskip.extras import missing_extra

        message = (
            "`frameskip bench` needs the Meta-World harness, which is not on PyPI: from a "
            f"FrameSkip source checkout, run `{HARNESS_INSTALL}` ({err})"
        )
        extra = missing_extra(err, "`frameskip bench`")  # the harness is there, an extra is not
        if extra is not None:
            message = str(extra)

        @click.command(
            "bench",
            context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
            add_help_option=False,
        )
        def bench() -> None:
            """Meta-World reproduction harness (not installed)."""
            raise MissingExtraError(message)

    return bench


class _Main(FriendlyGroup):
    """``frameskip``: the ``bench`` subcommand is resolved only when it is asked for."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted({*super().list_commands(ctx), "bench"})

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name == "bench" and name not in self.commands:
            return _load_harness()
        return super().get_command(ctx, name)


@click.group(cls=_Main)
@click.version_option(__version__, prog_name="frameskip")
def main() -> None:
    """Score robot-demonstration frames and keep the informative ones."""


ratios_option = click.option(
    "--ratios",
    type=RATIOS,
    default=",".join(map(str, DEFAULT_RATIOS)),
    show_default=True,
    help="Retention ratios to precompute (comma separated).",
)
preset_option = click.option(
    "--preset", "preset_name", type=click.Choice(PRESETS), default="full", show_default=True
)
config_option = click.option(
    "--config",
    "config_file",
    type=click.Path(exists=True, dir_okay=False),
    help="YAML/JSON configuration (overrides --preset).",
)


@main.command()
@click.option(
    "--source",
    type=click.Choice(["metaworld", "pick-place", "arrays"]),
    default="metaworld",
    show_default=True,
    help="metaworld: scripted-expert demos recorded in MuJoCo; pick-place: a rendered "
    "synthetic LeRobot dataset; arrays: in-memory synthetic trajectories (no dataset).",
)
@click.option("--out", default="demo-data", show_default=True, type=click.Path(file_okay=False))
@click.option(
    "--tasks", default="pick-place-v3,assembly-v3", show_default=True, help="Meta-World tasks."
)
@click.option("--demos", default=5, show_default=True, help="Demonstrations per task / episodes.")
@click.option("--vac", "vac_spec", default="pixels", show_default=True, help="VAC encoder.")
@click.option("--seed", default=0, show_default=True)
@ratios_option
@preset_option
@config_option
def demo(source, out, tasks, demos, vac_spec, seed, ratios, preset_name, config_file):
    """The main job on a small default input: record a few Meta-World demonstrations into a
    LeRobot v3.0 dataset (once), score them and write an HTML report."""
    cfg = _load_config(preset_name, config_file)
    out = Path(out)
    if source == "arrays":
        _synthetic_demo(demos, seed, ratios, cfg)
        return
    from frameskip.cache import Cache

    _check_demo_needs(source, vac_spec)  # all of them at once, before any recording
    if source == "metaworld":
        from frameskip_metaworld.collect import make_metaworld_demo_dataset

        with console.status("recording Meta-World demonstrations (MuJoCo, scripted experts)"):
            with _quiet_native_output():
                collection = make_metaworld_demo_dataset(
                    out / "metaworld",
                    tasks=[t for t in tasks.split(",") if t],
                    demos_per_task=demos,
                    seed=seed,
                )
        root = collection.dataset
        console.print(
            f"dataset: {root} ({len(collection.episodes)} successful demonstrations of "
            f"{', '.join(collection.tasks)})"
        )
    else:
        from frameskip.testing import make_lerobot_demo_dataset

        root = out / "pick-place"
        if not (root / "meta" / "info.json").exists():
            with console.status(f"creating a {demos}-episode LeRobot dataset at {root}"):
                with _quiet_native_output():
                    make_lerobot_demo_dataset(root, n_episodes=demos, seed=seed)
    start = time.perf_counter()
    cache = Cache.build(
        root,
        config=cfg,
        ratios=ratios,
        vac=None if vac_spec == "off" else vac_spec,
        out=out / "cache" / f"{root.parent.name}-{cfg.hash()}-{vac_spec}",
    )
    _print_summary(cache, time.perf_counter() - start)
    from frameskip.report.html import build_report

    report = build_report(cache, out / "report", dataset=root, episodes=4, seed=seed)
    console.print(f"report: {report.index} (open it in a browser; it works offline)")


DEMO_NEEDS = {
    # What each --source records with, then the report (its figures, pages and thumbnails).
    "metaworld": ["lerobot", "matplotlib", "jinja2", "av"],
    "pick-place": ["lerobot", "matplotlib", "jinja2", "av"],
}
VAC_NEEDS = {"dinov2": ["torch", "transformers"]}
HARNESS_MODULES = ["frameskip_metaworld", "metaworld", "mujoco"]


def _check_demo_needs(source: str, vac_spec: str) -> None:
    """:class:`MissingExtraError` naming, in one line, every package ``demo --source SOURCE
    --vac VAC`` lacks (the extras that bring them) and, for ``metaworld``, the Meta-World
    harness (a separate install from a FrameSkip checkout)."""
    from frameskip.extras import absent, missing_all

    modules = [*DEMO_NEEDS[source], *VAC_NEEDS.get(vac_spec, [])]
    purpose = f"`frameskip demo --source {source}`"
    parts = [m for m in [missing_all(modules, purpose, {"torch": "vac"})] if m]
    if source == "metaworld" and absent(HARNESS_MODULES):
        harness = (
            "the Meta-World harness, a separate install from a FrameSkip source checkout: "
            f"{HARNESS_INSTALL}"
        )
        parts.append(f"and {harness}" if parts else f"{purpose} needs {harness}")
    if parts:
        raise MissingExtraError("; ".join(parts) + "; or use --source arrays (nothing to install)")


@contextlib.contextmanager
def _quiet_native_output():
    """Silence the video encoder's and datasets' chatter on stderr (file descriptor 2)."""
    with contextlib.suppress(ImportError):
        import datasets

        datasets.disable_progress_bars()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _synthetic_demo(n: int, seed: int, ratios: list[float], cfg) -> None:
    from frameskip.api import score_and_prune_batch
    from frameskip.testing import make_set

    data = make_set(n, seed=seed)
    start = time.perf_counter()
    result = score_and_prune_batch(
        data.actions, data.lengths, ratios, gripper_dims=data.gripper_dims, config=cfg
    )
    elapsed = time.perf_counter() - start
    table = Table(
        title=f"{cfg.preset}: {n} synthetic trajectories, "
        f"{int(data.lengths.sum())} frames (config {cfg.hash()})"
    )
    for col in ("ratio", "kept frames", "achieved (mean)", "achieved (max)", "grasp+release kept"):
        table.add_column(col, justify="right")
    for ratio in result.ratios:
        view = result[ratio]
        kept_events = sum(int(np.isin(data.events[i], view.trajectory(i)).sum()) for i in range(n))
        table.add_row(
            f"{ratio:g}",
            f"{view.indices.size}",
            f"{view.achieved.mean():.3f}",
            f"{view.achieved.max():.3f}",
            f"{kept_events}/{data.events.size}",
        )
    console.print(table)
    total = int(data.lengths.sum())
    console.print(f"scored and pruned in {elapsed * 1000:.1f} ms ({rate(total, elapsed)})")


def rate(frames: int, seconds: float) -> str:
    """``frames / seconds`` for people: ``2.4 M frames/s`` from a million up, else
    ``52,300 frames/s`` (never ``0.0 M``); ``seconds`` <= 0 counts as 1 ns."""
    per_second = frames / max(seconds, 1e-9)
    if per_second >= 1e6:
        return f"{per_second / 1e6:.1f} M frames/s"
    return f"{per_second:,.0f} frames/s"


def _resolve(dataset, root: str | None = None, revision: str | None = None, need: str = "data"):
    """DATASET (a path or a LeRobot repo id, with --root / --revision) on disk, fetched as
    LeRobot does when missing; prints the resolver's note (a name that is both a path and a
    repo id)."""
    from frameskip.sources import ResolvedDataset, resolve_dataset

    if isinstance(dataset, ResolvedDataset):
        return dataset
    resolved = resolve_dataset(dataset, root=root, revision=revision, need=need)
    if resolved.note:
        console.print(f"note: {resolved.note}", soft_wrap=True, highlight=False)
    if resolved.downloaded and resolved.origin is not None:
        console.print(f"fetched {resolved.origin.repo_id} into {resolved.path}", soft_wrap=True)
    return resolved


def _open(
    dataset,
    action_key: str | None,
    gripper_dims: list[int] | None,
    split: str | None = None,
    episode_key: str | None = None,
    *,
    root: str | None = None,
    revision: str | None = None,
    need: str = "data",
):
    from frameskip.sources import check_local_path, find_builder_dir, open_source

    if isinstance(dataset, str):
        check_local_path(dataset)  # gs://...: one line saying what is read
    dataset = _resolve(dataset, root, revision, need)

    kwargs: dict = {}
    if action_key is not None:
        kwargs["action_key"] = action_key
    if gripper_dims is not None:
        kwargs["gripper_dims"] = gripper_dims
    rlds = {"split": split, "episode_key": episode_key}
    for name, value in rlds.items():
        if value is not None:
            if find_builder_dir(dataset.path) is None:
                flag = "--" + name.replace("_", "-")
                raise click.BadParameter(f"{flag} applies to RLDS datasets only", param_hint=flag)
            kwargs[name] = value
    return open_source(dataset, **kwargs)


source_options = [
    click.option("--action-key", default=None, help="Action column (default: the format's)."),
    click.option(
        "--gripper-dims",
        type=GRIPPER_DIMS,
        default=None,
        help="Gripper action dims, e.g. '6' or '-1', or 'none' (default: from the dataset's "
        "feature names; RLDS: the action keys named *gripper*, else the last dim of one key).",
    ),
    click.option("--split", default=None, help="RLDS: the split to read (default train)."),
    click.option(
        "--episode-key",
        default=None,
        help="RLDS: the field(s) that identify an episode, comma-separated, e.g. "
        "episode_metadata/file_path (what dlimp / Octo keep) or episode_metadata/episode_id "
        "(default: the TFDS id, shard + record).",
    ),
]


repo_options = [
    click.option(
        "--root",
        type=click.Path(file_okay=False),
        default=None,
        help="LeRobot: the folder of the DATASET repo id (default: $HF_LEROBOT_HOME/REPO_ID).",
    ),
    click.option(
        "--revision",
        default=None,
        help="LeRobot: the Hub revision of the DATASET repo id when it is fetched (default: "
        "LeRobot's codebase version tag).",
    ),
]


def _with(options):
    def wrap(fn):
        for opt in reversed(options):
            fn = opt(fn)
        return fn

    return wrap


@main.command()
@click.argument("dataset")
@ratios_option
@preset_option
@config_option
@click.option(
    "--tpi",
    type=click.Choice(PRIORS.names()),
    default=None,
    help="Progress prior (gmm needs --annotations).",
)
@click.option("--annotations", "annotations_file", type=click.Path(exists=True, dir_okay=False))
@click.option("--out", type=click.Path(file_okay=False), help="Cache directory.")
@click.option("--force", is_flag=True, help="Rebuild even if a matching cache exists.")
@click.option(
    "--threads",
    type=int,
    default=None,
    help="Scoring threads (default: the usable CPUs, one per 2 M frames scored at a time).",
)
@click.option(
    "--vac",
    "vac_spec",
    default="off",
    show_default=True,
    help=f"VAC from frames: {' | '.join(ENCODERS)} | column:NAME | off.",
)
@click.option(
    "--vac-model", default=None, help="DINOv2 model id or local directory (facebook/dinov2-small)."
)
@click.option(
    "--vac-camera", multiple=True, help="Camera key (default the first); repeat to average."
)
@click.option("--vac-batch-size", default=64, show_default=True, help="Frames per encoder batch.")
@click.option("--decode-workers", default=4, show_default=True, help="Video decoding threads.")
@click.option(
    "--strict", is_flag=True, help="Fail on the first episode whose frames cannot be read."
)
@_with(source_options)
@_with(repo_options)
def score(
    dataset,
    ratios,
    preset_name,
    config_file,
    tpi,
    annotations_file,
    out,
    force,
    threads,
    vac_spec,
    vac_model,
    vac_camera,
    vac_batch_size,
    decode_workers,
    strict,
    action_key,
    gripper_dims,
    split,
    episode_key,
    root,
    revision,
):
    """Score DATASET and cache its retained frames for every ratio.

    DATASET is a LeRobot repo id (found under $HF_LEROBOT_HOME or --root, fetched from the
    Hub as LeRobot does when missing) or a path: a LeRobot v3.0 / v2.1 root, a robomimic /
    LIBERO HDF5 file or an RLDS dataset (a TFDS builder directory: dataset_info.json,
    features.json, tfrecords). Under `torchrun --nproc-per-node N` the episodes are scored
    across the ranks.
    """
    from frameskip.annotations import load_annotations
    from frameskip.cache import Cache
    from frameskip.distributed import build_cache, world

    cfg = _load_config(preset_name, config_file, tpi)
    annotations = load_annotations(annotations_file) if annotations_file else None
    frames = vac_spec not in ("off", "none") and not vac_spec.startswith("column:")
    source = _open(
        dataset,
        action_key,
        gripper_dims,
        split,
        episode_key,
        root=root,
        revision=revision,
        need="videos" if frames else "data",
    )
    start = time.perf_counter()
    with world() as group:
        is_main = group is None or group.rank == 0
        with Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            TextColumn("{task.completed:,}/{task.total:,} frames"),
            TimeElapsedColumn(),
            console=console,
            transient=True,
            disable=not (is_main and console.is_terminal),  # elsewhere: a stray blank line
        ) as bar:
            task = bar.add_task("scoring", total=source.num_frames)

            def progress(stage, done, total):
                label = "decoding + encoding frames" if stage == "vac" else "scoring"
                bar.update(task, completed=done, total=total, description=label)

            vac = None
            if vac_spec not in ("off", "none"):
                from frameskip.visual.pipeline import VACSettings

                vac = VACSettings(
                    spec=vac_spec,
                    model=vac_model,
                    cameras=tuple(vac_camera),
                    batch_size=vac_batch_size,
                    decode_workers=decode_workers,
                    strict=strict,
                )
                vac.key()
            kwargs = dict(
                vac=vac,
                config=cfg,
                ratios=ratios,
                out=out,
                force=force,
                annotations=annotations,
                threads=threads,
                progress=progress,
            )
            cache = (
                build_cache(source, group=group, **kwargs)
                if group
                else Cache.build(source, **kwargs)
            )
    if is_main:
        _print_summary(cache, time.perf_counter() - start)


def dataset_label(dataset: dict) -> tuple[str, str]:
    """A manifest's ``dataset`` section -> (short name, full description): the repo id or
    the folder's name, and ``REPO_ID at /absolute/root`` or the absolute root (as recorded;
    the name as typed at scoring time may not resolve from another folder). A dataset with
    no root (in memory) is its name in both."""
    root, repo_id = dataset.get("root"), dataset.get("repo_id")
    where = root or dataset["name"]
    short = repo_id or (Path(root).name if root else dataset["name"])
    return short, f"{repo_id} at {where}" if repo_id else where


def _print_summary(cache, elapsed: float | None = None) -> None:
    m = cache.manifest
    short, full = dataset_label(m["dataset"])
    table = Table(
        title=f"{short}: {m['dataset']['episodes']} episodes, {m['dataset']['frames']:,} frames"
    )
    for col in ("ratio", "kept frames", "achieved (frames)", "per episode mean", "min", "max"):
        table.add_column(col, justify="right")
    for item in sorted(m["achieved"].values(), key=lambda item: item["ratio"]):
        table.add_row(
            f"{item['ratio']:g}",
            f"{item['kept_frames']:,}",
            f"{item['frame_weighted']:.3f}",
            f"{item['mean']:.3f}",
            f"{item['min']:.3f}",
            f"{item['max']:.3f}",
        )
    console.print(table)
    for ratio, over in cache.over_budget().items():
        console.print(
            f"r={ratio:g}: forced keeps exceed the budget in {over['episodes']:,} of "
            f"{cache.num_episodes:,} episodes: {over['kept']:,} frames kept where r={ratio:g} "
            f"allows {over['budget']:,} ({over['kept'] / max(cache.num_frames, 1):.1%} of the "
            "frames; a lower ratio keeps no fewer)",
            soft_wrap=True,
            highlight=False,
        )
    failures = m.get("failures", [])
    console.print(f"dataset: {full}", soft_wrap=True, highlight=False)
    console.print(f"cache: {cache.path}", soft_wrap=True, highlight=False)
    vac = m["vac"].get("label") or "off (uniform)"
    console.print(
        f"preset {m['config']['preset']}  config {m['config_hash']}  "
        f"dataset {m['dataset']['fingerprint'][:12]}  "
        f"VAC: {vac}  TPI: {m['tpi_prior']['kind']}",
        soft_wrap=True,
        highlight=False,
    )
    console.print(_gripper_line(m), soft_wrap=True, highlight=False)
    console.print(_idle_line(cache), soft_wrap=True, highlight=False)
    if cache.config.pruning.selection == "idle":
        kept = [a for a in m["achieved"].values() if a["ratio"] < 1.0]
        if kept:
            console.print(
                "idle selection: every ratio below 1 keeps the frames that are not "
                f"near-static ({kept[0]['frame_weighted']:.3f} of the frames here), whatever "
                "ratio was asked for",
                soft_wrap=True,
                highlight=False,
            )
    identity = m["dataset"].get("episode_key")
    if identity is not None:
        console.print(
            f"split {m['dataset'].get('split')}  episodes identified by {identity['key']}",
            soft_wrap=True,
            highlight=False,
        )
    console.print(
        f"failures: {len(failures)}"
        + "".join(f"\n  episode {f['episode']}: {f['reason']}" for f in failures[:20])
    )
    if elapsed is not None:
        t = m.get("timings", {})
        if cache.timings is None:  # an existing cache: its build's times are not this run's
            console.print(
                f"time: {elapsed:.2f} s (the cache was reused; its build read "
                f"{t.get('read_s', 0):.2f} s and scored {t.get('score_s', 0):.2f} s)"
            )
        else:
            console.print(
                f"time: {elapsed:.2f} s (read {cache.timings.read:.2f} s, "
                f"score {cache.timings.score:.2f} s)"
            )


IDLE_SUMMARY_FRAMES = 10_000_000
"""``info`` / ``score`` compute the near-static share of caches up to this many frames (it
reads and sorts every frame's stored action change); larger ones point to ``trim --dry-run``."""


def _idle_line(cache) -> str:
    """The near-static share of the cached dataset, from its stored action change (the
    ``idle-trim`` preset's criterion with the ``change`` signal)."""
    from frameskip.idle import idle_summary
    from frameskip.report.stats import cache_idle

    p = cache.config.pruning
    if cache.num_frames > IDLE_SUMMARY_FRAMES:
        return (
            f"near-static share: not computed for {cache.num_frames:,} frames (over "
            f"{IDLE_SUMMARY_FRAMES:,}); `frameskip trim DATASET --dry-run` gives it"
        )
    s = idle_summary(*cache_idle(cache))
    worst = ", ".join(f"{e['episode_index']} ({e['share']:.0%})" for e in s["episodes"])
    return (
        f"near-static (action change <= {p.idle_threshold:g} x the episode's 95th "
        f"percentile, runs >= {p.idle_min_run}): {s['share']:.1%} of frames (head "
        f"{s['head']:.1%}, tail {s['tail']:.1%}, internal {s['internal']:.1%}); most: {worst}"
        + ("  (`frameskip trim` cuts heads and tails)" if s["head"] + s["tail"] > 0.05 else "")
    )


def _gripper_line(manifest: dict) -> str:
    """``gripper dims: 6 (gripper_closedness_action)`` or ``gripper: none``."""
    dims = manifest.get("gripper_dims")
    if not dims:
        return "gripper: none (no gripper cue; name the dims with --gripper-dims)"
    names = manifest["dataset"].get("action_names") or []
    labels = [f"{d} ({names[d]})" if d < len(names) else str(d) for d in dims]
    return f"gripper dims: {', '.join(labels)}"


@main.command()
@click.argument("target", metavar="CACHE|DATASET")
@_with(repo_options)
def info(target, root, revision):
    """Describe a cache (dataset, config, ratios, achieved ratios, failures) or a dataset (a
    path or a LeRobot repo id: episodes, frames, actions, cameras, and the caches scored for
    it at the default location)."""
    from frameskip.cache import Cache
    from frameskip.cache.format import MANIFEST, POINTER
    from frameskip.framestore import describe, stores_of
    from frameskip.sources import SourceError
    from frameskip.sources.hub import is_repo_id

    path = Path(target)
    if root is None and revision is None and any((path / f).exists() for f in (POINTER, MANIFEST)):
        cache = Cache.load(path)
        _print_summary(cache)
        for store in stores_of(cache):
            console.print(f"frame store {describe(store)}", soft_wrap=True)
        return
    try:
        source = _open(target, None, None, root=root, revision=revision, need="meta")
    except SourceError as err:
        if path.is_dir():
            raise click.ClickException(
                f"{target} is neither a FrameSkip cache (it has no {POINTER}) nor a dataset: {err}"
            ) from None
        if not path.exists() and not is_repo_id(target):  # a mistyped path: a usage error
            raise click.BadParameter(str(err), param_hint="CACHE|DATASET") from None
        raise
    _describe_dataset(source)


def _describe_dataset(source) -> None:
    """What `frameskip info DATASET` prints: the dataset, then its default-location caches."""
    from frameskip.cache import Cache, CacheError
    from frameskip.cache.build import default_cache_path

    origin = source.origin
    named = f"{origin.repo_id} " if origin is not None else ""
    console.print(f"dataset {named}({source.format}) at {source.root}", soft_wrap=True)
    if origin is not None and origin.revision:
        console.print(f"revision {origin.revision}")
    dims = source.gripper_dims
    console.print(
        f"{source.num_episodes:,} episodes, {source.num_frames:,} frames"
        + (f", {source.fps:g} fps" if source.fps else "")
        + f"; action {source.action_key!r} ({getattr(source, 'action_dim', '?')}-D), gripper "
        + (f"dims {', '.join(map(str, dims))}" if dims else "dims not declared")
        + f"; cameras: {', '.join(source.camera_keys) or 'none'}",
        soft_wrap=True,
    )
    where = default_cache_path(source, preset("full")).parent
    found = sorted(p for p in where.glob("*") if (p / "CURRENT").is_file())
    if not found:
        console.print(f"no cache at the default location {where} yet (`frameskip score`)")
        return
    console.print(f"caches at the default location {where}:", soft_wrap=True)
    for path in found:
        try:
            m = Cache.load(path, verify="headers").manifest
        except CacheError as err:
            console.print(f"  {path.name}: unreadable ({err})", soft_wrap=True)
            continue
        ratios = ",".join(f"{r:g}" for r in m["ratios"])
        console.print(
            f"  {path.name}: preset {m['config']['preset']}, {m['dataset']['episodes']:,} "
            f"episodes, ratios {ratios}, VAC {m['vac'].get('label') or 'off'}, "
            f"built {m['created']}",
            soft_wrap=True,
        )


@main.command()
@click.argument("cache_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--ratio", required=True, type=float, help="The pruned ratio to serve (cached).")
@click.option("--camera", "cameras", multiple=True, help="Video key (repeat; default: all).")
@click.option("--size", type=click.IntRange(min=1), help="Resize frames: shorter side, pixels.")
@click.option(
    "--delta-indices",
    type=INTS,
    default="0",
    show_default=True,
    help="Frame offsets the cameras' delta_timestamps reach, e.g. '-1,0'.",
)
@click.option(
    "--dataset",
    default=None,
    help="Dataset root or LeRobot repo id (default: the one the cache records).",
)
@_with(repo_options)
@click.option(
    "--codec",
    type=click.Choice(["raw", "jpeg", "png"]),
    default="raw",
    show_default=True,
    help="raw: uint8 arrays; png: exact, smaller; jpeg: lossy, smallest (see --quality).",
)
@click.option(
    "--quality",
    type=click.IntRange(1, 100),
    default=None,
    help="JPEG quality, 1-100 (default 90; jpeg only).",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Default: <cache>.frames-r<ratio> (raw), <cache>.frames-r<ratio>-<codec> otherwise.",
)
@click.option("--force", is_flag=True, help="Rebuild / replace an existing store.")
def materialize(
    cache_dir,
    ratio,
    cameras,
    size,
    delta_indices,
    dataset,
    root,
    revision,
    codec,
    quality,
    out,
    force,
):
    """Decode once the frames pruned batches can load into a memory-mapped frame store."""
    from frameskip.cache import Cache
    from frameskip.framestore import Codec, CodecError, build_store, describe, open_lerobot
    from frameskip.framestore.build import lerobot_dataset
    from frameskip.framestore.codec import describe_error

    try:
        frame_codec = Codec.of(codec, quality)
    except CodecError as err:
        raise click.UsageError(str(err)) from None
    cache = Cache.load(cache_dir)
    if dataset is None and (root is not None or revision is not None):
        raise click.UsageError("--root and --revision name the folder of a --dataset repo id")
    resolved = None if dataset is None else _resolve(dataset, root, revision, "videos")
    with _quiet_native_output():
        base = open_lerobot(cache) if resolved is None else lerobot_dataset(resolved)
        report = build_store(
            cache,
            ratio,
            dataset=base,
            cameras=cameras or None,
            delta_indices=delta_indices,
            size=size,
            codec=frame_codec,
            out=out,
            force=force,
        )
    videos = sum(
        (Path(base.root) / f).stat().st_size
        for f in {
            str(base.meta.get_video_file_path(e, k))
            for e in range(base.meta.total_episodes)
            for k in report.cameras
        }
    )
    state = f"built in {report.seconds:.1f} s" if report.rebuilt else "up to date (kept)"
    console.print(f"frame store {describe(report.path)}", soft_wrap=True)
    console.print(
        f"{state}: {report.bytes / 2**20:,.1f} MiB = {report.bytes / max(videos, 1):.1f}x the "
        f"size of the videos ({videos / 2**20:,.1f} MiB) and "
        f"{report.bytes / max(report.full_bytes, 1):.0%} of the size of all "
        f"{report.total_frames:,} frames decoded "
        f"({report.full_bytes / 2**20:,.1f} MiB)",
        soft_wrap=True,
    )
    for key, error in report.errors.items():  # png: verified exact; jpeg: the loss
        console.print(f"{key} against the decoded video: {describe_error(error)}")


@main.command()
@click.argument("cache_dir", metavar="CACHE|STORE", type=click.Path(exists=True, file_okay=False))
@click.option(
    "--level",
    type=click.Choice(["full", "structure", "index", "headers"]),
    default="full",
    show_default=True,
    help="full: every file's checksum (a cache's arrays and invariants; a store's every "
    "frame); structure (caches): all invariants, no checksums; index (stores): the "
    "checksums of all files but the frames'; headers: manifest, file sizes, headers.",
)
def verify(cache_dir, level):
    """Check a cache or a frame store: its manifest schema, every file's layout and (full)
    every file's checksum. Exits 1 naming the file (and frame) and what is broken."""
    from frameskip.cache import Cache
    from frameskip.framestore import VERIFY_LEVELS, FrameStore
    from frameskip.framestore.format import is_store

    start = time.perf_counter()
    if is_store(Path(cache_dir)):
        if level not in VERIFY_LEVELS:
            raise click.UsageError(
                f"--level {level} checks caches; a frame store's levels: {', '.join(VERIFY_LEVELS)}"
            )
        store = FrameStore.load(cache_dir, verify=level)
        console.print(
            f"ok: {store.path} ({store.generation}): {len(store.manifest['files'])} files, "
            f"{store.bytes() / 2**20:.1f} MiB, {store.positions.size:,} frames of "
            f"{', '.join(store.cameras)} ({store.codec.label}); verified ({level}) in "
            f"{time.perf_counter() - start:.3f} s",
            soft_wrap=True,
        )
        return
    if level == "index":
        raise click.UsageError(
            "--level index checks frame stores; a cache's: full, structure, headers"
        )
    cache = Cache.load(cache_dir, verify=level)
    elapsed = time.perf_counter() - start
    files = cache.manifest["files"]
    size = sum(entry["bytes"] for entry in files.values())
    console.print(
        f"ok: {cache.path} ({cache.generation}): {len(files)} arrays, {size / 2**20:.1f} MiB, "
        f"{cache.num_episodes} episodes, {cache.num_frames:,} frames, ratios {cache.ratios}; "
        f"verified ({level}) in {elapsed:.3f} s",
        soft_wrap=True,
    )


@main.command()
@click.argument("dataset")
@click.option("--fraction", default=0.05, show_default=True, help="Share of episodes to annotate.")
@click.option("--seed", default=0, show_default=True)
@click.option("--out", required=True, type=click.Path(dir_okay=False), help="YAML or JSON file.")
@_with(source_options)
@_with(repo_options)
def annotate(
    dataset, fraction, seed, out, action_key, gripper_dims, split, episode_key, root, revision
):
    """Propose stage-centre annotations (grasp, release) from gripper transitions.

    DATASET: as for `frameskip score` (a path or a LeRobot repo id)."""
    from frameskip.annotations import propose_from_gripper

    if not 0 < fraction <= 1:
        raise click.BadParameter(f"--fraction must be in (0, 1], got {fraction}")
    source = _open(
        dataset, action_key, gripper_dims, split, episode_key, root=root, revision=revision
    )
    if source.gripper_dims is None:
        raise click.ClickException(
            f"{source.name}: no gripper dimension is declared in the dataset's action names; "
            "pass --gripper-dims"
        )
    ids = source.episode_ids()
    n = max(1, math.ceil(fraction * ids.size))
    chosen = np.sort(np.random.default_rng(seed).choice(ids, size=n, replace=False))
    table = source.read_actions(chosen.tolist())
    per_episode = zip(table.episode_indices.tolist(), table.split())
    annotations, skipped = propose_from_gripper(per_episode, source.gripper_dims)
    path = annotations.save(out)
    n_stages = sum(len(e.stages) for e in annotations.episodes)
    console.print(
        f"annotated {len(annotations.episodes)} of {ids.size} episodes "
        f"({n_stages} stage centres) -> {path}"
    )
    if skipped:
        listed = ", ".join(map(str, skipped))
        console.print(f"no gripper transition in episode(s) {listed}: left out")


def _register_optional_commands() -> None:
    """The report and dataset-writing commands (their heavy imports load lazily)."""
    from frameskip.dataset_cli import COMMANDS as DATASET_COMMANDS
    from frameskip.report.cli import COMMANDS

    for command in (*COMMANDS, *DATASET_COMMANDS):
        main.add_command(command)


_register_optional_commands()


main.add_command(ab_command)
