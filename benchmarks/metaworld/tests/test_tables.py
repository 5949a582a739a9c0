"""Table shapes, 95% intervals and the retention analysis, on synthetic run records."""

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
    assert header.count("|") == len(TASKS) + 4


def test_missing_and_stale_runs_are_reported():
    cfg = _cfg()
    records = _records(cfg)[1:]
    stale = {r["run_id"]: "other" for r in records[:3]}
    tables = build_tables(cfg, records, digests=stale)
    missing = [m for row in tables["table5"][0]["rows"] for m in row["missing"]]
    assert len(missing) == 4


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
