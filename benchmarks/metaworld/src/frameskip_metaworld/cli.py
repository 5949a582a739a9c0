"""``frameskip bench``: collect Meta-World demonstrations, run the ablations, print tables.

::

    frameskip bench collect --config default [--out bench-out/default]
    frameskip bench run     --config default [--workers 2]     # resumable
    frameskip bench table   --config default [--json-dir docs/results]

Heavy modules (metaworld, torch, lerobot) are imported inside the commands.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import click
from rich.console import Console

from frameskip.fileio import write_json_atomic, write_text_atomic
from frameskip_metaworld.config import CONFIGS, VARIANTS, BenchConfig, get_config

console = Console()


def _floats(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(x) for x in text.replace(",", " ").split())
    except ValueError:
        raise click.BadParameter(f"expected numbers like '0.1,0.2', got {text!r}") from None


def _ints(text: str | None) -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        return tuple(int(x) for x in text.replace(",", " ").split())
    except ValueError:
        raise click.BadParameter(f"expected integers like '1000,5000', got {text!r}") from None


def _names(text: str | None) -> tuple[str, ...] | None:
    if text is None:
        return None
    return tuple(x for x in text.replace(",", " ").split() if x)


def configure(name: str, **over) -> BenchConfig:
    """A named configuration with command-line overrides (None leaves a field as is)."""
    import dataclasses

    cfg = get_config(name)
    collect = {
        k: v
        for k, v in {
            "tasks": over.pop("tasks", None),
            "demos_per_task": over.pop("demos", None),
            "noise": over.pop("noise", None),
            "pause_rate": over.pop("pause_rate", None),
            "image_size": over.pop("image_size", None),
        }.items()
        if v is not None
    }
    evaluation = {
        k: v for k, v in {"episodes": over.pop("episodes", None)}.items() if v is not None
    }
    seeds = over.pop("seeds", None)
    if seeds is not None and len(seeds) == 1 and seeds[0] > 0 and name != "smoke":
        seeds = tuple(range(seeds[0]))  # "--seeds 3" means seeds 0, 1, 2
    top = {k: v for k, v in {**over, "seeds": seeds}.items() if v is not None}
    if collect:
        top["collect"] = dataclasses.replace(cfg.collect, **collect)
    if evaluation:
        top["eval"] = dataclasses.replace(cfg.eval, **evaluation)
    return cfg.replace(**top) if top else cfg


def _default_out(cfg_name: str, out: str | None) -> Path:
    return Path(out) if out else Path("bench-out") / cfg_name


config_option = click.option(
    "--config",
    "config_name",
    type=click.Choice(sorted(CONFIGS)),
    default="default",
    show_default=True,
    help="default: the published run (~90 min on 2 cores); smoke: CI (< 3 min).",
)
out_option = click.option(
    "--out", type=click.Path(file_okay=False), help="Output directory [bench-out/<config>]."
)


def collect_options(f):
    for opt in reversed(
        [
            click.option("--tasks", help="Meta-World tasks, comma separated."),
            click.option("--demos", type=int, help="Successful demonstrations per task."),
            click.option("--noise", type=float, help="Executed-action noise std on xyz."),
            click.option(
                "--pause-rate",
                type=float,
                help="Teleoperation-like pauses per 80 steps (0: scripted regime).",
            ),
            click.option("--image-size", type=int, help="Camera resolution (64-128 px)."),
        ]
    ):
        f = opt(f)
    return f


def _collect_overrides(tasks, demos, noise, pause_rate, image_size) -> dict:
    return dict(
        tasks=_names(tasks), demos=demos, noise=noise, pause_rate=pause_rate, image_size=image_size
    )


def _quiet_logs() -> None:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    for name in ("lerobot", "OpenGL", "datasets", "urllib3", "huggingface_hub"):
        logging.getLogger(name).setLevel(logging.ERROR)


class _BenchGroup(click.Group):
    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except (ValueError, FileNotFoundError, KeyError) as err:
            raise click.ClickException(str(err).strip("'\"")) from None


@click.group(cls=_BenchGroup)
def bench() -> None:
    """Meta-World reproduction harness: does training on retained frames help a policy?"""


# -- collect --------------------------------------------------------------------------------------


def _collect_with_progress(spec, out: Path, force: bool = False):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from frameskip_metaworld.collect import collect

    total = spec.demos_per_task * len(spec.tasks)
    with Progress(
        TextColumn("[bold]collect[/] {task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} demos"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        refresh_per_second=2,
    ) as bar:
        job = bar.add_task("starting", total=total)
        done = {"n": 0}

        def step(task: str, kept: int, wanted: int) -> None:
            done["n"] += 1
            bar.update(job, completed=done["n"], description=task)

        return collect(spec, out, force=force, progress=step)


def _print_collection(collection) -> None:
    from rich.table import Table

    info = collection.info
    table = Table(title=f"collection ({info['regime']} regime) — {collection.dataset}")
    for col in ("task", "kept", "attempts", "frames", "mean length"):
        table.add_column(col, justify="right" if col != "task" else "left")
    for task, row in info["per_task"].items():
        lengths = [e["length"] for e in collection.episodes if e["task"] == task]
        table.add_row(
            task,
            str(row["kept"]),
            str(row["attempts"]),
            str(sum(lengths)),
            f"{sum(lengths) / max(len(lengths), 1):.0f}",
        )
    console.print(table)
    console.print(
        f"{info['frames']} frames, {len(collection.episodes)} episodes; stage annotations for "
        f"episodes {info['annotated_episodes']} in {collection.annotations}; "
        f"{info['seconds']['total']:.0f}s"
    )


@bench.command("collect")
@config_option
@out_option
@collect_options
@click.option("--force", is_flag=True, help="Collect again even if a matching collection exists.")
def collect_cmd(config_name, out, tasks, demos, noise, pause_rate, image_size, force):
    """Record scripted-expert demonstrations into a LeRobot v3.0 dataset (+ stage annotations)."""
    from frameskip_metaworld.runner import DATA_DIR

    _quiet_logs()
    over = _collect_overrides(tasks, demos, noise, pause_rate, image_size)
    cfg = configure(config_name, **over)
    root = _default_out(config_name, out) / DATA_DIR
    collection = _collect_with_progress(cfg.collect, root, force=force)
    _print_collection(collection)


# -- run ------------------------------------------------------------------------------------------


@bench.command("run")
@config_option
@out_option
@collect_options
@click.option("--workers", type=int, help="Runs in parallel (one torch thread each).")
@click.option("--seeds", help="Training seeds ('3' means 0,1,2; or a list '0,4,7').")
@click.option("--budgets", help="Optimiser-step budgets of Table 5, e.g. '1000,4000'.")
@click.option("--sweep-budgets", help="Budgets of the retention sweep (Table 3).")
@click.option("--variants", help=f"Table 5 rows, comma separated ({', '.join(VARIANTS)}).")
@click.option("--sweep-ratios", help="Table 3 rows, e.g. '0.1,0.2,0.3,0.5,1.0'.")
@click.option("--warmup-sweep", help="Warmup shares of the budget to sweep, e.g. '0,0.1,0.4'.")
@click.option("--episodes", type=int, help="Evaluation episodes per task.")
@click.option("--vac", help="VAC encoder for the VAC variants: pixels | dinov2 | none.")
@click.option("--table/--no-table", default=True, show_default=True, help="Print the tables.")
def run_cmd(
    config_name,
    out,
    tasks,
    demos,
    noise,
    pause_rate,
    image_size,
    workers,
    seeds,
    budgets,
    sweep_budgets,
    variants,
    sweep_ratios,
    warmup_sweep,
    episodes,
    vac,
    table,
):
    """Collect (once), score, train and evaluate every run; finished runs are not redone."""
    from rich.progress import (
        BarColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from frameskip_metaworld.runner import DATA_DIR, plan, run_jobs, write_summary

    _quiet_logs()
    cfg = configure(
        config_name,
        **_collect_overrides(tasks, demos, noise, pause_rate, image_size),
        seeds=_ints(seeds),
        budgets=_ints(budgets),
        sweep_budgets=_ints(sweep_budgets),
        variants=_names(variants),
        sweep_ratios=_floats(sweep_ratios),
        warmup_sweep=_floats(warmup_sweep),
        episodes=episodes,
        vac=None if vac in ("none", "off") else vac,
    )
    if vac in ("none", "off"):
        cfg = cfg.replace(vac=None)
    root = _default_out(config_name, out)
    start = time.perf_counter()
    _collect_with_progress(cfg.collect, root / DATA_DIR)
    with console.status("scoring: one cache per variant"):
        the_plan = plan(cfg, root)
    encoders = sorted({str(i.get("label") or i.get("encoder")) for i in the_plan.caches.values()})
    console.print(
        f"{len(the_plan.jobs)} runs to do, {len(the_plan.done)} already finished; "
        f"VAC encoders: {', '.join(encoders)}"
    )
    n_workers = cfg.workers if workers is None else workers
    with Progress(
        TextColumn("[bold]runs[/] {task.description}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        refresh_per_second=1,
    ) as bar:
        job = bar.add_task("", total=len(the_plan.jobs))

        def done(record: dict) -> None:
            bar.update(
                job,
                advance=1,
                description=f"{record['run_id']}: {record['mean_success']:.2f}",
            )

        records = run_jobs(the_plan.jobs, workers=n_workers, on_done=done)
    summary = write_summary(cfg, root, the_plan, records, n_workers, time.perf_counter() - start)
    console.print(
        f"finished in {time.perf_counter() - start:.0f}s; results in {root / 'runs'} "
        f"({summary['runs']['total']} runs)"
    )
    if table:
        _print_tables(cfg, root, None)


# -- table ----------------------------------------------------------------------------------------


def _print_tables(
    cfg: BenchConfig, root: Path, json_dir: Path | None, markdown: Path | None = None
):
    from frameskip_metaworld.runner import expected_digests, load_records
    from frameskip_metaworld.tables import analysis_for, build_tables, to_markdown

    records = load_records(root)
    if not records:
        raise click.ClickException(f"no finished runs under {root / 'runs'}")
    tables = build_tables(cfg, records, expected_digests(cfg, root))
    analysis = analysis_for(cfg, root)
    text = to_markdown(tables, analysis)
    click.echo(text)
    json_dir = json_dir or root / "tables"
    json_dir.mkdir(parents=True, exist_ok=True)
    meta = _table_meta(cfg, root)
    for name in ("table5", "table3", "warmup"):
        if tables.get(name):
            payload = {"meta": meta, "tasks": tables["tasks"], "tables": tables[name]}
            write_json_atomic(json_dir / f"{name}.json", payload)
    if analysis:
        payload = {"meta": meta, **analysis}
        write_json_atomic(json_dir / "retention_analysis.json", payload)
    if markdown:
        write_text_atomic(markdown, text)
    console.print(f"JSON tables in {json_dir}", style="dim")


def _table_meta(cfg: BenchConfig, root: Path) -> dict:
    summary_path = root / "bench.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    return {
        "config": cfg.name,
        "regime": cfg.collect.regime,
        "tasks": list(cfg.collect.tasks),
        "demos_per_task": cfg.collect.demos_per_task,
        "seeds": list(cfg.seeds),
        "episodes_per_task": cfg.eval.episodes,
        "vac_encoders": {k: v.get("label") for k, v in summary.get("caches", {}).items()},
        "collection": summary.get("collection"),
        "seconds": summary.get("seconds"),
        "machine": summary.get("machine"),
    }


@bench.command("table")
@config_option
@out_option
@click.option(
    "--json-dir", type=click.Path(file_okay=False), help="Where the JSON tables go [OUT/tables]."
)
@click.option("--markdown", type=click.Path(dir_okay=False), help="Also write the markdown here.")
@click.option("--seeds", help="Training seeds the tables cover ('3' means 0,1,2).")
@click.option("--budgets", help="Budgets of Table 5.")
@click.option("--sweep-budgets", help="Budgets of Table 3.")
@click.option("--warmup-sweep", help="Warmup shares, as given to `run`.")
def table_cmd(config_name, out, json_dir, markdown, seeds, budgets, sweep_budgets, warmup_sweep):
    """Print Table 5 (variants x tasks) and Table 3 (retention sweep) as markdown; save JSON."""
    _quiet_logs()
    root = _default_out(config_name, out)
    cfg = configure(
        config_name,
        seeds=_ints(seeds),
        budgets=_ints(budgets),
        sweep_budgets=_ints(sweep_budgets),
        warmup_sweep=_floats(warmup_sweep),
    )
    summary = root / "bench.json"
    if summary.is_file():  # the configuration the runs were made with
        stored = json.loads(summary.read_text()).get("config")
        if stored and stored.get("name") == cfg.name:
            cfg = _config_from_dict(stored, cfg)
    _print_tables(
        cfg, root, Path(json_dir) if json_dir else None, Path(markdown) if markdown else None
    )


def _config_from_dict(data: dict, fallback: BenchConfig) -> BenchConfig:
    """Rebuild a BenchConfig saved by ``run`` (tuples restored)."""
    from frameskip_metaworld.config import CollectSpec, EvalSpec, TrainSpec

    def frozen(v):
        return tuple(frozen(x) for x in v) if isinstance(v, list) else v

    def tup(d: dict, cls):
        fields = cls.__dataclass_fields__
        return cls(**{k: frozen(v) for k, v in d.items() if k in fields})

    try:
        top = {
            k: frozen(v)
            for k, v in data.items()
            if k in BenchConfig.__dataclass_fields__ and k not in ("collect", "train", "eval")
        }
        return BenchConfig(
            collect=tup(data["collect"], CollectSpec),
            train=tup(data["train"], TrainSpec),
            eval=tup(data["eval"], EvalSpec),
            **top,
        )
    except (KeyError, TypeError, ValueError):
        return fallback
