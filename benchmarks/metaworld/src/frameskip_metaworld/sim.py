"""Meta-World environments with a seeded task variant, rendering and the scripted experts.

On metaworld 3.1.1 ``env.reset(seed=k)`` does not select the variant (object and goal
positions): MT1 holds 50 fixed variants and draws one from its own random state. Here the
variant is drawn at every reset from the environment's generator, re-seeded with the
episode's seed (:func:`reset_variant`), so variant ``k`` is a fixed function of ``k`` and
demonstration seeds (0, 1, ...) and evaluation seeds (1000, ...) give disjoint variants
from a continuous distribution rather than 50 shared ones.

Observations are Meta-World's 39-D vector (goal visible, as in the MT benchmarks); actions
are 4-D in [-1, 1]: hand-target xyz delta and the gripper effort.
"""

from __future__ import annotations

import logging
import os
import pickle
from typing import Any

import numpy as np

logger = logging.getLogger(__name__)

STATE_NAMES: tuple[str, ...] = (
    *("hand_x", "hand_y", "hand_z", "gripper_open"),
    *("obj1_x", "obj1_y", "obj1_z", "obj1_qw", "obj1_qx", "obj1_qy", "obj1_qz"),
    *("obj2_x", "obj2_y", "obj2_z", "obj2_qw", "obj2_qx", "obj2_qy", "obj2_qz"),
    *(f"prev_{i}" for i in range(18)),
    *("goal_x", "goal_y", "goal_z"),
)
"""Names of the 39 observation dims (current frame, previous frame, goal)."""
ACTION_NAMES: tuple[str, ...] = ("dx", "dy", "dz", "gripper")
"""Action dims; the gripper dim is found by name when the dataset is scored."""
STATE_DIM = len(STATE_NAMES)
ACTION_DIM = len(ACTION_NAMES)

TASK_TEXT: dict[str, str] = {
    "pick-place-v3": "pick up the puck and place it at the goal",
    "assembly-v3": "pick up the nut and fit it onto the peg",
    "shelf-place-v3": "pick up the block and place it on the shelf",
    "bin-picking-v3": "pick up the cube and move it into the other bin",
    "basketball-v3": "pick up the ball and drop it into the basket",
    "pick-out-of-hole-v3": "pick the peg out of the hole",
    "hammer-v3": "pick up the hammer and hit the nail",
    "disassemble-v3": "pick the nut off the peg",
    "button-press-v3": "press the button",
    "drawer-open-v3": "open the drawer",
    "peg-insert-side-v3": "insert the peg into the side hole",
}


def task_text(name: str) -> str:
    """Language instruction of a task (the dataset's task string)."""
    return TASK_TEXT.get(name, name.removesuffix("-v3").replace("-", " "))


def ensure_gl_backend() -> None:
    """Default ``MUJOCO_GL`` to ``egl`` (headless) unless the user chose one."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def make_env(
    name: str, *, render: bool = False, image_size: int = 64, camera: str = "corner2"
) -> Any:
    """A Meta-World v3 environment whose variant is drawn at every reset from its seed.

    Args:
        name: environment name, e.g. ``pick-place-v3``.
        render: create an offscreen renderer (``image_size`` square, camera ``camera``)
            with anti-aliasing and shadows off (about 6x faster on a CPU).
    """
    import warnings

    if render:
        ensure_gl_backend()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS, ML1_ARGS_KWARGS
        from metaworld.types import Task

    if name not in ALL_V3_ENVIRONMENTS:
        raise ValueError(f"unknown Meta-World task {name!r}")
    cls = ALL_V3_ENVIRONMENTS[name]
    kwargs: dict = {}
    if render:
        kwargs = dict(render_mode="rgb_array", camera_name=camera, width=image_size)
        kwargs["height"] = image_size
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = cls(**kwargs)
    task_kwargs = dict(ML1_ARGS_KWARGS.get(name, {"kwargs": {}})["kwargs"])
    task_kwargs.pop("task_id", None)
    initial_rand_vec = np.zeros(env._random_reset_space.low.size)  # replaced at every reset
    data = dict(task_kwargs, env_cls=cls, rand_vec=initial_rand_vec, partially_observable=False)
    env.set_task(Task(env_name=name, data=pickle.dumps(data)))
    env._freeze_rand_vec = False  # draw a variant at each reset ...
    env.seeded_rand_vec = True  # ... from env.np_random, which reset_variant seeds
    if render:
        env.model.vis.quality.offsamples = 0
        env.model.light_castshadow[:] = 0
    env._frameskip_pristine_model = model_arrays(env.model)
    return env


def model_arrays(model: Any) -> dict[str, np.ndarray]:
    """Copies of every writable numeric array of a ``mujoco.MjModel`` (positions, sizes,
    colours, ... that a task's reset may change)."""
    out = {}
    for name in dir(model):
        if name.startswith("_"):
            continue
        try:
            value = getattr(model, name)
        except Exception:  # noqa: BLE001 - some attributes raise on access
            continue
        if isinstance(value, np.ndarray) and value.flags.writeable and value.dtype.kind in "fiub":
            out[name] = value.copy()
    return out


def restore_physics(env: Any) -> None:
    """Put the simulator back to the state it was built in: ``mj_resetData`` (positions,
    velocities, mocap targets, warm-start accelerations, time) and every model array a
    previous reset may have changed (goal sites, object bodies), so that nothing of an
    earlier episode reaches the next one."""
    import mujoco

    pristine = getattr(env, "_frameskip_pristine_model", None)
    if pristine is not None:
        for name, value in pristine.items():
            np.copyto(getattr(env.model, name), value)
    mujoco.mj_resetData(env.model, env.data)
    mujoco.mj_forward(env.model, env.data)


def reset_variant(env: Any, seed: int) -> np.ndarray:
    """Reset ``env`` to the variant of ``seed``; returns the (39,) float64 observation.

    The physics is first restored to its as-built state (:func:`restore_physics`): Meta-World's
    own reset runs its task's reset once from the *previous* episode's final state before
    resetting the data, so without it an episode could depend, in its last bits, on which
    episode ran before it in the same environment. With it, the episode is a function of
    ``seed`` alone."""
    restore_physics(env)
    env.seed(int(seed))
    obs, _ = env.reset()
    return np.asarray(obs, dtype=np.float64)


def render_upright(env: Any) -> np.ndarray:
    """The camera image (H, W, 3) uint8, upright (Meta-World's corner cameras render
    upside down)."""
    return np.ascontiguousarray(env.render()[::-1, ::-1])


def expert(name: str) -> Any:
    """Meta-World's scripted expert for ``name`` (``get_action(obs) -> (4,)``)."""
    from metaworld.policies import ENV_POLICY_MAP

    return ENV_POLICY_MAP[name]()


class _ModelNames:
    """``model.geom_name2id`` (an older MuJoCo binding's API some v3 tasks still call)."""

    def __init__(self, model: Any) -> None:
        self._model = model

    def geom_name2id(self, name: str) -> int:
        import mujoco

        return int(mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_GEOM, name))


class _EnvNames:
    def __init__(self, env: Any) -> None:
        self.model = _ModelNames(env.model)
        self.data = env.data


def touching(env: Any) -> bool:
    """Whether the finger pads touch the task's main object (simulator contacts)."""
    geom = getattr(env, "_frameskip_main_geom", None)
    if geom is None:
        try:
            geom = int(env._get_id_main_object())
        except AttributeError:
            geom = int(type(env)._get_id_main_object(_EnvNames(env)))
        env._frameskip_main_geom = geom
    return bool(env.touching_object(geom))


def close_env(env: Any) -> None:
    """Free the renderer now (its finaliser fails noisily at interpreter exit)."""
    try:
        env.close()
    except Exception:  # noqa: BLE001 - best effort
        logger.debug("closing the environment failed", exc_info=True)
