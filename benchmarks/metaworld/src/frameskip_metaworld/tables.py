"""Paper-shaped tables from finished runs, and where retained frames fall.

* Table 5 (per step budget): variants x tasks at the pruned ratio; each cell is the mean
  success rate over training seeds with a 95% Student-t interval over seeds (each seed's
  rate is over the task's evaluation episodes). ``Avg`` averages the tasks per seed first.
  All arms share initialisation and sampler seeds and evaluation episodes, so the primary
  comparison is **paired** (``paired``): the per-seed difference of Avg to full-frame, with
  a 95% Student-t interval over seeds, a 95% paired bootstrap and the minimum detectable
  effect at 80% power from the observed paired SD (``mde``). Every training seed is
  evaluated on the same episodes (variant seeds), so the bootstrap is crossed: one draw of
  seeds and one draw of episodes per task per replicate, shared by both arms and by every
  seed. ``delta`` is the unpaired one beside it (seeds resampled within each arm, then
  episodes within each seed and task).
* Curves (per step budget): the same arms evaluated at every checkpoint of one run each:
  mean and t-interval per checkpoint, the paired difference to full-frame per checkpoint,
  and the steps each arm needs to reach full-frame's final success (linear between
  checkpoints; with a paired bootstrap over seeds), plus each arm's data exposure (epochs
  over the full data, passes over each retained frame). A configuration with a first
  checkpoint (``converged-long``) also checks that its runs continue the shorter runs of
  that many steps step for step (``continuation``: same loss trace, same episodes there).
* Table 3 (per sweep budget): retention ratios of the sweep variant x tasks (1.0 is the
  full-frame run).
* Warmup table (optional): warmup lengths of the sweep variant at the pruned ratio.
* Retention analysis: per variant's cache at the pruned ratio, the share of stage events
  (grasp, release, success; all episodes, read from the simulator) with a retained frame
  within +-2 frames, and the share of frames, retained frames and training samples (a
  retained frame is drawn in proportion to the gap before it) in each phase (approach:
  before the grasp; carry: grasp to success; release: after success).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from frameskip.config import PruningConfig
from frameskip.prune import target_counts
from frameskip.stats import (  # noqa: F401 - re-exported: the harness's names for them
    BOOTSTRAP,
    CONFIDENCE,
    bootstrap_delta,
    minimum_detectable_effect,
    paired_delta,
    seed_interval,
    t_power_quantile,
    t_quantile,
)
from frameskip_metaworld.config import FULL_FRAME, ORACLE, BenchConfig, RunSpec

logger = logging.getLogger(__name__)

EVENT_WINDOW = 2
PHASES = ("approach", "carry", "release")
SEGMENTS = ("pauses", "slow", "jitters", "idle_head", "idle_hold")
TOP_SHARE = 0.1
"""The concentration of the remap's sampling weight is the share of pruned samples drawn to
the top this-share of retained frames (by weight); an even spread gives this share."""
"""Teleoperation-like segments recorded per episode (``collection.json``)."""
K_MIN = PruningConfig().k_min


# -- statistics (the paired t-interval, crossed bootstrap and MDE: frameskip.stats) --------------


def steps_to_reach(steps: Sequence[int], curve: Sequence[float], target: float) -> dict:
    """First step at which ``curve`` (success per checkpoint) reaches ``target``, linear
    between checkpoints. ``upper_bound`` is True when the first checkpoint already reaches
    it (the crossing is at or before it); ``step`` is None when it is never reached."""
    for i, (step, value) in enumerate(zip(steps, curve)):
        if value >= target - 1e-12:
            if i == 0:
                return {"step": float(step), "upper_bound": True, "reached": True}
            s0, v0 = steps[i - 1], curve[i - 1]
            frac = (target - v0) / (value - v0) if value > v0 else 1.0
            return {"step": float(s0 + frac * (step - s0)), "upper_bound": False, "reached": True}
    return {"step": None, "upper_bound": False, "reached": False}


# -- assembling -----------------------------------------------------------------------------------


def _index(records: Sequence[dict], digests: dict[str, str] | None) -> dict[str, dict]:
    out = {}
    for rec in records:
        if digests is not None and digests.get(rec["run_id"]) not in (None, rec["digest"]):
            logger.warning("ignoring %s: made with other settings or data", rec["run_id"])
            continue
        out[rec["run_id"]] = rec
    return out


def _arm(index: dict, specs: Sequence[RunSpec], tasks: Sequence[str]) -> dict:
    """Cells of one table row from the runs of ``specs`` (one per seed)."""
    runs = [index[s.run_id] for s in specs if s.run_id in index]
    cells = {t: seed_interval([r["success"][t] for r in runs]) for t in tasks}
    avg = seed_interval([float(np.mean([r["success"][t] for t in tasks])) for r in runs])
    episodes = [np.array([r["episodes"][t]["success"] for t in tasks], dtype=bool) for r in runs]
    return {
        "_by_seed": {int(r["spec"]["seed"]): e for r, e in zip(runs, episodes)},
        "cells": cells,
        "avg": avg,
        "seeds": [r["spec"]["seed"] for r in runs],
        "per_seed": {t: [r["success"][t] for r in runs] for t in tasks},
        "missing": [s.run_id for s in specs if s.run_id not in index],
        "_episodes": episodes,
    }


def _add_delta(rows: list[dict], baseline_key, key: str) -> None:
    base = next((r for r in rows if r[key] == baseline_key), None)
    for row in rows:
        if base is None or not row["_episodes"] or not base["_episodes"] or row is base:
            row["delta"] = row["paired"] = None
        else:
            row["delta"] = bootstrap_delta(row["_episodes"], base["_episodes"])
            row["paired"] = paired_delta(row["_by_seed"], base["_by_seed"])
    for row in rows:
        row.pop("_episodes", None)
        row.pop("_by_seed", None)


def build_tables(cfg: BenchConfig, records: Sequence[dict], digests=None) -> dict:
    """All tables of ``cfg`` from run records (see the module docstring)."""
    index = _index(records, digests)
    tasks = list(cfg.collect.tasks)
    episodes = cfg.eval.episodes
    out: dict = {"tasks": tasks, "seeds": list(cfg.seeds), "episodes_per_task": episodes}

    table5 = []
    for steps in cfg.budgets:
        warmup = cfg.warmup_steps(steps)
        seeds = cfg.seeds_for(steps)
        rows = []
        for variant in cfg.variants:
            specs = [RunSpec.make(variant, cfg.pruned_ratio, warmup, steps, s) for s in seeds]
            rows.append({"variant": variant, **_arm(index, specs, tasks)})
        _add_delta(rows, FULL_FRAME, "variant")
        table5.append(
            {
                "steps": steps,
                "ratio": cfg.pruned_ratio,
                "warmup": warmup,
                "seeds": list(seeds),
                "rows": rows,
            }
        )
    out["table5"] = table5

    table3 = []
    for steps in cfg.sweep_budgets:
        warmup = cfg.warmup_steps(steps)
        seeds = cfg.seeds_for(steps)
        rows = []
        for ratio in cfg.sweep_ratios:
            specs = [RunSpec.make(cfg.sweep_variant, ratio, warmup, steps, s) for s in seeds]
            rows.append({"ratio": ratio, **_arm(index, specs, tasks)})
        _add_delta(rows, 1.0, "ratio")
        table3.append(
            {
                "steps": steps,
                "variant": cfg.sweep_variant,
                "warmup": warmup,
                "seeds": list(seeds),
                "rows": rows,
            }
        )
    out["table3"] = table3

    warm = []
    if cfg.warmup_sweep:
        for steps in cfg.sweep_budgets:
            seeds = cfg.seeds_for(steps)
            rows = []
            for frac in sorted({cfg.warmup_fraction, *cfg.warmup_sweep}):
                w = cfg.warmup_steps(steps, frac)
                specs = [
                    RunSpec.make(cfg.sweep_variant, cfg.pruned_ratio, w, steps, s) for s in seeds
                ]
                rows.append({"warmup": w, "warmup_fraction": frac, **_arm(index, specs, tasks)})
            for row in rows:
                row.pop("_episodes", None)
                row.pop("_by_seed", None)
            warm.append(
                {"steps": steps, "variant": cfg.sweep_variant, "seeds": list(seeds), "rows": rows}
            )
    out["warmup"] = warm
    out["curves"] = build_curves(cfg, index)
    return out


def _checkpoints_of(record: dict) -> list[dict]:
    """A run's evaluations per checkpoint (a run without them: one, at its budget)."""
    if record.get("checkpoints"):
        return record["checkpoints"]
    return [{"step": record["spec"]["steps"], "episodes": record["episodes"]}]


def _exposure(runs: Sequence[dict], ratio: float, batch_size: int) -> dict:
    """How much each arm saw: samples over the full data and passes over retained frames."""
    if not runs or "train" not in runs[0]:
        return {}
    r = runs[0]
    frames = int(r["train"]["frames_total"])
    steps = int(r["train"]["steps"])
    ratio_steps = r["train"]["ratio_steps"]
    pruned_steps = int(ratio_steps.get(f"{ratio:g}", 0))
    kept = (r.get("cache") or {}).get("achieved") or {}
    kept_frames = kept.get("kept_frames")
    batch = min(batch_size, frames)
    out = {
        "frames": frames,
        "steps": steps,
        "batch_size": batch,
        "samples": steps * batch,
        "epochs_of_data": steps * batch / frames,
        "full_frame_steps": int(ratio_steps.get("1", 0)),
        "pruned_steps": pruned_steps,
        "distinct_frames": {
            key: float(np.mean([x["train"].get("distinct_frames", {}).get(key, 0) for x in runs]))
            for key in sorted({k for x in runs for k in x["train"].get("distinct_frames", {})})
        },
    }
    if pruned_steps and kept_frames:
        out["retained_frames"] = int(kept_frames)
        out["passes_per_retained_frame"] = pruned_steps * batch / int(kept_frames)
    return out


def build_curves(cfg: BenchConfig, index: dict[str, dict], reps: int = 2000) -> list[dict]:
    """Success-versus-steps curves of Table 5's arms, one entry per budget (see the module
    docstring); with ``cfg.reading`` also each arm's paired difference to random and the
    pre-registered reading (:func:`preregistered_reading`)."""
    out = []
    for steps in cfg.budgets:
        warmup = cfg.warmup_steps(steps)
        seeds = cfg.seeds_for(steps)
        marks = list(cfg.checkpoint_steps(steps))
        arms = {
            variant: _curve_arm(cfg, index, variant, warmup, steps, seeds, marks)
            for variant in cfg.variants
        }
        base = arms.get(FULL_FRAME)
        target = base["mean"][-1] if base and base["n_seeds"][-1] else None
        for variant, arm in arms.items():
            _compare(arm, None if variant == FULL_FRAME else base, marks, steps, target, reps)
        rand = arms.get(RANDOM_ARM) if cfg.reading else None
        for variant, arm in arms.items():
            if rand is not None and variant not in (FULL_FRAME, RANDOM_ARM):
                arm["paired_random"] = [
                    paired_delta(arm["_by_step"][m], rand["_by_step"][m]) for m in marks
                ]
        for arm in arms.values():
            arm.pop("_by_step")
        curve = {
            "steps": steps,
            "ratio": cfg.pruned_ratio,
            "warmup": warmup,
            "checkpoints": marks,
            "seeds": list(seeds),
            "target": target,
            "lr_schedule": cfg.train.lr_schedule,
            "lr_warmup": cfg.train.lr_warmup,
            "arms": [{"variant": name, **arm} for name, arm in arms.items()],  # table order
        }
        if cfg.reading:
            curve["reading"] = preregistered_reading(curve)
        continued = continuation_check(cfg, index, steps)
        if continued:
            curve["continuation"] = continued
        out.append(curve)
    return out


def continuation_check(cfg: BenchConfig, index: dict[str, dict], steps: int) -> dict | None:
    """Whether the runs of budget ``steps`` continue, step for step, the shorter runs of
    ``cfg.first_checkpoint`` steps in ``index`` (same arm, ratio, warmup, seed and data).

    Per arm: the seeds compared (both runs finished, same data fingerprint), how many of
    them have the shorter run's loss trace as the start of the longer one's, how many have
    every evaluation episode's outcome and length equal at ``cfg.first_checkpoint``, and the
    largest absolute difference of task-averaged success there. None when ``cfg`` has no
    first checkpoint below ``steps`` or no pair of runs is in ``index``.
    """
    first = cfg.first_checkpoint
    if not first or first >= steps:
        return None
    tasks = list(cfg.collect.tasks)
    warmup = cfg.warmup_steps(steps)
    arms = {}
    for variant in cfg.variants:
        seeds, same_loss, same_eval, diffs = [], 0, 0, []
        for seed in cfg.seeds_for(steps):
            long = index.get(RunSpec.make(variant, cfg.pruned_ratio, warmup, steps, seed).run_id)
            short = index.get(RunSpec.make(variant, cfg.pruned_ratio, warmup, first, seed).run_id)
            if long is None or short is None or long.get("data") != short.get("data"):
                continue
            at = {int(c["step"]): c["episodes"] for c in _checkpoints_of(long)}.get(first)
            if at is None:
                continue
            seeds.append(int(seed))
            loss_s, loss_l = short["train"]["loss"], long["train"]["loss"]
            same_loss += int(
                short["train"]["loss_every"] == long["train"]["loss_every"]
                and loss_l[: len(loss_s)] == loss_s
            )
            before = short["episodes"]
            same_eval += int(
                all(
                    at[t]["success"] == before[t]["success"]
                    and at[t].get("steps") == before[t].get("steps")
                    for t in tasks
                )
            )
            mean = [float(np.mean([np.mean(e[t]["success"]) for t in tasks])) for e in (at, before)]
            diffs.append(abs(mean[0] - mean[1]))
        if seeds:
            arms[variant] = {
                "seeds": seeds,
                "same_loss": same_loss,
                "same_episodes": same_eval,
                "max_abs_diff": max(diffs),
            }
    return {"step": first, "arms": arms} if arms else None


def arm_runs(index: dict, variant: str, ratio: float, warmup: int, steps: int, seeds) -> list:
    """The finished runs of one (variant, ratio, warmup, steps) arm, in seed order."""
    specs = [RunSpec.make(variant, ratio, warmup, steps, s) for s in seeds]
    return [index[s.run_id] for s in specs if s.run_id in index]


def success_by_step(runs: Sequence[dict], tasks: Sequence[str], marks) -> dict:
    """checkpoint -> training seed -> (tasks, episodes) bool success of ``runs``."""
    by_step: dict[int, dict[int, np.ndarray]] = {m: {} for m in marks}
    for run in runs:
        for c in _checkpoints_of(run):
            if int(c["step"]) in by_step:
                arr = np.array([c["episodes"][t]["success"] for t in tasks], dtype=bool)
                by_step[int(c["step"])][int(run["spec"]["seed"])] = arr
    return by_step


def _curve_arm(cfg: BenchConfig, index, variant, warmup, steps, seeds, marks) -> dict:
    """One arm's curve: mean and t-interval per checkpoint, its exposure, and (``_by_step``,
    dropped later) the (tasks, episodes) success array per checkpoint and seed."""
    runs = arm_runs(index, variant, cfg.pruned_ratio, warmup, steps, seeds)
    by_step = success_by_step(runs, list(cfg.collect.tasks), marks)
    stats = [seed_interval([a.mean() for a in by_step[m].values()]) for m in marks]
    return {
        "seeds": sorted({int(r["spec"]["seed"]) for r in runs}),
        "mean": [st["mean"] for st in stats],
        "lo": [st["lo"] for st in stats],
        "hi": [st["hi"] for st in stats],
        "n_seeds": [st["n_seeds"] for st in stats],
        "exposure": _exposure(
            runs, 1.0 if variant == FULL_FRAME else cfg.pruned_ratio, cfg.train.batch_size
        ),
        "_by_step": by_step,
    }


def _compare(arm: dict, base: dict | None, marks, steps: int, target, reps: int) -> None:
    """Add to ``arm`` its paired and unpaired differences to ``base`` per checkpoint (None for
    the baseline itself, ``base=None``) and the steps it needs to reach ``target``."""
    if base is None:
        arm["paired"] = arm["unpaired"] = None
    else:
        arm["paired"] = [paired_delta(arm["_by_step"][m], base["_by_step"][m]) for m in marks]
        arm["unpaired"] = [
            bootstrap_delta(list(arm["_by_step"][m].values()), list(base["_by_step"][m].values()))
            if arm["_by_step"][m] and base["_by_step"][m]
            else None
            for m in marks
        ]
    reference = base if base is not None else arm
    if target is not None and all(arm["n_seeds"]):
        arm["reach"] = steps_to_reach(marks, arm["mean"], target)
        if arm["reach"]["step"] is not None:
            arm["reach"]["compute_saved"] = 1.0 - arm["reach"]["step"] / steps
        arm["reach"]["bootstrap"] = _reach_bootstrap(
            marks, arm["_by_step"], reference["_by_step"], reps
        )
    else:
        arm["reach"] = None


# -- the converged study's reading, fixed before its runs (docs/results.md §10.1) -----------------

RANDOM_ARM = "random"
PAPER_ARM = "full"
PLATEAU_GAIN = 0.03
"""Full-frame has plateaued when its mean success gains less than this between its last two
checkpoints."""
REFUTE_BOUND = 0.05
"""Refuted when the upper 95% t bound of ``full`` minus full-frame is below this at the last
two checkpoints (and full-frame has plateaued)."""
MDE_TARGET = 0.06
"""The design's power: a minimum detectable paired effect at 80% power of at most this."""


def _lies_above_zero(p: dict | None) -> bool:
    return bool(p) and p["t_lo"] is not None and p["t_lo"] > 0


def preregistered_reading(curve: dict) -> dict:
    """Apply the reading written down before the converged study's runs to one curve entry
    of :func:`build_curves` (which holds, with ``cfg.reading``, each arm's paired differences
    to full-frame, ``paired``, and to random, ``paired_random``, per checkpoint).

    * plateau: full-frame's mean gain between its last two checkpoints < :data:`PLATEAU_GAIN`;
    * an arm is *positive* if its paired 95% t-interval at the final checkpoint lies above 0
      against full-frame **and** against random (random itself cannot be positive);
    * *refuted* (for this learner and data) if full-frame has plateaued and the upper t bound
      of ``full`` - full-frame is below :data:`REFUTE_BOUND` at the last two checkpoints;
    * the verdict: ``positive`` if some arm is, else ``refuted`` if so, else ``inconclusive``.

    Returns a dict with ``verdict``, ``positive_arms``, ``plateau``, ``refutation``, per arm
    the final differences and whether the design's power (MDE <= :data:`MDE_TARGET`) was
    reached, ``complete`` (every arm has every seed of the design at every checkpoint) and
    ``sentence``, the outcome in one line. Needs at least two checkpoints for the plateau and
    refutation rules (otherwise they are None: not decided).
    """
    arms = {a["variant"]: a for a in curve["arms"]}
    marks = curve["checkpoints"]
    n_design = len(curve["seeds"])
    complete = bool(arms) and all(
        a["n_seeds"] and min(a["n_seeds"]) == n_design for a in arms.values()
    )
    base = arms.get(FULL_FRAME)
    plateau = None
    if base is not None and len(marks) >= 2 and None not in base["mean"][-2:]:
        gain = float(base["mean"][-1] - base["mean"][-2])
        plateau = {
            "gain": gain,
            "threshold": PLATEAU_GAIN,
            "plateaued": gain < PLATEAU_GAIN,
            "steps": marks[-2:],
        }
    per_arm: dict[str, dict] = {}
    positive = []
    for name, arm in arms.items():
        if name == FULL_FRAME or not arm.get("paired"):
            continue
        vs_full = arm["paired"][-1]
        vs_random = (arm.get("paired_random") or [None])[-1]
        is_positive = (
            name != RANDOM_ARM and _lies_above_zero(vs_full) and _lies_above_zero(vs_random)
        )
        mde = vs_full["mde"] if vs_full else None
        per_arm[name] = {
            "vs_full_frame": _brief(vs_full),
            "vs_random": _brief(vs_random),
            "positive": is_positive,
            "mde": mde,
            "powered": mde is not None and mde <= MDE_TARGET,
        }
        if is_positive:
            positive.append(name)
    refutation = None
    paper = arms.get(PAPER_ARM)
    if plateau is not None and paper and paper.get("paired") and len(marks) >= 2:
        last_two = paper["paired"][-2:]
        highs = [p["t_hi"] if p else None for p in last_two]
        below = all(h is not None and h < REFUTE_BOUND for h in highs)
        refutation = {
            "arm": PAPER_ARM,
            "upper_bounds": highs,
            "bound": REFUTE_BOUND,
            "steps": marks[-2:],
            "refuted": bool(plateau["plateaued"] and below),
        }
    if positive:
        verdict = "positive"
    elif refutation and refutation["refuted"]:
        verdict = "refuted"
    else:
        verdict = "inconclusive"
    out = {
        "verdict": verdict,
        "positive_arms": positive,
        "plateau": plateau,
        "refutation": refutation,
        "arms": per_arm,
        "complete": complete,
        "seeds": n_design,
        "checkpoint": marks[-1] if marks else None,
    }
    out["sentence"] = _reading_sentence(out)
    return out


def _brief(p: dict | None) -> dict | None:
    """The final-checkpoint fields of a paired difference the reading needs."""
    if not p:
        return None
    return {k: p[k] for k in ("mean", "t_lo", "t_hi", "boot_lo", "boot_hi", "mde", "n_seeds")}


def _reading_sentence(r: dict) -> str:
    """The outcome in one line (``interim`` while seeds are missing)."""
    head = "" if r["complete"] else "interim (not every seed is in): "
    plateau = r["plateau"]
    flat = (
        "full-frame has plateaued"
        if plateau and plateau["plateaued"]
        else "full-frame has not plateaued"
        if plateau
        else "the plateau is not decided"
    )
    oracle = r["arms"].get(ORACLE)
    oracle_part = ""
    if oracle is not None:
        oracle_part = (
            "; the oracle is positive, so selection as such can help this learner"
            if oracle["positive"]
            else "; the oracle is not positive, so no cue that finds the decisive frames "
            "could be, for this learner"
        )
    if r["verdict"] == "positive":
        body = f"positive for {', '.join(r['positive_arms'])} ({flat})"
    elif r["verdict"] == "refuted":
        body = (
            f"refuted for this learner and data ({flat}, and `{PAPER_ARM}` − full-frame "
            f"stays below +{REFUTE_BOUND:g} at the last two checkpoints)"
        )
    else:
        body = f"inconclusive ({flat})"
    return head + body + oracle_part + "."


def _reach_bootstrap(marks, arm_by_step, base_by_step, reps: int, seed: int = 0) -> dict | None:
    """Paired bootstrap over seeds of :func:`steps_to_reach` (the target re-drawn with
    the same seeds): share of draws that reach it and the 2.5/50/97.5% step quantiles of
    those that do."""
    seeds = sorted(set.intersection(*(set(arm_by_step[m]) & set(base_by_step[m]) for m in marks)))
    if len(seeds) < 2:
        return None
    arm = np.array([[arm_by_step[m][k].mean() for m in marks] for k in seeds])  # (S, C)
    base = np.array([[base_by_step[m][k].mean() for m in marks] for k in seeds])
    rng = np.random.default_rng(seed)
    found = []
    for _ in range(reps):
        pick = rng.integers(0, len(seeds), size=len(seeds))
        res = steps_to_reach(marks, arm[pick].mean(0).tolist(), float(base[pick, -1].mean()))
        found.append(res["step"])
    steps = np.array([x for x in found if x is not None], dtype=np.float64)
    out = {"reached_share": steps.size / reps, "reps": reps}
    if steps.size:
        lo, mid, hi = np.quantile(steps, [0.025, 0.5, 0.975])
        out.update({"lo": float(lo), "median": float(mid), "hi": float(hi)})
    return out


# -- where retained frames fall -------------------------------------------------------------------


def _phase_of(length: int, events: dict) -> np.ndarray:
    """(T,) phase index per frame (0 approach, 1 carry, 2 release)."""
    t = np.arange(length)
    grasp = events.get("grasp", 0)
    success = events.get("success", length - 1)
    phase = np.where(t < grasp, 0, np.where(t <= success, 1, 2))
    return phase


def retention_analysis(
    caches: dict[str, object], episodes: Sequence[dict], ratio: float, window: int = EVENT_WINDOW
) -> dict:
    """Stage events near retained frames, and phase shares, per cache (see module docstring).

    Args:
        caches: label -> ``frameskip.Cache``.
        episodes: ``collection.json``'s episodes (``episode_index``, ``length``, ``events``).
    """
    out = {}
    for label, cache in caches.items():
        near: dict[str, list[bool]] = {}
        frames = np.zeros(len(PHASES))
        kept = np.zeros(len(PHASES))
        sampled = np.zeros(len(PHASES))
        n_kept = n_frames = 0
        largest: list[int] = []
        weights: list[np.ndarray] = []
        segments = {k: np.zeros(3) for k in SEGMENTS}  # frames, retained, sampled
        for ep in episodes:
            length = int(ep["length"])
            retained = np.asarray(cache.retained(int(ep["episode_index"]), ratio), dtype=np.int64)
            for name, frame in ep["events"].items():
                near.setdefault(name, []).append(
                    bool(np.any(np.abs(retained - int(frame)) <= window))
                )
            phase = _phase_of(length, ep["events"])
            gaps = np.diff(np.concatenate([[-1], retained]))
            largest.append(int(max(gaps.max(), length - 1 - retained[-1])))
            gaps[-1] += length - 1 - retained[-1]  # frames past the last one remap to it
            weights.append(gaps)
            frames += np.bincount(phase, minlength=len(PHASES))
            kept += np.bincount(phase[retained], minlength=len(PHASES))
            sampled += np.bincount(phase[retained], weights=gaps, minlength=len(PHASES))
            n_kept += retained.size
            n_frames += length
            for kind in SEGMENTS:
                inside = np.zeros(length, dtype=bool)
                for start, n, *_ in ep.get(kind, []):
                    inside[int(start) : int(start) + int(n)] = True
                segments[kind] += [
                    inside.sum(),
                    inside[retained].sum(),
                    gaps[inside[retained]].sum(),
                ]
        out[label] = {
            "near_event": {k: float(np.mean(v)) for k, v in sorted(near.items())},
            "events": {k: len(v) for k, v in sorted(near.items())},
            "phase_share": {
                p: {
                    "frames": float(frames[i] / frames.sum()),
                    "retained": float(kept[i] / kept.sum()),
                    "sampled": float(sampled[i] / sampled.sum()),
                }
                for i, p in enumerate(PHASES)
            },
            "achieved": n_kept / max(n_frames, 1),
            "largest_gap_mean": float(np.mean(largest)),
            "top_sample_share": sample_concentration(weights),
            "segment_share": {
                kind: {
                    "frames": float(v[0] / max(n_frames, 1)),
                    "retained": float(v[1] / max(n_kept, 1)),
                    "sampled": float(v[2] / max(n_frames, 1)),
                }
                for kind, v in segments.items()
                if v[0] > 0
            },
        }
    return out


def sample_concentration(weights: Sequence[np.ndarray], top: float = TOP_SHARE) -> float:
    """Share of the remap's samples that go to the top ``top`` share of retained frames.

    ``weights``: per episode, (K,) the number of frames each retained frame is drawn for
    (the gap before it, the last one also the frames after it). With every frame retained,
    or an even spread, the result is about ``top``; 1.0 means all samples go to them.
    """
    w = np.sort(np.concatenate([np.asarray(x, dtype=np.float64) for x in weights]))[::-1]
    if w.size == 0 or w.sum() <= 0:
        return float("nan")
    n_top = max(1, math.ceil(top * w.size - 1e-9))
    return float(w[:n_top].sum() / w.sum())


def uniform_near_event(
    episodes: Sequence[dict], ratio: float, window: int = EVENT_WINDOW, k_min: int = K_MIN
) -> float:
    """Expected share of events with a retained frame within ``window`` under a uniform
    random choice of K_r frames (the library's :func:`frameskip.prune.target_counts`;
    hypergeometric, averaged over events)."""
    probs = []
    for ep in episodes:
        length = int(ep["length"])
        k = int(target_counts(np.array([length]), ratio, k_min)[0])
        for frame in ep["events"].values():
            lo, hi = max(0, int(frame) - window), min(length - 1, int(frame) + window)
            m = hi - lo + 1
            # P(no retained frame among the m window frames)
            p_none = math.comb(length - m, k) / math.comb(length, k) if length - m >= k else 0.0
            probs.append(1.0 - p_none)
    return float(np.mean(probs)) if probs else float("nan")


# -- markdown -------------------------------------------------------------------------------------


def _short(task: str) -> str:
    return task.removesuffix("-v3")


def _cell(stat: dict) -> str:
    if stat["n_seeds"] == 0:
        return "—"
    if stat["half"] is None:
        return f"{stat['mean']:.2f}"
    return f"{stat['mean']:.2f} ± {stat['half']:.2f}"


def _delta(delta: dict | None) -> str:
    if not delta:
        return "—"
    return f"{delta['mean']:+.2f} [{delta['lo']:+.2f}, {delta['hi']:+.2f}]"


def _paired(p: dict | None, kind: str = "t") -> str:
    if not p:
        return "—"
    lo, hi = (p["t_lo"], p["t_hi"]) if kind == "t" else (p["boot_lo"], p["boot_hi"])
    if lo is None:
        return f"{p['mean']:+.3f}"
    return f"{p['mean']:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def _table(head: str, rows: list[dict], key: str, tasks: list[str], fmt) -> list[str]:
    lines = [
        f"| {head} | "
        + " | ".join(_short(t) for t in tasks)
        + " | Avg | Δ paired (95% t) | Δ paired (95% bootstrap) | MDE (80% power) "
        "| Δ unpaired (95% bootstrap) |",
        "|---" * (len(tasks) + 6) + "|",
    ]
    for row in rows:
        cells = " | ".join(_cell(row["cells"][t]) for t in tasks)
        paired = row.get("paired")
        lines.append(
            f"| {fmt(row[key])} | {cells} | **{_cell(row['avg'])}** | {_paired(paired)} | "
            f"{_paired(paired, 'boot')} | {_mde(paired)} | {_delta(row.get('delta'))} |"
        )
    return lines


def _mde(p: dict | None) -> str:
    if not p or p.get("mde") is None:
        return "—"
    return f"{p['mde']:.3f}"


def _paired_cell(p: dict | None) -> str:
    """A paired difference: mean [t-interval] / [bootstrap], the mean alone with one seed."""
    if not p:
        return "—"
    if p["t_lo"] is None:
        return f"{p['mean']:+.3f}"
    return (
        f"{p['mean']:+.3f} [{p['t_lo']:+.3f}, {p['t_hi']:+.3f}] / "
        f"[{p['boot_lo']:+.3f}, {p['boot_hi']:+.3f}]"
    )


def _paired_rows(caption: str, arms: dict, marks, cell, key: str = "paired") -> list[str]:
    """A captioned arm x checkpoint table of ``cell(paired difference)`` from each arm's
    ``key`` list; arms without one (the baseline) are left out."""
    lines = [
        "",
        caption,
        "",
        "| arm | " + " | ".join(f"step {m}" for m in marks) + " |",
        "|---" * (len(marks) + 1) + "|",
    ]
    for name, arm in arms.items():
        if arm.get(key):
            lines.append(f"| {name} | " + " | ".join(cell(p) for p in arm[key]) + " |")
    return lines


def _t_only(p: dict | None) -> str:
    if not p or p["t_lo"] is None:
        return "—"
    return f"{p['t_lo']:+.3f}, {p['t_hi']:+.3f}"


def reading_markdown(r: dict) -> list[str]:
    """The pre-registered reading (:func:`preregistered_reading`) as a short list."""
    lines = [
        "",
        f"**The pre-registered reading** (docs/results.md §10.1; {r['seeds']} paired seeds"
        f"{'' if r['complete'] else ', not all of them in yet'}): **{r['verdict']}**. "
        + r["sentence"][0].upper()
        + r["sentence"][1:],
        "",
    ]
    p = r["plateau"]
    if p:
        lines.append(
            f"- Plateau: full-frame gained {p['gain']:+.3f} between steps {p['steps'][0]} and "
            f"{p['steps'][1]} (plateaued if < {p['threshold']:g}): "
            + ("plateaued." if p["plateaued"] else "not plateaued.")
        )
    f = r["refutation"]
    if f:
        highs = ", ".join("—" if h is None else f"{h:+.3f}" for h in f["upper_bounds"])
        lines.append(
            f"- Refutation: upper 95% t bound of `{f['arm']}` − full-frame at steps "
            f"{f['steps'][0]} and {f['steps'][1]}: {highs} (refuted if both < "
            f"+{f['bound']:g} and plateaued): " + ("met." if f["refuted"] else "not met.")
        )
    for name, a in r["arms"].items():
        vf, vr = a["vs_full_frame"], a["vs_random"]
        part = f"- `{name}` at step {r['checkpoint']}: − full-frame " + (
            f"{vf['mean']:+.3f} [{_t_only(vf)}]" if vf else "—"
        )
        if vr:
            part += f", − random {vr['mean']:+.3f} [{_t_only(vr)}]"
        mde = a["mde"]
        part += (
            f"; MDE {mde:.3f} ({'meets' if a['powered'] else 'misses'} the design's {MDE_TARGET:g})"
            if mde is not None
            else ""
        )
        part += ": positive." if a["positive"] else "."
        lines.append(part)
    return lines


def curves_markdown(curves: list[dict]) -> list[str]:
    """Curves, paired differences per checkpoint, steps to reach full-frame, exposure."""
    lines: list[str] = []
    for cv in curves:
        marks = cv["checkpoints"]
        arms = {a["variant"]: a for a in cv["arms"]}
        n = max((max(a["n_seeds"]) for a in arms.values() if a["n_seeds"]), default=0)
        lines += [
            f"**Success versus steps ({cv['steps']} steps, warmup {cv['warmup']}, r = "
            f"{cv['ratio']:g}, learning rate {cv['lr_schedule']}"
            + (f" after {cv['lr_warmup']} warmup steps" if cv["lr_warmup"] else "")
            + f", up to {n} seeds).** Task-averaged success, mean ± 95% t half-width over seeds.",
            "",
            "| arm | " + " | ".join(f"step {m}" for m in marks) + " |",
            "|---" * (len(marks) + 1) + "|",
        ]
        for name, arm in arms.items():
            cells = []
            for mean, lo, hi, k in zip(arm["mean"], arm["lo"], arm["hi"], arm["n_seeds"]):
                stat = {"mean": mean, "half": None if lo is None else (hi - lo) / 2, "n_seeds": k}
                cells.append(_cell(stat))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        lines += _paired_rows(
            "Paired difference to full-frame per checkpoint: mean of the per-seed differences "
            "[95% t-interval] / [95% paired bootstrap].",
            arms,
            marks,
            _paired_cell,
        )
        lines += _paired_rows(
            "Minimum detectable paired effect at 80% power (two-sided 5% paired t-test over "
            "seeds, from the observed SD of the per-seed differences) per checkpoint.",
            arms,
            marks,
            _mde,
        )
        if any(a.get("paired_random") for a in arms.values()):
            lines += _paired_rows(
                "Paired difference to random per checkpoint: mean [95% t-interval] / [95% "
                "paired bootstrap].",
                arms,
                marks,
                _paired_cell,
                key="paired_random",
            )
        target = cv.get("target")
        lines += [
            "",
            "Steps to reach full-frame's final success"
            + (f" ({target:.3f})" if target is not None else "")
            + " (linear between checkpoints; ≤: already at the first checkpoint; bootstrap: "
            "seeds resampled jointly for the arm and the target), and exposure: epochs over "
            "the full data (samples / frames) and passes over each retained frame in pruned "
            "batches.",
            "",
            "| arm | steps to reach | compute saved | bootstrap: reached / median [95%] | "
            "epochs of data | passes per retained frame | distinct frames seen (full / pruned "
            "batches) |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, arm in arms.items():
            reach = arm.get("reach") or {}
            if reach.get("step") is None:
                at, saved = ("not reached" if reach else "—"), "—"
            else:
                at = ("≤ " if reach["upper_bound"] else "") + f"{reach['step']:.0f}"
                saved = f"{reach['compute_saved'] + 0.0:.0%}".replace("-0%", "0%")
            boot = reach.get("bootstrap") if reach else None
            if boot and "median" in boot:
                b = (
                    f"{boot['reached_share']:.0%} / {boot['median']:.0f} "
                    f"[{boot['lo']:.0f}, {boot['hi']:.0f}]"
                )
            elif boot:
                b = f"{boot['reached_share']:.0%} / —"
            else:
                b = "—"
            exp = arm.get("exposure") or {}
            epochs = f"{exp['epochs_of_data']:.2f}" if "epochs_of_data" in exp else "—"
            passes = (
                f"{exp['passes_per_retained_frame']:.2f}"
                if "passes_per_retained_frame" in exp
                else "—"
            )
            seen = exp.get("distinct_frames") or {}
            ratio_key = f"{cv['ratio']:g}"
            distinct = f"{seen.get('1', 0):,.0f} / " + (
                f"{seen[ratio_key]:,.0f}" if ratio_key in seen else "—"
            )
            lines.append(f"| {name} | {at} | {saved} | {b} | {epochs} | {passes} | {distinct} |")
        if cv.get("continuation"):
            lines += continuation_markdown(cv["continuation"], cv["steps"])
        if cv.get("reading"):
            lines += reading_markdown(cv["reading"])
        lines.append("")
    return lines


def continuation_markdown(c: dict, steps: int) -> list[str]:
    """:func:`continuation_check` as one line per arm."""
    lines = [
        "",
        f"Continuation: the {steps}-step runs against the {c['step']}-step runs of the same "
        f"arm, seed and data, at step {c['step']}.",
        "",
    ]
    for name, a in c["arms"].items():
        n = len(a["seeds"])
        lines.append(
            f"- `{name}`: {n} seeds compared; the loss trace continues the shorter run's in "
            f"{a['same_loss']} of {n}; every evaluation episode the same in "
            f"{a['same_episodes']} of {n} (largest difference of mean success "
            f"{a['max_abs_diff']:.3f})."
        )
    return lines


def plot_curves(curves: list[dict], path: str | Path, title: str | None = None) -> Path:
    """PNG of the curves (mean and 95% t band per arm) and of the paired difference to
    full-frame (mean and 95% t band), one row per budget."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(len(curves), 2, figsize=(11, 4 * len(curves)), squeeze=False)
    for row, cv in zip(axes, curves):
        marks = np.asarray(cv["checkpoints"], dtype=float)
        for arm in cv["arms"]:
            name = arm["variant"]
            mean = np.asarray(arm["mean"], dtype=float)
            (line,) = row[0].plot(marks, mean, marker="o", label=name)
            if all(v is not None for v in arm["lo"]):
                lo, hi = np.clip(arm["lo"], 0, 1), np.clip(arm["hi"], 0, 1)
                row[0].fill_between(marks, lo, hi, alpha=0.12, color=line.get_color())
            paired = arm.get("paired")
            if paired and all(p for p in paired):
                d = np.array([p["mean"] for p in paired])
                row[1].plot(marks, d, marker="o", label=name, color=line.get_color())
                if all(p["t_lo"] is not None for p in paired):
                    row[1].fill_between(
                        marks,
                        [p["t_lo"] for p in paired],
                        [p["t_hi"] for p in paired],
                        alpha=0.15,
                        color=line.get_color(),
                    )
        if cv.get("target") is not None:
            row[0].axhline(cv["target"], color="gray", lw=0.8, ls="--")
        row[1].axhline(0.0, color="gray", lw=0.8)
        for ax in row:
            ax.axvline(cv["warmup"], color="gray", lw=0.6, ls=":")
            ax.set_xlim(0, cv["steps"] * 1.03)
            ax.set_xlabel("optimiser steps")
            ax.grid(alpha=0.3)
        row[0].set_ylabel("success rate (task mean)")
        row[1].set_ylabel("paired Δ vs full-frame")
        row[0].set_ylim(0, 1)
        row[0].set_title(f"{cv['steps']} steps: mean ± 95% t over seeds (dashed: target)")
        row[1].set_title("paired difference per seed: mean ± 95% t")
        row[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def to_markdown(tables: dict, analysis: dict | None = None) -> str:
    """The tables as markdown (cells: mean ± 95% t half-width over seeds)."""
    tasks = tables["tasks"]
    eps = tables["episodes_per_task"]
    lines: list[str] = []
    for t5 in tables["table5"]:
        planned = len(t5["seeds"])
        n_seeds = max((len(r["seeds"]) for r in t5["rows"]), default=0)
        seeds = f"{n_seeds}" if n_seeds == planned else f"{n_seeds} (of {planned} planned)"
        lines += [
            f"**Table 5 — ablation at r = {t5['ratio']:g}, {t5['steps']} steps "
            f"(warmup {t5['warmup']}, then pruned and full batches).** Success rate, mean ± "
            f"95% t-interval over {seeds} training seeds, {eps} episodes per task and seed; "
            "Δ: Avg minus full-frame (paired: per-seed differences; unpaired: arms resampled "
            "independently).",
            "",
            *_table("variant", t5["rows"], "variant", tasks, str),
            "",
        ]
    for t3 in tables["table3"]:
        lines += [
            f"**Table 3 — retention sweep ({t3['variant']}, {t3['steps']} steps, warmup "
            f"{t3['warmup']}, {len(t3['seeds'])} seeds).** r = 1.0 is the full-frame run; "
            "Δ: Avg minus r = 1.0.",
            "",
            *_table("r", t3["rows"], "ratio", tasks, lambda r: f"{r:g}"),
            "",
        ]
    for tw in tables.get("warmup", []):
        lines += [
            f"**Warmup sweep ({tw['variant']}, {tw['steps']} steps).**",
            "",
            *_table("warmup steps", tw["rows"], "warmup", tasks, str),
            "",
        ]
    if tables.get("curves"):
        lines += curves_markdown(tables["curves"])
    if analysis:
        lines += analysis_markdown(analysis)
    return "\n".join(lines).rstrip() + "\n"


def analysis_markdown(analysis: dict) -> list[str]:
    ratio = analysis["ratio"]
    per = analysis["caches"]
    events = sorted({e for v in per.values() for e in v["near_event"]})
    head = " | ".join(f"{e} ±{EVENT_WINDOW}" for e in events)
    lines = [
        f"**Where retained frames fall (r = {ratio:g}).** Share of stage events with a retained "
        f"frame within ±{EVENT_WINDOW} frames; then per phase the share of retained frames and "
        "of training samples (remap weight), and the mean over episodes of the largest "
        "stretch of frames remapped to one retained frame — frames: "
        + ", ".join(
            f"{p} {next(iter(per.values()))['phase_share'][p]['frames']:.2f}" for p in PHASES
        )
        + ".",
        "",
        f"| cache | {head} | "
        + " | ".join(f"{p} kept / sampled" for p in PHASES)
        + " | largest gap |",
        "|---" * (2 + len(events) + len(PHASES)) + "|",
    ]
    for label, v in per.items():
        near = " | ".join(f"{v['near_event'].get(e, float('nan')):.2f}" for e in events)
        share = " | ".join(
            f"{v['phase_share'][p]['retained']:.2f} / {v['phase_share'][p]['sampled']:.2f}"
            for p in PHASES
        )
        gap = v.get("largest_gap_mean")
        lines.append(f"| {label} | {near} | {share} | {'—' if gap is None else f'{gap:.1f}'} |")
    if "uniform_expectation" in analysis:
        lines.append(
            "| uniform expectation | "
            + " | ".join(f"{analysis['uniform_expectation']:.2f}" for _ in events)
            + " | "
            + " | ".join("—" for _ in PHASES)
            + " | — |"
        )
    kinds = sorted({k for v in per.values() for k in v.get("segment_share", {})})
    if kinds:
        lines += [
            "",
            "Teleoperation-like segments: share of all frames, of retained frames and of "
            "training samples in pruned batches.",
            "",
            "| cache | " + " | ".join(f"{k} frames / kept / sampled" for k in kinds) + " |",
            "|---" * (1 + len(kinds)) + "|",
        ]
        for label, v in per.items():
            cells = []
            for k in kinds:
                sh = v.get("segment_share", {}).get(k)
                cells.append(
                    "—"
                    if sh is None
                    else f"{sh['frames']:.3f} / {sh['retained']:.3f} / {sh['sampled']:.3f}"
                )
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lag = analysis.get("grasp_lag_after_close_command")
    if lag:
        lines += [
            "",
            f"The simulator's grasp (object held) comes {lag['mean']:.1f} frames after the "
            f"gripper command's closing edge on average ({lag['min']}..{lag['max']}).",
        ]
    lines.append("")
    return lines


def analysis_for(cfg: BenchConfig, out: str | Path) -> dict | None:
    """:func:`retention_analysis` of the configuration's caches at the pruned ratio."""
    from frameskip import Cache
    from frameskip_metaworld.collect import Collection
    from frameskip_metaworld.runner import CACHES_DIR, DATA_DIR, cache_name

    out = Path(out)
    try:
        collection = Collection.load(out / DATA_DIR)
    except FileNotFoundError:
        return None
    caches = {}
    for variant in cfg.variants:
        if variant == FULL_FRAME:
            continue
        name = cache_name(variant, cfg.seeds[0])
        try:
            caches[variant if variant != "random" else f"random (seed {cfg.seeds[0]})"] = (
                Cache.load(out / CACHES_DIR / name)
            )
        except Exception:  # noqa: BLE001 - missing caches are left out of the analysis
            logger.warning("no cache %s for the analysis", name)
    if not caches:
        return None
    episodes, lags = with_command_edges(collection.episodes, out / DATA_DIR / "signals.npz")
    return {
        "ratio": cfg.pruned_ratio,
        "window": EVENT_WINDOW,
        "caches": retention_analysis(caches, episodes, cfg.pruned_ratio),
        "uniform_expectation": uniform_near_event(episodes, cfg.pruned_ratio),
        "events_from": "simulator (info / contacts), every episode; close command: the "
        "recorded gripper command's closing edge",
        "grasp_lag_after_close_command": lags,
    }


def with_command_edges(episodes: Sequence[dict], signals_path: Path) -> tuple[list[dict], dict]:
    """Episodes with a ``close command`` event (the gripper command's closing edge, from
    ``signals.npz``) added, and the lag in frames from it to the simulator's grasp."""
    if not Path(signals_path).is_file():
        return list(episodes), {}
    signals = np.load(signals_path)
    out, lags = [], []
    for ep in episodes:
        key = f"gripper_{int(ep['episode_index'])}"
        ep = dict(ep, events=dict(ep["events"]))
        if key in signals.files:
            g = signals[key]
            closed = g > g[0] + 0.5 * (g.max() - g[0])
            if g.max() - g[0] >= 0.1 and closed.any():
                ep["events"]["close command"] = int(np.argmax(closed))
                if "grasp" in ep["events"]:
                    lags.append(ep["events"]["grasp"] - ep["events"]["close command"])
        out.append(ep)
    if not lags:
        return out, {}
    lag = np.asarray(lags)
    return out, {"mean": float(lag.mean()), "min": int(lag.min()), "max": int(lag.max())}
