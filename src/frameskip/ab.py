"""A paired A/B of FrameSkip views through LeRobot's own training and evaluation.

A study is a set of runs, one per (arm, seed). An arm is a view: full-frame (always there),
and each preset at each ratio (``random`` at each ratio too, the control every preset is
read against). A preset whose selection keeps a share of the training frames more than
:data:`MATCH_TOLERANCE` away from its nominal ratio (``idle-trim`` keeps every frame that is
not near-static, whatever the ratio; ``full`` cannot keep fewer than its forced frames) is
read against ``random`` at the share it actually keeps, an arm added for it
(:func:`plan_arms` with ``achieved``, measured by :func:`selection_ratios`). Every run
trains with ``frameskip-lerobot-train`` (LeRobot's own training script) with the same
flags, the same ``--seed`` per seed (same initialisation, same data order) and the same
schedule; only ``--frameskip.preset`` / ``--frameskip.ratio`` differ.
Full-frame is ratio 1.0 on the same code path.

Each run is a directory ``<out>/runs/<arm>-seed<k>-<digest>``, the digest (16 hex) over its
``config.json`` (dataset, episodes, training flags, arm, seed, schedule, evaluation): a
changed flag is a new run, an unchanged one is found again. A run with ``result.json`` is
finished and reused; one with a LeRobot checkpoint resumes from its last one
(``--resume=true``); one that died before its first checkpoint starts over. Every attempt
is a line of ``attempts.log``.

Evaluation, the same for every arm:

* ``--env.type=...`` given: ``lerobot-eval`` of the last checkpoint with those ``--env.*``
  / ``--eval.*`` flags and one evaluation seed, so every arm meets the same episodes;
  the score per episode is its success.
* else: the held-out episodes (kept out of training), scored by
  :mod:`frameskip.training.lerobot_heldout`: the policy's own loss in eval mode and its
  action error per episode, a proxy for task success, not a measure of it.

:func:`study_table` pairs the runs by seed (:func:`frameskip.stats.paired_delta`): per arm
the difference to full-frame and to ``random`` at a matched ratio (:func:`control_for`),
with the paired 95% t-interval, the MDE and the reading.

The job of one run is ``python -m frameskip.ab <run dir>`` (:func:`job_command`); the local
executor runs them one after another, ``--print-jobs`` prints them for any scheduler, and
``--slurm`` submits them through ``submitit``.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xxhash

from frameskip.config import PRESETS
from frameskip.fileio import write_json_atomic
from frameskip.prune import check_ratio
from frameskip.stats import paired_delta, reading

FULL_FRAME = "full-frame"
RANDOM = "random"
MATCH_TOLERANCE = 0.05
"""Two selections are compared only where the shares of frames they keep differ by at most
this much (docs/results.md §11.1)."""
RESULT = "result.json"
CONFIG = "config.json"
SUCCESS, LOSS, ACTION_ERROR = "success", "loss", "action_error"
HIGHER_IS_BETTER = {SUCCESS: True, LOSS: False, ACTION_ERROR: False}
PROXY_NOTE = (
    "Held-out episodes, no environment: the validation loss and action error are a proxy "
    "for task success, not a measure of it; evaluate in an environment (--env.type=...) "
    "before relying on a difference."
)


@dataclass(frozen=True)
class Arm:
    """A FrameSkip view: ``preset`` at ``ratio`` (ratio 1.0: full-frame, whatever preset).

    ``achieved``: the share of the training frames the view keeps, where it was measured
    (None: taken as ``ratio``); not part of the arm's name or of a run's digest."""

    preset: str
    ratio: float
    achieved: float | None = field(default=None, compare=False)

    @property
    def name(self) -> str:
        return FULL_FRAME if self.ratio == 1.0 else f"{self.preset}@{self.ratio:g}"

    @property
    def kept(self) -> float:
        """The share of frames the view keeps: ``achieved``, else ``ratio``."""
        return self.ratio if self.achieved is None else self.achieved


def plan_arms(
    presets: Sequence[str],
    ratios: Sequence[float],
    random: bool = True,
    achieved: dict[tuple[str, float], float] | None = None,
) -> list[Arm]:
    """Full-frame, then every preset at every ratio (``random`` added unless ``random`` is
    False). Ratios in (0, 1); presets among :data:`frameskip.config.PRESETS`.

    ``achieved``: ``{(preset, ratio): share of the training frames kept}``
    (:func:`selection_ratios`). Where a preset's share is more than :data:`MATCH_TOLERANCE`
    from ``ratio``, ``random`` at that share (to two decimals) is added after the ratio's
    arms as its matched control, unless ``random`` is False or the share is within the
    tolerance of 1.0 (full-frame is then the control: :func:`control_for`)."""
    for name in presets:
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
    for r in ratios:
        if not 0 < check_ratio(r) < 1:
            raise ValueError(f"an A/B ratio must be in (0, 1) (1.0 is full-frame), got {r!r}")
    achieved = achieved or {}
    names = list(dict.fromkeys([*presets, *([RANDOM] if random else [])]))
    arms = [Arm("full", 1.0)]
    for r in sorted(set(float(x) for x in ratios)):
        row = [Arm(name, r, achieved.get((name, r))) for name in names]
        arms += row
        if not random:
            continue
        for arm in row:
            if not matched(arm.kept, r) and not matched(arm.kept, 1.0):
                control = Arm(RANDOM, max(round(arm.kept, 2), 0.01))
                if all(a.name != control.name for a in arms):
                    arms.append(control)
    return arms


def matched(a: float, b: float) -> bool:
    """Whether two shares of kept frames are close enough to compare (:data:`MATCH_TOLERANCE`)."""
    return abs(a - b) <= MATCH_TOLERANCE + 1e-9


def nearest_match(share: float, shares: Sequence[float]) -> int | None:
    """The index of the value of ``shares`` nearest ``share`` within :data:`MATCH_TOLERANCE`
    (ties: the smaller share, then the first); None where none is within it."""
    near = [i for i, s in enumerate(shares) if matched(s, share)]
    return min(near, key=lambda i: (abs(shares[i] - share), shares[i], i), default=None)


def control_for(arm: Arm, arms: Sequence[Arm]) -> Arm | None:
    """The ``random`` arm of ``arms`` a pruned preset arm is read against: the one whose
    ratio is nearest the share ``arm`` keeps, within :data:`MATCH_TOLERANCE`
    (:func:`nearest_match`); full-frame where that share is within it of 1.0; None where
    neither is (no matched control)."""
    if arm.ratio >= 1.0 or arm.preset == RANDOM:
        return None
    if matched(arm.kept, 1.0):
        return Arm("full", 1.0)
    candidates = [a for a in arms if a.preset == RANDOM and a.ratio < 1.0]
    best = nearest_match(arm.kept, [a.ratio for a in candidates])
    return None if best is None else candidates[best]


def selection_ratios(
    folder: str | os.PathLike,
    presets: Sequence[str],
    ratios: Sequence[float],
    episodes: Sequence[int] | None = None,
    out: str | os.PathLike | None = None,
) -> dict[tuple[str, float], float]:
    """``{(preset, ratio): share of the frames kept}`` for every preset but ``random`` (whose
    share is its ratio), scored on the dataset folder's ``episodes`` (None: all) as
    training will see them, no VAC (as ``frameskip-lerobot-train`` scores). Each preset's
    cache is written under ``out/<preset>`` (None: the default cache location)."""
    from frameskip.cache import Cache
    from frameskip.sources import open_source

    source = open_source(Path(folder), episodes=None if episodes is None else list(episodes))
    wanted = sorted({float(r) for r in ratios})
    shares: dict[tuple[str, float], float] = {}
    for preset in dict.fromkeys(presets):
        if preset == RANDOM:
            continue
        target = None if out is None else Path(out) / _slug(preset)
        cache = Cache.build(source, config=preset, ratios=wanted, out=target)
        total = int(np.sum(cache.lengths))
        for r in wanted:
            shares[(preset, r)] = int(cache.view(r).offsets[-1]) / total
    return shares


@dataclass(frozen=True)
class Study:
    """Everything that is the same for every run of one A/B.

    ``train_args``: lerobot-train flags (``--policy.*`` and any other), passed unchanged;
    ``eval_args``: ``--env.*`` / ``--eval.*`` flags for lerobot-eval (empty: held-out);
    ``train_episodes`` / ``held_out``: episode ids (None: all, for training).
    """

    dataset: str
    root: str | None
    out: str
    arms: tuple[Arm, ...]
    seeds: tuple[int, ...]
    steps: int
    warmup_steps: int
    pruned_batches: int
    full_batches: int
    save_freq: int
    train_args: tuple[str, ...]
    eval_args: tuple[str, ...]
    train_episodes: tuple[int, ...] | None
    held_out: tuple[int, ...]
    heldout_frames: int = 32
    eval_seed: int = 1000
    accelerate: str | None = None

    def run_config(self, arm: Arm, seed: int) -> dict:
        """The config a run's digest covers (JSON types only)."""
        return {
            "dataset": self.dataset,
            "root": self.root,
            "preset": arm.preset if arm.ratio < 1.0 else "full",
            "ratio": arm.ratio,
            "arm": arm.name,
            "seed": int(seed),
            "steps": self.steps,
            "schedule": {
                "warmup_steps": self.warmup_steps if arm.ratio < 1.0 else 0,
                "pruned_batches": self.pruned_batches,
                "full_batches": self.full_batches,
            },
            "save_freq": self.save_freq,
            "train_args": list(self.train_args),
            "train_episodes": None if self.train_episodes is None else list(self.train_episodes),
            "evaluation": {
                "env_args": list(self.eval_args),
                "eval_seed": self.eval_seed,
                "held_out": list(self.held_out),
                "heldout_frames": self.heldout_frames,
            },
            "accelerate": self.accelerate,
        }

    def runs(self) -> list[Path]:
        """Every run's directory (created, with its config.json), arm by arm, seed by seed."""
        out = []
        for arm in self.arms:
            for seed in self.seeds:
                config = self.run_config(arm, seed)
                path = Path(self.out) / "runs" / f"{_slug(arm.name)}-seed{seed}-{digest(config)}"
                if not (path / CONFIG).is_file():
                    path.mkdir(parents=True, exist_ok=True)
                    write_json_atomic(path / CONFIG, config)
                out.append(path)
        return out


def _slug(name: str) -> str:
    return name.replace("@", "-r").replace("+", "_")


def digest(config: dict) -> str:
    """16 hex digits over the canonical JSON of ``config``."""
    text = json.dumps(config, sort_keys=True, separators=(",", ":"))
    return xxhash.xxh3_64_hexdigest(text.encode())


def read_config(run: Path) -> dict:
    """A run's config.json, checked against its directory's digest (files are untrusted)."""
    path = Path(run) / CONFIG
    try:
        config = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as err:
        raise ValueError(f"{path}: not a readable A/B run config ({err})") from None
    if not isinstance(config, dict) or not Path(run).name.endswith("-" + digest(config)):
        raise ValueError(f"{path}: its content does not match the run's digest in the name")
    return config


def is_finished(run: Path) -> bool:
    return (Path(run) / RESULT).is_file()


def last_checkpoint(run: Path) -> Path | None:
    """``train/checkpoints/last/pretrained_model`` when LeRobot wrote one, else None."""
    path = Path(run) / "train" / "checkpoints" / "last" / "pretrained_model"
    return path if (path / "train_config.json").is_file() else None


def _trained_to(run: Path, step_name: str) -> bool:
    """LeRobot points ``checkpoints/last`` at a checkpoint once it is completely written."""
    checkpoint = last_checkpoint(run)
    return checkpoint is not None and checkpoint.parent.resolve().name == step_name


def _python_module(module: str, accelerate: str | None) -> list[str]:
    if accelerate is None:
        return [sys.executable, "-m", module]
    # accelerate's launcher from this interpreter (its `accelerate` script may not be on PATH)
    launch = [sys.executable, "-m", "accelerate.commands.launch"]
    return [*launch, *shlex.split(accelerate), "-m", module]


def train_command(run: Path, config: dict) -> list[str]:
    """``frameskip-lerobot-train`` for this run: a fresh start, or ``--resume=true`` from
    its last checkpoint (same ``--frameskip.*`` flags)."""
    schedule = config["schedule"]
    ours = [
        f"--frameskip.preset={config['preset']}",
        f"--frameskip.ratio={config['ratio']}",
        f"--frameskip.warmup_steps={schedule['warmup_steps']}",
        f"--frameskip.pruned_batches={schedule['pruned_batches']}",
        f"--frameskip.full_batches={schedule['full_batches']}",
    ]
    head = _python_module("frameskip.training.lerobot_train", config["accelerate"])
    checkpoint = last_checkpoint(run)
    if checkpoint is not None:
        return [*head, *ours, "--resume=true", f"--config_path={checkpoint / 'train_config.json'}"]
    lerobot = [f"--dataset.repo_id={config['dataset']}"]
    if config["root"] is not None:
        lerobot.append(f"--dataset.root={config['root']}")
    if config["train_episodes"] is not None:
        lerobot.append("--dataset.episodes=[" + ",".join(map(str, config["train_episodes"])) + "]")
    lerobot += [
        f"--seed={config['seed']}",
        f"--steps={config['steps']}",
        f"--save_freq={config['save_freq']}",
        "--save_checkpoint=true",
        f"--output_dir={Path(run) / 'train'}",
        f"--job_name={Path(run).name}",
    ]
    return [*head, *ours, *lerobot, *config["train_args"]]


def eval_command(run: Path, config: dict) -> list[str]:
    """The evaluation of the run's last checkpoint: lerobot-eval with the study's env flags,
    else the held-out scorer (:mod:`frameskip.training.lerobot_heldout`)."""
    checkpoint = Path(run) / "train" / "checkpoints" / "last" / "pretrained_model"
    ev = config["evaluation"]
    if ev["env_args"]:
        return [
            sys.executable,
            "-m",
            "lerobot.scripts.lerobot_eval",
            f"--policy.path={checkpoint}",
            *ev["env_args"],
            f"--seed={ev['eval_seed']}",
            f"--output_dir={Path(run) / 'eval'}",
        ]
    command = [
        sys.executable,
        "-m",
        "frameskip.training.lerobot_heldout",
        f"--checkpoint={checkpoint}",
        f"--dataset={config['dataset']}",
        "--episodes=" + ",".join(map(str, ev["held_out"])),
        f"--frames={ev['heldout_frames']}",
        f"--seed={ev['eval_seed']}",
        f"--out={Path(run) / 'heldout.json'}",
    ]
    return command + ([f"--root={config['root']}"] if config["root"] is not None else [])


def job_command(run: Path) -> list[str]:
    """The one command that takes a run to finished (any scheduler can run it)."""
    return [sys.executable, "-m", "frameskip.ab", str(Path(run).resolve())]


def _log_attempt(run: Path, what: str, command: Sequence[str]) -> None:
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S")
    with open(Path(run) / "attempts.log", "a", encoding="utf-8") as fh:
        fh.write(f"{stamp} {what}: {shlex.join(command)}\n")


def _run_logged(run: Path, what: str, command: list[str]) -> None:
    _log_attempt(run, what, command)
    with open(Path(run) / f"{what}.log", "a", encoding="utf-8") as log:
        done = subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, check=False)
    if done.returncode != 0:
        raise RuntimeError(
            f"{what} of {Path(run).name} failed (exit status {done.returncode}); "
            f"see {Path(run) / (what + '.log')}"
        )


def run_one(run: str | os.PathLike) -> dict:
    """Take one run to finished: train (or resume), evaluate, write ``result.json``.
    A finished run returns its result unchanged."""
    run = Path(run)
    if is_finished(run):
        return read_result(run)
    config = read_config(run)
    steps = int(config["steps"])
    final = f"{steps:0{max(6, len(str(steps)))}d}"  # LeRobot's checkpoint folder name
    if not _trained_to(run, final):
        if last_checkpoint(run) is None and (run / "train").exists():
            shutil.rmtree(run / "train")  # died before its first checkpoint: start over
        _run_logged(run, "train", train_command(run, config))
    if not _trained_to(run, final):
        raise RuntimeError(f"{run}: training ended without its step-{steps} checkpoint")
    _run_logged(run, "eval", eval_command(run, config))
    result = {"arm": config["arm"], "seed": config["seed"], "scores": _scores(run, config)}
    write_json_atomic(run / RESULT, result)
    return result


def episode_successes(info: Any, path: Path) -> list[float]:
    """Per-episode success (1.0 / 0.0) from ``lerobot-eval``'s ``eval_info.json``: LeRobot
    0.6's ``per_task`` list (each task's ``metrics.successes``, tasks in the order listed),
    or an older ``per_episode`` list of ``{"success": ...}``. Raises ValueError naming
    ``path`` when neither holds an episode."""
    out: list[float] = []
    if isinstance(info, dict) and isinstance(info.get("per_task"), list):
        for task in info["per_task"]:
            successes = (
                (task.get("metrics") or {}).get("successes") if isinstance(task, dict) else None
            )
            if not isinstance(successes, list):
                raise ValueError(f"{path}: a per_task entry without metrics.successes")
            out += [float(bool(s)) for s in successes]
    elif isinstance(info, dict) and isinstance(info.get("per_episode"), list):
        out = [float(bool(ep["success"])) for ep in info["per_episode"]]
    if not out:
        raise ValueError(f"{path}: no episode in per_task or per_episode")
    return out


def _scores(run: Path, config: dict) -> dict[str, list[float]]:
    """Per-episode scores of an evaluated run (from files it wrote; checked)."""
    if config["evaluation"]["env_args"]:
        path = run / "eval" / "eval_info.json"
        return {SUCCESS: episode_successes(json.loads(path.read_text(encoding="utf-8")), path)}
    held = json.loads((run / "heldout.json").read_text(encoding="utf-8"))
    out = {}
    for key in (LOSS, ACTION_ERROR):
        values = held.get(key) if isinstance(held, dict) else None
        if values is not None:
            out[key] = [float(v) for v in values]
    if LOSS not in out:
        raise ValueError(f"{run / 'heldout.json'}: no per-episode loss")
    return out


def read_result(run: Path) -> dict:
    path = Path(run) / RESULT
    data = json.loads(path.read_text(encoding="utf-8"))
    scores = data.get("scores") if isinstance(data, dict) else None
    if not isinstance(scores, dict) or not all(isinstance(v, list) for v in scores.values()):
        raise ValueError(f"{path}: not an A/B result (expected per-episode score lists)")
    return data


def run_local(runs: Sequence[Path], echo=print) -> None:
    """Every unfinished run, one after another, each as its own job process."""
    pending = [r for r in runs if not is_finished(r)]
    echo(f"{len(runs) - len(pending)} of {len(runs)} runs finished before; running {len(pending)}")
    for i, run in enumerate(pending, 1):
        echo(f"[{i}/{len(pending)}] {run.name}")
        done = subprocess.run(job_command(run), check=False)
        if done.returncode != 0:
            raise RuntimeError(
                f"run {run.name} failed (exit status {done.returncode}); its logs are in {run}"
            )


def submit_slurm(
    runs: Sequence[Path], folder: Path, parameters: dict, cluster: str | None = None
) -> list[Any]:
    """Submit every unfinished run as one SLURM job through ``submitit`` (its executor's
    ``update_parameters(**parameters)``, e.g. ``slurm_partition``, ``gpus_per_node``).
    ``cluster``: submitit's executor kind (None: SLURM where ``sbatch`` exists, else local
    processes; ``debug`` runs the jobs in this process when their results are read)."""
    import submitit

    executor = submitit.AutoExecutor(folder=str(folder), cluster=cluster)
    executor.update_parameters(**parameters)
    pending = [str(r) for r in runs if not is_finished(r)]
    with executor.batch():
        jobs = [executor.submit(run_one, r) for r in pending]
    return jobs


# -- the paired table ------------------------------------------------------------------------


def _arrays(results: Sequence[dict], metric: str) -> dict[str, dict[int, list[float]]]:
    by_arm: dict[str, dict[int, list[float]]] = {}
    for res in results:
        values = res["scores"].get(metric)
        if values is not None:
            by_arm.setdefault(res["arm"], {})[int(res["seed"])] = values
    return by_arm


def study_table(arms: Sequence[Arm], results: Sequence[dict], reps: int = 4000) -> dict:
    """Per metric and arm: mean over seeds and the paired differences to full-frame and to
    ``random`` at the same ratio (:func:`frameskip.stats.paired_delta` over per-episode
    scores, episodes crossed), each with its reading."""
    metrics = sorted({m for res in results for m in res["scores"]})
    table: dict[str, Any] = {"metrics": {}}
    for metric in metrics:
        by_arm = _arrays(results, metric)
        better = HIGHER_IS_BETTER.get(metric, True)
        rows = []
        for arm in arms:
            runs = by_arm.get(arm.name, {})
            row: dict[str, Any] = {
                "arm": arm.name,
                "seeds": sorted(runs),
                "mean": (sum(sum(v) / len(v) for v in runs.values()) / len(runs) if runs else None),
            }
            if arm.achieved is not None:
                row["achieved"] = arm.achieved
            baselines = {"vs_full": FULL_FRAME}
            if arm.ratio < 1.0 and arm.preset != RANDOM:
                control = control_for(arm, arms)
                row["control"] = None if control is None else control.name
                if control is not None and control.name != FULL_FRAME:
                    baselines["vs_random"] = control.name
            for key, other in baselines.items():
                if arm.name == FULL_FRAME or other not in by_arm:
                    continue
                p = paired_delta(runs, by_arm[other], reps=reps) if runs else None
                row[key] = None if p is None else {**p, "reading": reading(p, better)}
            rows.append(row)
        table["metrics"][metric] = {"higher_is_better": better, "rows": rows}
    return table


def _interval(p: dict | None) -> str:
    if not p:
        return "-"
    if p["t_lo"] is None:
        return f"{p['mean']:+.3f} (1 seed: no interval)"
    mde = "" if p["mde"] is None else f", MDE {p['mde']:.3f}"
    return f"{p['mean']:+.3f} [{p['t_lo']:+.3f}, {p['t_hi']:+.3f}]{mde}: {p['reading']}"


def _keeps(row: dict) -> str:
    """The share an arm keeps, for the table: measured where it was, else its ratio."""
    if "achieved" in row:
        return f"{row['achieved']:.3f}"
    if row["arm"] == FULL_FRAME:
        return "1"
    return row["arm"].rsplit("@", 1)[-1]


def table_lines(table: dict, proxy: bool) -> list[str]:
    """The table as text lines (one block per metric)."""
    lines = []
    for metric, block in table["metrics"].items():
        direction = "higher is better" if block["higher_is_better"] else "lower is better"
        lines.append(f"{metric} ({direction}); difference = arm - baseline, paired 95% t-interval")
        width = max(len(r["arm"]) for r in block["rows"])
        lines.append(f"  {'arm':<{width}}  keeps  seeds  mean     vs full-frame / vs random")
        for row in block["rows"]:
            mean = "-" if row["mean"] is None else f"{row['mean']:.3f}"
            keeps = _keeps(row)
            text = f"  {row['arm']:<{width}}  {keeps:>5}  {len(row['seeds']):>5}  {mean:<7}"
            parts = [_interval(row.get("vs_full"))] if "vs_full" in row else []
            if "vs_random" in row:
                parts.append(f"vs {row['control']} " + _interval(row.get("vs_random")))
            elif row.get("control", "") is None:
                parts.append(f"vs random: none within {MATCH_TOLERANCE:g} of its share")
            lines.append(text + "  " + " | ".join(parts) if parts else text)
        lines.append("")
    if proxy:
        lines.append(PROXY_NOTE)
    return lines


def default_held_out(n_episodes: int) -> list[int]:
    """The last ``max(1, round(n / 10))`` episodes (at least one stays for training)."""
    if n_episodes < 2:
        raise ValueError(
            f"a held-out split needs at least 2 episodes, the dataset has {n_episodes}"
        )
    k = max(1, round(n_episodes / 10))
    return list(range(n_episodes - k, n_episodes))


def default_warmup(steps: int) -> int:
    """The full-frame warmup of an A/B: 5000 steps (the paper's), at most a fifth of the run."""
    return min(5000, math.floor(steps / 5))


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m frameskip.ab RUN_DIR``: take one run to finished (the job of a run)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        raise SystemExit("usage: python -m frameskip.ab RUN_DIR")
    try:
        result = run_one(args[0])
    except (RuntimeError, ValueError, OSError) as err:
        print(f"Error: {err}", file=sys.stderr)
        raise SystemExit(1) from None
    print(json.dumps({"arm": result["arm"], "seed": result["seed"]}))


if __name__ == "__main__":
    main()
