import os
import socket
import subprocess
import sys

import numpy as np
import pytest

import frameskip
from frameskip import Cache, CacheMismatchError
from frameskip.sources import open_source
from frameskip.visual.pipeline import VACSettings, compute_vac

from .conftest import SIZE, write_lerobot


@pytest.fixture(scope="module")
def still_arm_moving_scene(tmp_path_factory, hf_offline):
    """Actions vary everywhere except frames 20..29, where the arm is still while the image
    changes (something moves in the scene); elsewhere the image is constant."""
    pytest.importorskip("lerobot")
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(3):
        n = 50
        actions = np.cumsum(rng.normal(0, 0.3, size=(n, 4)), axis=0)
        actions[20:30] = actions[19]
        images = np.full((n, SIZE, SIZE, 3), 60, dtype=np.uint8)
        for t in range(20, 30):
            images[t:, :, : 3 * (t - 19)] = 200
        episodes.append((actions, images))
    return write_lerobot(tmp_path_factory.mktemp("scene") / "ds", episodes)


@pytest.mark.parametrize("spec", ["pixels", "dinov2"])
def test_vac_ranks_high_where_the_image_changes_and_the_arm_is_still(
    still_arm_moving_scene, spec, tiny_dinov2
):
    source = open_source(still_arm_moving_scene)
    table = source.read_actions()
    settings = VACSettings(
        spec=spec,
        model=str(tiny_dinov2) if spec == "dinov2" else None,
        batch_size=20,
        decode_workers=2,
    )
    cfg = frameskip.FrameSkipConfig.from_dict({"importance": {"vac_max_frames": 50}})
    result = compute_vac(source, table, settings, cfg)
    assert not result.failures and result.frames_encoded == table.num_frames
    for e in range(3):
        vac = result.vac[table.offsets[e] : table.offsets[e + 1]]
        inside, outside = vac[20:30].mean(), np.r_[vac[:19], vac[31:]].mean()
        assert inside > 5 * outside, (spec, inside, outside)


def test_vac_enters_the_cache_and_is_part_of_its_key(still_arm_moving_scene, tmp_path):
    cache = Cache.build(still_arm_moving_scene, config="avi+vac", vac="pixels", out=tmp_path / "c")
    m = cache.manifest["vac"]
    assert m["encoder"] == "pixels" and "model-free" in m["label"] and m["failed_episodes"] == 0
    s = cache.scores(1)
    assert s.vac.max() == 1.0 and 20 <= int(np.argmax(s.vac)) <= 29
    with pytest.raises(CacheMismatchError, match="VAC source"):
        Cache.build(still_arm_moving_scene, config="avi+vac", out=tmp_path / "c")
    assert (
        Cache.build(
            still_arm_moving_scene, config="avi+vac", vac="pixels", out=tmp_path / "c"
        ).manifest["build_id"]
        == cache.manifest["build_id"]
    )


def test_failures_are_recorded_or_raise_in_strict_mode(
    still_arm_moving_scene, copy_dataset, tmp_path
):
    root = copy_dataset(still_arm_moving_scene)
    video = next((root / "videos").rglob("*.mp4"))
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])  # truncated
    cache = Cache.build(root, vac="pixels", out=tmp_path / "c")
    failed = {f["episode"] for f in cache.failures}
    assert failed and all(
        "reason" in f and f["camera"] == "observation.images.cam" for f in cache.failures
    )
    for ep in failed:
        np.testing.assert_array_equal(cache.scores(ep).vac, 1.0)  # constant -> uniform
    assert cache.manifest["vac"]["failed_episodes"] == len(cache.failures)
    with pytest.raises(ValueError, match="frames could not be read"):
        Cache.build(root, vac=VACSettings(spec="pixels", strict=True), out=tmp_path / "strict")
    assert not (tmp_path / "strict").exists()
    with pytest.raises(ValueError, match="no camera 'observation.images.nope'"):
        Cache.build(root, vac=VACSettings(cameras=("observation.images.nope",)), out=tmp_path / "x")


def test_precomputed_embedding_column(tmp_path, pick_place):
    from frameskip.testing import write_lerobot_v30_dataset

    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place[:3])
    # observation.state stands in for a stored per-frame embedding column.
    cache = Cache.build(root, config="avi+vac", vac="column:observation.state", out=tmp_path / "c")
    assert cache.manifest["vac"]["encoder"] == "column" and not cache.failures
    assert cache.scores(0).vac.std() > 0


def test_several_cameras_are_averaged(tmp_path, pick_place):
    import h5py

    from frameskip.testing import write_robomimic_hdf5

    path = write_robomimic_hdf5(tmp_path / "img.hdf5", pick_place[:2], image_size=24)
    rng = np.random.default_rng(0)
    with h5py.File(path, "a") as fh:  # two cameras whose content changes differently
        for name in ("demo_0", "demo_1"):
            obs = fh["data"][name]["obs"]
            n = obs["agentview_image"].shape[0]
            moving = np.cumsum(rng.integers(0, 4, size=n)).astype(np.uint8)
            obs["agentview_image"][...] = moving[:, None, None, None]
            wrist = np.zeros((n, 24, 24, 3), dtype=np.uint8)
            wrist[n // 2 :] = 200  # one jump half-way
            obs.create_dataset("eye_in_hand_image", data=wrist)
    src = open_source(path)
    cam_a, cam_b = sorted(src.camera_keys)
    cfg = frameskip.FrameSkipConfig()
    table = src.read_actions()
    a = compute_vac(src, table, VACSettings(cameras=(cam_a,)), cfg)
    b = compute_vac(src, table, VACSettings(cameras=(cam_b,)), cfg)
    both = compute_vac(src, table, VACSettings(cameras=(cam_a, cam_b)), cfg)
    assert not np.allclose(a.vac, b.vac)
    np.testing.assert_allclose(both.vac, (a.vac + b.vac) / 2)
    assert both.frames_encoded == a.frames_encoded + b.frames_encoded


def test_two_ranks_give_the_same_vac_cache(still_arm_moving_scene, tmp_path):
    pytest.importorskip("torch")
    from frameskip.distributed import cache_digest

    single = Cache.build(still_arm_moving_scene, vac="pixels", out=tmp_path / "single")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node=2",
        f"--master-port={port}",
        "-m",
        "frameskip",
        "score",
        str(still_arm_moving_scene),
        "--vac",
        "pixels",
        "--out",
        str(tmp_path / "multi"),
    ]
    run = subprocess.run(
        cmd, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"}
    )
    assert run.returncode == 0, run.stderr[-3000:]
    multi = Cache.load(tmp_path / "multi")
    assert cache_digest(multi) == cache_digest(single)
    assert multi.manifest["vac"]["key"] == single.manifest["vac"]["key"]
