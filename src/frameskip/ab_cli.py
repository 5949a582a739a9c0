"""``frameskip ab``: the paired A/B of FrameSkip views (:mod:`frameskip.ab`) from the shell."""

from __future__ import annotations

import json
import shlex
from pathlib import Path

import click

from frameskip.ab import (
    MATCH_TOLERANCE,
    Study,
    control_for,
    default_held_out,
    default_warmup,
    job_command,
    plan_arms,
    read_result,
    run_local,
    selection_ratios,
    study_table,
    submit_slurm,
    table_lines,
)
from frameskip.cliutils import RATIOS
from frameskip.config import PRESETS

EVAL_PREFIXES = ("--env.", "--eval.")
OURS_IN_LEROBOT = ("--seed", "--steps", "--output_dir", "--dataset.", "--resume", "--save_freq")


def _dataset_location(dataset: str, root: str | None) -> tuple[str, str | None, Path]:
    """(repo id, root for LeRobot, folder read here): a folder path is its own root."""
    path = Path(dataset).expanduser()
    if root is None and (path / "meta" / "info.json").is_file():
        return f"local/{path.resolve().name}", str(path.resolve()), path
    if root is not None:
        return dataset, root, Path(root)
    from frameskip.sources.hub import lerobot_home

    return dataset, None, lerobot_home() / dataset


def _episode_count(folder: Path) -> int:
    info = folder / "meta" / "info.json"
    try:
        data = json.loads(info.read_text(encoding="utf-8"))
        return int(data["total_episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        raise click.UsageError(
            f"no LeRobot dataset at {folder} (expected {info} with total_episodes); give a "
            "dataset folder, --root, or fetch the repo id first (e.g. `frameskip score REPO`)"
        ) from None


def _split_args(extra: list[str]) -> tuple[list[str], list[str]]:
    train: list[str] = []
    evaluation: list[str] = []
    for arg in extra:
        if not arg.startswith("--"):
            raise click.UsageError(f"unexpected argument {arg!r}; pass flags as --key=value")
        if arg.startswith(OURS_IN_LEROBOT):
            raise click.UsageError(
                f"{arg.split('=')[0]} is set per run by `frameskip ab` (use its own options)"
            )
        (evaluation if arg.startswith(EVAL_PREFIXES) else train).append(arg)
    if evaluation and not any(a.startswith("--env.type=") for a in evaluation):
        raise click.UsageError("--env.* / --eval.* flags need --env.type=... (lerobot-eval)")
    return train, evaluation


@click.command(
    "ab",
    context_settings={"ignore_unknown_options": True, "allow_extra_args": True},
)
@click.option("--dataset", required=True, help="LeRobot repo id, or a dataset folder.")
@click.option("--root", default=None, help="The dataset's folder (LeRobot's --dataset.root).")
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Study folder.")
@click.option(
    "--preset",
    "presets",
    multiple=True,
    default=("full",),
    show_default=True,
    type=click.Choice(PRESETS),
    help="Preset arm(s); repeat the option for several.",
)
@click.option("--ratios", type=RATIOS, default="0.2", show_default=True, help="Pruned ratios.")
@click.option("--no-random", is_flag=True, help="Leave out the random arm at each ratio.")
@click.option("--seeds", type=click.IntRange(1), default=3, show_default=True)
@click.option("--steps", type=click.IntRange(1), required=True, help="Training steps per run.")
@click.option(
    "--warmup-steps",
    type=click.IntRange(0),
    default=None,
    help="Full-frame warmup (default: 5000, at most a fifth of --steps).",
)
@click.option("--pruned-batches", type=click.IntRange(1), default=5, show_default=True)
@click.option("--full-batches", type=click.IntRange(0), default=1, show_default=True)
@click.option(
    "--save-freq",
    type=click.IntRange(1),
    default=None,
    help="Checkpoint every N steps (default: a tenth of --steps): what a killed run resumes from.",
)
@click.option(
    "--held-out",
    type=click.IntRange(1),
    default=None,
    help="Without --env.type: the last N episodes are held out (default 10%).",
)
@click.option("--heldout-frames", type=click.IntRange(1), default=32, show_default=True)
@click.option(
    "--eval-seed",
    type=int,
    default=1000,
    show_default=True,
    help="lerobot-eval's --seed: the same episodes for every arm.",
)
@click.option(
    "--accelerate",
    default=None,
    help="Train each run with `accelerate launch ARGS` (e.g. '--num_processes=4').",
)
@click.option("--print-jobs", is_flag=True, help="Print one command per unfinished run; run none.")
@click.option(
    "--slurm",
    "slurm",
    default=None,
    metavar="JSON",
    help="Submit the unfinished runs through submitit with these executor "
    'parameters, e.g. \'{"slurm_partition": "gpu", "gpus_per_node": 1}\'.',
)
@click.pass_context
def ab(ctx: click.Context, **opts) -> None:
    """Paired A/B of FrameSkip views through LeRobot's own training and evaluation.

    Every arm (full-frame; each --preset at each ratio; random at each ratio, and at the
    share a preset keeps where that is more than 0.05 from its ratio) trains over --seeds
    paired seeds with frameskip-lerobot-train; other flags go to lerobot-train
    (--policy.*), or to lerobot-eval (--env.*, --eval.*). Prints the paired table once
    every run is finished; run the same command again to resume.
    """
    train_args, eval_args = _split_args(list(ctx.args))
    repo, root, folder = _dataset_location(opts["dataset"], opts["root"])
    n_episodes = _episode_count(folder)
    if eval_args and opts["held_out"] is None:
        train_episodes, held = None, []
    else:
        held = (
            default_held_out(n_episodes)
            if opts["held_out"] is None
            else list(range(n_episodes - opts["held_out"], n_episodes))
        )
        if len(held) >= n_episodes or min(held) < 0:
            raise click.UsageError(
                f"--held-out {opts['held_out']} leaves no training episode of {n_episodes}"
            )
        train_episodes = [e for e in range(n_episodes) if e not in set(held)]
    steps = opts["steps"]
    out = Path(opts["out"]).resolve()
    achieved = _selection_shares(folder, opts["presets"], opts["ratios"], train_episodes, out)
    arms = plan_arms(opts["presets"], opts["ratios"], not opts["no_random"], achieved)
    _echo_shares(arms)
    study = Study(
        dataset=repo,
        root=root,
        out=str(out),
        arms=tuple(arms),
        seeds=tuple(range(opts["seeds"])),
        steps=steps,
        warmup_steps=(
            default_warmup(steps) if opts["warmup_steps"] is None else opts["warmup_steps"]
        ),
        pruned_batches=opts["pruned_batches"],
        full_batches=opts["full_batches"],
        save_freq=opts["save_freq"] or max(1, steps // 10),
        train_args=tuple(train_args),
        eval_args=tuple(eval_args),
        train_episodes=None if train_episodes is None else tuple(train_episodes),
        held_out=tuple(held),
        heldout_frames=opts["heldout_frames"],
        eval_seed=opts["eval_seed"],
        accelerate=opts["accelerate"],
    )
    runs = study.runs()
    if opts["print_jobs"]:
        for run in runs:
            if not (run / "result.json").is_file():
                click.echo(shlex.join(job_command(run)))
        return
    if opts["slurm"] is not None:
        _submit(runs, Path(study.out), opts["slurm"])
        return
    try:
        run_local(runs, echo=click.echo)
    except RuntimeError as err:
        raise click.ClickException(str(err)) from None
    _report(study, runs)


def _selection_shares(folder: Path, presets, ratios, episodes, out: Path) -> dict:
    """Each preset's share of the training frames at each ratio, scored once into
    ``out/selections`` (seconds: actions only); a dataset that cannot be scored is one line."""
    if all(p == "random" for p in presets):
        return {}
    try:
        return selection_ratios(folder, presets, ratios, episodes, out / "selections")
    except (ValueError, OSError, RuntimeError) as err:
        raise click.ClickException(f"scoring {folder} for the arms' shares failed: {err}") from None


def _echo_shares(arms) -> None:
    """One line per preset arm whose share is not its ratio, naming its matched control."""
    for arm in arms:
        if arm.achieved is None or abs(arm.achieved - arm.ratio) < 0.005:
            continue
        control = control_for(arm, arms)
        against = (
            f"no random arm within {MATCH_TOLERANCE:g} of it (--no-random): read against "
            "full-frame only"
            if control is None
            else f"read against {control.name}"
        )
        click.echo(f"{arm.name} keeps {arm.achieved:.3f} of the training frames: {against}")


def _submit(runs, out: Path, parameters: str) -> None:
    try:
        params = json.loads(parameters)
    except ValueError:
        raise click.UsageError(f"--slurm must be a JSON object, got {parameters!r}") from None
    if not isinstance(params, dict):
        raise click.UsageError(f"--slurm must be a JSON object, got {parameters!r}")
    try:
        jobs = submit_slurm(runs, out / "slurm", params)
    except ImportError:
        raise click.ClickException(
            "--slurm needs submitit: pip install 'frameskip[slurm]' (or use --print-jobs)"
        ) from None
    click.echo(f"submitted {len(jobs)} jobs; run the same command without --slurm for the table")


def _report(study: Study, runs) -> None:
    results = [read_result(r) for r in runs]
    table = study_table(study.arms, results)
    proxy = not study.eval_args
    table["evaluation"] = "held-out episodes (proxy)" if proxy else "lerobot-eval"
    table["runs"] = [str(r) for r in runs]
    for line in table_lines(table, proxy):
        click.echo(line)
    path = Path(study.out) / "table.json"
    from frameskip.fileio import write_json_atomic

    write_json_atomic(path, table)
    click.echo(f"table JSON: {path}")
