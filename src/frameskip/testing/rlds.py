"""An RLDS dataset written by the real TensorFlow Datasets writer (a TFDS builder directory).

``write_rlds_dataset`` lays out what Open X-Embodiment datasets look like on disk:
``<root>/<name>/<version>/`` with ``dataset_info.json``, ``features.json`` and
``<name>-<split>.tfrecord-<i>-of-<n>`` shards, one serialized episode per record.

Feature spec (RLDS): ``steps`` is a ``tfds.features.Dataset`` of
``observation/{<camera>: Image, state: float32 (d,)}``, ``action`` float32 (D,),
``reward``, ``discount``, ``is_first``, ``is_last``, ``is_terminal`` and
``language_instruction``; ``episode_metadata`` holds ``episode_id`` (int64, the position of
the trajectory in the input list) and ``file_path`` (text).

TFDS orders the records by a hash of each episode's key, so the order on disk is not the
input order: use ``episode_metadata/episode_id`` to tell which input an episode came from.
Needs the ``rlds`` extra (tensorflow, tensorflow-datasets).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from frameskip.extras import require

__all__ = ["write_rlds_dataset"]


def _tfds():
    return require("tensorflow_datasets", "rlds", "writing RLDS datasets")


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
) -> Path:
    """Write ``trajectories`` as an RLDS dataset with TFDS; returns the builder directory.

    Each trajectory maps ``actions`` to a (T, D) array and optionally ``state`` to (T, d),
    ``task`` to a string and ``images`` to ``{camera: (T, H, W, 3) uint8}`` (the same
    cameras and image shapes in every trajectory; a camera may instead hold T encoded
    images as bytes, stored as given). ``image_formats`` gives each camera's encoding,
    ``"png"`` (default, lossless) or ``"jpeg"``. By default step 0 has ``is_first`` and the
    last step ``is_last`` and ``is_terminal``; a trajectory's ``is_first`` / ``is_last`` /
    ``is_terminal`` (T,) arrays replace them. ``episode_ids`` (default 0..E-1) fill
    ``episode_metadata/episode_id``. ``action_encoding`` is TFDS's Tensor encoding of the
    actions: ``"none"`` (a float list), ``"bytes"`` or ``"zlib"`` (raw bytes per step).
    """
    tfds = _tfds()
    tfds.disable_progress_bar()
    if not trajectories:
        raise ValueError("write_rlds_dataset: no trajectories")
    if num_shards < 1:
        raise ValueError(f"num_shards must be >= 1, got {num_shards}")
    ids = list(range(len(trajectories))) if episode_ids is None else list(episode_ids)
    if len(ids) != len(trajectories):
        raise ValueError("episode_ids must give one id per trajectory")
    features, images, state_dim = _feature_spec(trajectories[0], image_formats, action_encoding)

    def episodes():
        yield from _examples(trajectories, ids, images, state_dim)

    info_features = features

    with tfds.core.registered.skip_registration():

        class _Builder(tfds.core.GeneratorBasedBuilder):  # type: ignore[name-defined]
            VERSION = tfds.core.Version(version)

            def _info(self):
                return tfds.core.DatasetInfo(builder=self, features=info_features)

            def _split_generators(self, dl_manager):
                return {split: self._generate_examples()}

            def _generate_examples(self):
                yield from episodes()

        _Builder.name = name
    builder = _Builder(data_dir=str(root))
    builder.download_and_prepare(
        download_config=tfds.download.DownloadConfig(num_shards=num_shards)
    )
    return Path(builder.data_dir)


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


def _examples(trajectories, ids, images, state_dim):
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
        meta = {"episode_id": int(ids[i]), "file_path": f"episode_{i}"}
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
