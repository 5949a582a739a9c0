import pytest
from frameskip_metaworld.config import FULL_FRAME, VARIANTS, BenchConfig, RunSpec, get_config


def test_default_plan_covers_the_tables_once():
    cfg = get_config("default")
    runs = cfg.runs()
    ids = [r.run_id for r in runs]
    assert len(ids) == len(set(ids))
    table5 = sum(len(cfg.variants) * len(cfg.seeds_for(b)) for b in cfg.budgets)
    extra_sweep = sum(1 for r in cfg.sweep_ratios if r not in (cfg.pruned_ratio, 1.0))
    assert len(runs) == table5 + sum(extra_sweep * len(cfg.seeds_for(b)) for b in cfg.sweep_budgets)
    assert set(cfg.variants) == set(VARIANTS)
    assert len(cfg.collect.tasks) >= 4 and cfg.eval.episodes >= 50
    assert min(len(cfg.seeds_for(b)) for b in cfg.budgets) >= 3


def test_seeds_per_budget():
    cfg = BenchConfig(budgets=(100, 400), seeds=(0, 1, 2, 3), seeds_per_budget=((400, 2),))
    assert cfg.seeds_for(100) == (0, 1, 2, 3) and cfg.seeds_for(400) == (0, 1)
    assert {r.seed for r in cfg.runs() if r.steps == 400} == {0, 1}


def test_ratio_one_is_the_full_frame_run():
    a = RunSpec.make("full", 1.0, 200, 1000, 3)
    b = RunSpec.make(FULL_FRAME, 0.2, 200, 1000, 3)
    assert a == b and a.variant == FULL_FRAME and a.warmup == 0
    with pytest.raises(ValueError):
        RunSpec("full-frame", 0.2, 0, 10, 0)
    with pytest.raises(ValueError):
        RunSpec("nope", 0.2, 0, 10, 0)


def test_smoke_is_small():
    cfg = get_config("smoke")
    assert len(cfg.collect.tasks) == 1 and cfg.eval.episodes <= 10
    assert max(cfg.budgets) <= 500 and len(cfg.runs()) <= 12


def test_validation():
    with pytest.raises(ValueError, match="cache_ratios"):
        BenchConfig(sweep_ratios=(0.15, 1.0))
    with pytest.raises(ValueError):
        get_config("huge")
    assert BenchConfig(warmup_fraction=0.25).warmup_steps(1000) == 250
