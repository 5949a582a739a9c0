"""Commands that write a new dataset (click), registered on ``frameskip``: ``trim`` and
``export``."""

from __future__ import annotations

from pathlib import Path

import click
from rich import box
from rich.console import Console
from rich.table import Table

from frameskip.idle import IDLE_SIGNALS

console = Console()
SHOWN_EPISODES = 20
"""``trim`` prints this many episodes' rows (the most cut first), then the totals."""


def trim_table(plan, title: str) -> Table:
    """The per-episode table of a trim plan (the most frames cut first) and its total."""
    rows = sorted(plan.rows(), key=lambda r: r["kept"] - r["frames"])
    table = Table(title=title, box=box.SIMPLE_HEAD, title_justify="left")
    for name in ("episode", "frames", "kept", "head cut", "tail cut", "internal cut", "note"):
        table.add_column(name, justify="left" if name == "note" else "right")
    for r in rows[:SHOWN_EPISODES]:
        table.add_row(
            str(r["episode_index"]),
            f"{r['frames']:,}",
            f"{r['kept']:,}",
            f"{r['head']:,}",
            f"{r['tail']:,}",
            f"{r['internal']:,}",
            "near-static throughout: dropped" if r["dropped"] else "",
        )
    if len(rows) > SHOWN_EPISODES:
        table.add_row(f"({len(rows) - SHOWN_EPISODES} more)", "", "", "", "", "", "")
    total = {k: sum(r[k] for r in rows) for k in ("frames", "kept", "head", "tail", "internal")}
    share = 1 - total["kept"] / max(total["frames"], 1)
    table.add_section()
    table.add_row(
        "all",
        f"{total['frames']:,}",
        f"{total['kept']:,}",
        f"{total['head']:,}",
        f"{total['tail']:,}",
        f"{total['internal']:,}",
        f"{share:.1%} cut",
    )
    return table


def _new_dataset_options(fn):
    """``--repo-id`` (of the new dataset) and ``--root`` (of the DATASET repo id)."""
    fn = click.option(
        "--root",
        type=click.Path(file_okay=False),
        default=None,
        help="LeRobot: the folder of the DATASET repo id.",
    )(fn)
    return click.option(
        "--repo-id", default=None, help="The new dataset's repo id [frameskip/<out name>]."
    )(fn)


@click.command("trim")
@click.argument("dataset")
@click.option("--out", type=click.Path(file_okay=False), help="The new dataset's folder.")
@click.option(
    "--internal",
    type=click.IntRange(min=0),
    default=None,
    help="Also shorten internal near-static runs longer than N frames to N (default: only "
    "the head and tail are cut).",
)
@click.option(
    "--signal",
    type=click.Choice(IDLE_SIGNALS),
    default="change",
    show_default=True,
    help="Motion from the action's change (absolute position targets) or its magnitude "
    "(delta / velocity commands).",
)
@click.option(
    "--threshold",
    type=click.FloatRange(0.0, 1.0, max_open=True),
    default=None,
    help="Near-static: motion <= this x the episode's 95th-percentile motion [0.05].",
)
@click.option("--min-run", type=click.IntRange(min=1), default=None, help="Shortest idle run [5].")
@click.option("--dry-run", is_flag=True, help="Print what would be cut; write nothing.")
@_new_dataset_options
def trim_command(dataset, out, internal, signal, threshold, min_run, dry_run, repo_id, root):
    """Write a copy of a LeRobot v3.0 dataset without the near-static head and tail of every
    episode (and, with --internal, the middle of long internal pauses), through LeRobot's own
    dataset writer: videos re-encoded, statistics recomputed, the criterion and what was cut
    recorded in meta/frameskip_trim.json. The near-static rule is the idle-trim preset's."""
    from frameskip.cli import _open
    from frameskip.trim import check_output, plan_trim, write_trimmed

    if not dry_run and not out:
        raise click.UsageError("give --out NEW (a new folder), or --dry-run to print the table")
    source = _open(dataset, None, None, root=root)
    if source.format != "lerobot-v3.0":
        raise click.ClickException(
            f"{source.root} is {source.format}; trim writes LeRobot v3.0 datasets from "
            "LeRobot v3.0 datasets (convert a v2.1 dataset with LeRobot's "
            "convert_dataset_v21_to_v30 first)"
        )
    if out:
        check_output(Path(source.root), Path(out))
    table = source.read_actions()
    plan = plan_trim(
        table.actions,
        table.lengths,
        table.episode_indices,
        signal=signal,
        threshold=threshold,
        min_run=min_run,
        internal=internal,
        gripper_dims=source.gripper_dims,
    )
    s = plan.settings
    console.print(
        f"near-static: motion ({s['signal']}) <= {s['threshold']:g} x the episode's "
        f"95th-percentile motion, in runs of >= {s['min_run']} frames"
        + (
            f"; internal runs longer than {internal} frames cut to {internal}"
            if internal is not None
            else "; internal runs kept"
        ),
        soft_wrap=True,
        highlight=False,
    )
    console.print(trim_table(plan, f"{source.root}: {table.num_episodes:,} episodes"))
    if dry_run:
        return
    if int(plan.keep.sum()) == 0:
        raise click.ClickException(f"{source.root}: every episode is near-static; nothing to write")
    with console.status("writing through LeRobot's dataset writer"):
        path = write_trimmed(source.root, plan, out, repo_id=repo_id)
    dropped = int(plan.dropped.sum())
    console.print(
        f"wrote {path}: {int((~plan.dropped).sum()):,} episodes, {int(plan.keep.sum()):,} frames"
        + (f" ({dropped} near-static episodes dropped)" if dropped else ""),
        soft_wrap=True,
    )


@click.command("export")
@click.argument("dataset")
@click.option(
    "--cache",
    "cache_dir",
    required=True,
    type=click.Path(file_okay=False, exists=True),
    help="The cache whose scores and views are written (from `frameskip score`).",
)
@click.option("--out", required=True, type=click.Path(file_okay=False), help="The new dataset.")
@_new_dataset_options
def export_command(dataset, cache_dir, out, repo_id, root):
    """Write a copy of a LeRobot v3.0 dataset with FrameSkip's per-frame columns:
    frameskip.importance, .avi, .vac, .tpi and one frameskip.keep_r<ratio> flag per cached
    ratio (through LeRobot's add_features; the cache's config hash in
    meta/frameskip_export.json), for loaders that use none of FrameSkip's code."""
    from frameskip.cache import Cache
    from frameskip.cli import _resolve
    from frameskip.export import write_export
    from frameskip.sources import open_source

    resolved = _resolve(dataset, root)
    cache = Cache.load(cache_dir)
    source = open_source(resolved)
    if source.format != "lerobot-v3.0":
        raise click.ClickException(
            f"{source.root} is {source.format}; export writes LeRobot v3.0 datasets"
        )
    if source.fingerprint() != cache.fingerprint:
        raise click.ClickException(
            f"the cache {cache_dir} was scored for other data than {source.root} "
            "(their fingerprints differ); score this dataset first"
        )
    with console.status("writing through LeRobot's add_features"):
        path = write_export(resolved.path, cache, out, repo_id=repo_id)
    ratios = ", ".join(f"{r:g}" for r in cache.ratios if r < 1.0)
    console.print(
        f"wrote {path}: scores and keep flags at {ratios} (config {cache.config_hash})",
        soft_wrap=True,
    )


COMMANDS = (trim_command, export_command)
