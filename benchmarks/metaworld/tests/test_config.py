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


def test_variants_are_presets_with_overrides():
    from frameskip_metaworld.config import parse_variant, variant_slug

    assert parse_variant("full+gap8") == ("full", {"pruning": {"max_gap": 8}})
    assert parse_variant("full+kmin10") == ("full", {"pruning": {"k_min": 10}})
    assert parse_variant("avi+vac+tpi") == ("avi+vac+tpi", {})  # longest preset wins
    assert parse_variant("avi+tpi+pruning.k_min=3+importance.alpha=0.5") == (
        "avi+tpi",
        {"pruning": {"k_min": 3}, "importance": {"alpha": 0.5}},
    )
    assert parse_variant(FULL_FRAME) == ("full", {})
    with pytest.raises(ValueError, match="cannot read 'zzz'"):
        parse_variant("full+zzz")
    with pytest.raises(ValueError, match="must start with a preset"):
        parse_variant("nope+gap8")
    with pytest.raises(ValueError, match="max_gap"):
        parse_variant("full+gap0")  # the library's own validation
    with pytest.raises(ValueError):
        parse_variant("full+pruning.no_such_key=1")
    assert variant_slug("full+gap8") == "full_gap8"
    assert RunSpec.make("full+gap8", 0.2, 10, 100, 1).run_id == "full_gap8-r0.2-w10-s100-seed1"


def test_each_variant_gets_its_own_cache_and_scoring_config():
    from frameskip_metaworld.runner import cache_name, frameskip_config

    cfg = BenchConfig()
    names = {v: cache_name(v, 3) for v in ("full", "full+gap8", "full+kmin10", "random")}
    assert len(set(names.values())) == 4
    assert names["random"] == "random-seed3" and cache_name("random+gap4", 3) == "random_gap4-seed3"
    gap = frameskip_config("full+gap8", cfg)
    assert gap.pruning.max_gap == 8 and gap.importance.tpi_prior == "gmm"
    assert gap.hash() != frameskip_config("full", cfg).hash()
    assert frameskip_config("random+gap4", cfg, seed=5).pruning.seed == 5


def test_demonstration_and_evaluation_seeds_must_not_overlap():
    from frameskip_metaworld.config import CollectSpec, EvalSpec

    with pytest.raises(ValueError, match="overlap the demonstration seeds"):
        BenchConfig(collect=CollectSpec(demos_per_task=200))  # attempts reach seed 1000
    with pytest.raises(ValueError, match="overlap"):
        BenchConfig(eval=EvalSpec(seed=50))
    BenchConfig(collect=CollectSpec(demos_per_task=200), eval=EvalSpec(seed=5000))
    for name in ("rich", "limited", "image"):
        cfg = get_config(name)
        assert cfg.eval.seed >= cfg.collect.seed_range.stop


def test_checkpoints_and_video_need():
    cfg = get_config("rich")
    assert cfg.checkpoint_steps(1500) == (500, 1000, 1500)
    assert BenchConfig(checkpoints=1).checkpoint_steps(1000) == (1000,)
    assert not cfg.needs_video() and cfg.collect_spec().video is False
    assert get_config("smoke").needs_video()  # avi+vac from pixels
    assert get_config("image").needs_video() and get_config("image").collect_spec().video
    assert not get_config("smoke").replace(vac=None).needs_video()
    with pytest.raises(ValueError, match="image policy needs the video"):
        from frameskip_metaworld.config import TrainSpec

        BenchConfig(
            collect=get_config("smoke").collect.__class__(video=False),
            train=TrainSpec(policy="image"),
        )


def test_study_configs_are_the_issue_regimes():
    rich, limited = get_config("rich"), get_config("limited")
    assert len(rich.collect.tasks) == 4 and rich.collect.demos_per_task >= 200
    assert rich.collect.regime == "teleop-like" and rich.collect.slow_rate > 0
    assert len(rich.seeds) >= 8 and rich.workers == 1
    assert set(rich.variants) >= {FULL_FRAME, "random", "avi+tpi", "full", "full+gap8"}
    assert rich.train.lr_schedule == "constant" and rich.checkpoints >= 3
    # D2 differs from D1 only in the number of demonstrations
    assert limited.collect.demos_per_task == 6
    assert limited.replace(name="rich", collect=rich.collect) == rich


def test_command_line_knobs_reach_the_configuration():
    from frameskip_metaworld.cli import configure

    cfg = configure(
        "smoke",
        warmup_fraction=0.3,
        pruned_ratio=0.3,
        pruned_batches=3,
        full_batches=2,
        batch_size=32,
        lr=5e-4,
        lr_schedule="constant",
        lr_warmup=10,
        checkpoints=3,
        pause_len=(2, 4),
        slow_rate=1.0,
        slow_speed=(0.2, 0.4),
        jitter_rate=0.5,
        variants=("full-frame", "full+gap8"),
        collect_workers=2,
        horizon=77,
        eval_seed=5000,
        vac="none",
    )
    assert (cfg.warmup_fraction, cfg.pruned_ratio) == (0.3, 0.3)
    assert (cfg.pruned_batches, cfg.full_batches, cfg.checkpoints) == (3, 2, 3)
    assert (cfg.train.batch_size, cfg.train.lr, cfg.train.lr_schedule) == (32, 5e-4, "constant")
    assert cfg.train.lr_warmup == 10 and cfg.collect_workers == 2
    assert cfg.collect.pause_len == (2, 4) and cfg.collect.slow_speed == (0.2, 0.4)
    assert cfg.collect.slow_rate == 1.0 and cfg.collect.jitter_rate == 0.5
    assert cfg.eval.horizon == 77 and cfg.eval.horizon_factor == 0 and cfg.eval.seed == 5000
    assert cfg.vac is None and cfg.variants == ("full-frame", "full+gap8")


def test_run_help_lists_every_knob():
    from click.testing import CliRunner
    from frameskip_metaworld.cli import bench

    out = CliRunner().invoke(bench, ["run", "--help"], terminal_width=200).output
    for opt in (
        "--warmup-fraction", "--pruned-ratio", "--pruned-batches", "--full-batches",
        "--batch-size", "--lr", "--lr-schedule", "--checkpoints", "--pause-len",
        "--slow-rate", "--jitter-rate", "--collect-workers", "--policy", "--variants",
    ):  # fmt: skip
        assert opt in out, opt
    bad = CliRunner().invoke(bench, ["run", "--config", "smoke", "--pause-len", "x"])
    assert bad.exit_code == 2 and "MIN-MAX" in bad.output
    bad = CliRunner().invoke(bench, ["run", "--config", "smoke", "--variants", "full+zzz"])
    assert bad.exit_code == 1 and "cannot read 'zzz'" in bad.output


def test_state_and_image_runs_have_their_own_result_files():
    import dataclasses

    from frameskip_metaworld.config import get_config
    from frameskip_metaworld.runner import run_file_name

    state = get_config("smoke")
    image = dataclasses.replace(
        state,
        train=dataclasses.replace(state.train, policy="image"),
        collect=dataclasses.replace(state.collect, video=True),
    )
    spec = state.runs()[0]
    assert run_file_name(spec, state) == f"{spec.run_id}.json"  # unchanged for state runs
    assert run_file_name(spec, image) == f"{spec.run_id}-image.json"


def test_the_long_study_continues_the_converged_runs():
    conv, long = get_config("converged"), get_config("converged-long")
    assert long.collect_key() == conv.collect_key()  # the same collection
    assert conv.reading and long.reading
    # the converged runs keep their identity (results made before these settings exist)
    assert "first_checkpoint" not in conv.result_key()
    assert conv.warmup_steps(12_000) == 600 and conv.checkpoint_steps(12_000) == (
        3000,
        6000,
        9000,
        12000,
    )
    assert long.warmup_steps(24_000) == 600  # kept, not 5% of the longer budget
    assert long.warmup_steps(24_000, fraction=0.1) == 2400  # an explicit share still works
    assert long.checkpoint_steps(24_000) == (12000, 15000, 18000, 21000, 24000)
    assert long.result_key()["first_checkpoint"] == 12_000
    assert {k: v for k, v in long.result_key().items() if k != "first_checkpoint"} == {
        **conv.result_key(),
        "checkpoints": 8,
    }
    ids = {s.run_id for s in long.runs()}
    assert "full-r0.2-w600-s24000-seed15" in ids and "full-frame-r1-w0-s24000-seed0" in ids
    assert len(ids) == 80
    with pytest.raises(ValueError, match="warmup must be in"):
        conv.replace(warmup=12_000)
    with pytest.raises(ValueError, match="first_checkpoint must be in"):
        conv.replace(first_checkpoint=12_001)
