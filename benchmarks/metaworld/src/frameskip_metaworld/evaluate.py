"""Closed-loop success rate of a policy on seeded Meta-World episodes.

Episode ``j`` of a task resets the environment to variant ``seed + j`` (disjoint from the
demonstrations' seeds 0, 1, ...) and draws the policy's flow noise from a generator
seeded with the same number, so an evaluation is a deterministic function of the policy
and the seeds. Episodes run ``n_envs`` at a time in lockstep; the policy is always called
on ``n_envs`` rows and the episode of seed ``s`` always sits in row ``s % n_envs`` (CPU
matrix kernels may round a row differently depending on its position in the batch), and
every reset restores the physics to its as-built state, so an episode's result is the same
bit for bit whichever episodes share its group or ran before it in the same environment
(changing ``n_envs`` itself may change float rounding in the batched calls). The policy
predicts a chunk of H actions from the current state and the first ``execute`` of them
are executed before it re-plans (as in training, where chunks start at every frame). An
episode succeeds as soon as ``info["success"]`` holds (Meta-World's convention) and fails
after the task's horizon: 1.5x the longest demonstration's steps to success by default,
capped at 200 (:func:`task_horizons`), so a failing episode does not cost more
simulation than needed.

Every episode also records ``first_move``: the step of the first executed command whose
xyz norm exceeds :data:`MOVE_THRESHOLD` (the horizon if the hand never moves), which is
how long a policy trained on idle-heavy data waits before it starts.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from frameskip_metaworld.config import EvalSpec
from frameskip_metaworld.sim import close_env, make_env, render_upright, reset_variant

logger = logging.getLogger(__name__)

MOVE_THRESHOLD = 0.1
"""An executed command moves the hand when its xyz norm exceeds this (a tenth of the
action bound)."""


def task_horizons(spec: EvalSpec, episodes: Sequence[dict]) -> dict[str, int]:
    """Per task: ``min(horizon, ceil(horizon_factor * L))``, L the longest demonstration's
    steps to success (``collection.json`` episodes); ``horizon`` when the factor is 0."""
    longest: dict[str, int] = {}
    for ep in episodes:
        steps = int(ep["success_step"]) + 1
        longest[ep["task"]] = max(longest.get(ep["task"], 0), steps)
    if spec.horizon_factor <= 0:
        return {task: spec.horizon for task in longest}
    return {
        task: min(spec.horizon, math.ceil(spec.horizon_factor * n)) for task, n in longest.items()
    }


class EnvPool:
    """Environments per task, created once and reused (construction costs ~0.4 s each).

    ``image_size > 0`` gives environments with an offscreen camera (``camera``), for the
    image-conditioned policy."""

    def __init__(self, image_size: int = 0, camera: str = "corner2") -> None:
        self._envs: dict[str, list] = {}
        self.image_size, self.camera = int(image_size), camera

    def get(self, task: str, n: int) -> list:
        envs = self._envs.setdefault(task, [])
        while len(envs) < n:
            if self.image_size:
                env = make_env(task, render=True, image_size=self.image_size, camera=self.camera)
            else:
                env = make_env(task)
            env.max_path_length = 10**9
            envs.append(env)
        return envs[:n]

    def close(self) -> None:
        for envs in self._envs.values():
            for env in envs:
                close_env(env)
        self._envs.clear()


def _note_first_move(first_move: np.ndarray, j: int, t: int, command, horizon: int) -> None:
    """Record step ``t`` as episode ``j``'s first move if none was and ``command`` moves."""
    if first_move[j] == horizon and np.linalg.norm(command[:3]) > MOVE_THRESHOLD:
        first_move[j] = t


def evaluate_task(
    policy,
    task: str,
    task_id: int,
    spec: EvalSpec,
    *,
    flow_steps: int,
    pool: EnvPool | None = None,
    horizon: int | None = None,
) -> dict:
    """Run ``spec.episodes`` episodes of ``task`` for at most ``horizon`` steps each (default
    ``spec.horizon``); returns ``{"success": [bool] (episodes,), "steps": [int] (steps to
    success or the horizon), "first_move": [int] (steps before the first moving command,
    the horizon if none), "seeds": [int], "horizon": int, "seconds": float}``."""
    import torch

    own_pool = pool is None
    image_size = int(getattr(policy, "image_size", 0))
    pool = pool or EnvPool(image_size)
    if image_size and pool.image_size != image_size:
        raise ValueError(
            f"the image policy needs {image_size} px cameras, the pool has {pool.image_size}"
        )
    start = time.perf_counter()
    horizon = int(spec.horizon if horizon is None else horizon)
    seeds = [spec.seed + j for j in range(spec.episodes)]
    success = np.zeros(spec.episodes, dtype=bool)
    steps = np.full(spec.episodes, horizon, dtype=np.int64)
    first_move = np.full(spec.episodes, horizon, dtype=np.int64)
    chunk = policy.chunk
    execute = min(spec.execute, chunk)
    try:
        for lo in range(0, spec.episodes, spec.n_envs):
            group = list(range(lo, min(lo + spec.n_envs, spec.episodes)))
            envs = pool.get(task, len(group))
            obs = np.stack([reset_variant(env, seeds[j]) for env, j in zip(envs, group)])
            gens = [torch.Generator().manual_seed(int(seeds[j])) for j in group]
            rows = [int(seeds[j]) % spec.n_envs for j in group]  # distinct: seeds consecutive
            active = np.ones(len(group), dtype=bool)
            plan = np.zeros((len(group), execute, policy.action_dim), dtype=np.float32)
            for t in range(horizon):
                live = np.flatnonzero(active)
                if live.size == 0:
                    break
                if t % execute == 0:
                    # Always a batch of n_envs rows (finished and missing episodes padded), the
                    # episode in its seed's row, so its rounding does not depend on neighbours.
                    noise = torch.zeros(spec.n_envs, chunk, policy.action_dim)
                    state = torch.zeros(spec.n_envs, obs.shape[1])
                    for i in live:
                        noise[rows[i]] = torch.randn(chunk, policy.action_dim, generator=gens[i])
                        state[rows[i]] = torch.as_tensor(obs[i], dtype=torch.float32)
                    task_ids = torch.full((spec.n_envs,), int(task_id), dtype=torch.int64)
                    image = None
                    if image_size:
                        image = torch.zeros(
                            spec.n_envs, image_size, image_size, 3, dtype=torch.uint8
                        )
                        for i in live:
                            image[rows[i]] = torch.from_numpy(render_upright(envs[i]))
                    acts = policy.sample(
                        state, task_ids, noise, steps=flow_steps, image=image
                    ).numpy()
                    plan[live] = acts[[rows[i] for i in live], :execute]
                for i in live:
                    command = plan[i, t % execute]
                    _note_first_move(first_move, group[i], t, command, horizon)
                    o, _, _, _, info = envs[i].step(command)
                    obs[i] = o
                    if info["success"]:
                        active[i] = False
                        success[group[i]] = True
                        steps[group[i]] = t + 1
    finally:
        if own_pool:
            pool.close()
    return {
        "success": success.tolist(),
        "steps": steps.tolist(),
        "first_move": first_move.tolist(),
        "seeds": seeds,
        "horizon": horizon,
        "seconds": time.perf_counter() - start,
    }


def evaluate(
    policy,
    tasks: Sequence[str],
    spec: EvalSpec,
    *,
    flow_steps: int,
    pool: EnvPool | None = None,
    horizons: dict[str, int] | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, dict]:
    """:func:`evaluate_task` for every task (task id = position in ``tasks``; ``horizons``
    per task, default ``spec.horizon``)."""
    out = {}
    horizons = horizons or {}
    for task_id, task in enumerate(tasks):
        out[task] = evaluate_task(
            policy,
            task,
            task_id,
            spec,
            flow_steps=flow_steps,
            pool=pool,
            horizon=horizons.get(task),
        )
        rate = float(np.mean(out[task]["success"]))
        logger.debug("%s: success %.2f in %.1fs", task, rate, out[task]["seconds"])
        if progress:
            progress(task)
    return out
