"""The trade-off study's tables and reading (frameskip_metaworld.tradeoff), on synthetic runs
whose per-seed differences are known."""

import numpy as np
import pytest
from frameskip_metaworld.config import (
    FULL_FRAME,
    IDLE_TRIM,
    BenchConfig,
    CollectSpec,
    EvalSpec,
    RunSpec,
    get_config,
)
from frameskip_metaworld.tradeoff import (
    arm_cells,
    arm_label,
    build_tradeoff,
    matched_random,
    plot_tradeoff,
    tradeoff_markdown,
)

TASKS = ("pick-place-v3", "assembly-v3")
EPISODES = 40
FRAMES = 1000


def _cfg(seeds=(0, 1, 2, 3)) -> BenchConfig:
    return BenchConfig(
        collect=CollectSpec(tasks=TASKS),
        eval=EvalSpec(episodes=EPISODES),
        variants=(FULL_FRAME, "random", "full"),
        arms=(("coverage", 0.1), ("random", 0.1), (IDLE_TRIM, 0.2), ("random", 0.3)),
        cache_ratios=(0.1, 0.2, 0.3, 1.0),
        budgets=(300,),
        checkpoints=3,
        sweep_ratios=(),
        sweep_budgets=(),
        seeds=seeds,
        vac=None,
    )


ACHIEVED = {"random@0.1": 0.1, "coverage@0.1": 0.1, "full@0.2": 0.2, "random@0.2": 0.2}
ACHIEVED.update({IDLE_TRIM: 0.27, "random@0.3": 0.3})


def _record(spec: RunSpec, cfg: BenchConfig, rate_at) -> dict:
    """A run whose success at checkpoint m is ``rate_at(m)`` on every task (first k episodes
    succeed), with the achieved ratio of its arm."""
    label = arm_label(spec.variant, spec.ratio)
    checkpoints = []
    for m in cfg.checkpoint_steps(spec.steps):
        k = int(round(rate_at(m) * EPISODES))
        eps = {
            t: {"success": [True] * k + [False] * (EPISODES - k), "first_move": [3] * EPISODES}
            for t in TASKS
        }
        checkpoints.append({"step": m, "episodes": eps})
    final = checkpoints[-1]["episodes"]
    kept = int(FRAMES * (1.0 if spec.variant == FULL_FRAME else ACHIEVED[label]))
    return {
        "run_id": spec.run_id,
        "digest": "x",
        "spec": spec.key(),
        "success": {t: float(np.mean(e["success"])) for t, e in final.items()},
        "episodes": final,
        "checkpoints": checkpoints,
        "cache": {"achieved": {"kept_frames": kept}},
        "data": {"frames": FRAMES},
    }


def _index(cfg, effect):
    """Runs where an arm's success is 0.5 + its effect (per seed: + 0.025 * seed noise)."""
    out = {}
    for spec in cfg.runs():
        label = arm_label(spec.variant, spec.ratio)
        base = 0.5 + 0.025 * (spec.seed % 2)
        shift = effect.get(label, 0.0) + (0.025 * (spec.seed % 3 - 1) if label in effect else 0.0)
        out[spec.run_id] = _record(spec, cfg, lambda m, b=base, s=shift: b + s)
    return out


def test_arm_cells_put_full_frame_first_then_ratios():
    cells = arm_cells(_cfg())
    assert cells[0] == (FULL_FRAME, 1.0)
    assert ("coverage", 0.1) in cells and ("full", 0.2) in cells and (IDLE_TRIM, 0.2) in cells
    assert [r for _, r in cells[1:]] == sorted(r for _, r in cells[1:])


def test_the_studys_configs_reuse_the_converged_runs_and_match_their_settings():
    tradeoff, converged = get_config("tradeoff"), get_config("converged")
    assert tradeoff.result_key() == converged.result_key()
    shared = {s.run_id for s in tradeoff.runs()} & {s.run_id for s in converged.runs()}
    assert {"full-frame-r1-w0-s12000-seed0", "full-r0.2-w600-s12000-seed7"} <= shared
    idle = get_config("idle")
    assert idle.collect.regime == "idle-heavy" and idle.eval.horizon == 400
    assert {v for v, _ in idle.arms} == {"random"}


def test_matched_random_is_the_nearest_within_the_tolerance():
    cfg = _cfg()
    (entry,) = build_tradeoff(cfg, _index(cfg, {}), reps=200)
    arms = {a["label"]: a for a in entry["arms"]}
    assert arms["coverage@0.1"]["random_match"] == "random@0.1"
    assert arms[IDLE_TRIM]["random_match"] == "random@0.3"  # 0.27: 0.03 from 0.3, 0.07 from 0.2
    assert arms["full@0.2"]["random_match"] == "random@0.2"
    assert arms["random@0.1"]["random_match"] is None  # random is not compared with random
    assert arms["random@0.1"]["paired_random"] is None
    lonely = dict(arms["full@0.2"], achieved=0.6)
    assert matched_random(lonely, entry["arms"]) is None


def test_reading_finds_a_positive_arm_only_against_every_baseline():
    cfg = _cfg()
    # coverage +0.2 over everything; idle-trim +0.3 over full-frame: coverage then loses
    # to idle-trim and cannot be positive, idle-trim is
    (entry,) = build_tradeoff(cfg, _index(cfg, {"coverage@0.1": 0.2}), reps=200)
    reading = entry["reading"]
    assert reading["arms"]["coverage@0.1"]["verdict"] == "positive"
    cov = next(a for a in entry["arms"] if a["label"] == "coverage@0.1")
    noise = np.mean([0.025 * (s % 3 - 1) for s in cfg.seeds])  # the arm's own seed noise
    assert cov["paired"][-1]["mean"] == pytest.approx(0.2 + noise, abs=1e-9)
    assert reading["arms"]["random@0.1"]["verdict"] != "positive"
    (entry,) = build_tradeoff(cfg, _index(cfg, {"coverage@0.1": 0.2, IDLE_TRIM: 0.3}), reps=200)
    assert entry["reading"]["arms"]["coverage@0.1"]["verdict"] != "positive"
    assert entry["reading"]["arms"][IDLE_TRIM]["verdict"] == "positive"


def _noisy(index: dict) -> dict:
    """random@0.3 equal to full-frame but for a +-0.2 seed noise: its interval includes 0 and
    its MDE exceeds 0.06."""
    for rec in index.values():
        if rec["spec"]["variant"] == "random" and rec["spec"]["ratio"] == 0.3:
            shift = 0.2 if rec["spec"]["seed"] % 2 else -0.2
            k = int(round((0.5 + shift) * EPISODES))
            for c in rec["checkpoints"]:
                for t in TASKS:
                    c["episodes"][t]["success"] = [True] * k + [False] * (EPISODES - k)
    return index


def test_an_extended_comparison_reads_the_further_seeds_and_no_other_does():
    cfg = _cfg()  # design: seeds 0-3
    more = _noisy(_index(_cfg(seeds=tuple(range(8))), {"random@0.3": 0.0, "full@0.2": -0.1}))
    # seeds 4-7 exist for the flagged pair (random@0.3, full-frame) and for full@0.2
    extra = ("random-r0.3", "full-frame", "full-r0.2")
    index = {
        k: v for k, v in more.items() if int(k.rsplit("seed", 1)[1]) < 4 or k.startswith(extra)
    }
    (entry,) = build_tradeoff(cfg, index, reps=200)
    arms = {a["label"]: a for a in entry["arms"]}
    assert arms["random@0.3"]["paired"][-1]["n_seeds"] == 8  # flagged at 4 seeds: extended
    assert arms["full@0.2"]["paired"][-1]["n_seeds"] == 4  # not flagged: the design's seeds
    assert arms["full@0.2"]["n_seeds"][-1] == 8 and arms[FULL_FRAME]["n_seeds"][-1] == 8
    flags = {(x["arm"], x["against"]): x["n_seeds"] for x in entry["reading"]["extend"]}
    assert flags[("random@0.3", "full-frame")] == 8  # of 16: still listed
    assert flags[("random@0.3", IDLE_TRIM)] == 4  # flagged too, but idle-trim has 4 seeds
    text = "\n".join(tradeoff_markdown([entry], "T"))
    assert "random@0.3 vs full-frame (8 of 16 seeds in)" in text and "Extended to" not in text
    for flag in entry["reading"]["extend"]:  # once a comparison has its 16 seeds
        flag["n_seeds"] = 16
    text = "\n".join(tradeoff_markdown([entry], "T"))
    assert "Extended to 16 seeds by the rule" in text and "To extend" not in text


def test_an_arm_short_of_the_design_seeds_is_interim():
    cfg = _cfg()
    index = {k: v for k, v in _index(cfg, {"coverage@0.1": 0.2}).items()}
    index = {k: v for k, v in index.items() if not (k.startswith("coverage") and k.endswith("3"))}
    (entry,) = build_tradeoff(cfg, index, reps=200)
    verdict = entry["reading"]["arms"]["coverage@0.1"]["verdict"]
    assert verdict == "interim (positive so far)" and not entry["reading"]["complete"]


def test_reading_refutes_a_flat_loss_and_asks_to_extend_open_comparisons():
    cfg = _cfg()
    (entry,) = build_tradeoff(cfg, _index(cfg, {"full@0.2": -0.15}), reps=200)
    reading = entry["reading"]
    assert reading["plateau"]["plateaued"]
    assert reading["arms"]["full@0.2"]["verdict"] == "refuted"
    noisy = _noisy(_index(cfg, {"random@0.3": 0.0}))
    (entry,) = build_tradeoff(cfg, noisy, reps=200)
    extend = {(x["arm"], x["against"]) for x in entry["reading"]["extend"]}
    assert ("random@0.3", "full-frame") in extend
    # while the design's first seeds are not all in, nothing is extended yet
    partial = {k: v for k, v in noisy.items() if not k.endswith("seed3")}
    (entry,) = build_tradeoff(cfg, partial, reps=200)
    assert entry["reading"]["extend"] == [] and not entry["reading"]["complete"]


def test_an_arm_without_runs_is_pending():
    cfg = _cfg()
    index = {k: v for k, v in _index(cfg, {}).items() if not k.startswith("coverage")}
    (entry,) = build_tradeoff(cfg, index, reps=200)
    assert entry["reading"]["arms"]["coverage@0.1"]["verdict"] == "pending"
    assert not entry["reading"]["complete"]


def test_markdown_and_plot(tmp_path):
    cfg = _cfg()
    (entry,) = build_tradeoff(cfg, _index(cfg, {"coverage@0.1": 0.2}), reps=200)
    text = "\n".join(tradeoff_markdown([entry], "D1"))
    assert "| coverage@0.1 | 0.100 |" in text and "VAC uniform (no camera)" in text
    assert "random@0.1" in text and "positive" in text
    png = plot_tradeoff([("D1", entry), ("D4", entry)], tmp_path / "t.png")
    assert png.stat().st_size > 10_000
