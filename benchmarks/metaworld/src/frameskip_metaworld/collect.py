"""Record Meta-World scripted-expert demonstrations into a LeRobot v3.0 dataset.

For each task, demonstration ``k`` tries variant seeds ``seed + k, ...`` until
``demos_per_task`` attempts succeed (failed attempts are counted and dropped). An attempt:

* executes the expert's action with Gaussian noise on xyz (``noise``; the gripper stays
  clean) while recording the *clean* action clipped to the action space;
* optionally inserts teleoperation-like pauses (``pause_rate`` per 80 steps, seeded): the
  hand holds still with the gripper command held, recorded as such;
* ends ``tail`` steps after the first success, the tail being a scripted release: the
  gripper opens for 3 steps, then the hand retreats upward with the gripper open.

Each attempt is first simulated without rendering; only successful ones are replayed
(deterministically, same seed) with the camera on. Written under ``out``:

* ``dataset/``: LeRobot v3.0 (``observation.state`` (39,), ``action`` (4,) named
  ``dx, dy, dz, gripper``, ``observation.images.<camera>`` video, task text);
* ``stages.yaml``: stage annotations (grasp, release, success) of a ``annotate_fraction``
  subset of episodes, in :mod:`frameskip.annotations`' format (for the GMM prior);
* ``collection.json``: the spec, per-episode seeds, lengths, stage events of *every*
  episode, pauses, success counts and timings.

Stage events are read from the simulator at every step: ``grasp`` is the first frame where
``info["grasp_success"]`` holds (the object is held and lifted), else the first frame where
the finger pads touch the object (simulator contacts) while the gripper command is closed
(above halfway from its initial value to its maximum), else the command's closing edge;
``release`` is the first frame after the grasp where the gripper command is open and the
pads no longer touch the object, else the opening command; ``success`` is the first frame
after which ``info["success"]`` holds. The per-step signals are kept in ``signals.npz``
(``<key>_<episode>``: success, grasp_info, touching) so events can be re-derived;
:func:`refresh_events` recomputes them by replaying the seeds when that file is missing.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import shutil
import time
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from frameskip.fileio import write_json_atomic
from frameskip_metaworld.config import CollectSpec, digest
from frameskip_metaworld.sim import (
    ACTION_NAMES,
    STATE_NAMES,
    close_env,
    expert,
    make_env,
    render_upright,
    reset_variant,
    task_text,
)
from frameskip_metaworld.sim import touching as sim_touching

logger = logging.getLogger(__name__)

COLLECTION_FILE = "collection.json"
SIGNALS_FILE = "signals.npz"
SIGNALS = ("success", "grasp_info", "touching")
DATASET_DIR = "dataset"
ANNOTATIONS_FILE = "stages.yaml"
REPO_ID = "frameskip/metaworld_bench"
STEPS_PER_SECOND = 80  # Meta-World: 5 MuJoCo steps of 2.5 ms per env step
RELEASE_OPEN_STEPS = 3
RETREAT_DZ = 0.5


def camera_key(camera: str) -> str:
    return f"observation.images.{camera}"


@dataclass
class Demo:
    """One recorded attempt.

    Attributes:
        states: (T, 39) float32 observations before each action.
        actions: (T, 4) float32 clean actions, clipped to [-1, 1].
        images: (T, H, W, 3) uint8 frames before each action, or None (not rendered).
        success: (T,) bool, ``info["success"]`` after each action.
        grasp_info: (T,) bool, ``info["grasp_success"]`` after each action.
        touching: (T,) bool, finger pads touching the main object after each action.
        success_step: first frame whose action led to success, or None (failed).
        pauses: (start frame, length) of inserted pauses.
    """

    task: str
    seed: int
    states: np.ndarray
    actions: np.ndarray
    images: np.ndarray | None
    success: np.ndarray
    grasp_info: np.ndarray
    touching: np.ndarray
    success_step: int | None
    pauses: list[tuple[int, int]] = field(default_factory=list)

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def noise_rng(task: str, seed: int) -> np.random.Generator:
    """The generator of an attempt's action noise and pauses: a function of (task, seed)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(task.encode())]))


def rollout_expert(env, task: str, seed: int, spec: CollectSpec, *, render: bool) -> Demo:
    """Run the scripted expert on variant ``seed`` (see the module docstring)."""
    rng = noise_rng(task, seed)
    policy = expert(task)
    env.max_path_length = 10**9  # the attempt ends by our own rules
    obs = reset_variant(env, seed)
    hazard = spec.pause_rate / STEPS_PER_SECOND
    states, actions, images, success, grasp, touching = [], [], [], [], [], []
    pauses: list[tuple[int, int]] = []
    success_step = None
    expert_steps = 0
    pause_left = 0
    last_grip = 0.0
    t = 0
    while True:
        if success_step is None:
            if spec.pause_rate > 0 and t > 0 and pause_left == 0 and rng.random() < hazard:
                pause_left = int(rng.integers(spec.pause_len[0], spec.pause_len[1] + 1))
                pauses.append((t, pause_left))
            if pause_left > 0:
                clean = np.array([0.0, 0.0, 0.0, last_grip])
                executed = clean
                pause_left -= 1
            else:
                clean = np.clip(np.asarray(policy.get_action(obs), dtype=np.float64), -1, 1)
                executed = clean.copy()
                if spec.noise > 0:
                    executed[:3] += rng.normal(0.0, spec.noise, size=3)
                executed = np.clip(executed, -1, 1)
                expert_steps += 1
        else:
            k = t - success_step - 1
            dz = 0.0 if k < RELEASE_OPEN_STEPS else RETREAT_DZ
            clean = np.array([0.0, 0.0, dz, -1.0])
            executed = clean
        last_grip = float(clean[3])
        states.append(obs.astype(np.float32))
        actions.append(clean.astype(np.float32))
        if render:
            images.append(render_upright(env))
        obs, _, _, _, info = env.step(executed.astype(np.float32))
        obs = np.asarray(obs, dtype=np.float64)
        success.append(bool(info["success"]))
        grasp.append(bool(info.get("grasp_success", 0.0)))
        touching.append(sim_touching(env))
        if success_step is None and success[-1]:
            success_step = t
        t += 1
        if success_step is not None and t >= success_step + 1 + spec.tail:
            break
        if success_step is None and expert_steps >= spec.max_steps:
            break
    return Demo(
        task=task,
        seed=int(seed),
        states=np.stack(states),
        actions=np.stack(actions),
        images=np.stack(images) if render else None,
        success=np.asarray(success),
        grasp_info=np.asarray(grasp),
        touching=np.asarray(touching),
        success_step=success_step,
        pauses=pauses,
    )


def stage_events(
    success: np.ndarray, grasp_info: np.ndarray, touching: np.ndarray, gripper: np.ndarray
) -> tuple[dict[str, int], dict[str, str]]:
    """Stage frames of one demonstration from per-step simulator signals.

    Args:
        success, grasp_info, touching: (T,) bool, after the action of each frame.
        gripper: (T,) the recorded gripper command.
    Returns:
        ``{"grasp": t, "release": t, "success": t}`` (a stage that does not occur is left
        out) and, per stage, which signal located it (``info``, ``contact``, ``command``).
    """
    success = np.asarray(success, dtype=bool)
    grasp_info = np.asarray(grasp_info, dtype=bool)
    touching = np.asarray(touching, dtype=bool)
    g = np.asarray(gripper, dtype=np.float64)
    events: dict[str, int] = {}
    sources: dict[str, str] = {}
    if success.any():
        events["success"] = int(np.argmax(success))
        sources["success"] = "info"
    if g.size == 0 or float(g.max() - g[0]) < 0.1:
        return events, sources
    # "closed": above halfway from the initial (open) command to the most closed one, so
    # experts that start at 0, -1 or anything in between are read alike.
    closed = g > g[0] + 0.5 * (g.max() - g[0])
    closing = np.flatnonzero(closed & ~np.concatenate([[False], closed[:-1]]))
    if grasp_info.any():
        events["grasp"], sources["grasp"] = int(np.argmax(grasp_info)), "info"
    elif (touching & closed).any():
        events["grasp"], sources["grasp"] = int(np.argmax(touching & closed)), "contact"
    elif closing.size:
        events["grasp"], sources["grasp"] = int(closing[0]), "command"
    if "grasp" in events:
        after = np.arange(g.size) > events["grasp"]
        opened = after & ~closed
        if (opened & ~touching).any():
            events["release"], sources["release"] = int(np.argmax(opened & ~touching)), "contact"
        elif opened.any():
            events["release"], sources["release"] = int(np.argmax(opened)), "command"
    return events, sources


def annotation_subset(n_episodes: int, fraction: float, seed: int) -> np.ndarray:
    """Sorted episode indices of the annotated subset: ``max(1, ceil(fraction * n))``."""
    n = min(n_episodes, max(1, math.ceil(fraction * n_episodes - 1e-9)))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xA770]))
    return np.sort(rng.choice(n_episodes, size=n, replace=False))


def write_annotations(episodes: Sequence[dict], subset: Sequence[int], path: Path) -> Path:
    """Stage annotations of the ``subset`` episodes (``episodes[i]`` has ``episode_index``,
    ``length`` and ``events``) in the core's format."""
    from frameskip.annotations import make_annotations

    items = []
    for i in subset:
        ep = episodes[int(i)]
        stages = sorted((int(f), label) for label, f in ep["events"].items())
        if stages:
            items.append((int(ep["episode_index"]), int(ep["length"]), stages))
    if not items:
        raise ValueError("no annotated episode has a stage event")
    return make_annotations(items).save(path)


@dataclass
class Collection:
    """What :func:`collect` produced (paths and the ``collection.json`` content)."""

    root: Path
    info: dict

    @property
    def dataset(self) -> Path:
        return self.root / DATASET_DIR

    @property
    def annotations(self) -> Path:
        return self.root / ANNOTATIONS_FILE

    @property
    def episodes(self) -> list[dict]:
        return self.info["episodes"]

    @property
    def tasks(self) -> list[str]:
        return list(self.info["spec"]["tasks"])

    @classmethod
    def load(cls, root: str | Path) -> Collection:
        root = Path(root)
        path = root / COLLECTION_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist; run `frameskip bench collect`")
        return cls(root, json.loads(path.read_text()))


def _versions() -> dict:
    out = {}
    for mod in ("metaworld", "mujoco", "lerobot"):
        try:
            from importlib.metadata import version

            out[mod] = version(mod)
        except Exception:  # noqa: BLE001 - informational only
            out[mod] = None
    return out


def collect(
    spec: CollectSpec,
    out: str | Path,
    *,
    force: bool = False,
    progress: Callable[[str, int, int], None] | None = None,
) -> Collection:
    """Collect (or reuse) the demonstrations of ``spec`` under ``out``.

    A finished collection with the same spec is reused; anything else there is replaced.
    ``progress(task, kept, wanted)`` is called after each kept demonstration.
    """
    spec.validate()
    out = Path(out)
    key = digest(dataclasses.asdict(spec))
    meta = out / COLLECTION_FILE
    if meta.is_file() and not force:
        existing = Collection.load(out)
        if existing.info.get("spec_digest") == key and (existing.dataset / "meta").is_dir():
            logger.info("reusing the collection in %s", out)
            return existing
        logger.info("the collection in %s has another spec; collecting again", out)
    for stale in (out / DATASET_DIR, meta, out / ANNOTATIONS_FILE, out / SIGNALS_FILE):
        if stale.is_dir():
            shutil.rmtree(stale)
        elif stale.exists():
            stale.unlink()
    out.mkdir(parents=True, exist_ok=True)

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    start = time.perf_counter()
    cam = camera_key(spec.camera)
    features = {
        "observation.state": {
            "dtype": "float32",
            "shape": (len(STATE_NAMES),),
            "names": list(STATE_NAMES),
        },
        "action": {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": list(ACTION_NAMES)},
        cam: {
            "dtype": "video",
            "shape": (spec.image_size, spec.image_size, 3),
            "names": ["height", "width", "channels"],
        },
    }
    dataset = LeRobotDataset.create(
        repo_id=REPO_ID,
        fps=spec.fps,
        features=features,
        root=out / DATASET_DIR,
        robot_type="sawyer",
        use_videos=True,
    )
    episodes: list[dict] = []
    signals: dict[str, np.ndarray] = {}
    per_task: dict[str, dict] = {}
    sim_seconds = render_seconds = 0.0
    try:
        for task in spec.tasks:
            env = make_env(task, render=True, image_size=spec.image_size, camera=spec.camera)
            kept, failed = 0, []
            seed = spec.seed
            try:
                while kept < spec.demos_per_task:
                    if seed - spec.seed > 20 * spec.demos_per_task + 20:
                        raise RuntimeError(
                            f"{task}: the expert failed {len(failed)} of {seed - spec.seed} "
                            "attempts; lower collect.noise or raise collect.max_steps"
                        )
                    t0 = time.perf_counter()
                    dry = rollout_expert(env, task, seed, spec, render=False)
                    sim_seconds += time.perf_counter() - t0
                    if dry.success_step is None:
                        failed.append(seed)
                        seed += 1
                        continue
                    t0 = time.perf_counter()
                    demo = rollout_expert(env, task, seed, spec, render=True)
                    render_seconds += time.perf_counter() - t0
                    if demo.success_step != dry.success_step or not np.array_equal(
                        demo.actions, dry.actions
                    ):
                        logger.warning("%s seed %d did not replay identically; dropped", task, seed)
                        failed.append(seed)
                        seed += 1
                        continue
                    for name in SIGNALS:
                        signals[f"{name}_{len(episodes)}"] = getattr(demo, name)
                    signals[f"gripper_{len(episodes)}"] = demo.actions[:, 3]
                    episodes.append(_write_episode(dataset, demo, cam, len(episodes)))
                    kept += 1
                    seed += 1
                    if progress:
                        progress(task, kept, spec.demos_per_task)
            finally:
                close_env(env)
            per_task[task] = {
                "kept": kept,
                "attempts": kept + len(failed),
                "failed_seeds": failed,
                "success_rate_of_expert": kept / max(kept + len(failed), 1),
            }
            logger.info("%s: kept %d of %d attempts", task, kept, kept + len(failed))
    finally:
        dataset.finalize()

    np.savez_compressed(out / SIGNALS_FILE, **signals)
    subset = annotation_subset(len(episodes), spec.annotate_fraction, spec.seed)
    write_annotations(episodes, subset, out / ANNOTATIONS_FILE)
    info = {
        "format": "frameskip-bench-collection/1",
        "spec": dataclasses.asdict(spec),
        "spec_digest": key,
        "regime": spec.regime,
        "dataset": DATASET_DIR,
        "camera_key": cam,
        "annotations": ANNOTATIONS_FILE,
        "annotated_episodes": [int(i) for i in subset],
        "episodes": episodes,
        "per_task": per_task,
        "frames": int(sum(e["length"] for e in episodes)),
        "seconds": {
            "total": time.perf_counter() - start,
            "simulate": sim_seconds,
            "simulate_and_render": render_seconds,
        },
        "versions": _versions(),
    }
    write_json_atomic(meta, info)
    return Collection(out, info)


def refresh_events(root: str | Path) -> Collection:
    """Re-derive every episode's stage events with :func:`stage_events`.

    From ``signals.npz`` when present, else by replaying each episode's seed without the
    camera (deterministic; the replay must reproduce the recorded length and success step,
    and the signals are then saved). ``collection.json`` is rewritten; the annotation file
    is left as it is (a warning names annotated episodes whose events changed).
    """
    collection = Collection.load(root)
    root = Path(root)
    spec_data = dict(collection.info["spec"])
    spec_data = {k: tuple(v) if isinstance(v, list) else v for k, v in spec_data.items()}
    spec = CollectSpec(**spec_data)
    path = root / SIGNALS_FILE
    signals = dict(np.load(path)) if path.is_file() else {}
    envs: dict[str, object] = {}
    changed = []
    try:
        for ep in collection.episodes:
            i = int(ep["episode_index"])
            if f"success_{i}" not in signals:
                env = envs.get(ep["task"]) or envs.setdefault(ep["task"], make_env(ep["task"]))
                demo = rollout_expert(env, ep["task"], int(ep["seed"]), spec, render=False)
                if demo.length != ep["length"] or demo.success_step != ep["success_step"]:
                    raise RuntimeError(f"episode {i} did not replay identically")
                for name in SIGNALS:
                    signals[f"{name}_{i}"] = getattr(demo, name)
                signals[f"gripper_{i}"] = demo.actions[:, 3]
            events, sources = stage_events(*(signals[f"{n}_{i}"] for n in (*SIGNALS, "gripper")))
            if events != ep["events"]:
                changed.append(i)
            ep["events"], ep["event_sources"] = events, sources
    finally:
        for env in envs.values():
            close_env(env)
    np.savez_compressed(path, **signals)
    stale = sorted(set(changed) & set(collection.info["annotated_episodes"]))
    if stale:
        ann = root / ANNOTATIONS_FILE
        logger.warning("annotated episodes %s have new events; %s is unchanged", stale, ann)
    n = len(collection.episodes)
    logger.info("refreshed the events of %d episodes (%d changed)", n, len(changed))
    meta = root / COLLECTION_FILE
    write_json_atomic(meta, collection.info)
    return collection


DEMO_TASKS = ("pick-place-v3", "assembly-v3")


def make_metaworld_demo_dataset(
    root: str | Path,
    *,
    tasks: Sequence[str] = DEMO_TASKS,
    demos_per_task: int = 4,
    seed: int = 0,
    image_size: int = 64,
) -> Collection:
    """A small real-simulator LeRobot v3.0 dataset for a first look (collected once).

    Scripted Meta-World experts with action noise 0.2 and the release tail; the dataset is
    at ``Collection.dataset`` (``root/dataset``), stage annotations at
    ``Collection.annotations``. About 5-10 s per demonstration on 2 CPU cores.
    """
    spec = CollectSpec(
        tasks=tuple(tasks), demos_per_task=demos_per_task, seed=seed, image_size=image_size
    )
    return collect(spec, root)


def _write_episode(dataset, demo: Demo, cam: str, episode_index: int) -> dict:
    text = task_text(demo.task)
    for t in range(demo.length):
        dataset.add_frame(
            {
                "observation.state": demo.states[t],
                "action": demo.actions[t],
                cam: demo.images[t],
                "task": text,
            }
        )
    dataset.save_episode()
    events, sources = stage_events(demo.success, demo.grasp_info, demo.touching, demo.actions[:, 3])
    return {
        "episode_index": episode_index,
        "task": demo.task,
        "task_text": text,
        "seed": demo.seed,
        "length": demo.length,
        "success_step": demo.success_step,
        "events": events,
        "event_sources": sources,
        "pauses": [list(p) for p in demo.pauses],
    }
