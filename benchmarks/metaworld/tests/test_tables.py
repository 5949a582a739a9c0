"""Table shapes, 95% intervals and the retention analysis, on synthetic run records."""

import json
import math

import numpy as np
import pytest
from frameskip_metaworld.config import FULL_FRAME, BenchConfig, CollectSpec, EvalSpec, RunSpec
from frameskip_metaworld.tables import (
    bootstrap_delta,
    build_tables,
    retention_analysis,
    seed_interval,
    to_markdown,
    uniform_near_event,
)

TASKS = ("pick-place-v3", "assembly-v3")


def _cfg():
    return BenchConfig(
        collect=CollectSpec(tasks=TASKS),
        eval=EvalSpec(episodes=20),
        budgets=(100,),
        sweep_budgets=(100,),
        seeds=(0, 1, 2),
    )


def _record(spec: RunSpec, rates: dict, episodes: int = 20) -> dict:
    eps = {}
    for task, rate in rates.items():
        k = int(round(rate * episodes))
        eps[task] = {"success": [True] * k + [False] * (episodes - k)}
    return {
        "run_id": spec.run_id,
        "digest": "x",
        "spec": spec.key(),
        "success": {t: sum(e["success"]) / episodes for t, e in eps.items()},
        "episodes": eps,
    }


def _records(cfg):
    rng = np.random.default_rng(0)
    out = []
    for spec in cfg.runs():
        bonus = 0.2 if spec.variant == "full" else 0.0
        out.append(
            _record(spec, {t: min(1.0, 0.4 + bonus + 0.05 * rng.integers(3)) for t in TASKS})
        )
    return out


def test_seed_interval_is_a_t_interval():
    stat = seed_interval([0.5, 0.6, 0.7])
    assert stat["mean"] == pytest.approx(0.6)
    assert stat["half"] == pytest.approx(4.302653 * 0.1 / math.sqrt(3), rel=1e-5)
    assert stat["lo"] < stat["mean"] < stat["hi"]
    assert seed_interval([0.4])["half"] is None


def test_table_shapes_with_intervals():
    cfg = _cfg()
    tables = build_tables(cfg, _records(cfg))
    (t5,) = tables["table5"]
    assert [r["variant"] for r in t5["rows"]] == list(cfg.variants)
    for row in t5["rows"]:
        assert set(row["cells"]) == set(TASKS) and not row["missing"]
        for stat in [*row["cells"].values(), row["avg"]]:
            assert stat["n_seeds"] == 3 and stat["lo"] <= stat["mean"] <= stat["hi"]
    full = next(r for r in t5["rows"] if r["variant"] == "full")
    base = next(r for r in t5["rows"] if r["variant"] == FULL_FRAME)
    assert base["delta"] is None
    assert full["delta"]["lo"] <= full["delta"]["mean"] <= full["delta"]["hi"]
    assert full["delta"]["mean"] > 0.1
    (t3,) = tables["table3"]
    assert [r["ratio"] for r in t3["rows"]] == list(cfg.sweep_ratios)
    md = to_markdown(tables)
    assert "Table 5" in md and "Table 3" in md and "| full-frame |" in md and "±" in md
    header = next(line for line in md.splitlines() if line.startswith("| variant"))
    assert header.count("|") == len(TASKS) + 7  # name, tasks, Avg, 3 deltas, MDE


def test_missing_and_stale_runs_are_reported():
    cfg = _cfg()
    records = _records(cfg)[1:]
    stale = {r["run_id"]: "other" for r in records[:3]}
    tables = build_tables(cfg, records, digests=stale)
    missing = [m for row in tables["table5"][0]["rows"] for m in row["missing"]]
    assert len(missing) == 4
    assert "over 3 training seeds" in to_markdown(tables)  # every arm has some seeds
    seed0 = [r for r in _records(cfg) if r["spec"]["seed"] == 0]
    text = to_markdown(build_tables(cfg, seed0))
    assert "over 1 (of 3 planned) training seeds" in text


def test_bootstrap_delta_brackets_a_clear_gap():
    arm = [np.ones((2, 50), bool) for _ in range(3)]
    base = [np.zeros((2, 50), bool) for _ in range(3)]
    d = bootstrap_delta(arm, base, reps=200)
    assert d == {"mean": 1.0, "lo": 1.0, "hi": 1.0}


class _FakeCache:
    def __init__(self, kept):
        self.kept = kept

    def retained(self, episode, ratio):
        return np.asarray(self.kept[episode])


def test_retention_analysis():
    episodes = [
        {"episode_index": 0, "length": 20, "events": {"grasp": 5, "success": 14, "release": 15}},
        {"episode_index": 1, "length": 20, "events": {"grasp": 8, "success": 16, "release": 17}},
    ]
    cache = _FakeCache({0: [0, 5, 15, 19], 1: [0, 12, 19]})
    res = retention_analysis({"c": cache}, episodes, 0.2)["c"]
    assert res["near_event"] == {"grasp": 0.5, "release": 1.0, "success": 0.5}
    share = res["phase_share"]
    assert sum(v["retained"] for v in share.values()) == pytest.approx(1.0)
    assert sum(v["sampled"] for v in share.values()) == pytest.approx(1.0)
    assert share["approach"]["frames"] == pytest.approx(13 / 40)
    p = uniform_near_event(episodes, 0.2)
    assert 0.5 < p < 0.9


def test_paired_interval_uses_per_seed_differences():
    from frameskip_metaworld.tables import paired_delta

    rng = np.random.default_rng(1)
    base, arm = {}, {}
    for seed, level in enumerate([0.2, 0.5, 0.8, 0.35]):  # large seed-to-seed spread
        b = rng.random((2, 40)) < level
        a = b.copy()
        a[:, :4] = True  # the arm adds up to 4 successes per task on the same episodes
        base[seed], arm[seed] = b, a
    p = paired_delta(arm, base, reps=500)
    per_seed = [float(arm[k].mean() - base[k].mean()) for k in range(4)]
    assert p["per_seed"] == pytest.approx(per_seed)
    assert p["mean"] == pytest.approx(np.mean(per_seed))
    stat = seed_interval(per_seed)
    assert (p["t_lo"], p["t_hi"]) == pytest.approx((stat["lo"], stat["hi"]))
    assert 0 < p["boot_lo"] <= p["mean"] <= p["boot_hi"]
    unpaired = bootstrap_delta(list(arm.values()), list(base.values()), reps=500)
    assert p["t_hi"] - p["t_lo"] < unpaired["hi"] - unpaired["lo"]  # pairing removes spread
    assert unpaired["lo"] < 0  # unpaired, the gain is not resolved
    assert paired_delta({0: arm[0]}, {1: base[1]}) is None  # no common seed
    one = paired_delta({0: arm[0]}, {0: base[0]}, reps=50)
    assert one["t_lo"] is None and one["n_seeds"] == 1
    with pytest.raises(ValueError, match="same episodes"):
        paired_delta({0: arm[0]}, {0: base[0][:, :10]})


def test_minimum_detectable_effect_matches_the_t_formula_and_scales_with_seeds():
    from frameskip_metaworld.tables import minimum_detectable_effect
    from scipy.stats import t

    x = [0.1, -0.05, 0.02, 0.08, -0.01, 0.04]
    sd, n = float(np.std(x, ddof=1)), len(x)
    expected = (t.ppf(0.975, n - 1) + t.ppf(0.8, n - 1)) * sd / np.sqrt(n)
    assert minimum_detectable_effect(x) == pytest.approx(expected)
    assert minimum_detectable_effect(x * 4) < minimum_detectable_effect(x)  # more seeds
    assert minimum_detectable_effect([0.1]) is None


def test_paired_bootstrap_draws_the_shared_episodes_once_for_every_seed():
    """Episode noise shared by every seed (the same hard episodes fail for all of them)
    moves all seeds together: the crossed bootstrap sees it once and its interval covers the
    spread the episode draw alone gives, computed here by hand."""
    from frameskip_metaworld.tables import paired_delta

    rng = np.random.default_rng(3)
    n_seeds, n_eps = 8, 30
    effect = rng.random((1, n_eps)) < 0.3  # the arm wins these episodes, for every seed
    base = {k: np.zeros((1, n_eps), dtype=bool) for k in range(n_seeds)}
    arm = {k: effect.copy() for k in range(n_seeds)}
    p = paired_delta(arm, base, reps=2000, seed=0)
    assert p["t_hi"] == pytest.approx(p["mean"])  # no seed-to-seed spread at all
    # the only uncertainty is which episodes were drawn: a one-level bootstrap of 30 episodes
    draws = rng.integers(0, n_eps, size=(4000, n_eps))
    lo, hi = np.quantile(effect[0][draws].mean(axis=1), [0.025, 0.975])
    assert p["boot_lo"] == pytest.approx(lo, abs=0.03) and p["boot_hi"] == pytest.approx(
        hi, abs=0.03
    )


def test_steps_to_reach():
    from frameskip_metaworld.tables import steps_to_reach

    marks = [100, 200, 300, 400]
    assert steps_to_reach(marks, [0.1, 0.3, 0.5, 0.6], 0.4) == {
        "step": 250.0,
        "upper_bound": False,
        "reached": True,
    }
    assert steps_to_reach(marks, [0.5, 0.6, 0.6, 0.6], 0.4)["upper_bound"] is True
    assert steps_to_reach(marks, [0.1, 0.2, 0.2, 0.3], 0.4)["step"] is None
    assert steps_to_reach(marks, [0.1, 0.4, 0.4, 0.4], 0.4)["step"] == 200.0


def _curve_records(cfg, gain):
    """Runs with evaluations at every checkpoint: success grows with the step; the arm
    ``full`` is ``gain`` better at every checkpoint on the same episodes."""
    marks = cfg.checkpoint_steps(cfg.budgets[0])
    out = []
    for spec in cfg.runs():
        rng = np.random.default_rng(spec.seed)
        checkpoints = []
        for k, step in enumerate(marks):
            rate = 0.2 + 0.15 * k + (gain if spec.variant == "full" else 0.0)
            eps = {t: {"success": (rng.random(20) < rate).tolist()} for t in TASKS}
            checkpoints.append({"step": step, "episodes": eps})
        rec = _record(spec, {t: 0.5 for t in TASKS})
        rec["episodes"] = checkpoints[-1]["episodes"]
        rec["checkpoints"] = checkpoints
        rec["train"] = {
            "frames_total": 1000,
            "steps": spec.steps,
            "ratio_steps": {"1": spec.steps} if spec.ratio == 1.0 else {"1": 30, "0.2": 70},
            "distinct_frames": {"1": 900},
        }
        rec["cache"] = {"achieved": {"kept_frames": 200}}
        out.append(rec)
    return out


def test_curves_reach_and_plot(tmp_path):
    import json

    from frameskip_metaworld.tables import plot_curves

    cfg = BenchConfig(
        collect=CollectSpec(tasks=TASKS),
        eval=EvalSpec(episodes=20),
        variants=(FULL_FRAME, "random", "full"),
        budgets=(100,),
        sweep_ratios=(),
        sweep_budgets=(),
        checkpoints=4,
        seeds=(0, 1, 2),
    )
    tables = build_tables(cfg, _curve_records(cfg, gain=0.2))
    (cv,) = tables["curves"]
    assert cv["checkpoints"] == [25, 50, 75, 100]
    assert [a["variant"] for a in cv["arms"]] == list(cfg.variants)
    arms = {a["variant"]: a for a in cv["arms"]}
    full, base = arms["full"], arms[FULL_FRAME]
    assert cv["target"] == pytest.approx(base["mean"][-1])
    assert all(p["mean"] > 0.1 for p in full["paired"])  # the same rng draws, +0.2 rate
    assert full["reach"]["reached"] and full["reach"]["step"] < 100
    assert 0 < full["reach"]["compute_saved"] < 1
    assert full["reach"]["bootstrap"]["reached_share"] > 0.9
    assert base["paired"] is None and base["exposure"]["epochs_of_data"] == pytest.approx(
        100 * 128 / 1000
    )
    assert full["exposure"]["passes_per_retained_frame"] == pytest.approx(70 * 128 / 200)
    # markdown from the JSON round trip is the markdown of the tables
    stored = json.loads(json.dumps(tables))
    md = to_markdown(stored)
    assert md == to_markdown(tables)
    assert "Success versus steps" in md and "Steps to reach" in md and "compute saved" in md
    png = plot_curves(stored["curves"], tmp_path / "curves.png", title="test")
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_retention_of_teleoperation_like_segments():
    episodes = [
        {
            "episode_index": 0,
            "length": 20,
            "events": {"success": 15},
            "pauses": [[4, 6]],  # frames 4..9
            "slow": [[12, 2, 0.3]],
        }
    ]
    res = retention_analysis({"c": _FakeCache({0: [0, 5, 11, 19]})}, episodes, 0.2)["c"]
    pauses = res["segment_share"]["pauses"]
    assert pauses["frames"] == pytest.approx(6 / 20)
    assert pauses["retained"] == pytest.approx(1 / 4)  # frame 5
    assert pauses["sampled"] == pytest.approx(5 / 20)  # frame 5 stands for frames 1..5
    assert res["segment_share"]["slow"]["retained"] == 0.0
    assert "jitters" not in res["segment_share"]


def _reading_cfg(**over):
    from frameskip_metaworld.config import CONVERGED_VARIANTS

    base = dict(
        collect=CollectSpec(tasks=TASKS),
        eval=EvalSpec(episodes=40),
        variants=CONVERGED_VARIANTS,
        budgets=(100,),
        sweep_ratios=(),
        sweep_budgets=(),
        checkpoints=4,
        seeds=(0, 1, 2, 3, 4, 5),
        reading=True,
    )
    return BenchConfig(**{**base, **over})


def _reading_records(cfg, rates: dict, skip=()):
    """Runs whose success at checkpoint k is ``rates[variant][k]`` (default: full-frame's),
    drawn from one uniform stream per seed, so arms are paired as in the study; ``skip``:
    run ids left out."""
    marks = cfg.checkpoint_steps(cfg.budgets[0])
    n = cfg.eval.episodes
    out = []
    for spec in cfg.runs():
        if spec.run_id in skip:
            continue
        rng = np.random.default_rng(spec.seed)
        curve = rates.get(spec.variant, rates[FULL_FRAME])
        checkpoints = []
        for k, step in enumerate(marks):
            u = rng.random((len(TASKS), n))
            eps = {t: {"success": (u[i] < curve[k]).tolist()} for i, t in enumerate(TASKS)}
            checkpoints.append({"step": step, "episodes": eps})
        rec = _record(spec, {t: 0.5 for t in TASKS}, episodes=n)
        rec["episodes"] = checkpoints[-1]["episodes"]
        rec["checkpoints"] = checkpoints
        out.append(rec)
    return out


def _reading(cfg, rates, skip=()):
    (cv,) = build_tables(cfg, _reading_records(cfg, rates, skip))["curves"]
    return cv


PLATEAU = [0.3, 0.5, 0.7, 0.71]


def test_reading_positive_needs_both_full_frame_and_random_beaten():
    cv = _reading(_reading_cfg(), {FULL_FRAME: PLATEAU, "oracle": [p + 0.15 for p in PLATEAU]})
    r = cv["reading"]
    assert r["verdict"] == "positive" and r["positive_arms"] == ["oracle"] and r["complete"]
    assert r["plateau"]["plateaued"] and r["plateau"]["gain"] == pytest.approx(0.01, abs=0.03)
    oracle = r["arms"]["oracle"]
    assert oracle["vs_full_frame"]["t_lo"] > 0 and oracle["vs_random"]["t_lo"] > 0
    assert "positive for oracle" in r["sentence"] and "selection as such can help" in r["sentence"]
    # an arm above full-frame but not above random is not positive, nor is random itself
    cv = _reading(
        _reading_cfg(),
        {
            FULL_FRAME: PLATEAU,
            "random": [p + 0.15 for p in PLATEAU],
            "full": [p + 0.15 for p in PLATEAU],
        },
    )
    r = cv["reading"]
    assert r["arms"]["full"]["vs_full_frame"]["t_lo"] > 0
    assert r["verdict"] != "positive" and r["positive_arms"] == []
    assert not r["arms"]["random"]["positive"] and r["arms"]["random"]["vs_random"] is None
    assert "Paired difference to random" in to_markdown(
        json.loads(
            json.dumps(
                build_tables(
                    _reading_cfg(), _reading_records(_reading_cfg(), {FULL_FRAME: PLATEAU})
                )
            )
        )
    )


def test_reading_refuted_only_when_full_frame_plateaued_and_full_stays_below():
    below = [p - 0.15 for p in PLATEAU]
    r = _reading(_reading_cfg(), {FULL_FRAME: PLATEAU, "full": below})["reading"]
    assert r["verdict"] == "refuted" and r["refutation"]["refuted"]
    assert all(h < 0.05 for h in r["refutation"]["upper_bounds"])
    assert "oracle is not positive" in r["sentence"]
    climbing = [0.2, 0.4, 0.55, 0.75]
    r = _reading(_reading_cfg(), {FULL_FRAME: climbing, "full": [p - 0.15 for p in climbing]})[
        "reading"
    ]
    assert not r["plateau"]["plateaued"] and r["plateau"]["gain"] > 0.1
    assert r["verdict"] == "inconclusive" and not r["refutation"]["refuted"]
    assert "has not plateaued" in r["sentence"]
    # the same success as full-frame is refuted (no +0.05 left); above +0.05 at one of the
    # last two checkpoints is not
    r = _reading(_reading_cfg(), {FULL_FRAME: PLATEAU})["reading"]
    assert r["verdict"] == "refuted"
    ahead_once = [0.3, 0.5, 0.8, 0.71]
    r = _reading(_reading_cfg(), {FULL_FRAME: PLATEAU, "full": ahead_once})["reading"]
    assert r["plateau"]["plateaued"] and r["refutation"]["upper_bounds"][0] > 0.05
    assert r["verdict"] == "inconclusive" and "inconclusive" in r["sentence"]


def test_reading_is_interim_while_runs_are_missing_and_off_by_default():
    cfg = _reading_cfg()
    missing = RunSpec.make("oracle", cfg.pruned_ratio, cfg.warmup_steps(100), 100, 5).run_id
    r = _reading(cfg, {FULL_FRAME: PLATEAU}, skip={missing})["reading"]
    assert not r["complete"] and r["sentence"].startswith("interim")
    md = to_markdown(build_tables(cfg, _reading_records(cfg, {FULL_FRAME: PLATEAU}, {missing})))
    assert "not all of them in yet" in md and "The pre-registered reading" in md
    cv = _reading(_reading_cfg(reading=False), {FULL_FRAME: PLATEAU})
    assert "reading" not in cv and not any("paired_random" in a for a in cv["arms"])


def _train(variant: str, steps: int) -> dict:
    ratio_steps = {"1": steps} if variant == FULL_FRAME else {"1": 30, "0.2": steps - 30}
    return {"frames_total": 1000, "steps": steps, "ratio_steps": ratio_steps, "loss_every": 50}


def test_continuation_check_counts_runs_that_continue_the_shorter_ones_step_for_step():
    short_cfg = _reading_cfg(seeds=(0, 1, 2), variants=(FULL_FRAME, "full"), warmup=10)
    long_cfg = short_cfg.replace(budgets=(200,), checkpoints=8, first_checkpoint=100)
    assert long_cfg.checkpoint_steps(200) == (100, 125, 150, 175, 200)
    short = _reading_records(short_cfg, {FULL_FRAME: [0.3, 0.5, 0.6, 0.7]})
    by_key = {(r["spec"]["variant"], r["spec"]["seed"]): r for r in short}
    long = []
    for spec in long_cfg.runs():
        before = by_key[(spec.variant, spec.seed)]
        before["train"] = {**_train(spec.variant, 100), "loss": [1.0, 0.5, 0.4]}
        rec = _record(spec, {t: 0.5 for t in TASKS}, episodes=40)
        later = [dict(c, step=s) for c, s in zip(before["checkpoints"], (125, 150, 175, 200))]
        rec["checkpoints"] = [{"step": 100, "episodes": before["episodes"]}, *later]
        rec["episodes"] = rec["checkpoints"][-1]["episodes"]
        rec["train"] = {**_train(spec.variant, 200), "loss": [1.0, 0.5, 0.4, 0.3, 0.3, 0.2]}
        long.append(rec)
    # seed 1 of `full` drifted: one episode of its step-100 evaluation and one loss value
    drifted = next(r for r in long if r["spec"]["variant"] == "full" and r["spec"]["seed"] == 1)
    episodes = json.loads(json.dumps(drifted["checkpoints"][0]["episodes"]))
    episodes[TASKS[0]]["success"][0] = not episodes[TASKS[0]]["success"][0]
    drifted["checkpoints"][0]["episodes"] = episodes
    drifted["train"]["loss"][1] = 0.51
    tables = build_tables(long_cfg, short + long)
    check = tables["curves"][0]["continuation"]
    assert check["step"] == 100
    assert check["arms"][FULL_FRAME] == {
        "seeds": [0, 1, 2],
        "same_loss": 3,
        "same_episodes": 3,
        "max_abs_diff": 0.0,
    }
    full = check["arms"]["full"]
    assert (full["seeds"], full["same_loss"], full["same_episodes"]) == ([0, 1, 2], 2, 2)
    assert full["max_abs_diff"] == pytest.approx(1 / 80)  # one of 40 episodes, 2 tasks
    assert "every evaluation episode the same in 2 of 3" in to_markdown(tables)
    # the shorter runs' own curves have nothing to compare with
    assert "continuation" not in build_tables(short_cfg, short)["curves"][0]
