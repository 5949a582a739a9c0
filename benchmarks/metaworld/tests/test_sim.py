"""Task variants are a fixed function of the seed; demo and evaluation seeds differ."""

import numpy as np
import pytest

pytest.importorskip("metaworld")

from frameskip_metaworld.sim import STATE_DIM, make_env, reset_variant  # noqa: E402


@pytest.fixture(scope="module")
def envs():
    return make_env("pick-place-v3"), make_env("pick-place-v3")


def test_variant_is_a_function_of_the_seed(envs):
    a, b = envs
    first = reset_variant(a, 7)
    reset_variant(a, 3)  # history does not matter
    assert first.shape == (STATE_DIM,)
    np.testing.assert_array_equal(reset_variant(a, 7), first)
    np.testing.assert_array_equal(reset_variant(b, 7), first)
    assert not np.allclose(reset_variant(a, 8), first)


def test_goal_is_visible_and_demo_seeds_differ_from_eval_seeds(envs):
    env = envs[0]
    demo = {tuple(np.round(reset_variant(env, s)[-3:], 6)) for s in range(10)}
    evals = {tuple(np.round(reset_variant(env, 1000 + s)[-3:], 6)) for s in range(10)}
    assert len(demo) == 10 and len(evals) == 10 and not demo & evals
    assert all(any(g) for g in demo)  # the goal is in the observation, not zeros
