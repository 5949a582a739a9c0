"""Training: the learning-rate schedules and evaluation at checkpoints inside one run."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from frameskip_metaworld.config import TrainSpec  # noqa: E402
from frameskip_metaworld.train import lr_factor, train_policy  # noqa: E402

from frameskip import Cache, preset  # noqa: E402
from frameskip.sources import MemorySource  # noqa: E402
from frameskip.training import RatioSchedule  # noqa: E402


def test_lr_schedules():
    cosine = TrainSpec()
    assert lr_factor(0, 100, cosine) == pytest.approx(1.0)
    assert lr_factor(100, 100, cosine) == pytest.approx(0.1)
    constant = TrainSpec(lr_schedule="constant", lr_warmup=10)
    assert lr_factor(0, 100, constant) == pytest.approx(0.1)
    assert lr_factor(9, 100, constant) == 1.0
    # after warmup the factor does not depend on the step or the budget
    assert {lr_factor(k, n, constant) for k in (10, 50, 99) for n in (100, 5000)} == {1.0}
    assert lr_factor(0, 100, TrainSpec(lr_schedule="constant")) == 1.0


def _setup(tmp_path):
    from frameskip_metaworld.data import DemoArrays

    rng = np.random.default_rng(0)
    lengths = np.array([40, 30, 50])
    n = int(lengths.sum())
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    actions = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
    arrays = DemoArrays(
        states=rng.normal(size=(n, 6)).astype(np.float32),
        actions=actions,
        task_ids=np.zeros(n, dtype=np.int64),
        episode_ids=np.arange(3, dtype=np.int64),
        starts=starts,
        lengths=lengths,
        tasks=("a",),
    )
    source = MemorySource([actions[s : s + t] for s, t in zip(starts, lengths)])
    cache = Cache.build(source, config=preset("avi"), ratios=[0.2, 1.0], out=tmp_path / "c")
    return arrays, cache


def test_checkpoint_evaluation_does_not_change_the_run(tmp_path):
    torch.set_num_threads(1)
    arrays, cache = _setup(tmp_path)
    spec = TrainSpec(batch_size=16, hidden=16, layers=1, chunk=4, lr_schedule="constant")
    schedule = RatioSchedule(warmup_steps=5, pruned_ratio=0.2)
    seen = []

    def probe(step, policy):
        assert not policy.training
        with torch.no_grad():  # an evaluation-like forward pass with its own generator
            noise = torch.randn(2, 4, 4, generator=torch.Generator().manual_seed(step))
            policy.sample(torch.zeros(2, 6), torch.zeros(2, dtype=torch.int64), noise, steps=2)
        seen.append(step)

    a, log_a = train_policy(
        arrays,
        cache,
        schedule,
        spec,
        steps=30,
        seed=1,
        checkpoints=(10, 20, 30),
        on_checkpoint=probe,
    )
    b, log_b = train_policy(arrays, cache, schedule, spec, steps=30, seed=1)
    assert seen == [10, 20, 30]
    assert log_a.loss == log_b.loss
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


def test_a_longer_budget_with_the_same_warmup_continues_the_shorter_run(tmp_path):
    """What the converged study's extension relies on: with a constant learning rate and a
    fixed warmup, the first N steps of a 2N-step run are the N-step run, bit for bit."""
    torch.set_num_threads(1)
    arrays, cache = _setup(tmp_path)
    spec = TrainSpec(
        batch_size=16, hidden=16, layers=1, chunk=4, lr_schedule="constant", lr_warmup=5
    )
    schedule = RatioSchedule(warmup_steps=5, pruned_ratio=0.2)
    at_50 = {}  # one loss block (LOSS_EVERY) each

    def keep(step, policy):
        at_50.update({k: v.clone() for k, v in policy.state_dict().items()})

    short, log_short = train_policy(arrays, cache, schedule, spec, steps=50, seed=3)
    long, log_long = train_policy(
        arrays, cache, schedule, spec, steps=100, seed=3, checkpoints=(50,), on_checkpoint=keep
    )
    assert log_long.steps == 100 and log_long.loss[:1] == log_short.loss
    for name, value in short.state_dict().items():
        torch.testing.assert_close(at_50[name], value, rtol=0, atol=0)
    assert any(not torch.equal(at_50[k], v) for k, v in long.state_dict().items())
