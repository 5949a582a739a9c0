"""Small synthetic pick-and-place demonstrations and writers for real on-disk layouts.

* ``make_pick_place_trajectories`` — numpy-only scripted episodes with ground-truth
  phase labels (reach, hesitate, descend, grasp, transport, place, release, retreat).
* ``make_lerobot_demo_dataset`` — a LeRobot v3.0 dataset made with the real ``lerobot``
  package (one video camera).
* ``write_lerobot_v30_dataset`` / ``write_lerobot_v21_dataset`` — the LeRobot v3.0 and
  v2.1 parquet layouts written directly with pyarrow (no video, no ``lerobot`` needed).
* ``write_robomimic_hdf5`` — the robomimic / LIBERO HDF5 layout written with h5py.

Action convention of the synthetic episodes (7-D, float32): ``x, y, z`` end-effector
displacement per frame in units of ``ACTION_SCALE`` metres, ``roll, pitch, yaw``
rotation per frame in units of ``ROTATION_SCALE`` radians, and ``gripper`` a 0/1
command (1 = close). State (7-D): end-effector position (m), orientation (rad) and the
gripper opening (0 closed .. 1 open).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.extras import require

logger = logging.getLogger(__name__)

__all__ = [
    "ACTION_NAMES",
    "ACTION_SCALE",
    "CAMERA_KEY",
    "PHASES",
    "ROTATION_SCALE",
    "SMALL_ACT",
    "STATE_NAMES",
    "TASKS",
    "make_lerobot_demo_dataset",
    "make_pick_place_trajectories",
    "render_top_down",
    "write_lerobot_v21_dataset",
    "write_lerobot_v30_dataset",
    "write_robomimic_hdf5",
]

ACTION_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
PHASES = ("reach", "hesitate", "descend", "grasp", "transport", "place", "release", "retreat")
TASKS = ("put the red cube in the blue bin", "move the red cube onto the blue square")
CAMERA_KEY = "observation.images.front"
ACTION_SCALE = 0.05  # metres per action unit per frame
ROTATION_SCALE = 0.5  # radians per action unit per frame
WORKSPACE = 0.3  # the table spans [-WORKSPACE, WORKSPACE] metres in x and y
_DEFAULT_FEATURE_NAMES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


# --------------------------------------------------------------------------- synthesis


def _min_jerk(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    """``n`` points from just after ``a`` to ``b`` on a minimum-jerk profile."""
    s = np.arange(1, n + 1, dtype=np.float64) / n
    s = 10 * s**3 - 15 * s**4 + 6 * s**5
    return a[None, :] + s[:, None] * (b - a)[None, :]


def _hold(a: np.ndarray, n: int, rng: np.random.Generator, jitter: float) -> np.ndarray:
    """``n`` points near ``a`` with a slow random wander of about ``jitter`` metres."""
    walk = np.cumsum(rng.normal(0.0, jitter, size=(n, a.size)), axis=0)
    walk -= np.linspace(0, 1, n)[:, None] * walk[-1:]  # come back to ``a``
    return a[None, :] + walk


MIN_LENGTH = 24
"""The shortest episode ``lengths`` may ask for (every phase keeps at least two frames)."""
_LONGEST_SECONDS = 8.9  # the sum of the phases' longest durations below


def make_pick_place_trajectories(
    n_episodes: int = 8,
    seed: int = 0,
    fps: float = 10,
    lengths: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Scripted pick-and-place episodes, deterministic in ``(n_episodes, seed, fps, lengths)``.

    Each dict holds ``actions`` (T, 7) float32, ``state`` (T, 7) float32, ``task``
    (str), ``phase`` (T,) int8 indices into ``PHASES``, ``object_xyz`` (T, 3) and
    ``goal_xyz`` (3,) float64 (for rendering). Episodes last about 6-8 s of frames.
    Phase order: smooth reach above the cube, a hesitation (near-still wander),
    descend, grasp (gripper command flips 0 -> 1), lift and transport, place,
    release (1 -> 0), retreat.

    ``lengths`` (one per episode, each >= ``MIN_LENGTH``) fixes every episode's frame count
    instead: the motion is recorded at the frame rate that fits and resampled in time to
    exactly that many frames (``fps`` is then ignored).
    """
    if n_episodes < 1:
        raise ValueError("n_episodes must be >= 1")
    if lengths is not None:
        lengths = [int(n) for n in lengths]
        if len(lengths) != n_episodes or min(lengths) < MIN_LENGTH:
            raise ValueError(
                f"lengths must give {n_episodes} episode lengths of at least {MIN_LENGTH} "
                f"frames, got {lengths[:10]}"
            )
    root_rng = np.random.default_rng(seed)
    seeds = root_rng.integers(0, 2**63 - 1, size=n_episodes)
    out = []
    for k in range(n_episodes):
        rng = np.random.default_rng(int(seeds[k]))
        rate = fps if lengths is None else lengths[k] / _LONGEST_SECONDS

        def frames(lo: float, hi: float, rng: np.random.Generator = rng, rate=rate) -> int:
            return max(2, int(round(rng.uniform(lo, hi) * rate)))

        start = np.array([rng.normal(0, 0.03), rng.normal(0, 0.03), 0.30])
        obj = np.array([*rng.uniform(-0.18, 0.18, size=2), 0.02])
        while True:
            goal = np.array([*rng.uniform(-0.2, 0.2, size=2), 0.02])
            if np.linalg.norm(goal[:2] - obj[:2]) > 0.15:
                break
        yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        above_obj = obj + [0, 0, 0.10]
        at_obj = obj + [0, 0, 0.005]
        lift = obj + [0, 0, 0.12]
        above_goal = goal + [0, 0, 0.12]
        at_goal = goal + [0, 0, 0.03]
        retreat = at_goal + [0, 0, 0.12]

        segs: list[tuple[str, np.ndarray, float]] = []  # (phase, positions, gripper cmd)
        pos = start[None, :]
        segs.append(("reach", pos, 0.0))

        def move(target, n, phase, grip, segs=segs):
            segs.append((phase, _min_jerk(segs[-1][1][-1], np.asarray(target, float), n), grip))

        def wait(n, phase, grip, jitter, segs=segs, rng=rng):
            segs.append((phase, _hold(segs[-1][1][-1], n, rng, jitter), grip))

        move(above_obj, frames(1.2, 2.0), "reach", 0.0)
        wait(frames(0.4, 0.9), "hesitate", 0.0, 0.002)
        move(at_obj, frames(0.5, 0.8), "descend", 0.0)
        wait(frames(0.3, 0.5), "grasp", 1.0, 0.0003)
        move(lift, frames(0.4, 0.6), "transport", 1.0)
        move(above_goal, frames(1.2, 2.0), "transport", 1.0)
        move(at_goal, frames(0.5, 0.8), "place", 1.0)
        wait(frames(0.3, 0.5), "release", 0.0, 0.0003)
        move(retreat, frames(0.5, 0.8), "retreat", 0.0)

        p = np.concatenate([s[1] for s in segs], axis=0)
        phase = np.concatenate(
            [np.full(len(s[1]), PHASES.index(s[0]), dtype=np.int8) for s in segs]
        )
        grip_cmd = np.concatenate([np.full(len(s[1]), s[2]) for s in segs])
        if lengths is not None:
            p, phase, grip_cmd = _resample(p, phase, grip_cmd, lengths[k])
        t_len = p.shape[0]

        # Orientation: yaw turns toward the cube during the reach, roll/pitch stay level.
        n_reach = int(np.sum(phase == PHASES.index("reach")))
        yaw_t = np.full(t_len, yaw)
        yaw_t[:n_reach] = _min_jerk(np.zeros(1), np.array([yaw]), n_reach)[:, 0]
        rpy = np.stack([np.zeros(t_len), np.zeros(t_len), yaw_t], axis=1)
        rpy[:, :2] += rng.normal(0, 0.003, size=(t_len, 2))

        # Gripper opening lags the command by a first-order response (~3 frames).
        opening = np.empty(t_len)
        g = 1.0
        for t in range(t_len):
            g += (1.0 - grip_cmd[t] - g) * 0.45
            opening[t] = g

        # The cube rides with the gripper between grasp completion and release.
        grasp_i = np.flatnonzero(phase == PHASES.index("grasp"))
        release_i = np.flatnonzero(phase == PHASES.index("release"))
        obj_t = np.tile(obj, (t_len, 1))
        held = np.zeros(t_len, dtype=bool)
        held[grasp_i[-1] : release_i[0]] = True
        obj_t[held] = p[held] - [0, 0, 0.005]
        obj_t[release_i[0] :] = np.array([*p[release_i[0], :2], 0.02])

        dp = np.zeros_like(p)
        dp[:-1] = p[1:] - p[:-1]
        drpy = np.zeros_like(rpy)
        drpy[:-1] = rpy[1:] - rpy[:-1]
        actions = np.concatenate(
            [
                dp / ACTION_SCALE + rng.normal(0, 0.01, size=dp.shape),
                drpy / ROTATION_SCALE,
                grip_cmd[:, None],
            ],
            axis=1,
        )
        actions[:, :6] = np.clip(actions[:, :6], -1.0, 1.0)
        state = np.concatenate([p, rpy, opening[:, None]], axis=1)
        out.append(
            {
                "actions": actions.astype(np.float32),
                "state": state.astype(np.float32),
                "task": TASKS[int(rng.integers(len(TASKS)))],
                "phase": phase,
                "object_xyz": obj_t,
                "goal_xyz": goal,
            }
        )
    return out


def _resample(p: np.ndarray, phase: np.ndarray, grip: np.ndarray, n: int):
    """Positions (linearly), phases and gripper commands (nearest) at ``n`` evenly spaced
    times over the same motion."""
    t = np.linspace(0, p.shape[0] - 1, n)
    src = np.arange(p.shape[0])
    nearest = np.rint(t).astype(np.int64)
    moved = np.stack([np.interp(t, src, p[:, j]) for j in range(p.shape[1])], axis=1)
    return moved, phase[nearest], grip[nearest]


def render_top_down(episode: Mapping[str, Any], image_size: int = 64) -> np.ndarray:
    """Render an episode from ``make_pick_place_trajectories`` as ``(T, H, W, 3)`` uint8.

    Top-down view of the table: blue goal square, red cube, and the gripper as a ring
    whose radius grows with height (green open, black closed).
    """
    state = np.asarray(episode["state"], dtype=np.float64)
    obj = np.asarray(episode["object_xyz"], dtype=np.float64)
    goal = np.asarray(episode["goal_xyz"], dtype=np.float64)
    t_len = state.shape[0]
    px = (np.arange(image_size) + 0.5) / image_size * 2 * WORKSPACE - WORKSPACE
    gx = px[None, None, :]  # image column -> x
    gy = -px[None, :, None]  # image row -> y (up is +y)
    img = np.empty((t_len, image_size, image_size, 3), dtype=np.uint8)
    img[:] = (196, 186, 166)
    goal_mask = (np.abs(gx - goal[0]) < 0.05) & (np.abs(gy - goal[1]) < 0.05)
    img[:, goal_mask[0]] = (70, 110, 200)
    ox, oy, oz = (obj[:, i, None, None] for i in range(3))
    half = 0.02 * (1 + 0.8 * np.clip(oz - 0.02, 0, None) / 0.12)  # nearer looks bigger
    cube = (np.abs(gx - ox) < half) & (np.abs(gy - oy) < half)
    img[cube] = (200, 40, 40)
    ex, ey, ez = (state[:, i, None, None] for i in range(3))
    r = np.hypot(gx - ex, gy - ey)
    radius = 0.015 + 0.12 * ez
    ring = np.abs(r - radius) < max(0.008, 1.5 * 2 * WORKSPACE / image_size)
    closed = state[:, 6] < 0.5
    colors = np.where(closed[:, None], [[20, 20, 20]], [[40, 170, 70]]).astype(np.uint8)
    img[ring] = np.broadcast_to(colors[:, None, None, :], img.shape)[ring]
    return img


# --------------------------------------------------------------------------- real lerobot

SMALL_ACT = (
    "--policy.chunk_size=8",
    "--policy.n_action_steps=8",
    "--policy.dim_model=32",
    "--policy.n_heads=2",
    "--policy.dim_feedforward=64",
    "--policy.n_encoder_layers=1",
    "--policy.n_decoder_layers=1",
    "--policy.n_vae_encoder_layers=1",
    "--policy.latent_dim=4",
)
"""``lerobot-train`` flags that shrink ACT (``--policy.type=act``) to about the smallest
size LeRobot accepts (one layer of each kind, 32 wide; the ResNet-18 backbone stays): a CPU
step on a :func:`make_lerobot_demo_dataset` dataset takes well under a second. Offline, add
``--policy.pretrained_backbone_weights=null``."""


def make_lerobot_demo_dataset(
    root: str | Path,
    n_episodes: int = 8,
    seed: int = 0,
    image_size: int = 64,
    fps: int = 10,
    use_videos: bool = True,
    extra_cameras: Sequence[str] = (),
    idle_head: int = 0,
    idle_tail: int = 0,
) -> Path:
    """Create a LeRobot v3.0 pick-and-place dataset at ``root`` with the real ``lerobot``.

    Features: ``observation.state`` (7), ``action`` (7, names ``ACTION_NAMES``; the last
    dim is the 0/1 gripper command) and one camera ``observation.images.front``
    (``image_size`` square, AV1 video if ``use_videos`` else PNG images), plus a task
    string per episode. The actions equal ``make_pick_place_trajectories(n_episodes,
    seed, fps)``. Each of ``extra_cameras`` (e.g. ``"observation.images.wrist"``) is another
    camera of the same size showing a mirrored, colour-inverted view. ``idle_head`` /
    ``idle_tail`` repeat every episode's first / last frame (state, action, image) that many
    times before / after it, as an operator who waits before starting and after finishing
    records. ``root`` must not exist (or be an empty directory). Needs
    ``pip install 'frameskip[lerobot]'`` (Python >= 3.12); works offline.
    """
    purpose = "make_lerobot_demo_dataset (Python >= 3.12)"
    LeRobotDataset = require("lerobot.datasets.lerobot_dataset", "lerobot", purpose).LeRobotDataset
    root = Path(root)
    if root.exists():
        if root.is_dir() and not any(root.iterdir()):
            root.rmdir()
        else:
            raise FileExistsError(f"{root} already exists; choose a new dataset directory")
    t0 = time.perf_counter()
    episodes = make_pick_place_trajectories(n_episodes, seed, fps)
    features: dict[str, dict[str, Any]] = {
        "observation.state": {"dtype": "float32", "shape": (7,), "names": list(STATE_NAMES)},
        "action": {"dtype": "float32", "shape": (7,), "names": list(ACTION_NAMES)},
        CAMERA_KEY: {
            "dtype": "video" if use_videos else "image",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        },
    }
    for key in extra_cameras:
        features[key] = dict(features[CAMERA_KEY])
    ds = LeRobotDataset.create(
        repo_id="frameskip/demo_pick_place",
        fps=int(fps),
        features=features,
        root=root,
        robot_type="synthetic_arm",
        use_videos=use_videos,
    )
    try:
        for ep in episodes:
            frames = render_top_down(ep, image_size)
            n = ep["actions"].shape[0]
            order = [0] * int(idle_head) + list(range(n)) + [n - 1] * int(idle_tail)
            for t in order:
                ds.add_frame(
                    {
                        "observation.state": ep["state"][t],
                        "action": ep["actions"][t],
                        CAMERA_KEY: frames[t],
                        **{
                            k: np.ascontiguousarray(255 - frames[t][:, ::-1]) for k in extra_cameras
                        },
                        "task": ep["task"],
                    }
                )
            ds.save_episode()
    finally:
        ds.finalize()
    logger.info(
        "created LeRobot demo dataset %s: %d episodes, %d frames in %.1fs",
        root,
        n_episodes,
        sum(e["actions"].shape[0] + idle_head + idle_tail for e in episodes),
        time.perf_counter() - t0,
    )
    return root


def make_metaworld_env_dataset(
    root: str | Path, n_episodes: int = 4, length: int = 20, seed: int = 0
) -> Path:
    """A LeRobot v3.0 dataset with the features LeRobot's own Meta-World environment gives a
    policy (``env.type=metaworld``: ``observation.state`` (4,), ``observation.image`` a
    480 x 480 video, ``action`` (4,)), random content, task ``pick-place-v3``: enough for a
    policy trained on it to be evaluated by ``lerobot-eval`` in that environment (not to
    succeed there). Made by the real ``lerobot``; offline."""
    LeRobotDataset = require(
        "lerobot.datasets.lerobot_dataset", "lerobot", "make_metaworld_env_dataset"
    ).LeRobotDataset
    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "g"]},
        "observation.image": {
            "dtype": "video",
            "shape": (480, 480, 3),
            "names": ["height", "width", "channels"],
        },
        "action": {"dtype": "float32", "shape": (4,), "names": ["dx", "dy", "dz", "gripper"]},
    }
    ds = LeRobotDataset.create(
        repo_id="frameskip/metaworld_env", fps=80, features=features, root=Path(root),
        robot_type="sawyer", use_videos=True,
    )  # fmt: skip
    rng = np.random.default_rng(seed)
    try:
        for _ in range(n_episodes):
            for _ in range(length):
                ds.add_frame(
                    {
                        "observation.state": rng.normal(size=4).astype(np.float32),
                        "observation.image": rng.integers(0, 256, (480, 480, 3), dtype=np.uint8),
                        "action": np.clip(rng.normal(size=4), -1, 1).astype(np.float32),
                        "task": "pick-place-v3",
                    }
                )
            ds.save_episode()
    finally:
        ds.finalize()
    return Path(root)


# --------------------------------------------------------------------------- pyarrow writers


def _pa():
    names = ("pyarrow", "pyarrow.parquet")
    return tuple(require(name, None, "the parquet writers") for name in names)


def _episode_parts(item: Any, i: int) -> tuple[np.ndarray, np.ndarray | None, str]:
    """(actions (T, D) float32, state (T, d) float32 or None, task) from one trajectory.

    Accepts a mapping (``actions``/``action``, optional ``state``/``observation.state``
    or ``states`` mapping, ``task``), a ``frameskip.sources.Trajectory`` or an array.
    """
    state = None
    task = None
    if isinstance(item, Mapping):
        actions = item.get("actions", item.get("action"))
        if actions is None:
            raise ValueError(f"trajectory {i}: no 'actions' entry")
        state = item.get("state", item.get("observation.state"))
        if state is None and isinstance(item.get("states"), Mapping) and item["states"]:
            st = item["states"]
            state = st.get("observation.state", next(iter(st.values())))
        task = item.get("task")
    elif hasattr(item, "actions") and hasattr(item, "info"):
        actions = item.actions
        if item.states:
            state = item.states.get("observation.state", next(iter(item.states.values())))
        task = item.info.task
    else:
        actions = item
    a = np.asarray(actions, dtype=np.float32)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] == 0:
        raise ValueError(f"trajectory {i}: actions must be a non-empty (T, D) array, got {a.shape}")
    s = None
    if state is not None:
        s = np.asarray(state, dtype=np.float32)
        if s.ndim == 1:
            s = s[:, None]
        if s.shape[0] != a.shape[0]:
            raise ValueError(f"trajectory {i}: state has {s.shape[0]} rows, actions {a.shape[0]}")
    return a, s, "demo task" if task is None else str(task)


def _collect(trajectories: Sequence[Any]):
    parts = [_episode_parts(t, i) for i, t in enumerate(trajectories)]
    if not parts:
        raise ValueError("no trajectories to write")
    dims = {p[0].shape[1] for p in parts}
    if len(dims) != 1:
        raise ValueError(f"trajectories have different action dims {sorted(dims)}")
    has_state = [p[1] is not None for p in parts]
    if any(has_state) and not all(has_state):
        raise ValueError("either every trajectory has a state or none has")
    if all(has_state) and len({p[1].shape[1] for p in parts if p[1] is not None}) != 1:
        raise ValueError("trajectories have different state dims")
    return parts


def _list_array(values: np.ndarray, list_type: str):
    """Arrow list column of ``(n, w)`` float32 ``values``."""
    pa, _ = _pa()
    n, w = values.shape
    flat = pa.array(np.ascontiguousarray(values).reshape(-1), type=pa.float32())
    if list_type == "fixed":
        return pa.FixedSizeListArray.from_arrays(flat, w)
    if list_type == "list":
        offsets = pa.array(np.arange(0, n * w + 1, w, dtype=np.int32))
        return pa.ListArray.from_arrays(offsets, flat)
    raise ValueError(f"list_type must be 'fixed' or 'list', got {list_type!r}")


def _features(d_action: int, d_state: int | None, action_names: Sequence[str] | None) -> dict:
    if action_names is None and d_action == len(ACTION_NAMES):
        action_names = ACTION_NAMES
    feats: dict[str, dict] = {
        "action": {
            "dtype": "float32",
            "shape": [d_action],
            "names": list(action_names) if action_names is not None else None,
        }
    }
    if d_state is not None:
        names = list(STATE_NAMES) if d_state == len(STATE_NAMES) else None
        feats["observation.state"] = {"dtype": "float32", "shape": [d_state], "names": names}
    feats["timestamp"] = {"dtype": "float32", "shape": [1], "names": None}
    for k in _DEFAULT_FEATURE_NAMES[1:]:
        feats[k] = {"dtype": "int64", "shape": [1], "names": None}
    return feats


def _stats(x: np.ndarray) -> dict[str, list]:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    return {
        "min": x.min(axis=0).tolist(),
        "max": x.max(axis=0).tolist(),
        "mean": x.mean(axis=0).tolist(),
        "std": x.std(axis=0).tolist(),
        "count": [int(x.shape[0])],
    }


def _frame_columns(parts, fps: float, list_type: str) -> tuple:
    """All-episode column arrays (arrow) and their numpy sources for stats."""
    pa, _ = _pa()
    lengths = np.asarray([p[0].shape[0] for p in parts], dtype=np.int64)
    tasks = list(dict.fromkeys(p[2] for p in parts))
    task_of = {t: i for i, t in enumerate(tasks)}
    ep = np.repeat(np.arange(len(parts), dtype=np.int64), lengths)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    frame = np.arange(int(lengths.sum()), dtype=np.int64) - np.repeat(starts, lengths)
    np_cols: dict[str, np.ndarray] = {"action": np.concatenate([p[0] for p in parts])}
    if parts[0][1] is not None:
        np_cols["observation.state"] = np.concatenate([p[1] for p in parts])
    np_cols["timestamp"] = (frame / float(fps)).astype(np.float32)
    np_cols["frame_index"] = frame
    np_cols["episode_index"] = ep
    np_cols["index"] = np.arange(int(lengths.sum()), dtype=np.int64)
    np_cols["task_index"] = np.repeat(
        np.asarray([task_of[p[2]] for p in parts], dtype=np.int64), lengths
    )
    arrow = {}
    for k, v in np_cols.items():
        arrow[k] = _list_array(v, list_type) if v.ndim == 2 else pa.array(v)
    return arrow, np_cols, lengths, starts, tasks


def write_lerobot_v21_dataset(
    root: str | Path,
    trajectories: Sequence[Any],
    fps: int = 10,
    *,
    action_names: Sequence[str] | None = None,
    list_type: str = "fixed",
    robot_type: str | None = None,
) -> Path:
    """Write a LeRobot codebase v2.1 dataset (no video) with pyarrow.

    Layout: ``data/chunk-000/episode_000000.parquet`` (one per episode; columns
    ``action``, ``observation.state`` when given, ``timestamp``, ``frame_index``,
    ``episode_index``, ``index``, ``task_index``), ``meta/info.json``,
    ``meta/episodes.jsonl``, ``meta/tasks.jsonl``, ``meta/episodes_stats.jsonl``.
    ``trajectories``: mappings with ``actions`` (T, D), optional ``state``, ``task``
    (or ``Trajectory`` objects or bare arrays). ``action_names`` defaults to
    ``ACTION_NAMES`` for 7-D actions, else null. ``list_type`` "fixed" writes
    fixed-size lists, "list" variable lists (both occur in the wild).
    """
    pa, pq = _pa()
    root = Path(root)
    parts = _collect(trajectories)
    arrow, np_cols, lengths, starts, tasks = _frame_columns(parts, fps, list_type)
    chunks_size = 1000
    data_path = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    table = pa.table(arrow)
    (root / "meta").mkdir(parents=True, exist_ok=True)
    ep_lines, stat_lines = [], []
    for e, (a, b) in enumerate(zip(starts, starts + lengths, strict=True)):
        path = root / data_path.format(episode_chunk=e // chunks_size, episode_index=e)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table.slice(int(a), int(b - a)), path)
        ep_lines.append({"episode_index": e, "tasks": [parts[e][2]], "length": int(b - a)})
        stat_lines.append(
            {
                "episode_index": e,
                "stats": {k: _stats(v[int(a) : int(b)]) for k, v in np_cols.items()},
            }
        )
    d_state = parts[0][1].shape[1] if parts[0][1] is not None else None
    info = {
        "codebase_version": "v2.1",
        "robot_type": robot_type,
        "total_episodes": len(parts),
        "total_frames": int(lengths.sum()),
        "total_tasks": len(tasks),
        "total_videos": 0,
        "total_chunks": (len(parts) - 1) // chunks_size + 1,
        "chunks_size": chunks_size,
        "fps": int(fps),
        "splits": {"train": f"0:{len(parts)}"},
        "data_path": data_path,
        "video_path": None,
        "features": _features(parts[0][0].shape[1], d_state, action_names),
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    _write_jsonl(root / "meta" / "episodes.jsonl", ep_lines)
    _write_jsonl(
        root / "meta" / "tasks.jsonl", [{"task_index": i, "task": t} for i, t in enumerate(tasks)]
    )
    _write_jsonl(root / "meta" / "episodes_stats.jsonl", stat_lines)
    return root


def _write_jsonl(path: Path, rows: Sequence[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def write_lerobot_v30_dataset(
    root: str | Path,
    trajectories: Sequence[Any],
    fps: int = 10,
    *,
    episodes_per_file: int | None = None,
    action_names: Sequence[str] | None = None,
    list_type: str = "fixed",
    robot_type: str | None = None,
) -> Path:
    """Write a LeRobot codebase v3.0 dataset (no video) with pyarrow, as lerobot 0.6 lays it out.

    ``data/chunk-<c>/file-<f>.parquet`` hold ``episodes_per_file`` episodes each (all
    in one file by default), ``meta/episodes/chunk-000/file-000.parquet`` the episode
    table (``episode_index``, ``tasks``, ``length``, ``data/chunk_index``,
    ``data/file_index``, ``dataset_from_index``, ``dataset_to_index``, per-episode
    ``stats/<key>/<stat>``), ``meta/tasks.parquet``, ``meta/stats.json`` and
    ``meta/info.json``. Inputs as for ``write_lerobot_v21_dataset``.
    """
    pa, pq = _pa()
    root = Path(root)
    parts = _collect(trajectories)
    arrow, np_cols, lengths, starts, tasks = _frame_columns(parts, fps, list_type)
    n_ep = len(parts)
    per_file = n_ep if episodes_per_file is None else max(1, int(episodes_per_file))
    chunks_size = 1000
    data_path = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    table = pa.table(arrow)
    file_no = np.arange(n_ep) // per_file
    chunk_idx = file_no // chunks_size
    file_idx = file_no % chunks_size
    for f in range(int(file_no[-1]) + 1):
        eps = np.flatnonzero(file_no == f)
        a, b = int(starts[eps[0]]), int(starts[eps[-1]] + lengths[eps[-1]])
        path = root / data_path.format(
            chunk_index=int(chunk_idx[eps[0]]), file_index=int(file_idx[eps[0]])
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table.slice(a, b - a), path)

    ends = starts + lengths
    ep_cols: dict[str, Any] = {
        "episode_index": pa.array(np.arange(n_ep, dtype=np.int64)),
        "tasks": pa.array([[p[2]] for p in parts], type=pa.list_(pa.string())),
        "length": pa.array(lengths),
        "data/chunk_index": pa.array(chunk_idx.astype(np.int64)),
        "data/file_index": pa.array(file_idx.astype(np.int64)),
        "dataset_from_index": pa.array(starts.astype(np.int64)),
        "dataset_to_index": pa.array(ends.astype(np.int64)),
    }
    for k, v in np_cols.items():
        v2 = np.asarray(v, dtype=np.float64)
        v2 = v2[:, None] if v2.ndim == 1 else v2
        idx = starts.astype(np.int64)
        sums = np.add.reduceat(v2, idx, axis=0)
        sq = np.add.reduceat(v2 * v2, idx, axis=0)
        mean = sums / lengths[:, None]
        std = np.sqrt(np.maximum(sq / lengths[:, None] - mean**2, 0.0))
        per = {
            "min": np.minimum.reduceat(v2, idx, axis=0),
            "max": np.maximum.reduceat(v2, idx, axis=0),
            "mean": mean,
            "std": std,
        }
        for stat, arr in per.items():
            ep_cols[f"stats/{k}/{stat}"] = pa.array(list(arr), type=pa.list_(pa.float64()))
        ep_cols[f"stats/{k}/count"] = pa.array(
            [[int(n)] for n in lengths], type=pa.list_(pa.int64())
        )
    ep_cols["meta/episodes/chunk_index"] = pa.array(np.zeros(n_ep, dtype=np.int64))
    ep_cols["meta/episodes/file_index"] = pa.array(np.zeros(n_ep, dtype=np.int64))
    meta_path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    meta_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(ep_cols), meta_path)

    _write_tasks_parquet(root / "meta" / "tasks.parquet", tasks)
    stats = {k: _stats(v) for k, v in np_cols.items()}
    for s in stats.values():
        s["count"] = [int(lengths.sum())]
    (root / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))
    d_state = parts[0][1].shape[1] if parts[0][1] is not None else None
    info = {
        "codebase_version": "v3.0",
        "fps": int(fps),
        "features": _features(parts[0][0].shape[1], d_state, action_names),
        "total_episodes": n_ep,
        "total_frames": int(lengths.sum()),
        "total_tasks": len(tasks),
        "chunks_size": chunks_size,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "data_path": data_path,
        "video_path": None,
        "robot_type": robot_type,
        "splits": {"train": f"0:{n_ep}"},
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return root


def _write_tasks_parquet(path: Path, tasks: Sequence[str]) -> None:
    """``meta/tasks.parquet``: ``task_index`` with the task string as the pandas index."""
    pa, pq = _pa()
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.0.0",
    }
    table = pa.table(
        {
            "task_index": pa.array(np.arange(len(tasks), dtype=np.int64)),
            "task": pa.array(list(tasks), type=pa.string()),
        }
    ).replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
    pq.write_table(table, path)


# --------------------------------------------------------------------------- hdf5 writer


def write_robomimic_hdf5(
    path: str | Path,
    trajectories: Sequence[Any],
    *,
    demo_ids: Sequence[int] | None = None,
    env_name: str = "PickPlaceCube",
    control_freq: int = 20,
    language_instruction: str | None = None,
    image_size: int = 0,
) -> Path:
    """Write the robomimic / LIBERO HDF5 layout with h5py.

    ``data`` (attrs ``total`` = frame count, ``env_args`` = JSON with ``env_name``,
    ``type`` 1 and ``env_kwargs.control_freq``), one ``data/demo_N`` group per
    trajectory (attr ``num_samples``) with ``actions`` (T, D) float64, ``rewards``,
    ``dones`` and ``obs/robot0_eef_pos`` (T, 3) (the state's first 3 columns, else the
    integrated action xyz), ``obs/robot0_gripper_qpos`` (T, 2) when the state has 7
    columns, and ``mask/train`` listing the demos. ``demo_ids`` default to 0..E-1.
    ``language_instruction`` adds LIBERO's ``problem_info`` attribute; ``image_size``
    > 0 adds an ``obs/agentview_image`` (T, S, S, 3) uint8 camera.
    """
    h5py = require("h5py", "data", "write_robomimic_hdf5")
    path = Path(path)
    parts = _collect(trajectories)
    ids = list(range(len(parts))) if demo_ids is None else [int(i) for i in demo_ids]
    if len(ids) != len(parts) or len(set(ids)) != len(ids):
        raise ValueError("demo_ids must be unique, one per trajectory")
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as fh:
        data = fh.create_group("data")
        total = 0
        for (actions, state, _task), n in zip(parts, ids, strict=True):
            t_len = actions.shape[0]
            grp = data.create_group(f"demo_{n}")
            grp.attrs["num_samples"] = t_len
            grp.create_dataset("actions", data=actions.astype(np.float64))
            rewards = np.zeros(t_len)
            rewards[-1] = 1.0
            grp.create_dataset("rewards", data=rewards)
            dones = np.zeros(t_len, dtype=np.int64)
            dones[-1] = 1
            grp.create_dataset("dones", data=dones)
            obs = grp.create_group("obs")
            if state is not None and state.shape[1] >= 3:
                eef = state[:, :3].astype(np.float64)
            else:
                eef = np.cumsum(actions[:, : min(3, actions.shape[1])] * ACTION_SCALE, axis=0)
                eef = np.pad(eef, ((0, 0), (0, 3 - eef.shape[1]))).astype(np.float64)
            obs.create_dataset("robot0_eef_pos", data=eef)
            if state is not None and state.shape[1] == 7:
                half = 0.04 * state[:, 6:7].astype(np.float64)
                obs.create_dataset("robot0_gripper_qpos", data=np.concatenate([half, -half], 1))
            if image_size > 0:
                obs.create_dataset(
                    "agentview_image",
                    data=np.zeros((t_len, image_size, image_size, 3), dtype=np.uint8),
                    compression="gzip",
                )
            total += t_len
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(
            {
                "env_name": env_name,
                "type": 1,
                "env_kwargs": {
                    "robots": ["Panda"],
                    "controller_configs": {"type": "OSC_POSE"},
                    "control_freq": control_freq,
                    "has_renderer": False,
                    "has_offscreen_renderer": image_size > 0,
                    "use_camera_obs": image_size > 0,
                },
            }
        )
        if language_instruction is not None:
            data.attrs["problem_info"] = json.dumps(
                {
                    "problem_name": env_name,
                    "domain_name": "synthetic",
                    "language_instruction": language_instruction,
                }
            )
        mask = fh.create_group("mask")
        mask.create_dataset("train", data=np.array([f"demo_{n}".encode() for n in ids], dtype="S"))
    return path
