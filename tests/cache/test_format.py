import json

import pytest

from frameskip.cache import Cache, CacheError
from frameskip.cache.format import (
    RATIO_TOLERANCE,
    array_dtype,
    match_ratio,
    ratio_key,
    read_pointer,
)


def manifest_file(root):
    return root / read_pointer(root) / "manifest.json"


def edit_manifest(root, change):
    file = manifest_file(root)
    manifest = json.loads(file.read_text())
    change(manifest)
    file.write_text(json.dumps(manifest))


def test_ratio_keys_and_tolerant_matching():
    assert ratio_key(0.2) == "r0.2" and float(ratio_key(0.35)[1:]) == 0.35
    import numpy as np

    assert match_ratio(float(np.float32(0.2)), [0.1, 0.2, 1.0]) == 0.2
    assert match_ratio(0.2 + 2 * RATIO_TOLERANCE, [0.2]) is None
    assert array_dtype("scores/transitions").str == "|b1"
    assert array_dtype("scores/vac").str == "<f4" and array_dtype("scores/combined").str == "<f8"


def delete(path):
    def change(m):
        obj = m
        for key in path[:-1]:
            obj = obj[key]
        del obj[path[-1]]

    return change


def put(path, value):
    def change(m):
        obj = m
        for key in path[:-1]:
            obj = obj[key]
        obj[path[-1]] = value

    return change


@pytest.mark.parametrize(
    "change, message",
    [
        (delete(["dataset"]), "field 'dataset' is missing"),
        (delete(["vac", "key"]), "field 'vac.key' is missing"),
        (delete(["files"]), "field 'files' is missing"),
        (put(["dataset"], "lerobot"), "field 'dataset' must be an object"),
        (put(["dataset", "episodes"], "12"), "field 'dataset.episodes' must be an integer"),
        (put(["dataset", "episodes"], True), "field 'dataset.episodes' must be an integer"),
        (put(["dataset", "frames"], -3), "'dataset.frames' must be a non-negative integer"),
        (put(["dataset", "camera_keys"], [1]), r"'dataset.camera_keys\[0\]' must be a string"),
        (put(["ratios"], ["0.2", 1.0]), r"field 'ratios\[0\]' must be a finite number"),
        (put(["ratios"], [0.2, 1.5]), r"'ratios\[1\]' must be a ratio in \(0, 1\]"),
        (put(["ratios"], [0.5, 0.2, 1.0]), "ascending, unique and include 1.0"),
        (put(["achieved", "../../etc"], {}), "field 'achieved' must be keyed by exactly"),
        (put(["files", "../outside.npy"], {}), "field 'files' must be the layout's arrays"),
        (put(["complete"], False), "'complete' is false"),
        (put(["complete"], "yes"), "field 'complete' must be true or false"),
        (put(["format"], "frameskip-cache/1"), "format 'frameskip-cache/1', expected"),
        (put(["config", "pruning", "k_min"], 3), "field 'config_hash' is"),
        (put(["config", "pruning", "nope"], 3), "field 'config' is invalid"),
        (put(["failures"], [{"episode": "2", "reason": "x"}]), r"'failures\[0\].episode'"),
        (put(["timings", "read_s"], "fast"), "field 'timings.read_s' must be a finite number"),
        (put(["achieved", "r0.2", "kept_frames"], 1), "'achieved.r0.2.kept_frames' is 1, but"),
        (put(["files", "episodes.npy", "xxh3_128"], "zz"), "must be 32 hex digits"),
        (put(["files", "lengths.npy", "bytes"], 1), "lengths.npy has .* bytes, the manifest"),
    ],
)
def test_every_manifest_defect_is_a_cache_error_naming_file_and_field(cache_copy, change, message):
    edit_manifest(cache_copy, change)
    with pytest.raises(CacheError, match=message) as err:
        Cache.load(cache_copy)
    assert str(cache_copy) in str(err.value)


@pytest.mark.parametrize(
    "content, message",
    [
        (b"", "is empty"),
        (b"   \n", "is empty"),
        (b"{not json", "is not JSON"),
        (b"[1, 2]", "must hold a JSON object"),
        (b"\xff\xfe", "is not JSON"),
    ],
)
def test_unreadable_manifests(cache_copy, content, message):
    manifest_file(cache_copy).write_bytes(content)
    with pytest.raises(CacheError, match=message):
        Cache.load(cache_copy)


def test_pointer_defects(cache_copy, tmp_path):
    pointer = cache_copy / "CURRENT"
    generation = pointer.read_text().strip()
    pointer.write_text("gen-../../etc")
    with pytest.raises(CacheError, match="CURRENT holds .* not gen-<32 hex>"):
        Cache.load(cache_copy)
    pointer.write_text("gen-" + "0" * 32)
    with pytest.raises(CacheError, match="is missing or not a directory"):
        Cache.load(cache_copy)
    pointer.unlink()
    with pytest.raises(CacheError, match="CURRENT is missing"):
        Cache.load(cache_copy)
    pointer.write_text(generation + "\n")
    assert Cache.load(cache_copy).generation == generation
    with pytest.raises(CacheError, match="no cache at"):
        Cache.load(tmp_path / "nothing")


def test_a_cache_of_the_older_format_is_named_as_such(tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    (old / "manifest.json").write_text(json.dumps({"format": "frameskip-cache/1"}))
    with pytest.raises(CacheError, match="older FrameSkip .* rebuild it"):
        Cache.load(old)
