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
from collections.abc import Sequence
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


def _pair(kind):
    """A click callback reading ``MIN-MAX`` or ``MIN,MAX`` (or one number for both)."""

    def parse(ctx, param, text):
        if text is None:
            return None
        parts = text.replace(",", " ").replace("-", " ").split()
        try:
            values = tuple(kind(x) for x in parts)
        except ValueError:
            values = ()
        if len(values) == 1:
            values = values * 2
        if len(values) != 2:
            raise click.BadParameter(f"expected MIN-MAX like '5-15', got {text!r}")
        return values

    return parse


# option name -> (section of BenchConfig or None for the top level, field)
_FIELDS = {
    "tasks": ("collect", "tasks"),
    "demos": ("collect", "demos_per_task"),
    "noise": ("collect", "noise"),
    "pause_rate": ("collect", "pause_rate"),
    "pause_len": ("collect", "pause_len"),
    "slow_rate": ("collect", "slow_rate"),
    "slow_len": ("collect", "slow_len"),
    "slow_speed": ("collect", "slow_speed"),
    "jitter_rate": ("collect", "jitter_rate"),
    "jitter_len": ("collect", "jitter_len"),
    "jitter_scale": ("collect", "jitter_scale"),
    "max_steps": ("collect", "max_steps"),
    "collect_seed": ("collect", "seed"),
    "image_size": ("collect", "image_size"),
    "batch_size": ("train", "batch_size"),
    "lr": ("train", "lr"),
    "lr_schedule": ("train", "lr_schedule"),
    "lr_warmup": ("train", "lr_warmup"),
    "policy": ("train", "policy"),
    "episodes": ("eval", "episodes"),
    "eval_seed": ("eval", "seed"),
    "horizon": ("eval", "horizon"),
}


def _only_arms(cfg: BenchConfig, names: Sequence[str]) -> dict:
    """The overrides that keep only the arms ``names`` (labels as the trade-off tables print
    them: :func:`frameskip_metaworld.tradeoff.arm_label`) and no sweep; a name that is no
    arm of ``cfg`` is a usage error listing the arms."""
    from frameskip_metaworld.tradeoff import arm_cells, arm_label, base_cell

    cells = {arm_label(v, r): (v, r) for v, r in arm_cells(cfg)}
    unknown = [n for n in names if n not in cells]
    if unknown:
        raise click.UsageError(
            f"--only-arms: {', '.join(unknown)} is no arm of this configuration; its arms: "
            + ", ".join(cells)
        )
    wanted = {cells[n] for n in names}
    base = tuple(v for v in cfg.variants if base_cell(cfg, v) in wanted)
    arms = tuple(a for a in cfg.arms if (a[0], float(a[1])) in wanted)
    return {"variants": base, "arms": arms, "sweep_budgets": ()}


def configure(name: str, **over) -> BenchConfig:
    """A named configuration with command-line overrides (None leaves a field as is)."""
    import dataclasses

    cfg = get_config(name)
    sections: dict[str, dict] = {"collect": {}, "train": {}, "eval": {}}
    for key in list(over):
        if key in _FIELDS:
            section, field = _FIELDS[key]
            value = over.pop(key)
            if value is not None:
                sections[section][field] = value
    if "horizon" in sections["eval"]:
        sections["eval"]["horizon_factor"] = 0.0  # an explicit horizon is the horizon
    seeds = over.pop("seeds", None)
    if seeds is not None and len(seeds) == 1 and seeds[0] > 0 and name != "smoke":
        seeds = tuple(range(seeds[0]))  # "--seeds 3" means seeds 0, 1, 2
    vac = over.pop("vac", None)
    only = over.pop("only_arms", None)
    top = {k: v for k, v in {**over, "seeds": seeds}.items() if v is not None}
    if vac is not None:
        top["vac"] = None if vac in ("none", "off") else vac
    if "variants" in top and cfg.arms:  # narrows the extra (variant, ratio) arms too
        top["arms"] = tuple(a for a in cfg.arms if a[0] in top["variants"])
    if only is not None:
        top.update(_only_arms(cfg.replace(**top) if top else cfg, only))
    for section, values in sections.items():
        if values:
            top[section] = dataclasses.replace(getattr(cfg, section), **values)
    return cfg.replace(**top) if top else cfg


def _default_out(cfg_name: str, out: str | None) -> Path:
    return Path(out) if out else Path("bench-out") / cfg_name


config_option = click.option(
    "--config",
    "config_name",
    type=click.Choice(sorted(CONFIGS)),
    default="default",
    show_default=True,
    help="default: the first published run; smoke: CI (< 3 min); rich / limited / image: "
    "the regime study (D1 / D2 / D3, docs/results.md).",
)
out_option = click.option(
    "--out", type=click.Path(file_okay=False), help="Output directory [bench-out/<config>]."
)


def _apply(f, options):
    for opt in reversed(options):
        f = opt(f)
    return f


def collect_options(f):
    """Options of the collection (every one overrides the named configuration)."""
    return _apply(
        f,
        [
            click.option(
                "--tasks",
                callback=lambda c, p, v: _names(v),
                help="Meta-World tasks, comma separated.",
            ),
            click.option("--demos", type=int, help="Successful demonstrations per task."),
            click.option("--noise", type=float, help="Executed-action noise std on xyz."),
            click.option(
                "--pause-rate",
                type=float,
                help="Teleoperation-like pauses per 80 steps (0: none).",
            ),
            click.option("--pause-len", callback=_pair(int), help="Steps of one pause, MIN-MAX."),
            click.option(
                "--slow-rate",
                type=float,
                help="Slow (hesitant) segments per 80 steps: the expert's xyz scaled down.",
            ),
            click.option("--slow-len", callback=_pair(int), help="Steps of a slow segment."),
            click.option(
                "--slow-speed",
                callback=_pair(float),
                help="Speed factor of a slow segment, MIN-MAX.",
            ),
            click.option(
                "--jitter-rate", type=float, help="Small corrective jitters per 80 steps."
            ),
            click.option("--jitter-len", callback=_pair(int), help="Steps of one jitter."),
            click.option("--jitter-scale", type=float, help="xyz command magnitude of a jitter."),
            click.option("--max-steps", type=int, help="Expert steps before an attempt fails."),
            click.option("--collect-seed", type=int, help="First demonstration seed."),
            click.option("--image-size", type=int, help="Camera resolution (64-128 px)."),
            click.option(
                "--collect-workers", type=int, help="Processes that simulate demonstrations."
            ),
        ],
    )


def plan_options(f):
    """Options of the training schedule, the method and the evaluation."""
    return _apply(
        f,
        [
            click.option(
                "--workers", type=int, help="Runs trained in parallel (one torch thread each)."
            ),
            click.option(
                "--seeds",
                callback=lambda c, p, v: _ints(v),
                help="Training seeds ('3' means 0,1,2; or a list '0,4,7').",
            ),
            click.option(
                "--budgets",
                callback=lambda c, p, v: _ints(v),
                help="Optimiser-step budgets of Table 5, e.g. '1000,4000'.",
            ),
            click.option(
                "--sweep-budgets",
                callback=lambda c, p, v: _ints(v),
                help="Budgets of the retention sweep (Table 3); '' for none.",
            ),
            click.option(
                "--only-arms",
                callback=lambda c, p, v: _names(v),
                help="Only these arms, named as the trade-off tables name them (full-frame, "
                "random@0.2, idle-trim, ...): the runs a sequential extension needs.",
            ),
            click.option(
                "--variants",
                callback=lambda c, p, v: _names(v),
                help="Table 5 rows, comma separated: full-frame or a preset "
                f"({', '.join(VARIANTS[1:])}) with overrides, e.g. full+gap8, full+kmin10, "
                "avi+tpi+pruning.k_min=3.",
            ),
            click.option(
                "--sweep-ratios",
                callback=lambda c, p, v: _floats(v),
                help="Table 3 rows, e.g. '0.1,0.2,0.5,1.0'; '' for none.",
            ),
            click.option(
                "--warmup-sweep",
                callback=lambda c, p, v: _floats(v),
                help="Warmup shares of the budget to sweep, e.g. '0,0.1,0.4'.",
            ),
            click.option(
                "--warmup-fraction", type=float, help="Full-frame warmup as a share of the budget."
            ),
            click.option(
                "--pruned-ratio", type=float, help="Retention ratio of the pruned batches."
            ),
            click.option(
                "--pruned-batches", type=int, help="Pruned batches per cycle after warmup."
            ),
            click.option(
                "--full-batches", type=int, help="Full-frame batches per cycle after warmup."
            ),
            click.option(
                "--checkpoints", type=int, help="Evaluations per run, evenly spaced (curves)."
            ),
            click.option("--batch-size", type=int, help="Frames per mini-batch."),
            click.option("--lr", type=float, help="AdamW peak learning rate."),
            click.option(
                "--lr-schedule",
                type=click.Choice(["cosine", "constant"]),
                help="Learning-rate schedule.",
            ),
            click.option("--lr-warmup", type=int, help="Linear learning-rate warmup steps."),
            click.option(
                "--policy",
                type=click.Choice(["state", "image"]),
                help="state: MLP on state + task; image: a small CNN on the camera too.",
            ),
            click.option(
                "--episodes", type=int, help="Evaluation episodes per task (and checkpoint)."
            ),
            click.option("--eval-seed", type=int, help="First evaluation seed."),
            click.option("--horizon", type=int, help="Evaluation steps before an episode fails."),
            click.option("--vac", help="VAC encoder for the VAC variants: pixels | dinov2 | none."),
        ],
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
        except ImportError as err:
            raise click.ClickException(
                f"{err}: the harness needs its dependencies (pip install -e benchmarks/metaworld)"
            ) from None


@click.group(cls=_BenchGroup)
def bench() -> None:
    """Meta-World reproduction harness: does training on retained frames help a policy?"""


# -- collect --------------------------------------------------------------------------------------


def _collect_with_progress(spec, out: Path, force: bool = False, workers: int = 1):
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

        return collect(spec, out, force=force, progress=step, workers=workers)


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
def collect_cmd(config_name, out, force, **over):
    """Record scripted-expert demonstrations into a LeRobot v3.0 dataset (+ stage annotations).

    The camera is recorded only when the configuration's arms need it (VAC from video or
    the image policy)."""
    from frameskip_metaworld.runner import DATA_DIR

    _quiet_logs()
    cfg = configure(config_name, **over)
    root = _default_out(config_name, out) / DATA_DIR
    spec = cfg.collect_spec()
    collection = _collect_with_progress(spec, root, force=force, workers=cfg.collect_workers)
    _print_collection(collection)


# -- run ------------------------------------------------------------------------------------------


@bench.command("run")
@config_option
@out_option
@collect_options
@plan_options
@click.option("--table/--no-table", default=True, show_default=True, help="Print the tables.")
def run_cmd(config_name, out, table, **over):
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
    cfg = configure(config_name, **over)
    root = _default_out(config_name, out)
    start = time.perf_counter()
    _collect_with_progress(cfg.collect_spec(), root / DATA_DIR, workers=cfg.collect_workers)
    with console.status("scoring: one cache per variant"):
        the_plan = plan(cfg, root)
    encoders = sorted({str(i.get("label") or i.get("encoder")) for i in the_plan.caches.values()})
    console.print(
        f"{len(the_plan.jobs)} runs to do, {len(the_plan.done)} already finished; "
        f"VAC encoders: {', '.join(encoders)}; {the_plan.collection.info['frames']} frames"
    )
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
            console.print(
                f"{time.strftime('%H:%M:%S')} {record['run_id']}: "
                + ", ".join(f"{c['step']}: {c['mean_success']:.3f}" for c in record["checkpoints"])
                + f" ({record['seconds']:.0f}s)",
                highlight=False,
            )

        records = run_jobs(the_plan.jobs, workers=cfg.workers, on_done=done)
    summary = write_summary(cfg, root, the_plan, records, cfg.workers, time.perf_counter() - start)
    console.print(
        f"finished in {time.perf_counter() - start:.0f}s; results in {root / 'runs'} "
        f"({summary['runs']['total']} runs)"
    )
    if table:
        _print_tables(cfg, root, None)


# -- table ----------------------------------------------------------------------------------------


TABLE_FILES = ("table5", "table3", "warmup", "curves")


def _print_tables(
    cfg: BenchConfig,
    root: Path,
    json_dir: Path | None,
    markdown: Path | None = None,
    plot: Path | None = None,
):
    """Build the tables, write them as JSON, then print the markdown made from the JSON
    files read back (so every number printed is one stored there) and draw the curves."""
    from frameskip_metaworld.runner import expected_digests, load_records
    from frameskip_metaworld.tables import analysis_for, build_tables, plot_curves, to_markdown

    records = load_records(root)
    if not records:
        raise click.ClickException(f"no finished runs under {root / 'runs'}")
    tables = build_tables(cfg, records, expected_digests(cfg, root))
    analysis = analysis_for(cfg, root)
    json_dir = json_dir or root / "tables"
    json_dir.mkdir(parents=True, exist_ok=True)
    meta = _table_meta(cfg, root, records)
    head = {"tasks": tables["tasks"], "episodes_per_task": tables["episodes_per_task"]}
    for name in TABLE_FILES:
        if tables.get(name):
            write_json_atomic(
                json_dir / f"{name}.json", {"meta": meta, **head, "tables": tables[name]}
            )
    if analysis:
        write_json_atomic(json_dir / "retention_analysis.json", {"meta": meta, **analysis})
    stored = dict(head)
    for name in TABLE_FILES:
        path = json_dir / f"{name}.json"
        stored[name] = json.loads(path.read_text())["tables"] if tables.get(name) else []
    analysis_path = json_dir / "retention_analysis.json"
    stored_analysis = json.loads(analysis_path.read_text()) if analysis else None
    text = to_markdown(stored, stored_analysis)
    click.echo(text)
    if markdown:
        write_text_atomic(markdown, text)
    if plot and stored["curves"]:
        title = f"{cfg.name}: {meta['regime']}, {cfg.collect.demos_per_task} demos/task"
        plot_curves(stored["curves"], plot, title=title)
        console.print(f"curves plotted to {plot}", style="dim")
    console.print(f"JSON tables in {json_dir}", style="dim")


def _table_meta(cfg: BenchConfig, root: Path, records: list[dict]) -> dict:
    """What the tables were made from. ``seconds`` (summed) and ``vac_encoders`` (cache name ->
    VAC label) come from the runs of ``cfg`` found among ``records``, not from the last ``run``
    invocation (which may have been of another configuration sharing OUT), so regenerating the
    tables from the same runs writes the same JSON."""
    wanted = {spec.run_id for spec in cfg.runs()}
    covered = [r for r in records if r.get("run_id") in wanted]
    summary_path = root / "bench.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
    return {
        "config": cfg.name,
        "regime": cfg.collect.regime,
        "tasks": list(cfg.collect.tasks),
        "demos_per_task": cfg.collect.demos_per_task,
        "seeds": list(cfg.seeds),
        "episodes_per_task": cfg.eval.episodes,
        "vac_encoders": {
            Path(r["cache"]["path"]).name: r["cache"].get("vac", {}).get("label")
            for r in sorted(covered, key=lambda r: r["cache"]["path"])
        },
        "collection": summary.get("collection"),
        "seconds": {
            "runs": len(covered),
            "run_compute": sum(float(r.get("seconds", 0.0)) for r in covered),
            "evaluation": sum(float(r.get("eval_seconds", 0.0)) for r in covered),
        },
        "machine": summary.get("machine"),
    }


@bench.command("table")
@config_option
@out_option
@click.option(
    "--json-dir", type=click.Path(file_okay=False), help="Where the JSON tables go [OUT/tables]."
)
@click.option("--markdown", type=click.Path(dir_okay=False), help="Also write the markdown here.")
@click.option("--plot", type=click.Path(dir_okay=False), help="Draw the curves to this PNG.")
@click.option("--seeds", callback=lambda c, p, v: _ints(v), help="Training seeds the tables cover.")
@click.option("--budgets", callback=lambda c, p, v: _ints(v), help="Budgets of Table 5.")
@click.option(
    "--variants", callback=lambda c, p, v: _names(v), help="Arms of Table 5 and the curves."
)
@click.option("--sweep-budgets", callback=lambda c, p, v: _ints(v), help="Budgets of Table 3.")
@click.option(
    "--warmup-sweep", callback=lambda c, p, v: _floats(v), help="Warmup shares, as given to `run`."
)
def table_cmd(config_name, out, json_dir, markdown, plot, **over):
    """Print Table 5, Table 3, the curves and the retention analysis (markdown); save JSON.

    The configuration is the one ``run`` stored in OUT/bench.json when it is the same named
    configuration, else the named one; the options given here narrow it."""
    _quiet_logs()
    root = _default_out(config_name, out)
    cfg = get_config(config_name)
    summary = root / "bench.json"
    if summary.is_file():  # the configuration the runs were made with
        stored = json.loads(summary.read_text()).get("config")
        if stored and stored.get("name") == cfg.name:
            cfg = _config_from_dict(stored, cfg)
    seeds = over.pop("seeds")
    if seeds is not None and len(seeds) == 1 and seeds[0] > 0 and config_name != "smoke":
        seeds = tuple(range(seeds[0]))
    changes = {k: v for k, v in {**over, "seeds": seeds}.items() if v is not None}
    cfg = cfg.replace(**changes) if changes else cfg
    _print_tables(
        cfg,
        root,
        Path(json_dir) if json_dir else None,
        Path(markdown) if markdown else None,
        Path(plot) if plot else None,
    )


def _config_from_dict(data: dict, fallback: BenchConfig) -> BenchConfig:
    """Rebuild a BenchConfig saved by ``run`` (tuples restored); a top-level setting the
    saved one lacks (added since) takes ``fallback``'s value."""
    from frameskip_metaworld.config import CollectSpec, EvalSpec, TrainSpec

    def frozen(v):
        return tuple(frozen(x) for x in v) if isinstance(v, list) else v

    def tup(d: dict, cls):
        fields = cls.__dataclass_fields__
        return cls(**{k: frozen(v) for k, v in d.items() if k in fields})

    try:
        top = {
            k: frozen(data[k]) if k in data else getattr(fallback, k)
            for k in BenchConfig.__dataclass_fields__
            if k not in ("collect", "train", "eval")
        }
        return BenchConfig(
            collect=tup(data["collect"], CollectSpec),
            train=tup(data["train"], TrainSpec),
            eval=tup(data["eval"], EvalSpec),
            **top,
        )
    except (KeyError, TypeError, ValueError):
        return fallback


@bench.command("tradeoff")
@config_option
@out_option
@click.option(
    "--json-dir", type=click.Path(file_okay=False), help="Where tradeoff.json goes [OUT/tables]."
)
@click.option("--seeds", callback=lambda c, p, v: _ints(v), help="Training seeds covered.")
@click.option("--plot", type=click.Path(dir_okay=False), help="Draw success against retention.")
@click.option(
    "--beside",
    "beside",
    multiple=True,
    type=click.Path(dir_okay=False, exists=True),
    help="Another configuration's tradeoff.json, drawn as a further panel of --plot.",
)
def tradeoff_cmd(config_name, out, json_dir, seeds, plot, beside):
    """The trade-off study's table (every (variant, ratio) arm against full-frame, a matched
    random and idle-trim), its pre-registered reading (docs/results.md §11.1) and where the
    retained frames fall; writes tradeoff.json and prints the markdown made from it."""
    from frameskip_metaworld.runner import expected_digests, load_records
    from frameskip_metaworld.tables import _index
    from frameskip_metaworld.tradeoff import (
        analysis_markdown,
        build_tradeoff,
        plot_tradeoff,
        tradeoff_analysis,
        tradeoff_markdown,
    )

    _quiet_logs()
    root = _default_out(config_name, out)
    cfg = get_config(config_name)
    if seeds is not None:
        cfg = cfg.replace(seeds=tuple(range(seeds[0])) if len(seeds) == 1 else seeds)
    records = load_records(root)
    if not records:
        raise click.ClickException(f"no finished runs under {root / 'runs'}")
    entries = build_tradeoff(cfg, _index(records, expected_digests(cfg, root)))
    analysis = tradeoff_analysis(cfg, root)
    target = Path(json_dir) if json_dir else root / "tables"
    target.mkdir(parents=True, exist_ok=True)
    meta = _table_meta(cfg, root, records)
    write_json_atomic(
        target / "tradeoff.json", {"meta": meta, "entries": entries, "analysis": analysis}
    )
    stored = json.loads((target / "tradeoff.json").read_text())
    title = {"tradeoff": "D1", "idle": "D4"}.get(cfg.name, cfg.name)
    lines = tradeoff_markdown(stored["entries"], title)
    if stored["analysis"]:
        lines += analysis_markdown(stored["analysis"], title)
    click.echo("\n".join(lines))
    if plot:
        panels = [(title, stored["entries"][-1])]
        for other in beside:
            data = json.loads(Path(other).read_text())
            name = data["meta"]["config"]
            panels.append(({"tradeoff": "D1", "idle": "D4"}.get(name, name), data["entries"][-1]))
        plot_tradeoff(panels, plot)
        console.print(f"success against retention plotted to {plot}", style="dim")
    console.print(f"JSON in {target / 'tradeoff.json'}", style="dim")


@bench.command("lerobot-env-data")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--task", default="pick-place-v3", show_default=True, help="Meta-World v3 task.")
@click.option("--demos", type=click.IntRange(1), default=10, show_default=True)
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True)
def lerobot_env_data_cmd(out, task, demos, seed):
    """Record scripted-expert demonstrations with the features of LeRobot's own Meta-World
    environment (agent_pos state, 480 px corner2 camera), for `frameskip ab --env.type=metaworld`
    or `lerobot-train` + `lerobot-eval`."""
    from frameskip_metaworld.collect import write_lerobot_env_dataset

    _quiet_logs()
    start = time.perf_counter()
    path = write_lerobot_env_dataset(out, task=task, demos=demos, seed=seed)
    console.print(
        f"{demos} demonstrations of {task} in {path} ({time.perf_counter() - start:.0f} s)"
    )
