"""The trade-off study (docs/results.md §11): success against retention, arm by arm.

An *arm* is one (variant, ratio) cell of a configuration (``variants`` at ``pruned_ratio``
plus ``arms``), full-frame at 1.0. For every arm and checkpoint this module gives the mean
success over seeds (95% t), the paired difference (per-seed differences; 95% t-interval,
crossed bootstrap, MDE: :func:`frameskip.stats.paired_delta`) to

* full-frame;
* ``random`` at a *matched* retention: the ``random`` arm whose achieved ratio is nearest
  the arm's, if within :data:`MATCH_TOLERANCE` (none otherwise: the comparison is not made);
* ``idle-trim`` (the cheap baseline, at whatever ratio it achieves);

and the reading fixed before the runs (§11.1, :func:`tradeoff_reading`), with the
sequential rule that says which comparisons go on to 16 seeds.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from frameskip.ab import MATCH_TOLERANCE, RANDOM, nearest_match
from frameskip_metaworld.config import FULL_FRAME, IDLE_TRIM, BenchConfig
from frameskip_metaworld.tables import (
    MDE_TARGET,
    PLATEAU_GAIN,
    REFUTE_BOUND,
    _brief,
    _checkpoints_of,
    _lies_above_zero,
    arm_runs,
    paired_delta,
    seed_interval,
    success_by_step,
)

RATIO_TICKS = (0.05, 0.1, 0.2, 0.3, 0.5, 1.0)
"""The retention ratios marked on the figure's (log) axis."""
EXTEND_SEEDS = 16
"""Seeds a comparison is extended to when its interval includes 0 and its MDE exceeds
:data:`MDE_TARGET`."""


def base_cell(cfg: BenchConfig, variant: str) -> tuple[str, float]:
    """The (variant, ratio) arm a variant of ``cfg.variants`` names: full-frame at 1.0, any
    other at ``cfg.pruned_ratio``."""
    return (FULL_FRAME, 1.0) if variant == FULL_FRAME else (variant, cfg.pruned_ratio)


def arm_cells(cfg: BenchConfig) -> list[tuple[str, float]]:
    """Every (variant, ratio) arm of ``cfg`` in table order, full-frame first (ratio 1.0)."""
    cells: list[tuple[str, float]] = []
    for variant in cfg.variants:
        cell = base_cell(cfg, variant)
        if cell not in cells:
            cells.append(cell)
    for variant, ratio in cfg.arms:
        if (variant, float(ratio)) not in cells:
            cells.append((variant, float(ratio)))
    cells.sort(key=lambda c: (c[0] != FULL_FRAME, -c[1] if c[0] == FULL_FRAME else c[1]))
    return cells


def arm_label(variant: str, ratio: float) -> str:
    """``full@0.1``; full-frame and idle-trim (whose view is the same at every ratio) bare."""
    return variant if variant in (FULL_FRAME, IDLE_TRIM) else f"{variant}@{ratio:g}"


def _achieved(runs: Sequence[dict]) -> float | None:
    """Mean achieved ratio of an arm's caches (kept frames / frames), over its runs."""
    values = []
    for run in runs:
        kept = ((run.get("cache") or {}).get("achieved") or {}).get("kept_frames")
        frames = (run.get("data") or {}).get("frames")
        if kept is not None and frames:
            values.append(int(kept) / int(frames))
    return float(np.mean(values)) if values else None


def _arm(cfg: BenchConfig, index: dict, variant: str, ratio: float, steps: int, marks) -> dict:
    tasks = list(cfg.collect.tasks)
    warmup = cfg.warmup_steps(steps)
    # every seed up to EXTEND_SEEDS: an extended comparison reads the seeds beyond the design's
    seeds = tuple(dict.fromkeys([*cfg.seeds_for(steps), *range(EXTEND_SEEDS)]))
    runs = arm_runs(index, variant, ratio, warmup, steps, seeds)
    by_step = success_by_step(runs, tasks, marks)
    first_move: list[float] = []
    for run in runs:
        final = _checkpoints_of(run)[-1]["episodes"]
        moves = [m for t in tasks for m in final[t].get("first_move", [])]
        if moves:
            first_move.append(float(np.median(moves)))
    stats = [seed_interval([a.mean() for a in by_step[m].values()]) for m in marks]
    achieved = 1.0 if variant == FULL_FRAME else _achieved(runs)
    return {
        "label": arm_label(variant, ratio),
        "variant": variant,
        "ratio": ratio,
        "achieved": achieved,
        "seeds": sorted({int(r["spec"]["seed"]) for r in runs}),
        "mean": [st["mean"] for st in stats],
        "lo": [st["lo"] for st in stats],
        "hi": [st["hi"] for st in stats],
        "n_seeds": [st["n_seeds"] for st in stats],
        "first_move_median": float(np.median(first_move)) if first_move else None,
        "_by_step": by_step,
    }


def matched_random(arm: dict, arms: Sequence[dict]) -> dict | None:
    """The ``random`` arm nearest ``arm`` in achieved ratio, within :data:`MATCH_TOLERANCE`
    (:func:`frameskip.ab.nearest_match`)."""
    if arm["achieved"] is None:
        return None
    candidates = [
        o for o in arms if o["variant"] == RANDOM and o is not arm and o["achieved"] is not None
    ]
    best = nearest_match(arm["achieved"], [o["achieved"] for o in candidates])
    return None if best is None else candidates[best]


COMPARISONS: tuple[tuple[str, str], ...] = (
    ("paired", FULL_FRAME),
    ("paired_random", RANDOM),
    ("paired_idle_trim", IDLE_TRIM),
)
"""(arm key, baseline name as the reading names it) of the three comparisons an arm has."""


def build_tradeoff(cfg: BenchConfig, index: dict[str, dict], reps: int = 2000) -> list[dict]:
    """One entry per budget: every arm's curve, its paired differences per checkpoint to
    full-frame (``paired``), to its matched random (``paired_random``, ``random_match``)
    and to idle-trim (``paired_idle_trim``), and the reading (:func:`tradeoff_reading`).

    Sequential, as §11.1 fixes it: every comparison is made on the design's seeds first;
    those the rule extends (interval includes 0, MDE > :data:`MDE_TARGET`) are made again
    over every seed both arms have, up to :data:`EXTEND_SEEDS`, and keep their place in
    ``reading["extend"]`` (with the seeds they have) until they reach it. An arm's own
    success is over all its seeds."""
    return [_budget(cfg, index, steps, reps) for steps in cfg.budgets]


def _budget(cfg: BenchConfig, index: dict[str, dict], steps: int, reps: int) -> dict:
    marks = list(cfg.checkpoint_steps(steps))
    design = set(cfg.seeds_for(steps))
    arms = [_arm(cfg, index, v, r, steps, marks) for v, r in arm_cells(cfg)]
    base = next((a for a in arms if a["variant"] == FULL_FRAME), None)
    trim = next((a for a in arms if a["variant"] == IDLE_TRIM), None)
    for arm in arms:
        rand = None if arm["variant"] == RANDOM else matched_random(arm, arms)
        arm["random_match"] = rand["label"] if rand else None
        others = (
            {} if arm is base else {"paired": base, "paired_random": rand, "paired_idle_trim": trim}
        )
        arm["_baselines"] = {k: o for k, o in others.items() if o is not None and o is not arm}
        for key, _ in COMPARISONS:
            arm[key] = _compare(arm, key, marks, design, reps)
    entry = {
        "steps": steps,
        "warmup": cfg.warmup_steps(steps),
        "checkpoints": marks,
        "seeds": list(cfg.seeds_for(steps)),
        "regime": cfg.collect.regime,
        "vac": cfg.vac,
        "arms": arms,
    }
    flagged = tradeoff_reading(entry)["extend"]
    wanted = {(x["arm"], x["against"]) for x in flagged}
    keys = {name: key for key, name in COMPARISONS}
    for arm in arms:
        for key, against in COMPARISONS:
            if (arm["label"], against) in wanted:
                arm[key] = _compare(arm, key, marks, None, reps)
    reading = tradeoff_reading(entry)
    by_label = {a["label"]: a for a in arms}
    reading["extend"] = []
    for x in flagged:
        now = _final(by_label[x["arm"]], keys[x["against"]])
        reading["extend"].append({**x, "n_seeds": now["n_seeds"] if now else 0})
    entry["reading"] = reading
    for arm in arms:
        arm.pop("_baselines")
        arm.pop("_by_step")
    return entry


def _compare(arm: dict, key: str, marks: Sequence[int], seeds: set[int] | None, reps: int):
    """The paired differences per checkpoint of ``arm`` to its baseline ``key`` over
    ``seeds`` (None: every seed both have); None where it has no such baseline."""
    other = arm["_baselines"].get(key)
    if other is None:
        return None
    mine, theirs = arm["_by_step"], other["_by_step"]
    return [paired_delta(_only(mine[m], seeds), _only(theirs[m], seeds), reps=reps) for m in marks]


def _only(by_seed: dict, seeds: set[int] | None) -> dict:
    """``by_seed`` restricted to ``seeds`` (None: all of it)."""
    return dict(by_seed) if seeds is None else {k: v for k, v in by_seed.items() if k in seeds}


def _final(arm: dict, key: str) -> dict | None:
    values = arm.get(key)
    return values[-1] if values else None


def tradeoff_reading(entry: dict) -> dict:
    """The reading of §11.1 applied to one budget's arms.

    * plateau: full-frame gains < :data:`PLATEAU_GAIN` between its last two checkpoints;
    * an arm is *positive* if its paired 95% t-interval at the final checkpoint lies above 0
      against full-frame, against its matched ``random`` and against ``idle-trim`` (each
      that applies: ``random`` arms are not compared with random, idle-trim not with
      itself; a selection arm with no matched random cannot be positive);
    * *refuted* for an arm if full-frame has plateaued and the arm's upper t bound against
      full-frame is below :data:`REFUTE_BOUND` at the last two checkpoints;
    * otherwise *inconclusive* (*pending* while the arm has no finished run, *interim* while
      it has fewer than the design's seeds);
    * ``extend``: comparisons (arm, baseline) at the final checkpoint, with the design's
      seeds in, whose 95% t-interval includes 0 and whose MDE exceeds :data:`MDE_TARGET`, to
      be run to :data:`EXTEND_SEEDS`.
    """
    arms = entry["arms"]
    marks = entry["checkpoints"]
    base = next((a for a in arms if a["variant"] == FULL_FRAME), None)
    plateau = None
    if base is not None and len(marks) >= 2 and None not in base["mean"][-2:]:
        gain = float(base["mean"][-1] - base["mean"][-2])
        plateau = {"gain": gain, "threshold": PLATEAU_GAIN, "plateaued": gain < PLATEAU_GAIN}
    per_arm, extend = {}, []
    n_design = len(entry["seeds"])
    for arm in arms:
        if arm is base:
            continue
        checks = {"full-frame": _final(arm, "paired")}
        if arm["variant"] != RANDOM:
            checks["random"] = _final(arm, "paired_random")
        if arm["variant"] != IDLE_TRIM:
            checks["idle-trim"] = _final(arm, "paired_idle_trim")
        positive = arm["variant"] != RANDOM and all(_lies_above_zero(p) for p in checks.values())
        highs = [p["t_hi"] if p else None for p in (arm.get("paired") or [])[-2:]]
        refuted = bool(
            plateau
            and plateau["plateaued"]
            and len(highs) == 2
            and all(h is not None and h < REFUTE_BOUND for h in highs)
        )
        verdict = "positive" if positive else "refuted" if refuted else "inconclusive"
        if not arm["n_seeds"] or not arm["n_seeds"][-1]:
            verdict = "pending"  # no finished run yet
        elif arm["n_seeds"][-1] < n_design:
            verdict = f"interim ({verdict} so far)"  # the reading waits for the design's seeds
        per_arm[arm["label"]] = {
            "verdict": verdict,
            "achieved": arm["achieved"],
            "random_match": arm["random_match"],
            **{f"vs_{k}": _brief(p) for k, p in checks.items()},
        }
        for name, p in checks.items():
            if (
                p
                and p["t_lo"] is not None
                and p["t_lo"] <= 0 <= p["t_hi"]
                and p["mde"] is not None
                and p["mde"] > MDE_TARGET
                and n_design <= p["n_seeds"] < EXTEND_SEEDS  # once the first seeds are in
            ):
                extend.append({"arm": arm["label"], "against": name, "mde": p["mde"]})
    complete = all(a["n_seeds"] and min(a["n_seeds"]) >= n_design for a in arms)
    return {
        "plateau": plateau,
        "arms": per_arm,
        "extend": extend,
        "complete": complete,
        "checkpoint": marks[-1] if marks else None,
    }


# -- presentation ---------------------------------------------------------------------------------


def _num(x: float | None, fmt: str = "+.3f") -> str:
    return "—" if x is None else format(x, fmt)


def _interval(p: dict | None) -> str:
    if not p:
        return "—"
    if p["t_lo"] is None:
        return f"{p['mean']:+.3f} (1 seed)"
    return f"{p['mean']:+.3f} [{p['t_lo']:+.3f}, {p['t_hi']:+.3f}]"


def tradeoff_markdown(entries: Sequence[dict], title: str) -> list[str]:
    """The final-checkpoint table and the reading of each budget, as markdown lines."""
    lines: list[str] = []
    for e in entries:
        reading = e["reading"]
        plateau = reading["plateau"]
        flat = (
            "not decided"
            if plateau is None
            else f"{'plateaued' if plateau['plateaued'] else 'not plateaued'} "
            f"(gain {plateau['gain']:+.3f} over the last two checkpoints)"
        )
        lines += [
            f"**{title}: {e['steps']} steps, warmup {e['warmup']}, {e['regime']} data, "
            f"{len(e['seeds'])} design seeds (a comparison the rule extends: up to "
            f"{EXTEND_SEEDS}).** Task-averaged success at step "
            f"{reading['checkpoint']} (mean ± 95% t half-width over seeds) and paired "
            "differences (mean [95% t-interval]) to full-frame, to `random` at a matched "
            f"ratio (within {MATCH_TOLERANCE:g}) and to `idle-trim`; first move: the median "
            "over seeds of the median step at which an evaluation episode's first moving "
            "command came (the wait the policy learned). Cues: AVI, TPI and the "
            "gripper factor; VAC "
            + ("uniform (no camera)" if not e.get("vac") else f"from {e['vac']}")
            + f". Full-frame: {flat}.",
            "",
            "| arm | achieved ratio | success | first move | seeds | reading |",
            "|---|---|---|---|---|---|",
        ]
        differences = [
            "",
            "| arm | − full-frame | − random (matched) | − idle-trim | MDE vs full-frame |",
            "|---|---|---|---|---|",
        ]
        for arm in e["arms"]:
            mean, lo, hi = arm["mean"][-1], arm["lo"][-1], arm["hi"][-1]
            half = None if lo is None else (hi - lo) / 2
            success = (
                "—"
                if mean is None or not np.isfinite(mean)
                else f"{mean:.3f}" + ("" if half is None else f" ± {half:.3f}")
            )
            verdict = reading["arms"].get(arm["label"], {}).get("verdict", "baseline")
            vs_full = _final(arm, "paired")
            rand = _final(arm, "paired_random")
            rand_cell = _interval(rand) + (f" ({arm['random_match']})" if rand else "")
            lines.append(
                f"| {arm['label']} | {_num(arm['achieved'], '.3f')} | {success} | "
                f"{_num(arm.get('first_move_median'), '.0f')} | "
                f"{max(arm['n_seeds'] or [0])} | {verdict} |"
            )
            if vs_full is not None or arm["variant"] != FULL_FRAME:
                differences.append(
                    f"| {arm['label']} | {_interval(vs_full)} | {rand_cell} | "
                    f"{_interval(_final(arm, 'paired_idle_trim'))} | "
                    f"{_num(vs_full['mde'] if vs_full else None, '.3f')} |"
                )
        lines += differences
        done = [x for x in reading["extend"] if x["n_seeds"] >= EXTEND_SEEDS]
        todo = [x for x in reading["extend"] if x["n_seeds"] < EXTEND_SEEDS]
        rule = f"interval includes 0 at {len(e['seeds'])} seeds, MDE > {MDE_TARGET:g}"
        if done:
            lines += [
                "",
                f"Extended to {EXTEND_SEEDS} seeds by the rule ({rule}): "
                + "; ".join(f"{x['arm']} vs {x['against']}" for x in done)
                + ".",
            ]
        if todo:
            lines += [
                "",
                f"To extend to {EXTEND_SEEDS} seeds ({rule}): "
                + "; ".join(
                    f"{x['arm']} vs {x['against']} ({x['n_seeds']} of {EXTEND_SEEDS} seeds in)"
                    for x in todo
                )
                + ".",
            ]
        lines.append("")
    return lines


def plot_tradeoff(panels: Sequence[tuple[str, dict]], path: str | Path) -> Path:
    """Success against achieved retention ratio, one panel per (title, entry): each arm's
    final mean ± 95% t (points joined per variant), full-frame as a horizontal band; below,
    the paired difference to full-frame with its 95% t-interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(2, len(panels), figsize=(5.5 * len(panels), 7.5), squeeze=False)
    colours: dict[str, str] = {}
    for col, (title, entry) in enumerate(panels):
        top, bottom = axes[0, col], axes[1, col]
        base = next((a for a in entry["arms"] if a["variant"] == FULL_FRAME), None)
        if base and base["mean"][-1] is not None:
            m, lo, hi = base["mean"][-1], base["lo"][-1], base["hi"][-1]
            top.axhline(m, color="black", lw=1, label="full-frame")
            if lo is not None:
                top.axhspan(lo, hi, color="black", alpha=0.08)
        variants = sorted({a["variant"] for a in entry["arms"]} - {FULL_FRAME})
        for i, variant in enumerate(variants):
            pts = sorted(
                (a for a in entry["arms"] if a["variant"] == variant and a["mean"][-1] is not None),
                key=lambda a: a["achieved"] or 0,
            )
            if not pts:
                continue
            colour = colours.setdefault(variant, f"C{len(colours)}")
            x = np.array([a["achieved"] for a in pts], dtype=float)
            y = np.array([a["mean"][-1] for a in pts])
            err = np.array(
                [0.0 if a["lo"][-1] is None else (a["hi"][-1] - a["lo"][-1]) / 2 for a in pts]
            )
            jitter = 1.0 + 0.015 * (i - len(variants) / 2)
            top.errorbar(
                x * jitter, y, yerr=err, marker="o", capsize=3, color=colour, label=variant
            )
            d = [_final(a, "paired") for a in pts]
            keep = [j for j, p in enumerate(d) if p]
            if keep:
                dm = np.array([d[j]["mean"] for j in keep])
                dl = np.array(
                    [d[j]["t_lo"] if d[j]["t_lo"] is not None else d[j]["mean"] for j in keep]
                )
                dh = np.array(
                    [d[j]["t_hi"] if d[j]["t_hi"] is not None else d[j]["mean"] for j in keep]
                )
                bottom.errorbar(
                    x[keep] * jitter,
                    dm,
                    yerr=np.vstack([dm - dl, dh - dm]),
                    marker="o",
                    capsize=3,
                    color=colour,
                    label=variant,
                )
        for ax in (top, bottom):
            ax.set_xscale("log")
            ax.set_xlim(0.04, 1.15)
            ax.set_xticks(RATIO_TICKS, [f"{t:g}" for t in RATIO_TICKS])
            ax.minorticks_off()
            ax.set_xlabel("achieved retention ratio (log)")
            ax.grid(alpha=0.3)
        bottom.axhline(0.0, color="black", lw=0.8)
        top.set_ylim(0, 1)
        top.set_ylabel(f"success at step {entry['checkpoints'][-1]}")
        bottom.set_ylabel("paired Δ vs full-frame (95% t)")
        top.set_title(title)
        top.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def tradeoff_analysis(cfg: BenchConfig, out: str | Path) -> dict | None:
    """Where each arm's retained frames fall, measured from the caches before training
    (:func:`frameskip_metaworld.tables.retention_analysis` at the arm's own ratio; a
    ``random`` arm from the cache of the first seed), and the near-static share of the
    collection (:mod:`frameskip.idle`, the ``idle-trim`` preset's definition)."""
    from frameskip import Cache
    from frameskip_metaworld.collect import Collection
    from frameskip_metaworld.runner import CACHES_DIR, DATA_DIR, cache_name
    from frameskip_metaworld.tables import retention_analysis, with_command_edges

    out = Path(out)
    try:
        collection = Collection.load(out / DATA_DIR)
    except FileNotFoundError:
        return None
    episodes, _ = with_command_edges(collection.episodes, out / DATA_DIR / "signals.npz")
    arms: list[dict] = []
    for variant, ratio in arm_cells(cfg):
        if variant == FULL_FRAME:
            continue
        name = cache_name(variant, cfg.seeds[0])
        try:
            cache = Cache.load(out / CACHES_DIR / name)
        except Exception:  # noqa: BLE001 - a cache not built yet is left out
            continue
        label = arm_label(variant, ratio)
        arms.append({"label": label, **retention_analysis({label: cache}, episodes, ratio)[label]})
    return {"arms": arms, "near_static": near_static_share(collection, cfg.collect.tasks)}


def near_static_share(collection, tasks: Sequence[str]) -> dict:
    """The collection's near-static share in total and by head / tail / internal runs,
    with the library's definition (signal ``magnitude``: Meta-World's actions are deltas)."""
    from frameskip.config import PruningConfig
    from frameskip.idle import idle_frames, motion_signal
    from frameskip.segments import Segments
    from frameskip_metaworld.data import load_arrays

    arrays = load_arrays(str(collection.dataset), tuple(tasks), None)
    seg = Segments.from_lengths(arrays.lengths)
    pcfg = PruningConfig()
    motion = motion_signal(arrays.actions, seg, signal="magnitude", gripper_dims=[-1])
    idle = idle_frames(motion, seg, threshold=pcfg.idle_threshold, min_run=pcfg.idle_min_run)
    n = max(seg.n_frames, 1)
    return {
        "share": idle.share,
        "head": float(idle.head.sum() / n),
        "tail": float(idle.tail.sum() / n),
        "internal": float(idle.internal.sum() / n),
        "frames": int(seg.n_frames),
        "threshold": pcfg.idle_threshold,
        "min_run": pcfg.idle_min_run,
    }


def analysis_markdown(analysis: dict, title: str) -> list[str]:
    """The before-training table of :func:`tradeoff_analysis`."""
    ns = analysis["near_static"]
    lines = [
        f"**{title}: where the retained frames fall, before training.** Near-static frames: "
        f"{ns['share']:.3f} of {ns['frames']:,} (head {ns['head']:.3f}, tail {ns['tail']:.3f}, "
        f"internal {ns['internal']:.3f}). Near: share of events with a retained frame within "
        "±2; idle kept / sampled: share of retained frames and of pruned samples in labelled "
        "idle segments (pauses, idle head, hold); largest gap: mean over episodes; top-10% "
        "share: pruned samples drawn to the top 10% of retained frames (0.10 is even).",
        "",
        "| arm | achieved | near grasp | near release | near success | idle kept / sampled "
        "| largest gap | top-10% share |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for v in analysis["arms"]:
        label = v["label"]
        near = v["near_event"]
        segs = v.get("segment_share", {})
        kept = sum(
            segs.get(k, {}).get("retained", 0.0) for k in ("pauses", "idle_head", "idle_hold")
        )
        sampled = sum(
            segs.get(k, {}).get("sampled", 0.0) for k in ("pauses", "idle_head", "idle_hold")
        )
        lines.append(
            f"| {label} | {v['achieved']:.3f} | {near.get('grasp', float('nan')):.2f} | "
            f"{near.get('release', float('nan')):.2f} | {near.get('success', float('nan')):.2f} | "
            f"{kept:.3f} / {sampled:.3f} | {v['largest_gap_mean']:.1f} | "
            f"{v['top_sample_share']:.3f} |"
        )
    lines.append("")
    return lines
