"""Evaluation is a deterministic function of the policy and the seeds."""

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("metaworld")

from frameskip_metaworld.config import EvalSpec  # noqa: E402
from frameskip_metaworld.evaluate import EnvPool, evaluate_task  # noqa: E402
from frameskip_metaworld.policy import FlowPolicy  # noqa: E402
from frameskip_metaworld.sim import ACTION_DIM, STATE_DIM  # noqa: E402


def test_same_seed_same_result_whatever_the_grouping():
    torch.manual_seed(0)
    pol = FlowPolicy(STATE_DIM, ACTION_DIM, 1, chunk=4, hidden=32, layers=1).eval()
    spec = EvalSpec(episodes=3, seed=1000, horizon=12, execute=2, n_envs=3)
    pool = EnvPool()
    a = evaluate_task(pol, "pick-place-v3", 0, spec, flow_steps=2, pool=pool)
    b = evaluate_task(pol, "pick-place-v3", 0, spec, flow_steps=2, pool=pool)
    c = evaluate_task(
        pol, "pick-place-v3", 0, dataclasses.replace(spec, n_envs=1), flow_steps=2, pool=pool
    )
    assert a["seeds"] == [1000, 1001, 1002]
    for key in ("success", "steps"):
        assert a[key] == b[key] == c[key]

    # the trajectory itself is bitwise identical: episode 1001's final state, run in
    # env 1 beside episode 1000 or in env 0 beside episode 1002
    pair = dataclasses.replace(spec, episodes=2, n_envs=2)
    evaluate_task(pol, "pick-place-v3", 0, pair, flow_steps=2, pool=pool)
    second = pool.get("pick-place-v3", 2)[1]._get_obs().copy()
    evaluate_task(
        pol, "pick-place-v3", 0, dataclasses.replace(pair, seed=1001), flow_steps=2, pool=pool
    )
    first = pool.get("pick-place-v3", 2)[0]._get_obs().copy()
    np.testing.assert_array_equal(first, second)
    pool.close()
