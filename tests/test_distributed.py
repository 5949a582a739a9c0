import socket
import subprocess
import sys

import numpy as np
import pytest

from frameskip.cache import Cache
from frameskip.distributed import cache_digest, shard_bounds

torch = pytest.importorskip("torch")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_shard_bounds_balance_frames_and_cover_everything():
    lengths = np.array([10, 10, 10, 10, 100, 10])
    # Frame shares 40 | 110 are nearer to 75 | 75 than 140 | 10.
    assert shard_bounds(lengths, 2).tolist() == [0, 4, 6]
    assert shard_bounds(np.full(8, 5), 4).tolist() == [0, 2, 4, 6, 8]
    assert shard_bounds(np.array([5]), 3).tolist() == [0, 0, 1, 1]  # rank 0 and 1 may be empty
    for n in (1, 2, 3, 7):
        b = shard_bounds(np.random.default_rng(n).integers(1, 50, 20), n)
        assert b[0] == 0 and b[-1] == 20 and np.all(np.diff(b) >= 0)


def torchrun(args, nproc=2, timeout=240):
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        f"--nproc-per-node={nproc}",
        f"--master-port={free_port()}",
        "-m",
        "frameskip",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_two_gloo_ranks_build_the_same_cache_as_one_process(lerobot_v30, tmp_path):
    single = Cache.build(lerobot_v30, ratios=[0.1, 0.2, 0.5], out=tmp_path / "single")
    run = torchrun(
        ["score", str(lerobot_v30), "--ratios", "0.1,0.2,0.5", "--out", str(tmp_path / "multi")]
    )
    assert run.returncode == 0, run.stdout + run.stderr
    multi = Cache.load(tmp_path / "multi")
    assert cache_digest(multi) == cache_digest(single)
    # The single-process build streams chunk by chunk; the ranks score shares in memory:
    # every array file is byte-identical (same sizes and checksums).
    assert multi.manifest["files"] == single.manifest["files"]
    assert multi.manifest["config_hash"] == single.manifest["config_hash"]
    assert run.stdout.count("cache:") == 1  # the summary is printed by rank 0 only
    # A second distributed run finds the cache and reuses it.
    again = torchrun(
        ["score", str(lerobot_v30), "--ratios", "0.1,0.2", "--out", str(tmp_path / "multi")]
    )
    assert again.returncode == 0, again.stderr
    assert Cache.load(tmp_path / "multi").manifest["build_id"] == multi.manifest["build_id"]


def test_more_ranks_than_episodes(tmp_path, pick_place):
    from frameskip.testing import write_lerobot_v30_dataset

    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place[:1])
    run = torchrun(["score", str(root), "--out", str(tmp_path / "c")], nproc=2)
    assert run.returncode == 0, run.stderr
    assert cache_digest(Cache.load(tmp_path / "c")) == cache_digest(
        Cache.build(root, out=tmp_path / "s")
    )


VOLATILE = ("created", "build_id", "timings")


def comparable(manifest: dict) -> dict:
    """A manifest without what legitimately differs between two builds (times, ids)."""
    out = {k: v for k, v in manifest.items() if k not in VOLATILE}
    out["vac"] = {k: v for k, v in manifest["vac"].items() if k != "seconds"}
    return out


@pytest.mark.parametrize("damaged", [False, True])
def test_distributed_vac_build_keeps_the_vac_record(
    damaged, lerobot_v30_real, copy_dataset, tmp_path
):
    root = copy_dataset(lerobot_v30_real)
    if damaged:
        video = next((root / "videos").rglob("*.mp4"))
        video.write_bytes(video.read_bytes()[: video.stat().st_size // 2])  # truncated
    single = Cache.build(root, vac="pixels", ratios=[0.2], out=tmp_path / "single")
    assert bool(single.failures) == damaged
    assert single.manifest["vac"]["encoder"] == "pixels"
    run = torchrun(
        ["score", str(root), "--vac", "pixels", "--ratios", "0.2", "--out", str(tmp_path / "multi")]
    )
    assert run.returncode == 0, run.stdout + run.stderr
    multi = Cache.load(tmp_path / "multi")
    assert comparable(multi.manifest) == comparable(single.manifest)
    encoded = multi.manifest["vac"]["frames_encoded"]
    assert encoded == single.manifest["vac"]["frames_encoded"] and (encoded > 0) != damaged
    assert cache_digest(multi) == cache_digest(single)
    assert f"failures: {len(single.failures)}" in run.stdout and "VAC: off" not in run.stdout
