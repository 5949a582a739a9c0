import json
import shutil

import numpy as np
import pytest

from frameskip.sources import open_source
from frameskip.visual.frames import FrameError, decode_video, open_frames

from .conftest import FPS, SIZE, level

av = pytest.importorskip("av")


def test_v30_multi_episode_video_gives_the_right_episode_and_time(gray_v30):
    reader = open_frames(open_source(gray_v30))
    assert reader.camera == "observation.images.cam"
    for episode, frames in ((0, [0, 7, 29]), (1, [0, 5, 23]), (2, [3, 35])):
        images = reader.read(episode, frames)
        assert images.shape == (len(frames), SIZE, SIZE, 3) and images.dtype == np.uint8
        means = images.reshape(len(frames), -1).mean(axis=1)
        np.testing.assert_allclose(means, [level(episode, t) for t in frames], atol=2.5)


def test_frames_match_lerobots_own_decoder(lerobot_v30_real):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    source = open_source(lerobot_v30_real)
    reader = open_frames(source)
    base = LeRobotDataset("demo/pick_place", root=lerobot_v30_real)
    for info in source.episodes()[2:5]:
        frames = [0, info.length // 2, info.length - 1]
        mine = reader.read(info.episode_index, frames).astype(np.float32) / 255
        for k, t in enumerate(frames):
            theirs = base[info.global_from + t]["observation.images.front"].permute(1, 2, 0).numpy()
            assert np.abs(mine[k] - theirs).mean() < 0.02


def test_image_columns(gray_images):
    reader = open_frames(open_source(gray_images))
    images = reader.read(1, [0, 14])
    np.testing.assert_allclose(
        images.reshape(2, -1).mean(axis=1), [level(1, 0), level(1, 14)], atol=1
    )


def write_h264(path, frames, fps=FPS):
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = SIZE, SIZE, "yuv420p"
        for img in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


def test_v21_per_episode_h264_videos(tmp_path, lerobot_v21):
    from .conftest import gray_frames

    root = tmp_path / "v21"
    shutil.copytree(lerobot_v21, root)
    info = json.loads((root / "meta" / "info.json").read_text())
    info["video_path"] = (
        "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
    )
    info["features"]["observation.images.top"] = {
        "dtype": "video",
        "shape": [SIZE, SIZE, 3],
        "names": ["height", "width", "channel"],
    }
    (root / "meta" / "info.json").write_text(json.dumps(info))
    source = open_source(root)
    for e in source.episodes():
        write_h264(
            root / f"videos/chunk-000/observation.images.top/episode_{e.episode_index:06d}.mp4",
            gray_frames(e.episode_index % 5, e.length),
        )
    reader = open_frames(source, "observation.images.top")
    frames = [0, 10, source.episodes()[3].length - 1]
    means = reader.read(3, frames).reshape(3, -1).mean(axis=1)
    np.testing.assert_allclose(means, [level(3, t) for t in frames], atol=2.5)


def test_hdf5_image_arrays(tmp_path, pick_place):
    from frameskip.testing import write_robomimic_hdf5

    path = write_robomimic_hdf5(tmp_path / "img.hdf5", pick_place[:2], image_size=24)
    source = open_source(path)
    reader = open_frames(source)
    images = reader.read(1, [0, 3, 9])
    assert images.shape == (3, 24, 24, 3)
    with pytest.raises(FrameError, match="no image array"):
        reader.read(7, [0])


def test_missing_camera_and_missing_truncated_corrupt_videos(gray_v30, tmp_path):
    source = open_source(gray_v30)
    with pytest.raises(ValueError, match="no camera 'observation.images.nope'; the dataset has"):
        open_frames(source, "observation.images.nope")
    video = next((gray_v30 / "videos").rglob("*.mp4"))
    with pytest.raises(FrameError, match="missing"):
        decode_video(tmp_path / "none.mp4", np.array([0.0]), FPS, 4)
    truncated = tmp_path / "truncated.mp4"
    truncated.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    with pytest.raises(FrameError, match="episode 2"):
        decode_video(truncated, np.array([0.0, 8.0]), FPS, 2)
    garbage = tmp_path / "garbage.mp4"
    garbage.write_bytes(b"\x00not a video" * 100)
    with pytest.raises(FrameError, match="cannot decode"):
        decode_video(garbage, np.array([0.0]), FPS, 1)
    with pytest.raises(FrameError, match="ends before"):
        decode_video(video, np.array([0.0, 500.0]), FPS, 0)
