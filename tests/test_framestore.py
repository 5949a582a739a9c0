"""The retained-frame store against a real two-camera AV1 LeRobotDataset."""

from __future__ import annotations

import json
import os
import pickle
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("lerobot")

from lerobot.datasets import video_utils  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

from frameskip import Cache  # noqa: E402
from frameskip.cache.format import POINTER  # noqa: E402
from frameskip.framestore import (  # noqa: E402
    Codec,
    CodecError,
    FrameStore,
    LeRobotRows,
    StoreError,
    StoreMismatchError,
    build_store,
    default_store_path,
    needed_frames,
    resize,
    stores_of,
)
from frameskip.testing import assert_same_item  # noqa: E402
from frameskip.training import (  # noqa: E402
    FrameSkipBatchSampler,
    FrameSkipDataset,
    RatioSchedule,
    unpack_metadata,
)

FRONT, WRIST = "observation.images.front", "observation.images.wrist"
DELTA = {"action": [0.0, 0.1, 0.2], FRONT: [-0.1, 0.0], WRIST: [-0.1, 0.0]}


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory, hf_offline):
    from frameskip.testing import make_lerobot_demo_dataset

    root = tmp_path_factory.mktemp("cams") / "pick_place"
    make_lerobot_demo_dataset(root, n_episodes=4, seed=5, image_size=48, extra_cameras=[WRIST])
    cache = Cache.build(root, ratios=[0.2, 0.5], out=root.parent / "cache")
    return root, cache


@pytest.fixture(scope="module")
def store(two_cameras):
    root, cache = two_cameras
    report = build_store(cache, 0.2, delta_indices=[-1, 0])
    assert report.rebuilt and report.path == default_store_path(cache, 0.2)
    return FrameStore.load(report.path)


def open_base(root, **kw):
    return LeRobotDataset("demo/cams", root=root, **kw)


class CountingDecoder:
    """Counts calls of LeRobot's torchcodec frame decoder, which LeRobot's reader and the
    store's fallback both end in (the real decoder still runs)."""

    def __init__(self, monkeypatch):
        self.calls = 0
        original = video_utils.decode_video_frames_torchcodec

        def counting(*args, **kwargs):
            self.calls += 1
            return original(*args, **kwargs)

        monkeypatch.setattr(video_utils, "decode_video_frames_torchcodec", counting)


JPEG_MAE, JPEG_PSNR = 3.0, 30.0  # q90 on these 48 px renders (uint8 levels, dB); see docs


@pytest.fixture(scope="module")
def png_store(two_cameras):
    root, cache = two_cameras
    return FrameStore.load(build_store(cache, 0.2, delta_indices=[-1, 0], codec="png").path)


@pytest.fixture(scope="module")
def jpeg_store(two_cameras):
    root, cache = two_cameras
    return FrameStore.load(build_store(cache, 0.2, delta_indices=[-1, 0], codec="jpeg").path)


def test_codec_settings_are_validated():
    assert Codec.of("jpeg") == Codec("jpeg", 90) and Codec.of("jpeg", 75).label == "jpeg-q75"
    assert Codec.of("png").exact and not Codec.of("jpeg").exact and not Codec.of().encoded
    with pytest.raises(CodecError, match="unknown frame codec 'webp'"):
        Codec.of("webp")
    with pytest.raises(CodecError, match="jpeg codec only"):
        Codec.of("png", 90)
    with pytest.raises(CodecError, match=r"\[1, 100\], got 0"):
        Codec.of("jpeg", 0)
    with pytest.raises(CodecError, match="not 2"):
        Codec.of("jpeg").check_shape([2, 8, 8])


def test_error_statistics_of_a_known_difference():
    from frameskip.framestore.codec import ErrorStats

    reference = np.full((2, 3, 4, 4), 100, dtype=np.uint8)
    stored = reference.copy()
    stored[1] += 2  # frame 1 off by 2 everywhere: MSE 4 there, 2 over both frames
    stats = ErrorStats()
    stats.add(stored[:1], reference[:1])
    other = ErrorStats()
    other.add(stored[1:], reference[1:])
    stats.merge(other)  # blocks and ranks add up
    record = stats.record()
    assert record["mae"] == 1.0 and record["max_abs_error"] == 2 and record["pixels"] == 96
    assert record["psnr_db"] == pytest.approx(10 * np.log10(255**2 / 2), abs=1e-3)
    assert record["min_frame_psnr_db"] == pytest.approx(10 * np.log10(255**2 / 4), abs=1e-3)
    exact = ErrorStats()
    exact.add(reference, reference)
    assert exact.record()["psnr_db"] is None and exact.record()["max_abs_error"] == 0


def test_png_store_is_exact_and_serves_items_equal_to_the_base(
    two_cameras, store, png_store, monkeypatch
):
    root, cache = two_cameras
    assert png_store.path == default_store_path(cache, 0.2, Codec.of("png")) != store.path
    assert png_store.codec == Codec("png") and png_store.manifest["parts"] == [
        0,
        store.positions.size,
    ]
    every = np.arange(store.positions.size)
    for key in (FRONT, WRIST):
        assert np.array_equal(png_store.frames(key, every), store.camera(key)), key
        assert png_store.manifest["errors"][key]["max_abs_error"] == 0
    assert png_store.bytes() < store.bytes()
    base = open_base(root, delta_timestamps=DELTA)
    ds = FrameSkipDataset(base, cache, frames=png_store.path)
    decoder = CountingDecoder(monkeypatch)
    indices = list(range(0, len(base), 2))
    pruned = ds.__getitems__([(i, 0.2) for i in indices])
    assert decoder.calls == 0
    for i, item in zip(indices, pruned):
        assert_same_item(item, base[ds.remap_index(i, 0.2)])
    for i, item in zip(indices, ds.__getitems__([(i, 1.0) for i in indices])):
        assert_same_item(item, base[i])
    uint8 = open_base(root, delta_timestamps=DELTA, return_uint8=True)
    ds = FrameSkipDataset(uint8, cache, frames=png_store)
    for i in (0, 9, len(base) - 1):
        assert_same_item(ds[(i, 0.2)], uint8[ds.remap_index(i, 0.2)])


def test_jpeg_store_items_are_the_base_items_within_the_stated_tolerance(
    two_cameras, store, jpeg_store, tmp_path, monkeypatch
):
    root, cache = two_cameras
    assert jpeg_store.codec == Codec("jpeg", 90)
    assert jpeg_store.path.name.endswith(".frames-r0.2-jpeg-q90")
    every = np.arange(store.positions.size)
    for key in (FRONT, WRIST):
        decoded = jpeg_store.frames(key, every).astype(np.int16)
        video = store.camera(key).astype(np.int16)  # the video-decoded frames, exactly
        mae = float(np.abs(decoded - video).mean())
        psnr = 10 * np.log10(255**2 / float(((decoded - video) ** 2).mean()))
        recorded = jpeg_store.manifest["errors"][key]
        assert recorded["mae"] == pytest.approx(mae) and recorded["pixels"] == video.size
        assert recorded["psnr_db"] == pytest.approx(psnr, abs=1e-3)
        assert 0 < mae <= JPEG_MAE and psnr >= JPEG_PSNR, (key, mae, psnr)
    assert jpeg_store.bytes() * 3 < store.bytes()
    base = open_base(root, delta_timestamps=DELTA)
    ds = FrameSkipDataset(base, cache, frames=jpeg_store)
    decoder = CountingDecoder(monkeypatch)
    indices = list(range(1, len(base), 3))
    pruned = ds.__getitems__([(i, 0.2) for i in indices])
    assert decoder.calls == 0
    for i, item in zip(indices, pruned):
        want = base[ds.remap_index(i, 0.2)]
        cameras = {FRONT, WRIST}
        assert_same_item(
            {k: v for k, v in item.items() if k not in cameras},
            {k: v for k, v in want.items() if k not in cameras},
        )
        for key in cameras:
            got, ref = item[key], want[key]
            assert got.dtype == ref.dtype == torch.float32 and got.shape == ref.shape
            assert float((got - ref).abs().mean()) * 255 <= JPEG_MAE
    # Blocks are encoded alone: another block size writes the same bytes.
    again = build_store(
        cache, 0.2, delta_indices=[-1, 0], codec="jpeg", chunk=3, out=tmp_path / "b"
    )
    name = f"cameras/{FRONT}.part-00000.bin"
    again_gen = FrameStore.load(again.path).generation_path
    assert (again_gen / name).read_bytes() == (jpeg_store.generation_path / name).read_bytes()


def test_encoded_build_streams_block_by_block(two_cameras, tmp_path, monkeypatch):
    """Each block of decoded frames is encoded and on disk before the next one is decoded:
    the build holds one block, whatever the dataset size."""
    from frameskip.framestore.decode import _Decoder

    root, cache = two_cameras
    out = tmp_path / "streamed"
    written: list[int] = []
    original = _Decoder.__call__

    def watching(self, episode, key, timestamps, **kwargs):
        parts = list(out.glob(f".gen-*.tmp-*/cameras/{FRONT}.part-00000.bin"))
        if key == FRONT and parts:
            written.append(parts[0].stat().st_size)
        return original(self, episode, key, timestamps, **kwargs)

    monkeypatch.setattr(_Decoder, "__call__", watching)
    report = build_store(cache, 0.2, cameras=[FRONT], codec="jpeg", chunk=2, out=out)
    assert len(written) >= report.frames // 2 - 1  # one call per block of 2 frames
    assert written[0] == 0 and all(b >= a for a, b in zip(written, written[1:]))
    assert written[len(written) // 2] > 0  # half-way through, frames already reached the file


def test_codec_and_quality_are_part_of_the_fingerprint(two_cameras, jpeg_store, tmp_path):
    root, cache = two_cameras
    out = tmp_path / "q"
    build_store(cache, 0.2, codec="jpeg", quality=80, out=out)
    with pytest.raises(StoreMismatchError, match="codec.quality: store 80, now 90"):
        build_store(cache, 0.2, codec="jpeg", out=out)
    with pytest.raises(StoreMismatchError, match='codec.name: store "jpeg", now "png"'):
        build_store(cache, 0.2, codec="png", out=out)
    with pytest.raises(StoreMismatchError, match='codec.name: store "jpeg", now "raw"'):
        build_store(cache, 0.2, out=out)
    assert not build_store(cache, 0.2, codec="jpeg", quality=80, out=out).rebuilt
    assert build_store(cache, 0.2, codec="png", out=out, force=True).codec == "png"


def _writable_copy(source, target):
    import shutil

    shutil.copytree(source, target)
    for path in target.rglob("*"):
        path.chmod(0o755 if path.is_dir() else 0o644)
    return target


def _generation(root):
    """The generation folder a store's CURRENT names (read without loading the store)."""
    return root / (root / POINTER).read_text().strip()


def _rerecord(root, *names):
    """Record the files ``names`` of a store's generation in its manifest as they are now
    (a store damaged consistently with its manifest, to reach the checks behind it)."""
    from frameskip.cache.format import file_checksum

    gen = _generation(root)
    manifest = json.loads((gen / "manifest.json").read_text())
    for name in names:
        manifest["files"][name] = {
            "bytes": (gen / name).stat().st_size,
            "xxh3_128": file_checksum(gen / name),
        }
    (gen / "manifest.json").write_text(json.dumps(manifest))


def test_damaged_encoded_stores_are_refused_naming_the_file(jpeg_store, tmp_path):
    data = f"cameras/{FRONT}.part-00000.bin"
    offsets_name = f"cameras/{FRONT}.part-00000.offsets.npy"
    copy = _writable_copy(jpeg_store.path, tmp_path / "cut")
    gen = _generation(copy)
    (gen / data).write_bytes((gen / data).read_bytes()[:-10])
    with pytest.raises(StoreError, match=rf"{data}: \d+ bytes, the manifest records \d+"):
        FrameStore.load(copy)
    _rerecord(copy, data)  # the manifest agrees: the offsets still refuse it
    with pytest.raises(StoreError, match=f"offsets.npy: offsets span .* {data} holds"):
        FrameStore.load(copy)
    copy = _writable_copy(jpeg_store.path, tmp_path / "order")
    gen = _generation(copy)
    offsets = np.load(gen / offsets_name)
    offsets[3], offsets[4] = offsets[4], offsets[3]
    np.save(gen / offsets_name, offsets)
    with pytest.raises(StoreError, match=f"{offsets_name}: fails its checksum"):
        FrameStore.load(copy)
    _rerecord(copy, offsets_name)
    with pytest.raises(StoreError, match="offsets do not grow at frame 3"):
        FrameStore.load(copy)
    copy = _writable_copy(jpeg_store.path, tmp_path / "garbage")
    gen = _generation(copy)
    raw = bytearray((gen / data).read_bytes())
    begin, end = int(offsets[5]), int(offsets[6])
    raw[begin:end] = b"\x00" * (end - begin)  # frame 5 is no JPEG any more
    (gen / data).write_bytes(bytes(raw))
    damaged = FrameStore.load(copy)  # the index holds; the frame itself is refused when read
    assert np.array_equal(damaged.frames(FRONT, [4]), jpeg_store.frames(FRONT, [4]))
    with pytest.raises(StoreError, match=rf"{data}: frame 5 \(episode \d+, timestep \d+, bytes "):
        damaged.frames(FRONT, [4, 5])
    with pytest.raises(StoreError, match=rf"{data}: frame 5 .* fails its checksum"):
        FrameStore.load(copy, verify="full")
    sums = f"cameras/{FRONT}.xxh3.npy"
    recorded = np.load(gen / sums)
    recorded[5] = _digest(raw[begin:end])
    np.save(gen / sums, recorded)
    _rerecord(copy, sums, data)  # checksums that vouch for the zeros: the decoder refuses them
    with pytest.raises(StoreError, match=rf"{data}: frame 5 \(bytes {begin}-{end}\) does not"):
        FrameStore.load(copy).frames(FRONT, [4, 5])
    copy = _writable_copy(jpeg_store.path, tmp_path / "manifest")
    gen = _generation(copy)
    manifest = json.loads((gen / "manifest.json").read_text())
    for field, value, message in [
        ("parts", [0, 5], "parts is"),
        ("cameras", {"../x": [3, 48, 48]}, "not a plain file name"),
        ("cameras", {FRONT: [3, 48]}, "not \\[channels"),
        ("codec", {"name": "gif"}, "unknown frame codec"),
        ("format", "frameskip-frames/2", "another version"),
        ("files", {**manifest["files"], "extra.npy": manifest["files"][data]}, "unexpected"),
        ("build_id", "x", "build_id is 'x'"),
        ("complete", False, "an unfinished build"),
    ]:
        (gen / "manifest.json").write_text(json.dumps({**manifest, field: value}))
        with pytest.raises(StoreError, match=message):
            FrameStore.load(copy)
    (gen / "manifest.json").write_text(json.dumps(manifest))
    (gen / offsets_name).unlink()
    with pytest.raises(StoreError, match="offsets.npy is missing"):
        FrameStore.load(copy)
    with pytest.raises(StoreError, match="holds jpeg-q90 frames, not a raw array"):
        jpeg_store.camera(FRONT)


def _digest(data) -> int:
    import xxhash

    return xxhash.xxh3_64_intdigest(bytes(data))


def test_needed_frames_are_retained_frames_and_their_offsets():
    got = needed_frames(np.array([0, 4, 9]), 10, [-1, 0, 2])
    assert got.tolist() == [0, 2, 3, 4, 6, 8, 9]


def test_store_holds_what_pruned_batches_load_and_little_more(two_cameras, store):
    root, cache = two_cameras
    assert store.cameras == [FRONT, WRIST] and store.ratio == 0.2
    assert store.camera(FRONT).dtype == np.uint8 and store.camera(FRONT).shape[1:] == (3, 48, 48)
    expected = []
    for row, ep in enumerate(cache.episodes.tolist()):
        frames = needed_frames(cache.retained(ep, 0.2), int(cache.lengths[row]), [-1, 0])
        expected += (int(cache.global_from[row]) + frames).tolist()
    assert store.positions.tolist() == expected
    share = store.positions.size / cache.num_frames
    kept = sum(cache.retained(e, 0.2).size for e in cache.episodes.tolist()) / cache.num_frames
    assert kept <= share <= 2 * kept + 0.05  # retained frames plus their previous frames


def test_pruned_items_come_from_the_store_equal_to_the_base(two_cameras, store, monkeypatch):
    root, cache = two_cameras
    base = open_base(root, delta_timestamps=DELTA)
    ds = FrameSkipDataset(base, cache, frames=store.path)
    decoder = CountingDecoder(monkeypatch)
    indices = list(range(0, len(base), 3))
    pruned = ds.__getitems__([(i, 0.2) for i in indices])
    assert decoder.calls == 0  # every image of the pruned batch came from the store
    assert isinstance(ds.store._rows, LeRobotRows)  # and the rest from numpy columns
    for i, item in zip(indices, pruned):
        assert_same_item(item, base[ds.remap_index(i, 0.2)])
    # An episode subset (positions differ from global indices), through the same path.
    sub = open_base(root, delta_timestamps=DELTA, episodes=[1, 3])
    ds_sub = FrameSkipDataset(sub, cache, frames=store)
    for i in range(0, len(sub), 5):
        assert_same_item(ds_sub[(i, 0.2)], sub[ds_sub.remap_index(i, 0.2)])
    # A full-frame batch decodes exactly the items whose frames the store lacks, per camera.
    decoder.calls = 0
    full_indices = list(range(len(base)))
    full = ds.__getitems__([(i, 1.0) for i in full_indices])
    held = set(store.positions.tolist())
    starts = {int(g): int(g) for g in cache.global_from}
    lacking = 0
    for i in full_indices:
        start = max(s for s in starts if s <= i)
        lacking += not {max(i - 1, start), i} <= held  # the frames DELTA reaches
    assert 0 < lacking < len(full_indices) and decoder.calls == 2 * lacking
    for i, item in zip(full_indices, full):
        assert_same_item(item, base[i])
    for i in (0, -1, len(base) // 2):  # plain indices are full-frame items
        assert_same_item(ds[i], base[i])
    # uint8 output and image transforms are the base's too.
    flipped = open_base(root, delta_timestamps=DELTA, image_transforms=lambda x: x.flip(-1))
    ds = FrameSkipDataset(flipped, cache, frames=store)
    for i in (1, 17, len(base) - 1):
        assert_same_item(ds[(i, 0.2)], flipped[ds.remap_index(i, 0.2)])


def test_items_kept_across_batches_keep_their_frames(two_cameras, store, jpeg_store):
    """Batches are read into arrays reused from batch to batch only once no item of the
    previous batch holds them: items a caller keeps are never overwritten."""
    root, cache = two_cameras
    for uint8, frames in ((False, store), (True, store), (False, jpeg_store)):
        base = open_base(root, delta_timestamps=DELTA, return_uint8=uint8)
        ds = FrameSkipDataset(base, cache, frames=frames)
        first = ds.__getitems__([(i, 0.2) for i in range(0, 60, 3)])
        copies = [item[FRONT].clone() for item in first]
        ds.__getitems__([(i, 0.2) for i in range(61, 121, 3)])  # other frames, same shapes
        assert all(torch.equal(item[FRONT], c) for item, c in zip(first, copies))
        buffers = ds.store._buffers._arrays

        def ids(buffers=buffers):
            return {name: id(array) for name, array in buffers.items()}

        del first, copies
        ds.__getitems__([(i, 0.2) for i in range(1, 61, 3)])
        free = ids()
        ds.__getitems__([(i, 0.2) for i in range(2, 62, 3)])  # nothing kept: reused
        assert ids() == free
        kept = ds.__getitems__([(i, 0.2) for i in range(1, 61, 3)])
        ds.__getitems__([(i, 0.2) for i in range(2, 62, 3)])
        assert ids() != free and kept  # the kept batch's arrays were left alone


def test_frames_outside_the_store_are_decoded(two_cameras, tmp_path, monkeypatch):
    root, cache = two_cameras
    only_current = build_store(cache, 0.2, cameras=[FRONT], out=tmp_path / "front")
    assert only_current.cameras == [FRONT]
    base = open_base(root, delta_timestamps=DELTA)  # wants frame t - 1 too, and the wrist
    ds = FrameSkipDataset(base, cache, frames=only_current.path)
    decoder = CountingDecoder(monkeypatch)
    indices = list(range(1, len(base), 7))
    for i, item in zip(indices, ds.__getitems__([(i, 0.2) for i in indices])):
        assert_same_item(item, base[ds.remap_index(i, 0.2)])
    assert decoder.calls >= len(indices)  # wrist always, front when t - 1 is not stored
    # A store at another ratio holds some of the frames: the rest decode, values equal.
    ds = FrameSkipDataset(base, cache, frames=only_current.path)
    for i in (0, 5, 40):
        assert_same_item(ds[(i, 0.5)], base[ds.remap_index(i, 0.5)])


def test_dataloader_with_persistent_workers_and_resume(two_cameras, store):
    root, cache = two_cameras
    base = open_base(root, delta_timestamps=DELTA)
    ds = FrameSkipDataset(base, cache, frames=store, metadata=True)
    assert pickle.loads(pickle.dumps(ds)).store.store.positions.size == store.positions.size
    schedule = RatioSchedule(warmup_steps=1, pruned_batches=2, full_batches=1)
    sampler = FrameSkipBatchSampler(list(range(0, len(ds), 2)), 6, schedule)
    loader = torch.utils.data.DataLoader(
        ds, batch_sampler=sampler, num_workers=2, persistent_workers=True
    )
    seen = []
    for _ in range(2):
        for batch in loader:
            info = unpack_metadata(batch.pop("frameskip"))
            reference = torch.utils.data.default_collate(
                [base[j] for j in info["frameskip.remapped_index"].tolist()]
            )
            assert_same_item(batch, reference)
            seen.append(float(info["frameskip.ratio"][0]))
    assert seen == [float(schedule.ratio(n)) for n in range(len(seen))] and 0.2 in seen
    state = sampler.state_dict(step=4)
    again = FrameSkipBatchSampler(list(range(0, len(ds), 2)), 6, schedule)
    again.load_state_dict(state)
    resumed = torch.utils.data.DataLoader(ds, batch_sampler=again, num_workers=2)
    first = next(iter(resumed))
    assert float(unpack_metadata(first["frameskip"])["frameskip.ratio"][0]) == schedule.ratio(4)


def test_resized_store_resizes_every_batch_alike(two_cameras, tmp_path):
    root, cache = two_cameras
    small = build_store(cache, 0.2, size=32, out=tmp_path / "small")
    assert FrameStore.load(small.path).camera(WRIST).shape[1:] == (3, 32, 32)
    base = open_base(root)
    ds = FrameSkipDataset(base, cache, frames=small.path)
    uint8 = open_base(root, return_uint8=True)
    for ratio in (0.2, 1.0):
        for i in (3, 30):
            item = ds[(i, ratio)]
            j = ds.remap_index(i, ratio)
            want = resize(uint8[j][FRONT][None], 32)[0]
            assert item[FRONT].dtype == torch.float32 and item[FRONT].shape == (3, 32, 32)
            assert torch.equal(item[FRONT], (want / 255.0).type(torch.float32))


def test_mismatches_are_refused_naming_what_differs(two_cameras, store, tmp_path):
    root, cache = two_cameras
    with pytest.raises(StoreMismatchError, match='decoder.backend: store "torchcodec"'):
        FrameSkipDataset(open_base(root, video_backend="pyav"), cache, frames=store)
    with pytest.raises(StoreMismatchError, match="decoder.tolerance_s"):
        FrameSkipDataset(open_base(root, tolerance_s=0.05), cache, frames=store)
    other = Cache.build(root, ratios=[0.2], out=tmp_path / "other", config="random")
    assert other.config_hash != cache.config_hash
    with pytest.raises(StoreMismatchError, match="cache.config_hash: store"):
        FrameSkipDataset(open_base(root), other, frames=store)
    with pytest.raises(StoreMismatchError, match="delta_indices"):
        build_store(cache, 0.2, delta_indices=[0])  # the default path holds [-1, 0]
    assert not build_store(cache, 0.2, delta_indices=[-1, 0]).rebuilt  # up to date: kept
    with pytest.raises(ValueError, match="not a video key"):
        build_store(cache, 0.2, cameras=["observation.state"], out=tmp_path / "x")
    with pytest.raises(KeyError, match="ratio 0.3"):
        build_store(cache, 0.3, out=tmp_path / "y")


def test_damaged_stores_do_not_load(two_cameras, store, tmp_path):
    copy = _writable_copy(store.path, tmp_path / "copy")
    gen = _generation(copy)
    array = gen / "cameras" / f"{FRONT}.npy"
    array.write_bytes(array.read_bytes()[:-100])
    with pytest.raises(StoreError, match=f"{FRONT}.npy: \\d+ bytes, the manifest records"):
        FrameStore.load(copy)
    (gen / "manifest.json").write_text("{not json")
    with pytest.raises(StoreError, match="unreadable manifest"):
        FrameStore.load(copy)
    with pytest.raises(StoreError, match="not a frame store"):
        FrameStore.load(tmp_path)
    (copy / POINTER).write_text("gen-../../etc\n")
    with pytest.raises(StoreError, match="CURRENT: holds .* not gen-<32 hex>"):
        FrameStore.load(copy)
    linked = _writable_copy(store.path, tmp_path / "linked")
    gen = _generation(linked)
    (gen / "cameras").rename(tmp_path / "elsewhere")
    (gen / "cameras").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(StoreError, match="cameras is a symbolic link .* must not point outside"):
        FrameStore.load(linked)


def test_store_files_are_read_only_and_a_rewrite_after_load_is_refused(
    two_cameras, store, tmp_path
):
    root, cache = two_cameras
    for file in (p for p in store.generation_path.rglob("*") if p.is_file()):
        assert file.stat().st_mode & 0o7777 == 0o444, file
    copy = _writable_copy(store.path, tmp_path / "copy")
    gen = _generation(copy)
    ds = FrameSkipDataset(open_base(root), cache, frames=copy)
    sent = pickle.dumps(ds)  # as a DataLoader hands it to a spawned worker
    target = max((p for p in (gen / "cameras").iterdir()), key=lambda p: p.stat().st_size)
    name = f"{gen.name}/{target.relative_to(gen).as_posix()}"
    time.sleep(0.05)  # past the file-system clock's tick, however coarse
    with open(target, "r+b") as fh:  # the same file and size, other bytes
        fh.seek(-64, os.SEEK_END)
        tail = fh.read()
        fh.seek(-64, os.SEEK_END)
        fh.write(bytes(b ^ 0xFF for b in tail))
    with pytest.raises(StoreError, match=f"changed since it was verified: {name}: it was modified"):
        ds[(0, 0.2)]  # before this process serves its first item
    reopened = pickle.loads(sent)  # unpickling never fails (a worker would die)...
    with pytest.raises(StoreError, match=f"the process that pickled it loaded it: {name}"):
        reopened[(0, 0.2)]  # ...its first item says why


KILLED_BUILD = textwrap.dedent(
    """
    import sys, time
    from frameskip import Cache
    from frameskip import framestore
    from frameskip.framestore.decode import _Decoder

    original = _Decoder.__call__
    def slow(self, *args, **kwargs):
        print("decoding", flush=True)
        time.sleep(0.5)
        return original(self, *args, **kwargs)
    _Decoder.__call__ = slow
    framestore.build_store(Cache.load(sys.argv[1]), 0.2, out=sys.argv[2], chunk=4)
    """
)


def test_a_killed_build_leaves_nothing_that_loads(two_cameras, tmp_path):
    root, cache = two_cameras
    out = tmp_path / "store"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED_BUILD, str(cache.path), str(out)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    try:
        for _ in range(3):
            assert proc.stdout.readline().strip() == "decoding"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)
    leftovers = [p.name for p in out.iterdir()]
    assert any(name.startswith(".gen-") and ".tmp-" in name for name in leftovers), leftovers
    with pytest.raises(StoreError, match="not a frame store"):
        FrameStore.load(out)
    time.sleep(0.1)
    report = build_store(cache, 0.2, out=out)
    assert report.rebuilt and not any(".tmp-" in p.name for p in tmp_path.iterdir())
    assert sorted(p.name for p in out.iterdir()) == [POINTER, FrameStore.load(out).generation]


def test_materialize_and_info_commands(two_cameras, store, tmp_path):
    from click.testing import CliRunner

    from frameskip.cli import main

    root, cache = two_cameras
    out = tmp_path / "cli_store"
    args = ["materialize", str(cache.path), "--ratio", "0.2", "--camera", WRIST]
    run = CliRunner().invoke(main, [*args, "--delta-indices=-1,0", "--out", str(out)])
    assert run.exit_code == 0, run.output
    assert "built in" in run.output and "x the size of the videos" in run.output
    assert "% of the size of all " in run.output and " frames decoded (" in run.output
    assert FrameStore.load(out).manifest["cameras"] == {WRIST: [3, 48, 48]}
    again = CliRunner().invoke(main, [*args, "--delta-indices=-1,0", "--out", str(out)])
    assert "up to date" in again.output
    refused = CliRunner().invoke(main, [*args, "--out", str(out)])
    assert refused.exit_code != 0 and "delta_indices" in refused.output
    jpeg = CliRunner().invoke(main, [*args, "--codec", "jpeg", "--quality", "80"])
    assert jpeg.exit_code == 0, jpeg.output
    assert f"{WRIST} against the decoded video: MAE" in jpeg.output and "PSNR" in jpeg.output
    wrong = CliRunner().invoke(main, [*args, "--codec", "png", "--quality", "80"])
    assert wrong.exit_code == 2 and "jpeg codec only" in wrong.output
    info = CliRunner().invoke(main, ["info", str(cache.path)])
    assert info.exit_code == 0, info.output
    assert stores_of(cache) and f"{cache.path.name}.frames-r0.2: r=0.2, codec raw" in info.output
    line = next(x for x in info.output.splitlines() if "frames-r0.2-jpeg-q80" in x)
    assert "codec jpeg quality 80" in line and "frames held" in line and "MiB on disk" in line


def test_materialize_takes_the_dataset_by_repo_id(two_cameras, tmp_path):
    import shutil
    import uuid

    from click.testing import CliRunner

    from frameskip.cli import main
    from frameskip.sources import lerobot_home

    root, cache = two_cameras
    repo_id = f"local/cams_{uuid.uuid4().hex[:8]}"
    shutil.copytree(root, lerobot_home() / repo_id)
    try:
        args = ["materialize", str(cache.path), "--ratio", "0.2", "--camera", WRIST]
        run = CliRunner().invoke(main, [*args, "--dataset", repo_id, "--out", str(tmp_path / "s")])
        assert run.exit_code == 0, run.output
        assert "built in" in run.output
        store = FrameStore.load(tmp_path / "s").manifest
        assert store["dataset_root"] == str(lerobot_home() / repo_id)
        gone = CliRunner().invoke(main, [*args, "--dataset", "nobody/absent-here"])
        assert gone.exit_code == 1 and gone.output.count("\n") == 1, gone.output
        assert "LeRobot dataset nobody/absent-here is not on disk" in gone.output
    finally:
        shutil.rmtree(lerobot_home() / repo_id)


def torchrun(script, *args) -> list[str]:
    """The command that runs ``script`` with ``args`` as two gloo ranks on a free port."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node=2",
        f"--master-port={port}",
        str(script),
        *map(str, args),
    ]


def python(*args) -> subprocess.Popen:
    """A Python child (``-c CODE ARGS...`` or ``SCRIPT ARGS...``), its output piped as text."""
    return subprocess.Popen(
        [sys.executable, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )


RANK_BUILD = textwrap.dedent(
    """
    import os, sys
    from frameskip import Cache
    from frameskip.framestore import build_store

    import torch.distributed as dist

    dist.init_process_group("gloo")  # one group for both builds (each would make its own)
    cache = Cache.load(sys.argv[1])
    report = build_store(cache, 0.2, delta_indices=[-1, 0], out=sys.argv[2])
    jpeg = build_store(cache, 0.2, delta_indices=[-1, 0], out=sys.argv[2] + "-jpeg", codec="jpeg")
    dist.destroy_process_group()
    line = f"rank {os.environ['RANK']} {report.rebuilt} {report.frames} {jpeg.rebuilt}"
    with open(sys.argv[3] + "-" + os.environ["RANK"], "w") as fh:  # stdout lines interleave
        fh.write(line)
    """
)


def test_torchrun_build_shards_decoding_and_equals_one_process(
    two_cameras, store, jpeg_store, tmp_path
):
    root, cache = two_cameras
    script = tmp_path / "build.py"
    script.write_text(RANK_BUILD)
    out = tmp_path / "sharded"
    cmd = torchrun(script, cache.path, out, tmp_path / "report")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def reported():
        return {(tmp_path / f"report-{r}").read_text() for r in (0, 1)}

    run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr[-3000:]
    n = store.positions.size
    assert reported() == {f"rank 0 True {n} True", f"rank 1 True {n} True"}
    sharded = FrameStore.load(out)
    assert sharded.manifest["ranks"] == 2
    assert np.array_equal(sharded.positions, store.positions)
    for key in (FRONT, WRIST):
        assert np.array_equal(sharded.camera(key), store.camera(key)), key
    # An encoded store: one part per rank, the same frames and bytes as one process wrote,
    # and the ranks' error statistics merged into the same figures.
    parts = FrameStore.load(f"{out}-jpeg")
    first = parts.manifest["parts"]
    assert len(first) == 3 and first[0] == 0 < first[1] < first[2] == n
    every = np.arange(n)
    for key in (FRONT, WRIST):
        assert np.array_equal(parts.frames(key, every), jpeg_store.frames(key, every)), key
        joined = b"".join(
            (parts.generation_path / f"cameras/{key}.part-{p:05d}.bin").read_bytes() for p in (0, 1)
        )
        one = jpeg_store.generation_path / f"cameras/{key}.part-00000.bin"
        assert joined == one.read_bytes()
        merged, alone = parts.manifest["errors"][key], jpeg_store.manifest["errors"][key]
        assert merged["pixels"] == alone["pixels"] and merged["mae"] == pytest.approx(alone["mae"])
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert again.returncode == 0, again.stderr[-3000:]
    assert reported() == {f"rank 0 False {n} False", f"rank 1 False {n} False"}  # kept


@pytest.mark.parametrize("uint8", [False, True])
def test_full_frame_items_decoded_without_the_store_equal_the_base(two_cameras, store, uint8):
    root, cache = two_cameras
    base = open_base(root, delta_timestamps=DELTA, return_uint8=uint8)
    ds = FrameSkipDataset(base, cache, frames=store)
    held = set(store.positions.tolist())
    lacking = [i for i in range(len(base)) if i not in held][:6]  # decoded for both cameras
    for i, item in zip(lacking, ds.__getitems__([(i, 1.0) for i in lacking])):
        assert_same_item(item, base[i])
        assert item[FRONT].dtype == (torch.uint8 if uint8 else torch.float32)


# -- every frame vouched for ------------------------------------------------------------------


def _store_of(two_cameras, codec, tmp_path, name):
    """A writable copy of a fresh store of ``codec`` (cameras front and wrist, offsets 0)."""
    root, cache = two_cameras
    built = build_store(cache, 0.2, codec=codec, out=tmp_path / f"built-{name}")
    return _writable_copy(built.path, tmp_path / name), FrameStore.load(built.path)


def _frame_span(store, key, slot):
    """(file relative to the generation, first byte, end byte) of one stored frame."""
    if not store.codec.encoded:
        frame = int(np.prod(store.manifest["cameras"][key]))
        name = f"cameras/{key}.npy"
        start = (store.generation_path / name).stat().st_size - store.positions.size * frame
        return name, start + slot * frame, start + (slot + 1) * frame
    name, offsets, _data = store._camera(key).parts[0]
    return name, int(offsets[slot]), int(offsets[slot + 1])


def _flip_inside(path, begin, end, codec):
    """Flip one bit inside the frame bytes [begin, end) of ``path``: for JPEG in its
    entropy-coded data (after the start of scan), where the image still decodes."""
    raw = bytearray(path.read_bytes())
    at = (begin + end) // 2
    if codec == "jpeg":
        scan = raw.index(b"\xff\xda", begin) + 2
        at = scan + (end - scan) // 2
    raw[at] ^= 0x10
    path.write_bytes(bytes(raw))
    return raw[begin:end]


@pytest.mark.parametrize("codec", ["raw", "png", "jpeg"])
def test_a_damaged_frame_is_refused_naming_the_file_and_frame(two_cameras, codec, tmp_path):
    copy, clean = _store_of(two_cameras, codec, tmp_path, "flip")
    gen, slot = _generation(copy), 7
    name, begin, end = _frame_span(clean, FRONT, slot)
    frame = _flip_inside(gen / name, begin, end, codec)
    if codec == "jpeg":  # the damage decodes: only the checksum can tell
        import imagecodecs

        assert imagecodecs.jpeg8_decode(bytes(frame)).shape == (48, 48, 3)
    damaged = FrameStore.load(copy)  # the index is intact
    others = [s for s in range(clean.positions.size) if s != slot]
    assert np.array_equal(damaged.frames(FRONT, others), clean.frames(FRONT, others))
    assert np.array_equal(damaged.frames(WRIST, [slot]), clean.frames(WRIST, [slot]))
    pattern = rf"{gen.name}/{name}: frame {slot} \(episode \d+, timestep \d+.*fails its checksum"
    with pytest.raises(StoreError, match=pattern):
        damaged.frames(FRONT, [slot - 1, slot])
    with pytest.raises(StoreError, match=pattern):
        FrameStore.load(copy, verify="full")
    with pytest.raises(StoreError, match=pattern):
        damaged.verify("full")


def test_swapped_frames_cameras_and_files_of_another_store_are_refused(two_cameras, tmp_path):
    root, cache = two_cameras
    copy, clean = _store_of(two_cameras, "raw", tmp_path, "swap")
    gen = _generation(copy)
    array = np.load(gen / f"cameras/{FRONT}.npy")
    array[[3, 4]] = array[[4, 3]]  # two frames swapped, the file's size unchanged
    np.save(gen / f"cameras/{FRONT}.npy", array)
    with pytest.raises(StoreError, match=f"{FRONT}.npy: frame 3 "):
        FrameStore.load(copy).frames(FRONT, [3, 4])
    copy, clean = _store_of(two_cameras, "raw", tmp_path, "cameras")
    gen = _generation(copy)
    front, wrist = gen / f"cameras/{FRONT}.npy", gen / f"cameras/{WRIST}.npy"
    front_bytes = front.read_bytes()
    front.write_bytes(wrist.read_bytes())  # same shape: only the frames' checksums differ
    wrist.write_bytes(front_bytes)
    with pytest.raises(StoreError, match=f"{FRONT}.npy: frame 0 "):
        FrameStore.load(copy).frames(FRONT, [0])
    # The camera files of a q80 store in place of a q90 one: refused when it loads.
    q90, _ = _store_of(two_cameras, "jpeg", tmp_path, "q90")
    q80 = build_store(cache, 0.2, codec="jpeg", quality=80, out=tmp_path / "q80")
    source = FrameStore.load(q80.path).generation_path / "cameras"
    target = _generation(q90) / "cameras"
    for file in source.iterdir():
        (target / file.name).write_bytes(file.read_bytes())
    refused = r"\.(bin: \d+ bytes, the manifest|npy: fails its checksum)"
    with pytest.raises(StoreError, match=refused):
        FrameStore.load(q90)
    import shutil

    for file in source.iterdir():  # a whole q80 generation under the q90 store's name
        shutil.copyfile(file, target / file.name)
    shutil.copyfile(source.parent / "manifest.json", target.parent / "manifest.json")
    swapped = FrameStore.load(q90)
    assert swapped.codec == Codec("jpeg", 80)  # a whole store: its manifest says what it is
    with pytest.raises(StoreMismatchError, match="codec.quality: store 80, now 90"):
        build_store(cache, 0.2, codec="jpeg", out=q90)  # materialize does not keep it


def test_a_store_for_another_cache_build_or_ratio_is_refused(two_cameras, tmp_path):
    root, cache = two_cameras
    own = Cache.build(root, ratios=[0.2, 0.5], out=tmp_path / "cache")
    built = build_store(own, 0.2, cameras=[FRONT], out=tmp_path / "store")
    assert built.rebuilt and not build_store(own, 0.2, cameras=[FRONT], out=built.path).rebuilt
    with pytest.raises(StoreMismatchError, match="ratio: store 0.2, now 0.5"):
        build_store(own, 0.5, cameras=[FRONT], out=built.path)
    again = Cache.build(root, ratios=[0.2, 0.5], out=own.path, force=True)  # same settings
    assert again.build_id != own.build_id and again.config_hash == own.config_hash
    with pytest.raises(StoreMismatchError, match="cache.build_id: store "):
        FrameSkipDataset(open_base(root), again, frames=built.path)
    with pytest.raises(StoreMismatchError, match="cache.build_id: store .*--force"):
        build_store(again, 0.2, cameras=[FRONT], out=built.path)
    assert build_store(again, 0.2, cameras=[FRONT], out=built.path, force=True).rebuilt
    FrameSkipDataset(open_base(root), again, frames=built.path)


def test_a_damaged_or_older_store_is_rebuilt_not_kept(two_cameras, store, tmp_path, caplog):
    root, cache = two_cameras
    copy = _writable_copy(store.path, tmp_path / "damaged")
    name, begin, end = _frame_span(store, FRONT, 2)
    _flip_inside(_generation(copy) / name, begin, end, "raw")
    with caplog.at_level("WARNING", logger="frameskip.framestore.build"):
        report = build_store(cache, 0.2, delta_indices=[-1, 0], out=copy)
    assert report.rebuilt and "frame 2 (episode" in caplog.text
    FrameStore.load(copy, verify="full")
    older = tmp_path / "older"  # the single-folder layout of frameskip-frames/2
    (older / "cameras").mkdir(parents=True)
    (older / "manifest.json").write_text(json.dumps({"format": "frameskip-frames/2"}))
    (older / "cameras" / f"{FRONT}.npy").write_bytes(b"old")
    with pytest.raises(StoreError, match="frameskip-frames/2, written by an older version"):
        FrameStore.load(older)
    assert build_store(cache, 0.2, cameras=[FRONT], out=older).rebuilt
    assert sorted(p.name for p in older.iterdir()) == [POINTER, FrameStore.load(older).generation]
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="is not a FrameSkip frame store .*notes.txt"):
        build_store(cache, 0.2, cameras=[FRONT], out=foreign, force=True)
    assert (foreign / "notes.txt").read_text() == "mine"


def test_identity_checks_accept_a_permission_change_and_refuse_a_hidden_rewrite(
    two_cameras, tmp_path
):
    copy, clean = _store_of(two_cameras, "raw", tmp_path, "identity")
    store = FrameStore.load(copy)
    file = _generation(copy) / f"cameras/{FRONT}.xxh3.npy"
    time.sleep(0.05)
    file.chmod(0o400)  # the change time moves, the bytes do not: their checksum says so
    store.check_unchanged()
    before = file.stat()
    sums = np.load(file)
    sums[0] ^= np.uint64(1)
    np.save(file, sums)
    os.utime(file, ns=(before.st_atime_ns, before.st_mtime_ns))  # the modification time set back
    with pytest.raises(StoreError, match=r"its status changed .*xxh3-128 is now"):
        store.check_unchanged()


SERVE = textwrap.dedent(
    """
    import sys, torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from frameskip import Cache
    from frameskip.framestore import StoreError
    from frameskip.training import FrameSkipDataset

    def main():
        root, cache, store, context, slot_item = sys.argv[1:6]
        ds = FrameSkipDataset(LeRobotDataset("demo/cams", root=root), cache, frames=store)
        batches = [[(i, 0.2) for i in range(b, b + 4)] for b in range(0, 16, 4)]
        batches.append([(int(slot_item), 0.2)])
        loader = torch.utils.data.DataLoader(
            ds, batch_sampler=batches, num_workers=2, multiprocessing_context=context
        )
        try:
            for _ in loader:
                pass
        except StoreError as err:
            line = str(err).strip().splitlines()[-1]
            print("refused:", line.split("StoreError: ", 1)[-1])
            return
        print("served")

    if __name__ == "__main__":
        main()
    """
)


@pytest.mark.parametrize(
    "codec,context",
    [("raw", "fork"), ("png", "fork"), ("jpeg", "fork"), ("raw", "spawn"), ("jpeg", "spawn")],
)
def test_dataloader_workers_refuse_a_damaged_frame(two_cameras, codec, context, tmp_path):
    """A damaged frame reaches no batch: the worker that reads it refuses it, and the
    DataLoader re-raises the refusal, naming the file and frame, in the main process."""
    root, cache = two_cameras
    copy, clean = _store_of(two_cameras, codec, tmp_path, "served")
    base = open_base(root)
    ds = FrameSkipDataset(base, cache, frames=clean)
    item = 40
    target = ds.remap_index(item, 0.2)
    row = int(np.searchsorted(cache.global_from, target, side="right")) - 1
    episode, step = int(cache.episodes[row]), target - int(cache.global_from[row])
    slot = int(clean.slots(episode, [step], [float(base[target]["timestamp"])])[0])
    name, begin, end = _frame_span(clean, FRONT, slot)
    _flip_inside(_generation(copy) / name, begin, end, codec)
    script = tmp_path / "serve.py"
    script.write_text(SERVE)
    args = [str(root), str(cache.path), str(copy), context, str(item)]
    run = subprocess.run(
        [sys.executable, str(script), *args],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert run.returncode == 0, run.stderr[-3000:]
    where = _generation(copy) / name
    expected = f"refused: {where}: frame {slot} (episode {episode}, timestep {step}"
    assert run.stdout.startswith(expected), run.stdout + run.stderr[-2000:]
    assert "fails its checksum" in run.stdout


def test_a_frame_rewritten_while_persistent_workers_serve_is_refused(two_cameras, tmp_path):
    """Workers check the files' identities once, before their first item; a frame
    rewritten in place later is refused by its checksum at the first item that reads it."""
    root, cache = two_cameras
    copy, clean = _store_of(two_cameras, "raw", tmp_path, "persistent")
    ds = FrameSkipDataset(open_base(root), cache, frames=copy)
    batches = [[(i, 0.2) for i in range(b, b + 8)] for b in range(0, 32, 8)]
    loader = torch.utils.data.DataLoader(
        ds, batch_sampler=batches, num_workers=2, persistent_workers=True
    )
    assert sum(len(b["index"]) for b in loader) == 32  # the first epoch, undamaged
    name, begin, end = _frame_span(clean, FRONT, 0)
    with open(_generation(copy) / name, "r+b") as fh:  # in place: the same inode and size
        fh.seek(begin)
        fh.write(bytes(end - begin))
    with pytest.raises(StoreError, match=rf"{name}: frame 0 \(episode \d+, timestep \d+\)"):
        for _ in loader:
            pass


# -- one build at a time, and never half of one -------------------------------------------------

REBUILDS = textwrap.dedent(
    """
    import sys
    from frameskip import Cache
    from frameskip.framestore import build_store

    cache_path, out, rebuilds, camera = sys.argv[1:5]
    cache = Cache.load(cache_path)
    for i in range(int(rebuilds)):
        quality = (90, 80)[i % 2]
        build_store(cache, 0.2, cameras=[camera], codec="jpeg", quality=quality, out=out,
                    force=True)
        print("built", quality, flush=True)
    """
)


def test_loads_beside_alternating_force_rebuilds_never_pair_two_builds(two_cameras, tmp_path):
    root, cache = two_cameras
    reference = {}
    for quality in (90, 80):
        path = build_store(
            cache, 0.2, cameras=[FRONT], codec="jpeg", quality=quality, out=tmp_path / f"q{quality}"
        ).path
        built = FrameStore.load(path)
        reference[quality] = built.frames(FRONT, np.arange(built.positions.size))
    assert not np.array_equal(reference[90], reference[80])
    out = tmp_path / "store"
    build_store(cache, 0.2, cameras=[FRONT], codec="jpeg", quality=80, out=out)
    rebuilds = 8
    proc = python("-c", REBUILDS, cache.path, out, rebuilds, FRONT)
    loads, mixed, seen = 0, 0, set()
    try:
        while proc.poll() is None:
            store = FrameStore.load(out)
            frames = store.frames(FRONT, np.arange(store.positions.size))
            quality = store.codec.quality
            mixed += not np.array_equal(frames, reference[quality])
            loads += 1
            seen.add((store.build_id, quality))
    finally:
        output, errors = proc.communicate(timeout=300)
    assert proc.returncode == 0, errors[-3000:]
    assert output.split().count("built") == rebuilds
    assert mixed == 0 and loads > rebuilds and len(seen) > 2, (loads, seen)
    assert sorted(p.name for p in out.iterdir()) == [POINTER, FrameStore.load(out).generation]


KILLED_AT = textwrap.dedent(
    """
    import sys, time
    import frameskip.cache.build as generations
    from frameskip import Cache
    from frameskip.framestore import build_store
    from frameskip.framestore.decode import _Decoder

    point, codec, cache_path, out, camera = sys.argv[1:6]

    def pause(call, before=True):
        def paused(*args, **kwargs):
            if before:
                print(point, flush=True)
                time.sleep(120)
            result = call(*args, **kwargs)
            print(point, flush=True)
            time.sleep(120)
            return result
        return paused

    if point == "decoding":  # a frame decoded, more to come
        _Decoder.__call__ = pause(_Decoder.__call__, before=False)
    elif point == "sealed":  # the manifest written, the generation not yet renamed
        generations.make_read_only = pause(generations.make_read_only)
    elif point == "renamed":  # the generation in place, CURRENT not yet replaced
        generations.write_text_atomic = pause(generations.write_text_atomic)
    elif point == "switched":  # CURRENT replaced, the old generation not yet removed
        generations.write_text_atomic = pause(generations.write_text_atomic, before=False)
    build_store(Cache.load(cache_path), 0.2, cameras=[camera], codec=codec, out=out, force=True)
    """
)


@pytest.mark.parametrize(
    "point,codec",
    [
        ("decoding", "raw"),
        ("decoding", "png"),
        ("decoding", "jpeg"),
        ("sealed", "jpeg"),
        ("renamed", "raw"),
        ("switched", "png"),
    ],
)
def test_a_build_killed_at_any_point_leaves_nothing_that_loads(two_cameras, point, codec, tmp_path):
    """kill -9 at each step of a build: the store loads as it was before (or as the whole
    new build, once CURRENT moved), or not at all for a first build; the next build keeps
    the store that loads and removes every temporary and orphaned generation."""
    root, cache = two_cameras
    out = tmp_path / "store"
    before = None
    if point != "decoding":  # a store is there: the build replaces it (--force)
        before = build_store(cache, 0.2, cameras=[FRONT], codec=codec, out=out)
        before = FrameStore.load(out).build_id
    proc = python("-c", KILLED_AT, point, codec, cache.path, out, FRONT)
    try:
        assert proc.stdout.readline().strip() == point, proc.stderr.read()[-3000:]
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.communicate(timeout=60)
    if before is None:
        assert any(".tmp-" in p.name for p in out.iterdir())
        with pytest.raises(StoreError, match="not a frame store"):
            FrameStore.load(out)
    else:
        loaded = FrameStore.load(out, verify="full")
        assert (loaded.build_id == before) == (point != "switched")
        assert len([p for p in out.iterdir() if p.name != POINTER]) == 2  # debris left
    report = build_store(cache, 0.2, cameras=[FRONT], codec=codec, out=out)
    assert report.rebuilt == (before is None)
    assert sorted(p.name for p in out.iterdir()) == [POINTER, FrameStore.load(out).generation]
    assert not any(".tmp-" in p.name for p in tmp_path.iterdir())


RACE = textwrap.dedent(
    """
    import sys
    from frameskip import Cache
    from frameskip.framestore import build_store

    cache_path, out, camera = sys.argv[1:4]
    print(build_store(Cache.load(cache_path), 0.2, cameras=[camera], out=out).rebuilt)
    """
)


def test_two_concurrent_builds_make_one_store(two_cameras, tmp_path):
    root, cache = two_cameras
    out = tmp_path / "store"
    procs = [python("-c", RACE, cache.path, out, FRONT) for _ in range(2)]
    results = [p.communicate(timeout=300) for p in procs]
    assert all(p.returncode == 0 for p in procs), [e[-2000:] for _o, e in results]
    assert sorted(o.strip() for o, _e in results) == ["False", "True"]  # one built, one kept
    assert sorted(p.name for p in out.iterdir()) == [POINTER, FrameStore.load(out).generation]
    assert not any(".tmp-" in p.name for p in tmp_path.iterdir())


FULL_DISK = textwrap.dedent(
    """
    import resource, signal, sys
    from frameskip import Cache
    from frameskip.framestore import build_store, open_lerobot

    cache = Cache.load(sys.argv[1])
    dataset = open_lerobot(cache)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))
    try:
        build_store(cache, 0.2, dataset=dataset, codec="jpeg", out=sys.argv[2])
    except OSError as err:
        print("failed", err.errno, flush=True)
        sys.exit(3)
    """
)


def test_a_write_error_mid_build_leaves_nothing_behind(two_cameras, tmp_path):
    """A file that cannot grow (as on a full disk) fails the build; neither the store
    folder it created nor a temporary is left, and the next build succeeds."""
    import errno

    root, cache = two_cameras
    out = tmp_path / "store"
    run = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(cache.path), str(out)],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert run.returncode == 3 and run.stdout.split() == ["failed", str(errno.EFBIG)], run.stderr
    assert not out.exists() and not any(".tmp-" in p.name for p in tmp_path.iterdir())
    with pytest.raises(StoreError, match="not a frame store"):
        FrameStore.load(out)
    assert build_store(cache, 0.2, codec="jpeg", out=out).rebuilt


def test_verify_command_checks_a_whole_store(two_cameras, store, tmp_path):
    from click.testing import CliRunner

    from frameskip.cli import main

    root, cache = two_cameras
    for level in ("full", "index", "headers"):
        run = CliRunner().invoke(main, ["verify", str(store.path), "--level", level])
        assert run.exit_code == 0, run.output
        assert run.output.startswith(f"ok: {store.path} ({store.generation}):")
        assert f"verified ({level})" in run.output
    wrong = CliRunner().invoke(main, ["verify", str(store.path), "--level", "structure"])
    assert wrong.exit_code == 2 and "a frame store's levels: full, index, headers" in wrong.output
    wrong = CliRunner().invoke(main, ["verify", str(cache.path), "--level", "index"])
    assert wrong.exit_code == 2 and "checks frame stores" in wrong.output
    copy = _writable_copy(store.path, tmp_path / "damaged")
    name, begin, end = _frame_span(store, WRIST, 9)
    _flip_inside(_generation(copy) / name, begin, end, "raw")
    assert CliRunner().invoke(main, ["verify", str(copy), "--level", "index"]).exit_code == 0
    run = CliRunner().invoke(main, ["verify", str(copy)])
    assert run.exit_code == 1 and run.output.count("\n") == 1, run.output
    assert f"{name}: frame 9 (episode" in run.output and "fails its checksum" in run.output


RANK_KILLED = textwrap.dedent(
    """
    import os, sys, time
    from frameskip import Cache
    from frameskip.framestore import build_store
    from frameskip.framestore.decode import _Decoder

    cache_path, out, pid_file, codec = sys.argv[1:5]
    if os.environ["RANK"] == "1":  # rank 1 stops inside its share, to be killed there
        original = _Decoder.__call__

        def paused(self, *args, **kwargs):
            frames = original(self, *args, **kwargs)
            with open(pid_file + ".tmp", "w") as fh:
                fh.write(str(os.getpid()))
            os.replace(pid_file + ".tmp", pid_file)
            time.sleep(120)
            return frames

        _Decoder.__call__ = paused
    build_store(Cache.load(cache_path), 0.2, out=out, codec=codec)
    """
)


@pytest.mark.parametrize("codec", ["raw", "jpeg"])
def test_a_sharded_build_with_a_rank_killed_leaves_nothing_that_loads(two_cameras, codec, tmp_path):
    root, cache = two_cameras
    script, out, pid_file = tmp_path / "build.py", tmp_path / "store", tmp_path / "rank1.pid"
    script.write_text(RANK_KILLED)
    proc = python(*torchrun(script, cache.path, out, pid_file, codec)[1:])
    try:
        deadline = time.monotonic() + 240
        while not pid_file.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        assert pid_file.exists(), proc.communicate(timeout=60)[1][-3000:]
        os.kill(int(pid_file.read_text()), signal.SIGKILL)
        proc.communicate(timeout=180)  # torchrun stops rank 0 as well
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode != 0
    with pytest.raises(StoreError, match="not a frame store"):
        FrameStore.load(out)
    assert build_store(cache, 0.2, out=out, codec=codec).rebuilt
    assert sorted(p.name for p in out.iterdir()) == [POINTER, FrameStore.load(out).generation]
    assert not any(".tmp-" in p.name for p in tmp_path.iterdir())
