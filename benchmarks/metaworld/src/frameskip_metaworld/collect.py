"""Record Meta-World scripted-expert demonstrations into a LeRobot v3.0 dataset.

For each task, demonstration ``k`` tries variant seeds ``seed + k, ...`` until
``demos_per_task`` attempts succeed (failed attempts are counted and dropped). An attempt:

* executes the expert's action with Gaussian noise on xyz (``noise``; the gripper stays
  clean) while recording the *clean* action clipped to the action space;
* optionally makes the demonstration teleoperation-like (all seeded, recorded as executed):
  pauses (``pause_rate`` per 80 steps; the hand holds still, the gripper command held),
  slow segments (``slow_rate``; the expert's xyz command scaled by a factor in
  ``slow_speed``) and small corrective jitters (``jitter_rate``; a short move of
  ``jitter_scale`` in a random direction and back, then the expert corrects from where the
  hand is);
* ends ``tail`` steps after the first success, the tail being a scripted release: the
  gripper opens for 3 steps, then the hand retreats upward with the gripper open;
* optionally idles the way a teleoperator's recording does (``idle_head``: the operator
  waits before starting, ``idle_hold``: the hand holds still after the release tail before
  the recording stops), both zero-xyz commands with the gripper held, seeded.

Each attempt is first simulated without rendering; with ``video`` only successful ones are
replayed (deterministically, same seed) with the camera on; without it nothing is rendered
(~10x cheaper). Attempts run in ``workers`` processes; the dataset does not depend on how
many: per task, the first ``demos_per_task`` successful seeds in seed order are kept.
Written under ``out``:

* ``dataset/``: LeRobot v3.0 (``observation.state`` (39,), ``action`` (4,) named
  ``dx, dy, dz, gripper``, with ``video`` an ``observation.images.<camera>`` video, task
  text);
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
    ensure_gl_backend,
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
        slow: (start frame, length, speed factor) of slow segments.
        jitters: (start frame, length) of corrective jitters.
        idle_head: (start frame, length) of the idle head (empty without one).
        idle_hold: (start frame, length) of the hold after the release tail.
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
    slow: list[tuple[int, int, float]] = field(default_factory=list)
    jitters: list[tuple[int, int]] = field(default_factory=list)
    idle_head: list[tuple[int, int]] = field(default_factory=list)
    idle_hold: list[tuple[int, int]] = field(default_factory=list)

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


def noise_rng(task: str, seed: int) -> np.random.Generator:
    """The generator of an attempt's action noise and pauses: a function of (task, seed)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(task.encode())]))


class _Segments:
    """The seeded teleoperation-like segments of one attempt (see the module docstring).

    At every step before success with no segment running, a pause, a slow segment and a
    jitter may start, in that order, each with probability ``rate / 80``; a kind whose rate
    is 0 draws nothing, so attempts of a spec without it are unchanged.
    """

    def __init__(self, spec: CollectSpec, rng: np.random.Generator) -> None:
        self.spec, self.rng = spec, rng
        self.kind: str | None = None
        self.left = 0
        self.speed = 1.0
        self.direction = np.zeros(3)
        self.length = 0
        self.pauses: list[tuple[int, int]] = []
        self.slow: list[tuple[int, int, float]] = []
        self.jitters: list[tuple[int, int]] = []

    def _length(self, bounds: tuple[int, int]) -> int:
        return int(self.rng.integers(bounds[0], bounds[1] + 1))

    def maybe_start(self, t: int) -> None:
        spec, rng = self.spec, self.rng
        if self.left > 0 or t == 0:
            return
        if spec.pause_rate > 0 and rng.random() < spec.pause_rate / STEPS_PER_SECOND:
            self.kind, self.left = "pause", self._length(spec.pause_len)
            self.pauses.append((t, self.left))
        elif spec.slow_rate > 0 and rng.random() < spec.slow_rate / STEPS_PER_SECOND:
            self.kind, self.left = "slow", self._length(spec.slow_len)
            self.speed = float(rng.uniform(*spec.slow_speed))
            self.slow.append((t, self.left, round(self.speed, 4)))
        elif spec.jitter_rate > 0 and rng.random() < spec.jitter_rate / STEPS_PER_SECOND:
            self.kind, self.left = "jitter", self._length(spec.jitter_len)
            self.length = self.left
            d = rng.normal(size=3)
            self.direction = spec.jitter_scale * d / max(float(np.linalg.norm(d)), 1e-9)
            self.jitters.append((t, self.left))
        else:
            self.kind = None

    def action(self, expert_action, obs: np.ndarray, last_grip: float) -> np.ndarray | None:
        """The segment's clean action this step (None: the expert's own, noisy);
        ``expert_action(obs)`` is called only in a slow segment."""
        if self.left <= 0:
            return None
        self.left -= 1
        if self.kind == "pause":
            return np.array([0.0, 0.0, 0.0, last_grip])
        if self.kind == "jitter":
            out_leg = self.left >= self.length // 2  # first half out, second half back
            xyz = self.direction if out_leg else -self.direction
            return np.array([*xyz, last_grip])
        clean = np.clip(np.asarray(expert_action(obs), dtype=np.float64), -1, 1)
        clean[:3] *= self.speed
        return clean


def _operator_step(segments: _Segments, policy, obs, t: int, last_grip: float, rng):
    """Before success: ``(clean, executed, expert steps counted)`` of step ``t`` — a running
    teleoperation-like segment's action, else the expert's (with xyz noise when executed)."""
    segments.maybe_start(t)
    was_slow = segments.kind == "slow" and segments.left > 0
    clean = segments.action(policy.get_action, obs, last_grip)
    if clean is not None:
        return clean, clean, int(was_slow)
    clean = np.clip(np.asarray(policy.get_action(obs), dtype=np.float64), -1, 1)
    executed = clean.copy()
    if segments.spec.noise > 0:
        executed[:3] += rng.normal(0.0, segments.spec.noise, size=3)
    return clean, np.clip(executed, -1, 1), 1


def rollout_expert(env, task: str, seed: int, spec: CollectSpec, *, render: bool) -> Demo:
    """Run the scripted expert on variant ``seed`` (see the module docstring)."""
    rng = noise_rng(task, seed)
    policy = expert(task)
    env.max_path_length = 10**9  # the attempt ends by our own rules
    obs = reset_variant(env, seed)
    segments = _Segments(spec, rng)
    states, actions, images, success, grasp, touching = [], [], [], [], [], []

    def step(clean: np.ndarray, executed: np.ndarray) -> None:
        nonlocal obs
        states.append(obs.astype(np.float32))
        actions.append(clean.astype(np.float32))
        if render:
            images.append(render_upright(env))
        obs, _, _, _, info = env.step(executed.astype(np.float32))
        obs = np.asarray(obs, dtype=np.float64)
        success.append(bool(info["success"]))
        grasp.append(bool(info.get("grasp_success", 0.0)))
        touching.append(sim_touching(env))

    def hold(bounds: tuple[int, int], grip: float) -> list[tuple[int, int]]:
        """Zero-xyz steps with the gripper command held (drawn only when set)."""
        if max(bounds) == 0:
            return []
        start, n = len(actions), int(rng.integers(bounds[0], bounds[1] + 1))
        still = np.array([0.0, 0.0, 0.0, grip])
        for _ in range(n):
            step(still, still)
        return [(start, n)] if n else []

    success_step = None
    expert_steps = 0
    last_grip = 0.0
    idle_head = hold(spec.idle_head, last_grip)
    t = len(actions)
    while True:
        if success_step is None:
            clean, executed, counted = _operator_step(segments, policy, obs, t, last_grip, rng)
            expert_steps += counted
        else:
            k = t - success_step - 1
            dz = 0.0 if k < RELEASE_OPEN_STEPS else RETREAT_DZ
            clean = np.array([0.0, 0.0, dz, -1.0])
            executed = clean
        last_grip = float(clean[3])
        step(clean, executed)
        if success_step is None and success[-1]:
            success_step = t
        t += 1
        if success_step is not None and t >= success_step + 1 + spec.tail:
            break
        if success_step is None and expert_steps >= spec.max_steps:
            break
    idle_hold = hold(spec.idle_hold, -1.0) if success_step is not None else []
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
        pauses=segments.pauses,
        slow=segments.slow,
        jitters=segments.jitters,
        idle_head=idle_head,
        idle_hold=idle_hold,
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
    workers: int = 1,
) -> Collection:
    """Collect (or reuse) the demonstrations of ``spec`` under ``out``.

    A finished collection with the same spec is reused; anything else there is replaced.
    ``progress(task, kept, wanted)`` is called after each kept demonstration. ``workers``
    processes simulate attempts in parallel (the result does not depend on it).
    """
    spec.validate()
    out = Path(out)
    key = digest(spec.key())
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
    cam = camera_key(spec.camera) if spec.video else None
    features = {
        "observation.state": {
            "dtype": "float32",
            "shape": (len(STATE_NAMES),),
            "names": list(STATE_NAMES),
        },
        "action": {"dtype": "float32", "shape": (len(ACTION_NAMES),), "names": list(ACTION_NAMES)},
    }
    if cam:
        features[cam] = {
            "dtype": "video",
            "shape": (spec.image_size, spec.image_size, 3),
            "names": ["height", "width", "channels"],
        }
    dataset = LeRobotDataset.create(
        repo_id=REPO_ID,
        fps=spec.fps,
        features=features,
        root=out / DATASET_DIR,
        robot_type="sawyer",
        use_videos=bool(cam),
    )
    episodes: list[dict] = []
    signals: dict[str, np.ndarray] = {}
    per_task: dict[str, dict] = {}
    timing = {"simulate": 0.0, "simulate_and_render": 0.0}
    attempts = _AttemptRunner(spec, workers)
    try:
        for task in spec.tasks:
            kept, failed = 0, []
            for demo, seconds in attempts.successes(task, failed):
                for name, value in seconds.items():
                    timing[name] += value
                for name in SIGNALS:
                    signals[f"{name}_{len(episodes)}"] = getattr(demo, name)
                signals[f"gripper_{len(episodes)}"] = demo.actions[:, 3]
                episodes.append(_write_episode(dataset, demo, cam, len(episodes)))
                kept += 1
                if progress:
                    progress(task, kept, spec.demos_per_task)
            per_task[task] = {
                "kept": kept,
                "attempts": kept + len(failed),
                "failed_seeds": failed,
                "success_rate_of_expert": kept / max(kept + len(failed), 1),
            }
            logger.info("%s: kept %d of %d attempts", task, kept, kept + len(failed))
    finally:
        attempts.close()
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
        "video": bool(cam),
        "annotations": ANNOTATIONS_FILE,
        "annotated_episodes": [int(i) for i in subset],
        "episodes": episodes,
        "per_task": per_task,
        "frames": int(sum(e["length"] for e in episodes)),
        "seconds": {"total": time.perf_counter() - start, **timing},
        "workers": workers,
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


LEROBOT_ENV_SIZE = 480
"""The camera size of LeRobot's own Meta-World environment (``env.type=metaworld``)."""


def write_lerobot_env_dataset(
    root: str | Path, *, task: str = "pick-place-v3", demos: int = 10, seed: int = 0
) -> Path:
    """Scripted-expert demonstrations of ``task`` as a LeRobot v3.0 dataset whose features are
    those LeRobot's own Meta-World environment gives a policy: ``observation.state`` = the
    first 4 entries of the observation (its ``agent_pos``), ``observation.image`` = the
    ``corner2`` camera at 480 x 480, upright (as that environment flips it), ``action``
    (4,); the task text is the task's name, as that environment's. A policy trained on it
    can be evaluated by ``lerobot-eval --env.type=metaworld --env.task=TASK``. Attempts that
    fail are skipped (seeds ``seed``, ``seed + 1``, ...); ``root`` must not exist."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if root.exists():
        raise FileExistsError(f"{root} already exists; choose a new dataset directory")
    ensure_gl_backend()
    spec = CollectSpec(tasks=(task,), demos_per_task=demos, seed=seed)
    size = LEROBOT_ENV_SIZE
    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": list(STATE_NAMES[:4])},
        "observation.image": {
            "dtype": "video",
            "shape": (size, size, 3),
            "names": ["height", "width", "channels"],
        },
        "action": {"dtype": "float32", "shape": (4,), "names": list(ACTION_NAMES)},
    }
    dataset = LeRobotDataset.create(
        repo_id="frameskip/metaworld_lerobot_env", fps=spec.fps, features=features, root=root,
        robot_type="sawyer", use_videos=True,
    )  # fmt: skip
    env = make_env(task, render=True, image_size=size, camera=spec.camera)
    kept = 0
    try:
        for variant in spec.seed_range:
            if kept == demos:
                break
            demo = rollout_expert(env, task, variant, spec, render=True)
            if demo.success_step is None:
                continue
            for t in range(demo.length):
                dataset.add_frame(
                    {
                        "observation.state": demo.states[t][:4],
                        "observation.image": demo.images[t],
                        "action": demo.actions[t],
                        "task": task,
                    }
                )
            dataset.save_episode()
            kept += 1
    finally:
        dataset.finalize()
        close_env(env)
    if kept < demos:
        raise RuntimeError(f"{task}: {kept} of {demos} demonstrations succeeded")
    return root


def _write_episode(dataset, demo: Demo, cam: str | None, episode_index: int) -> dict:
    text = task_text(demo.task)
    for t in range(demo.length):
        frame = {"observation.state": demo.states[t], "action": demo.actions[t], "task": text}
        if cam:
            frame[cam] = demo.images[t]
        dataset.add_frame(frame)
    dataset.save_episode()
    events, sources = stage_events(demo.success, demo.grasp_info, demo.touching, demo.actions[:, 3])
    idle_runs = {"idle_head": demo.idle_head, "idle_hold": demo.idle_hold}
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
        "slow": [list(p) for p in demo.slow],
        "jitters": [list(p) for p in demo.jitters],
        # only when recorded, so collections without them read as before
        **{k: [list(p) for p in v] for k, v in idle_runs.items() if v},
    }


# -- attempts, in this process or in worker processes ---------------------------------------------

_WORKER: dict = {}


def _init_attempt_worker(spec: CollectSpec) -> None:
    ensure_gl_backend()
    logging.basicConfig(level=logging.WARNING)
    _WORKER.clear()
    _WORKER["spec"] = spec


def _attempt(job: tuple[str, int]) -> tuple[Demo | None, int, dict]:
    """Simulate one attempt (and, with video and success, replay it with the camera).

    Returns ``(demo or None when it failed, seed, seconds)``. Environments are created once
    per process and task.
    """
    task, seed = job
    spec: CollectSpec = _WORKER["spec"]
    envs = _WORKER.setdefault("envs", {})
    if task not in envs:
        envs[task] = make_env(
            task, render=spec.video, image_size=spec.image_size, camera=spec.camera
        )
    env = envs[task]
    seconds = {"simulate": 0.0, "simulate_and_render": 0.0}
    t0 = time.perf_counter()
    dry = rollout_expert(env, task, seed, spec, render=False)
    seconds["simulate"] = time.perf_counter() - t0
    if dry.success_step is None:
        return None, seed, seconds
    if not spec.video:
        return dry, seed, seconds
    t0 = time.perf_counter()
    demo = rollout_expert(env, task, seed, spec, render=True)
    seconds["simulate_and_render"] = time.perf_counter() - t0
    if demo.success_step != dry.success_step or not np.array_equal(demo.actions, dry.actions):
        logger.warning("%s seed %d did not replay identically; dropped", task, seed)
        return None, seed, seconds
    return demo, seed, seconds


class _AttemptRunner:
    """Yields a task's first ``demos_per_task`` successful attempts in seed order.

    Seeds are tried in blocks (as many as still needed, plus a margin), in this process for
    one worker or in a spawned pool; results are consumed in seed order, so which seeds are
    kept does not depend on the number of workers.
    """

    def __init__(self, spec: CollectSpec, workers: int) -> None:
        self.spec, self.workers = spec, max(1, int(workers))
        self.pool = None
        if self.workers > 1:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            self.pool = ctx.Pool(self.workers, _init_attempt_worker, (spec,))
        else:
            _init_attempt_worker(spec)

    def _map(self, jobs):
        if self.pool is None:
            return map(_attempt, jobs)
        return self.pool.imap(_attempt, jobs)

    def successes(self, task: str, failed: list[int]):
        spec = self.spec
        seed, kept = spec.seed, 0
        while kept < spec.demos_per_task:
            need = spec.demos_per_task - kept
            block = need + max(2, need // 8) if self.pool is not None else 1
            stop = min(seed + block, spec.seed + spec.max_attempts)
            if seed >= stop:
                raise RuntimeError(
                    f"{task}: the expert failed {len(failed)} of {seed - spec.seed} attempts; "
                    "lower collect.noise or raise collect.max_steps"
                )
            for demo, s, seconds in self._map([(task, k) for k in range(seed, stop)]):
                if kept == spec.demos_per_task:
                    continue  # surplus successes of the last block are not used
                if demo is None:
                    failed.append(s)
                    continue
                kept += 1
                yield demo, seconds
            seed = stop

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
            self.pool.join()
        for env in _WORKER.get("envs", {}).values():
            close_env(env)
        _WORKER.pop("envs", None)
