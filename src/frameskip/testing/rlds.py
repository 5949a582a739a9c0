"""RLDS datasets written by the real TensorFlow Datasets writer (TFDS builder directories).

``write_rlds_dataset`` lays out what Open X-Embodiment datasets look like on disk:
``<root>/<name>/<version>/`` with ``dataset_info.json``, ``features.json`` and
``<name>-<split>.tfrecord-<i>-of-<n>`` shards, one serialized episode per record.

Feature spec (RLDS): ``steps`` is a ``tfds.features.Dataset`` of
``observation/{<camera>: Image, state: float32 (d,)}``, ``action`` float32 (D,),
``reward``, ``discount``, ``is_first``, ``is_last``, ``is_terminal`` and
``language_instruction``; ``episode_metadata`` holds ``episode_id`` (int64, the position of
the trajectory in the input list) and ``file_path`` (text).

Two more layouts of real datasets, both through ``tfds.rlds.rlds_base`` (the builder
machinery RLDS datasets are made with): :func:`write_rt1_style_dataset` (RT-1 / fractal:
``steps/action`` is a dict of ``world_vector``, ``rotation_delta``,
``gripper_closedness_action`` and a one-hot ``terminate_episode``; the task is
``observation/natural_language_instruction``) and :func:`write_rlds_base_dataset`
(float64 actions, a PNG and a JPEG camera). :func:`write_tfds_builder` writes any feature
spec and examples, for every split given, optionally under a builder config
(``<name>/<config>/<version>``).

TFDS orders the records by a hash of each episode's key, so the order on disk is not the
input order: use ``episode_metadata/episode_id`` to tell which input an episode came from.
Needs the ``rlds`` extra (tensorflow, tensorflow-datasets).
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.extras import require

__all__ = [
    "write_rlds_base_dataset",
    "write_rlds_dataset",
    "write_rt1_style_dataset",
    "write_tfds_builder",
]


def _tfds():
    return require("tensorflow_datasets", "rlds", "writing RLDS datasets")


def write_tfds_builder(
    root: str | Path,
    splits: Mapping[str, Callable[[], Iterable[tuple[str, dict]]]],
    *,
    name: str,
    features: Any = None,
    rlds_config: Any = None,
    version: str = "1.0.0",
    config: str | None = None,
    num_shards: int = 3,
) -> Path:
    """Write a TFDS builder directory with ``tfds.core.GeneratorBasedBuilder``.

    ``splits`` maps a split name to a function yielding ``(key, example)`` pairs. The
    feature spec is ``features`` (a ``tfds.features.FeaturesDict``) or, for RLDS, built
    by ``tfds.rlds.rlds_base.build_info`` from ``rlds_config`` (a
    ``rlds_base.DatasetConfig``). ``config`` names a builder config (the directory is then
    ``<root>/<name>/<config>/<version>``). Returns the builder directory.
    """
    tfds = _tfds()
    tfds.disable_progress_bar()
    if (features is None) == (rlds_config is None):
        raise ValueError("write_tfds_builder: give exactly one of features and rlds_config")
    if num_shards < 1:
        raise ValueError(f"num_shards must be >= 1, got {num_shards}")

    def info(builder):
        if rlds_config is not None:
            from tensorflow_datasets.rlds import rlds_base

            return rlds_base.build_info(rlds_config, builder)
        return tfds.core.DatasetInfo(builder=builder, features=features)

    with tfds.core.registered.skip_registration():

        class _Builder(tfds.core.GeneratorBasedBuilder):  # type: ignore[name-defined]
            VERSION = tfds.core.Version(version)
            BUILDER_CONFIGS = [tfds.core.BuilderConfig(name=config)] if config else []

            def _info(self):
                return info(self)

            def _split_generators(self, dl_manager):
                return {split: self._generate_examples(make) for split, make in splits.items()}

            def _generate_examples(self, make):
                yield from make()

        _Builder.name = name
    options = {"config": config} if config else {}
    builder = _Builder(data_dir=str(root), **options)
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(num_shards=num_shards)
    )
    return Path(builder.data_dir)


def write_rlds_dataset(
    root: str | Path,
    trajectories: Sequence[Mapping[str, Any]],
    *,
    name: str = "frameskip_rlds",
    version: str = "1.0.0",
    num_shards: int = 3,
    image_formats: Mapping[str, str] | None = None,
    split: str = "train",
    episode_ids: Sequence[int] | None = None,
    action_encoding: str = "none",
    file_paths: Sequence[str] | None = None,
    other_splits: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
    config: str | None = None,
) -> Path:
    """Write ``trajectories`` as an RLDS dataset with TFDS; returns the builder directory.

    Each trajectory maps ``actions`` to a (T, D) array and optionally ``state`` to (T, d),
    ``task`` to a string and ``images`` to ``{camera: (T, H, W, 3) uint8}`` (the same
    cameras and image shapes in every trajectory; a camera may instead hold T encoded
    images as bytes, stored as given). ``image_formats`` gives each camera's encoding,
    ``"png"`` (default, lossless) or ``"jpeg"``. By default step 0 has ``is_first`` and the
    last step ``is_last`` and ``is_terminal``; a trajectory's ``is_first`` / ``is_last`` /
    ``is_terminal`` (T,) arrays replace them. ``episode_ids`` (default 0..E-1) fill
    ``episode_metadata/episode_id`` and ``file_paths`` (default ``episode_<i>``)
    ``episode_metadata/file_path``. ``action_encoding`` is TFDS's Tensor encoding of the
    actions: ``"none"`` (a float list), ``"bytes"`` or ``"zlib"`` (raw bytes per step).
    ``other_splits`` adds splits (their episode ids 0..n-1); ``config`` a builder config.
    """
    if not trajectories:
        raise ValueError("write_rlds_dataset: no trajectories")
    ids = list(range(len(trajectories))) if episode_ids is None else list(episode_ids)
    if len(ids) != len(trajectories):
        raise ValueError("episode_ids must give one id per trajectory")
    paths = [f"episode_{i}" for i in range(len(trajectories))] if file_paths is None else file_paths
    if len(paths) != len(trajectories):
        raise ValueError("file_paths must give one path per trajectory")
    features, images, state_dim = _feature_spec(trajectories[0], image_formats, action_encoding)
    every = {split: (trajectories, ids, list(paths))}
    for other, trajs in (other_splits or {}).items():
        every[other] = (trajs, list(range(len(trajs))), [f"{other}_{i}" for i in range(len(trajs))])
    splits = {
        s: (lambda t=t, i=i, p=p: _examples(t, i, p, images, state_dim))
        for s, (t, i, p) in every.items()
    }
    return write_tfds_builder(
        root,
        splits,
        name=name,
        features=features,
        version=version,
        config=config,
        num_shards=num_shards,
    )


def write_rt1_style_dataset(
    root: str | Path,
    trajectories: Sequence[Mapping[str, Any]],
    *,
    name: str = "rt1_style",
    num_shards: int = 2,
    image_size: int = 8,
) -> Path:
    """An RT-1 / fractal-style RLDS dataset through ``tfds.rlds.rlds_base``.

    Each trajectory maps ``actions`` to (T, 7) (world vector, rotation delta, gripper),
    ``task`` to a string and optionally ``image`` to (T, H, W, 3) uint8 (else grey
    frames). ``steps/action`` is a dict: ``world_vector`` (3,), ``rotation_delta`` (3,),
    ``gripper_closedness_action`` (1,) float32 and ``terminate_episode`` (3,) int32 one-hot
    (``[0, 1, 0]``, ``[1, 0, 0]`` on the last step); the task is
    ``steps/observation/natural_language_instruction``; no episode metadata.
    """
    tfds = _tfds()
    from tensorflow_datasets.rlds import rlds_base

    def vector(n, dtype=np.float32):
        return tfds.features.Tensor(shape=(n,), dtype=dtype)

    rlds_config = rlds_base.DatasetConfig(
        name=name,
        observation_info=tfds.features.FeaturesDict(
            {
                "image": tfds.features.Image(shape=(image_size, image_size, 3)),
                "natural_language_instruction": tfds.features.Text(),
            }
        ),
        action_info=tfds.features.FeaturesDict(
            {
                "world_vector": vector(3),
                "rotation_delta": vector(3),
                "gripper_closedness_action": vector(1),
                "terminate_episode": vector(3, np.int32),
            }
        ),
        reward_info=tfds.features.Scalar(dtype=np.float32),
        discount_info=tfds.features.Scalar(dtype=np.float32),
    )

    def examples():
        for i, traj in enumerate(trajectories):
            actions = np.asarray(traj["actions"], dtype=np.float32)
            n = len(actions)
            image = traj.get("image")
            if image is None:
                image = np.full((n, image_size, image_size, 3), 128, np.uint8)
            steps = [
                {
                    "observation": {
                        "image": np.asarray(image[t], np.uint8),
                        "natural_language_instruction": str(traj.get("task") or ""),
                    },
                    "action": {
                        "world_vector": actions[t, :3],
                        "rotation_delta": actions[t, 3:6],
                        "gripper_closedness_action": actions[t, 6:7],
                        "terminate_episode": np.array(
                            [1, 0, 0] if t == n - 1 else [0, 1, 0], np.int32
                        ),
                    },
                    "reward": float(t == n - 1),
                    "discount": 1.0,
                    "is_first": t == 0,
                    "is_last": t == n - 1,
                    "is_terminal": t == n - 1,
                }
                for t in range(n)
            ]
            yield f"episode_{i}", {"steps": steps}

    return write_tfds_builder(
        root, {"train": examples}, name=name, rlds_config=rlds_config, num_shards=num_shards
    )


def write_rlds_base_dataset(
    root: str | Path,
    trajectories: Sequence[Mapping[str, Any]],
    *,
    name: str = "rlds_base_style",
    num_shards: int = 2,
    top_level_metadata: bool = False,
) -> Path:
    """An RLDS dataset through ``tfds.rlds.rlds_base`` with float64 actions and two cameras.

    Each trajectory maps ``actions`` to (T, D), ``front`` to (T, H, W, 3) uint8 (stored as
    PNG) and ``wrist`` to (T, H, W, 3) uint8 (stored as JPEG). ``episode_metadata`` holds
    ``episode_id`` (the input position) and ``file_path``; with ``top_level_metadata`` the
    two are episode fields of their own beside ``steps`` (as ``rlds_base`` writes every
    entry of ``episode_metadata_info``). ``steps/episode_index`` repeats the input position
    on every step (a per-step episode key), or holds the trajectory's ``episode_index``
    (T,) when given.
    """
    tfds = _tfds()
    from tensorflow_datasets.rlds import rlds_base

    first = trajectories[0]
    dim = int(np.asarray(first["actions"]).shape[1])
    h, w = (int(x) for x in np.asarray(first["front"]).shape[1:3])
    rlds_config = rlds_base.DatasetConfig(
        name=name,
        observation_info=tfds.features.FeaturesDict(
            {
                "front": tfds.features.Image(shape=(h, w, 3), encoding_format="png"),
                "wrist": tfds.features.Image(shape=(h, w, 3), encoding_format="jpeg"),
            }
        ),
        action_info=tfds.features.Tensor(shape=(dim,), dtype=np.float64),
        reward_info=tfds.features.Scalar(dtype=np.float64),
        discount_info=tfds.features.Scalar(dtype=np.float64),
        step_metadata_info={"episode_index": tfds.features.Scalar(dtype=np.int64)},
        episode_metadata_info=(
            {"episode_id": np.int64, "file_path": tfds.features.Text()}
            if top_level_metadata
            else {
                "episode_metadata": tfds.features.FeaturesDict(
                    {"episode_id": np.int64, "file_path": tfds.features.Text()}
                )
            }
        ),
    )

    def examples():
        for i, traj in enumerate(trajectories):
            actions = np.asarray(traj["actions"], dtype=np.float64)
            n = len(actions)
            index = traj.get("episode_index")
            index = np.full(n, i) if index is None else np.asarray(index)
            steps = [
                {
                    "observation": {
                        "front": np.asarray(traj["front"][t], np.uint8),
                        "wrist": np.asarray(traj["wrist"][t], np.uint8),
                    },
                    "action": actions[t],
                    "reward": float(t == n - 1),
                    "discount": 1.0,
                    "is_first": t == 0,
                    "is_last": t == n - 1,
                    "is_terminal": t == n - 1,
                    "episode_index": int(index[t]),
                }
                for t in range(n)
            ]
            meta = {"episode_id": i, "file_path": f"/data/raw/run_{i:03d}.npy"}
            fields = meta if top_level_metadata else {"episode_metadata": meta}
            yield f"episode_{i}", {"steps": steps, **fields}

    return write_tfds_builder(
        root, {"train": examples}, name=name, rlds_config=rlds_config, num_shards=num_shards
    )


def _feature_spec(first: Mapping[str, Any], image_formats, action_encoding: str):
    """The RLDS feature spec for trajectories shaped like ``first``; (features, camera
    shapes, state width or None)."""
    tfds = _tfds()
    action_dim = int(np.asarray(first["actions"]).reshape(len(first["actions"]), -1).shape[1])
    state_dim = None
    if first.get("state") is not None:
        state_dim = int(np.asarray(first["state"]).reshape(len(first["state"]), -1).shape[1])
    images = {cam: _image_shape(value) for cam, value in (first.get("images") or {}).items()}
    formats = {cam: (image_formats or {}).get(cam, "png") for cam in images}
    observation: dict[str, Any] = {
        cam: tfds.features.Image(shape=shape, encoding_format=formats[cam])
        for cam, shape in images.items()
    }
    if state_dim is not None:
        observation["state"] = tfds.features.Tensor(shape=(state_dim,), dtype=np.float32)
    step_features = {
        "action": tfds.features.Tensor(
            shape=(action_dim,), dtype=np.float32, encoding=action_encoding
        ),
        "reward": tfds.features.Scalar(dtype=np.float32),
        "discount": tfds.features.Scalar(dtype=np.float32),
        "is_first": np.bool_,
        "is_last": np.bool_,
        "is_terminal": np.bool_,
        "language_instruction": tfds.features.Text(),
    }
    if observation:
        step_features["observation"] = tfds.features.FeaturesDict(observation)
    features = tfds.features.FeaturesDict(
        {
            "steps": tfds.features.Dataset(step_features),
            "episode_metadata": tfds.features.FeaturesDict(
                {"episode_id": np.int64, "file_path": tfds.features.Text()}
            ),
        }
    )

    return features, images, state_dim


def _examples(trajectories, ids, paths, images, state_dim):
    """(key, example) per trajectory, in the spec of :func:`_feature_spec`."""
    for i, traj in enumerate(trajectories):
        actions = np.asarray(traj["actions"], dtype=np.float32).reshape(len(traj["actions"]), -1)
        n = actions.shape[0]
        state = traj.get("state")
        cams = traj.get("images") or {}
        flags = {
            "is_first": np.arange(n) == 0,
            "is_last": np.arange(n) == n - 1,
            "is_terminal": np.arange(n) == n - 1,
        }
        for flag in flags:
            if traj.get(flag) is not None:
                flags[flag] = np.asarray(traj[flag], dtype=bool)
        steps = []
        for t in range(n):
            obs = {cam: _image(cams[cam][t]) for cam in images}
            if state_dim is not None:
                obs["state"] = np.asarray(state[t], dtype=np.float32).reshape(state_dim)
            step = {
                "action": actions[t],
                "reward": float(t == n - 1),
                "discount": 1.0,
                **{flag: bool(values[t]) for flag, values in flags.items()},
                "language_instruction": str(traj.get("task") or ""),
            }
            if images or state_dim is not None:
                step["observation"] = obs
            steps.append(step)
        meta = {"episode_id": int(ids[i]), "file_path": str(paths[i])}
        yield f"episode_{i}", {"steps": steps, "episode_metadata": meta}


def _image_shape(value: Any) -> tuple[int, int, int] | None:
    """(H, W, 3) of a camera's frames; None (unchecked) for pre-encoded bytes."""
    if len(value) and isinstance(value[0], bytes):
        return None
    h, w, c = (int(s) for s in np.asarray(value).shape[1:])
    return h, w, c


def _image(frame: Any) -> Any:
    """A frame for TFDS's Image feature: an array, or encoded bytes kept as they are."""
    if isinstance(frame, bytes):
        return io.BytesIO(frame)
    return np.asarray(frame, dtype=np.uint8)
