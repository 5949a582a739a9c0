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


PHYSICS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart", "time")


def physics_state(env) -> dict:
    from frameskip_metaworld.sim import model_arrays

    state = {f"data.{f}": np.array(getattr(env.data, f)).copy() for f in PHYSICS}
    state.update({f"model.{k}": v for k, v in model_arrays(env.model).items()})
    return state


@pytest.mark.parametrize("task", ["pick-place-v3", "assembly-v3"])
def test_reset_carries_nothing_of_the_previous_episode(task):
    """After an episode that moved the hand, the object and the goal, a reset to seed s
    leaves every physics array and every model array exactly as a fresh environment's
    reset to s does, and the same actions then give the same trajectory bit for bit."""
    fresh, used = make_env(task), make_env(task)
    used.max_path_length = fresh.max_path_length = 10**9
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (40, 4))
    for seed in (3, 11):  # a history of other variants, pushed around
        reset_variant(used, seed)
        for a in actions:
            used.step(a)
    reset_variant(used, 5)
    reset_variant(fresh, 5)
    a_state, b_state = physics_state(used), physics_state(fresh)
    assert a_state.keys() == b_state.keys()
    for key in a_state:
        np.testing.assert_array_equal(a_state[key], b_state[key], err_msg=key)
    for a in actions[::-1]:
        obs_used, *_ = used.step(a)
        obs_fresh, *_ = fresh.step(a)
    np.testing.assert_array_equal(obs_used, obs_fresh)
