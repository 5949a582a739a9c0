"""Datasets with known pixel content: frame t of episode e is a uniform grey of level
``level(e, t)``, so a decoded frame shows where it came from."""

import numpy as np
import pytest

SIZE = 32
FPS = 10


def level(episode: int, t: int) -> int:
    return (20 + 40 * episode + 3 * t) % 240


def gray_frames(episode: int, length: int) -> np.ndarray:
    levels = np.array([level(episode, t) for t in range(length)], dtype=np.uint8)
    return np.broadcast_to(levels[:, None, None, None], (length, SIZE, SIZE, 3)).copy()


def write_lerobot(root, episodes, use_videos=True):
    """episodes: list of (actions (T, 4) float, images (T, SIZE, SIZE, 3) uint8)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "action": {"dtype": "float32", "shape": (4,), "names": ["x", "y", "z", "gripper"]},
        "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
        "observation.images.cam": {
            "dtype": "video" if use_videos else "image",
            "shape": (SIZE, SIZE, 3),
            "names": ["height", "width", "channels"],
        },
    }
    ds = LeRobotDataset.create(
        repo_id="test/gray", root=root, fps=FPS, features=features, use_videos=use_videos
    )
    for actions, images in episodes:
        for a, img in zip(actions, images):
            ds.add_frame(
                {
                    "action": a.astype(np.float32),
                    "observation.state": a.astype(np.float32),
                    "observation.images.cam": img,
                    "task": "look",
                }
            )
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="session")
def gray_v30(tmp_path_factory, hf_offline):
    pytest.importorskip("lerobot")
    lengths = [30, 24, 36]
    rng = np.random.default_rng(0)
    episodes = [(rng.normal(size=(n, 4)), gray_frames(e, n)) for e, n in enumerate(lengths)]
    return write_lerobot(tmp_path_factory.mktemp("gray") / "ds", episodes)


@pytest.fixture(scope="session")
def gray_images(tmp_path_factory, hf_offline):
    pytest.importorskip("lerobot")
    rng = np.random.default_rng(1)
    episodes = [(rng.normal(size=(n, 4)), gray_frames(e, n)) for e, n in enumerate([12, 15])]
    return write_lerobot(tmp_path_factory.mktemp("grayimg") / "ds", episodes, use_videos=False)


@pytest.fixture(scope="session")
def tiny_dinov2(tmp_path_factory):
    """A real transformers Dinov2Model from a tiny config (random weights), saved locally."""
    transformers = pytest.importorskip("transformers")
    import torch

    torch.manual_seed(0)
    config = transformers.Dinov2Config(
        hidden_size=32,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=14,
        image_size=56,
    )
    model = transformers.Dinov2Model(config)
    processor = transformers.BitImageProcessor(
        size={"shortest_edge": 56},
        crop_size={"height": 56, "width": 56},
        do_center_crop=True,
        image_mean=[0.485, 0.456, 0.406],
        image_std=[0.229, 0.224, 0.225],
    )
    path = tmp_path_factory.mktemp("dinov2") / "tiny"
    model.save_pretrained(path)
    processor.save_pretrained(path)
    return path
