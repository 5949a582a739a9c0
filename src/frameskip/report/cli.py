"""The ``inspect``, ``report`` and ``compare`` commands (click), registered on ``frameskip``."""

from __future__ import annotations

from pathlib import Path

import click
from rich import box
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from frameskip.cliutils import RATIOS, NeedsExtras, friendly
from frameskip.extras import require

console = Console()
REPORT_EXTRA = "the report commands need: pip install 'frameskip[report]'"


def _idle_of_episode(cache, episode: int) -> str:
    """One line: the episode's near-static frames by run kind (the idle-trim criterion)."""
    from frameskip.idle import idle_table
    from frameskip.report.stats import cache_idle

    idle, segments = cache_idle(cache)
    row = idle_table(idle, segments)[cache.position(episode)]
    return (
        f"episode {episode}: near-static {row['share']:.0%} of {row['frames']} frames (head "
        f"{row['head']}, tail {row['tail']}, internal {row['internal']} in "
        f"{row['internal_runs']} runs)"
    )


def _load(path):
    from frameskip.cache import Cache

    return Cache.load(path)


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
    )


ratios_option = click.option(
    "--ratios",
    type=RATIOS,
    default=None,
    help="Ratios to show, comma separated (default: the cached ones below 1.0; others are "
    "pruned from the stored scores).",
)
dataset_option = click.option(
    "--dataset",
    default=None,
    help="The dataset: a root or a LeRobot repo id (default: the one recorded in the cache, "
    "found again by its repo id when it moved); gives tasks, the gripper command and "
    "thumbnails.",
)
root_option = click.option(
    "--root",
    type=click.Path(file_okay=False),
    default=None,
    help="The folder of the --dataset repo id (default: $HF_LEROBOT_HOME/REPO_ID).",
)
revision_option = click.option(
    "--revision", default=None, help="Hub revision of the --dataset repo id (when fetched)."
)


split_option = click.option(
    "--split",
    default=None,
    help="RLDS: the split the cache was scored on (default: the one it records).",
)


def _resolve_dataset(dataset, root, revision, need: str):
    """``--dataset`` / ``--root`` / ``--revision`` resolved (None: the recorded dataset)."""
    if dataset is None:
        if root is not None or revision is not None:
            raise click.UsageError("--root and --revision name the folder of a --dataset repo id")
        return None
    from frameskip.sources import resolve_dataset

    resolved = resolve_dataset(dataset, root=root, revision=revision, need=need)
    if resolved.note:
        console.print(f"note: {resolved.note}", soft_wrap=True, highlight=False)
    return resolved


camera_option = click.option("--camera", default=None, help="Camera key (default the first).")
thumbnails_option = click.option(
    "--thumbnails",
    "max_thumbnails",
    default=10,
    show_default=True,
    help="At most this many thumbnails of retained frames (0: none).",
)


@click.command("inspect", cls=NeedsExtras, needs=["matplotlib"])
@click.argument("cache_dir", metavar="CACHE", type=click.Path(exists=True, file_okay=False))
@click.option("--episode", "-e", type=int, required=True, help="Episode index.")
@dataset_option
@root_option
@revision_option
@split_option
@ratios_option
@camera_option
@thumbnails_option
@click.option(
    "--thumbnail-ratio",
    type=float,
    default=None,
    help="Show the frames kept at this ratio (default: the smallest shown).",
)
@click.option("--dpi", default=100, show_default=True, help="Resolution of the image.")
@click.option("--width", default=12.0, show_default=True, help="Figure width in inches.")
@click.option(
    "--out",
    required=True,
    type=click.Path(dir_okay=False),
    help="Image file (.png, .svg or .pdf).",
)
@friendly(REPORT_EXTRA)
def inspect_command(
    cache_dir,
    episode,
    dataset,
    root,
    revision,
    split,
    ratios,
    camera,
    max_thumbnails,
    thumbnail_ratio,
    dpi,
    width,
    out,
):
    """Draw one episode's timeline: the cue curves, the frames kept at each ratio (forced
    keeps and gripper transitions marked) and, with the dataset, thumbnails of the kept
    frames."""
    from frameskip.report.dataset import open_dataset
    from frameskip.report.figures import inspect_figure

    cache = _load(cache_dir)
    cache.position(episode)  # KeyError naming the cache for an unknown episode
    need = "videos" if max_thumbnails > 0 else "data"
    dataset = _resolve_dataset(dataset, root, revision, need)
    with console.status(f"drawing episode {episode}"):
        link = open_dataset(cache, dataset, need, split)
        fig = inspect_figure(
            cache,
            episode,
            ratios,
            link=link,
            camera=camera,
            thumbnails=max_thumbnails > 0,
            max_thumbnails=max_thumbnails,
            thumbnail_ratio=thumbnail_ratio,
            width=width,
        )
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=dpi)
    if link is None and max_thumbnails > 0:
        console.print(
            "no dataset available: drawn without thumbnails (pass --dataset ROOT)", soft_wrap=True
        )
    _warn_mismatch(link)
    console.print(_idle_of_episode(cache, episode), soft_wrap=True, highlight=False)
    console.print(f"episode {episode} -> {out}", soft_wrap=True)


def _warn_mismatch(link) -> None:
    if link is not None and link.mismatches:
        console.print(
            f"warning: the dataset {link.root} no longer matches the cache "
            f"({'; '.join(link.mismatches)}); rebuild it with `frameskip score --force`",
            soft_wrap=True,
        )


@click.command("report", cls=NeedsExtras, needs=["matplotlib", "jinja2"])
@click.argument("cache_dir", metavar="CACHE", type=click.Path(exists=True, file_okay=False))
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Report directory.")
@dataset_option
@root_option
@revision_option
@split_option
@click.option(
    "--episodes",
    "n_episodes",
    default=12,
    show_default=True,
    help="Episodes that get their own page (sampled; 0: none, -1: all).",
)
@click.option("--seed", default=0, show_default=True, help="Seed of the episode sample.")
@ratios_option
@camera_option
@thumbnails_option
@click.option("--dpi", default=90, show_default=True, help="Resolution of the figures.")
@friendly(REPORT_EXTRA)
def report_command(
    cache_dir,
    out,
    dataset,
    root,
    revision,
    split,
    n_episodes,
    seed,
    ratios,
    camera,
    max_thumbnails,
    dpi,
):
    """Write a static HTML report (opens offline): dataset summary, achieved ratios, gap
    lengths, retention per task, cue correlations, failures, one page per sampled episode."""
    from frameskip.report.html import build_report

    if n_episodes < -1:
        raise click.BadParameter(f"--episodes must be >= -1, got {n_episodes}")
    cache = _load(cache_dir)
    dataset = _resolve_dataset(dataset, root, revision, "videos" if max_thumbnails > 0 else "data")
    with _progress() as bar:
        tasks = {}

        def progress(stage, done, total):
            label = "summary plots" if stage == "summary" else "episode pages"
            if stage not in tasks:
                tasks[stage] = bar.add_task(label, total=total)
            bar.update(tasks[stage], completed=done, total=total)

        result = build_report(
            cache,
            out,
            dataset=dataset,
            episodes=None if n_episodes == -1 else n_episodes,
            seed=seed,
            ratios=ratios,
            camera=camera,
            thumbnails=max_thumbnails > 0,
            max_thumbnails=max_thumbnails,
            dpi=dpi,
            progress=progress,
            split=split,
        )
    if result.dataset_mismatches:
        console.print(
            f"warning: the dataset no longer matches the cache "
            f"({'; '.join(result.dataset_mismatches)}); rebuild it with `frameskip score --force`",
            soft_wrap=True,
        )
    console.print(
        f"report: {result.index} ({len(result.episode_pages)} of {cache.episodes.size} "
        f"episodes, {result.seconds:.1f} s)",
        soft_wrap=True,
    )


@click.command("compare")
@click.argument("cache_a", type=click.Path(exists=True, file_okay=False))
@click.argument("cache_b", type=click.Path(exists=True, file_okay=False))
@ratios_option
@click.option("--per-episode", is_flag=True, help="Also print the Jaccard of every episode.")
@click.option(
    "--plot", type=click.Path(dir_okay=False), default=None, help="Save a plot (.png) here."
)
@friendly(REPORT_EXTRA)
def compare_command(cache_a, cache_b, ratios, per_episode, plot):
    """How much two caches of the same dataset agree: the Jaccard overlap |A∩B| / |A∪B| of
    their retained frames per ratio, pooled over all frames and per episode (two empty
    selections count as 1.0)."""
    from frameskip.report.compare import Comparison, compare_caches

    if plot:  # before any output: the table alone needs no extra
        require("matplotlib", "report", "`frameskip compare --plot`")
    result = compare_caches(_load(cache_a), _load(cache_b), ratios)
    console.print(f"A: {result.label_a}", highlight=False, soft_wrap=True)
    console.print(f"B: {result.label_b}", highlight=False, soft_wrap=True)
    for note in result.notes:
        console.print(note, soft_wrap=True)
    table = Table(
        title=f"agreement on {result.episodes.size} episodes",
        caption=Comparison.TABLE_CAPTION,
        box=box.SIMPLE_HEAD,
    )
    for col in Comparison.TABLE_COLUMNS:
        table.add_column(col, justify="right", no_wrap=True, min_width=len(col))
    for row in result.table():
        table.add_row(*row)
    console.print(table)
    if per_episode:
        columns, rows = result.episode_table()
        ep_table = Table(title="per episode", box=box.SIMPLE_HEAD)
        for col in columns:
            ep_table.add_column(col, justify="right")
        for row in rows:
            ep_table.add_row(*row)
        console.print(ep_table)
    if plot:
        from frameskip.report.figures import comparison_figure

        path = Path(plot)
        path.parent.mkdir(parents=True, exist_ok=True)
        comparison_figure(result).savefig(path, dpi=100)
        console.print(f"plot -> {path}", soft_wrap=True)


COMMANDS = (inspect_command, report_command, compare_command)
"""Add them to a click group: ``for command in COMMANDS: main.add_command(command)``."""

__all__ = ["COMMANDS", "compare_command", "inspect_command", "report_command"]
