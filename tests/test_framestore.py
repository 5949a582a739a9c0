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
    assert (again.path / name).read_bytes() == (jpeg_store.path / name).read_bytes()


def test_encoded_build_streams_block_by_block(two_cameras, tmp_path, monkeypatch):
    """Each block of decoded frames is encoded and on disk before the next one is decoded:
    the build holds one block, whatever the dataset size."""
    from frameskip.framestore.decode import _Decoder

    root, cache = two_cameras
    out = tmp_path / "streamed"
    written: list[int] = []
    original = _Decoder.__call__

    def watching(self, episode, key, timestamps, **kwargs):
        parts = list(tmp_path.glob(f".{out.name}.tmp-*/cameras/{FRONT}.part-00000.bin"))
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


def test_damaged_encoded_stores_are_refused_naming_the_file(jpeg_store, tmp_path):
    data = f"cameras/{FRONT}.part-00000.bin"
    offsets_name = f"cameras/{FRONT}.part-00000.offsets.npy"
    copy = _writable_copy(jpeg_store.path, tmp_path / "cut")
    (copy / data).write_bytes((copy / data).read_bytes()[:-10])
    with pytest.raises(StoreError, match=f"offsets.npy: offsets span .* {data} holds"):
        FrameStore.load(copy)
    copy = _writable_copy(jpeg_store.path, tmp_path / "order")
    offsets = np.load(copy / offsets_name)
    offsets[3], offsets[4] = offsets[4], offsets[3]
    np.save(copy / offsets_name, offsets)
    with pytest.raises(StoreError, match="offsets do not grow at frame 3"):
        FrameStore.load(copy)
    copy = _writable_copy(jpeg_store.path, tmp_path / "garbage")
    raw = bytearray((copy / data).read_bytes())
    begin, end = int(offsets[5]), int(offsets[6])
    raw[begin:end] = b"\x00" * (end - begin)  # frame 5 is no JPEG any more
    (copy / data).write_bytes(bytes(raw))
    damaged = FrameStore.load(copy)  # bounds hold; the frame itself is refused when read
    with pytest.raises(StoreError, match=rf"{data}: frame 5 \(bytes {begin}-{end}\) does not"):
        damaged.frames(FRONT, [4, 5])
    copy = _writable_copy(jpeg_store.path, tmp_path / "manifest")
    manifest = json.loads((copy / "manifest.json").read_text())
    for field, value, message in [
        ("parts", [0, 5], "parts is"),
        ("cameras", {"../x": [3, 48, 48]}, "not a plain file name"),
        ("cameras", {FRONT: [3, 48]}, "not \\[channels"),
        ("codec", {"name": "gif"}, "unknown frame codec"),
        ("format", "frameskip-frames/1", "older version"),
    ]:
        (copy / "manifest.json").write_text(json.dumps({**manifest, field: value}))
        with pytest.raises(StoreError, match=message):
            FrameStore.load(copy)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    (copy / offsets_name).unlink()
    with pytest.raises(StoreError, match="offsets.npy is missing"):
        FrameStore.load(copy)
    with pytest.raises(StoreError, match="holds jpeg-q90 frames, not a raw array"):
        jpeg_store.camera(FRONT)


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
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(store.path, copy, copy_function=shutil.copyfile)  # writable files
    array = copy / "cameras" / f"{FRONT}.npy"
    array.write_bytes(array.read_bytes()[:-100])
    with pytest.raises(StoreError, match=FRONT):
        FrameStore.load(copy)
    (copy / "manifest.json").write_text("{not json")
    with pytest.raises(StoreError, match="unreadable manifest"):
        FrameStore.load(copy)
    with pytest.raises(StoreError, match="not a frame store"):
        FrameStore.load(tmp_path)


def test_store_files_are_read_only_and_a_rewrite_after_load_is_refused(
    two_cameras, store, tmp_path
):
    import shutil

    root, cache = two_cameras
    for file in (p for p in store.path.rglob("*") if p.is_file()):
        assert file.stat().st_mode & 0o7777 == 0o444, file
    copy = tmp_path / "copy"
    shutil.copytree(store.path, copy, copy_function=shutil.copyfile)  # writable files
    ds = FrameSkipDataset(open_base(root), cache, frames=copy)
    sent = pickle.dumps(ds)  # as a DataLoader hands it to a spawned worker
    target = max((p for p in (copy / "cameras").iterdir()), key=lambda p: p.stat().st_size)
    name = target.relative_to(copy).as_posix()
    time.sleep(0.05)  # past the file-system clock's tick, however coarse
    with open(target, "r+b") as fh:  # the same file and size, other bytes
        fh.seek(-64, os.SEEK_END)
        tail = fh.read()
        fh.seek(-64, os.SEEK_END)
        fh.write(bytes(b ^ 0xFF for b in tail))
    with pytest.raises(StoreError, match=f"changed since it was loaded: {name}: it was modified"):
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
    leftovers = [p.name for p in tmp_path.iterdir()]
    assert any(name.startswith(".store.tmp-") for name in leftovers), leftovers
    with pytest.raises(StoreError, match="not a frame store"):
        FrameStore.load(out)
    time.sleep(0.1)
    report = build_store(cache, 0.2, out=out)
    assert report.rebuilt and not any(".tmp-" in p.name for p in tmp_path.iterdir())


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
    assert json.loads((out / "manifest.json").read_text())["cameras"] == {WRIST: [3, 48, 48]}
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
        store = json.loads((tmp_path / "s" / "manifest.json").read_text())
        assert store["dataset_root"] == str(lerobot_home() / repo_id)
        gone = CliRunner().invoke(main, [*args, "--dataset", "nobody/absent-here"])
        assert gone.exit_code == 1 and gone.output.count("\n") == 1, gone.output
        assert "LeRobot dataset nobody/absent-here is not on disk" in gone.output
    finally:
        shutil.rmtree(lerobot_home() / repo_id)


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
    import socket

    root, cache = two_cameras
    script = tmp_path / "build.py"
    script.write_text(RANK_BUILD)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "sharded"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node=2",
        f"--master-port={port}",
        str(script),
        str(cache.path),
        str(out),
        str(tmp_path / "report"),
    ]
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
            (parts.path / f"cameras/{key}.part-{p:05d}.bin").read_bytes() for p in (0, 1)
        )
        assert joined == (jpeg_store.path / f"cameras/{key}.part-00000.bin").read_bytes()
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
