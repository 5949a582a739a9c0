import json
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from frameskip.cache import Cache, CacheError
from frameskip.cache.format import read_pointer
from frameskip.testing.files import CLOCK_TICK_S, rewrite_array_in_place


def results(cache: Cache) -> dict:
    """Everything a trainer reads from a cache, as plain arrays."""
    out = {f"scores/{k}": np.asarray(v).copy() for k, v in cache.all_scores().items()}
    out["episodes"] = np.asarray(cache.episodes).copy()
    out["lengths"] = np.asarray(cache.lengths).copy()
    out["global_from"] = np.asarray(cache.global_from).copy()
    g = np.arange(cache.num_frames)
    for r in cache.ratios:
        frames, offsets = cache.retained_global(r)
        out[f"{r}/frames"] = np.asarray(frames, dtype=np.int64).copy()
        out[f"{r}/offsets"] = np.asarray(offsets).copy()
        out[f"{r}/remap"] = cache.remap_global(g, r)
    return out


def same_results(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(
        a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]) for k in a
    )


def array_file(root, name):
    return root / read_pointer(root) / f"{name}.npy"


def resave(root, name, transform):
    """Rewrite one array of the cache as a valid .npy file holding ``transform(values)``."""
    file = array_file(root, name)
    values = np.load(file)
    np.save(file, transform(values), allow_pickle=False)


def test_load_is_memory_mapped_and_read_only(built_cache):
    cache = Cache.load(built_cache)
    frames, offsets = cache.retained_global(0.2)
    assert isinstance(frames, np.memmap) and isinstance(cache.all_scores()["combined"], np.memmap)
    with pytest.raises(ValueError, match="read-only"):
        frames[0] = 1


def test_a_ratio_read_back_from_float32_is_the_cached_ratio(built_cache):
    cache = Cache.load(built_cache)
    r32 = np.float32(0.2)
    assert float(r32) != 0.2
    np.testing.assert_array_equal(cache.retained(100, r32), cache.retained(100, 0.2))
    assert cache.remap_global(7, float(r32)) == cache.remap_global(7, 0.2)
    assert cache.view(r32).ratio == 0.2
    with pytest.raises(KeyError, match="ratio 0.25 is not in the cache"):
        cache.retained(100, 0.25)


def test_with_ratios_never_mutates_the_cache_it_was_handed(built_cache):
    cache = Cache.load(built_cache)
    before = cache.ratios
    extended = cache.with_ratios([0.3])
    assert cache.ratios == before and 0.3 not in cache.ratios
    assert extended.ratios == sorted([*before, 0.3]) and extended is not cache
    assert extended.manifest == cache.manifest  # the manifest describes what is on disk
    again = pickle.loads(pickle.dumps(extended))  # in-memory views travel to workers
    np.testing.assert_array_equal(again.retained(105, 0.3), extended.retained(105, 0.3))


@pytest.mark.parametrize(
    "name, transform, invariant",
    [
        ("lengths", lambda v: v.astype(np.float64), "has dtype <f8, expected <i8"),
        ("ratios/r0.2/frames", lambda v: np.roll(v, 1), "not strictly ascending|outside its"),
        ("ratios/r0.2/frames", lambda v: v[::-1], "not strictly ascending|outside its"),
        ("ratios/r0.5/frames", lambda v: v + 1, "outside its"),
        ("lengths", lambda v: np.roll(v, 1), "overlapping|retained frames"),
        ("episodes", lambda v: v[::-1], "not strictly ascending"),
        ("global_from", lambda v: v + 1, "retained frames|outside its"),
        ("ratios/r0.1/offsets", lambda v: np.r_[v[:1], v[2:], v[-1:]], "retained frames"),
        ("ratios/r0.1/achieved", lambda v: v * 1.01, "achieved.npy says"),
        ("scores/combined", lambda v: np.where(np.arange(v.size) == 3, np.nan, v), "non-finite"),
        ("scores/vac", lambda v: v * 2, r"outside \[0, 1"),
        ("scores/transitions", lambda v: v.view(np.uint8) * 2, "has dtype"),
    ],
)
def test_tampered_arrays_are_refused_naming_file_and_invariant(
    cache_copy, name, transform, invariant
):
    original = Cache.load(cache_copy)
    resave(cache_copy, name, transform)
    for level in ("full", "structure"):
        with pytest.raises(CacheError) as err:
            Cache.load(cache_copy, verify=level)
        assert f"{name}.npy" in str(err.value) and str(cache_copy) in str(err.value)
    # Without checksums the structural invariant itself names what broke (sizes may agree).
    with pytest.raises(CacheError, match=invariant + "|bytes, the manifest records"):
        Cache.load(cache_copy, verify="structure")
    del original


def test_same_size_tampering_is_caught_by_the_checksum(cache_copy):
    name = "scores/avi"  # values stay finite and in range: only the checksum can tell
    resave(cache_copy, name, lambda v: v[::-1].copy())
    assert Cache.load(cache_copy, verify="structure")  # structurally valid...
    with pytest.raises(CacheError, match=r"scores/avi.npy fails its checksum"):
        Cache.load(cache_copy)  # ...but the default verifies checksums
    with pytest.raises(CacheError, match="fails its checksum"):
        Cache.load(cache_copy, verify="structure").verify("full")


def test_truncated_or_extended_files_are_refused(cache_copy):
    file = array_file(cache_copy, "ratios/r0.2/frames")
    data = file.read_bytes()
    file.write_bytes(data[:-4])
    with pytest.raises(CacheError, match="frames.npy has .* bytes, the manifest records"):
        Cache.load(cache_copy, verify="headers")
    file.write_bytes(data)
    assert Cache.load(cache_copy)


@pytest.mark.parametrize("target", ["array", "manifest", "ratio folder", "scores", "generation"])
def test_symbolic_links_inside_a_cache_are_refused(cache_copy, tmp_path, target):
    gen = cache_copy / read_pointer(cache_copy)
    path = {
        "array": gen / "lengths.npy",
        "manifest": gen / "manifest.json",
        "ratio folder": gen / "ratios" / "r0.2",
        "scores": gen / "scores",
        "generation": gen,
    }[target]
    outside = tmp_path / "outside" / path.name
    outside.parent.mkdir()
    shutil.move(path, outside)
    os.symlink(outside, path)
    with pytest.raises(CacheError, match="symbolic link"):
        Cache.load(cache_copy)


def test_pointer_that_is_a_link_is_refused(cache_copy, tmp_path):
    pointer = cache_copy / "CURRENT"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.write_text(pointer.read_text())
    pointer.unlink()
    os.symlink(elsewhere, pointer)
    with pytest.raises(CacheError, match="symbolic link"):
        Cache.load(cache_copy)


def test_verify_levels_are_named(built_cache):
    with pytest.raises(ValueError, match=r"verify must be one of \['full', 'structure'"):
        Cache.load(built_cache, verify="quick")


def test_pickled_cache_refuses_a_rebuilt_directory(memory_source, tmp_path):
    cache = Cache.build(memory_source, out=tmp_path / "c")
    blob = pickle.dumps(cache)
    assert pickle.loads(blob).build_id == cache.build_id
    before = results(cache)
    Cache.build(memory_source, out=tmp_path / "c", force=True)
    refused = pickle.loads(blob)  # unpickling itself never fails (a worker would die)...
    assert "refused" in repr(refused)
    for use in (refused.check_unchanged, lambda: refused.retained(100, 0.2), results):
        with pytest.raises(CacheError, match="rebuilt since this object was pickled"):
            use() if use is not results else use(refused)  # ...every use says why
    assert pickle.loads(pickle.dumps(refused)).__getstate__() == refused.__getstate__()
    cache.check_unchanged()  # the loaded one keeps serving the build it verified
    assert same_results(results(cache), before)


# -- the files stay the files that were verified ---------------------------------------------


def next_tick() -> None:
    """Let the file-system clock move on: timestamps may be as coarse as a kernel tick."""
    time.sleep(CLOCK_TICK_S)


def test_an_in_place_rewrite_after_load_is_refused_naming_the_file(cache_copy):
    cache = Cache.load(cache_copy)
    sent = pickle.dumps(cache)  # as a DataLoader hands it to a spawned worker
    file = array_file(cache_copy, "ratios/r0.2/frames")
    inode = file.stat().st_ino
    rewrite_array_in_place(file, lambda v: v[::-1])
    assert file.stat().st_ino == inode
    assert not np.all(np.diff(np.asarray(cache.retained_global(0.2)[0])) > 0)  # the map moved
    name = f"{cache.generation}/ratios/r0.2/frames.npy"
    with pytest.raises(CacheError, match=f"changed since it was verified: {name}: it was modified"):
        cache.check_unchanged()
    with pytest.raises(CacheError, match=f"{name}: it was modified"):
        cache.verify("headers")
    reopened = pickle.loads(sent)
    with pytest.raises(CacheError, match=f"verified by the process that pickled it: {name}"):
        reopened.remap_global(0, 0.2)


def test_a_rewrite_with_its_modification_time_set_back_is_refused(cache_copy):
    cache = Cache.load(cache_copy)
    file = array_file(cache_copy, "scores/avi")
    st = file.stat()
    rewrite_array_in_place(file, lambda v: v[::-1])  # finite, in range: only checksums can tell
    os.utime(file, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert file.stat().st_size == st.st_size and file.stat().st_mtime_ns == st.st_mtime_ns
    with pytest.raises(CacheError, match=r"scores/avi.npy: its status changed .*xxh3-128 is now"):
        cache.check_unchanged()


def test_a_change_of_permissions_alone_is_accepted_after_its_checksum(cache_copy):
    cache = Cache.load(cache_copy)
    before = results(cache)
    file = array_file(cache_copy, "scores/combined")
    next_tick()
    os.chmod(file, 0o600)  # the change time moves, the link count does not
    cache.check_unchanged()  # the checksum still matches
    assert cache._files.changed() == []  # and the new identity is recorded
    reopened = pickle.loads(pickle.dumps(cache))
    reopened.check_unchanged()
    assert same_results(results(reopened), before)


def test_adding_a_ratio_leaves_a_loaded_cache_serving_what_it_verified(memory_source, tmp_path):
    """A ratio addition hard-links the arrays into a new generation and deletes the old
    one: the old files' change times move, their bytes do not."""
    cache = Cache.build(memory_source, ratios=[0.2], out=tmp_path / "c")
    before, sent = results(cache), pickle.dumps(cache)
    next_tick()
    Cache.load(tmp_path / "c").with_ratios([0.3], persist=True)
    cache.check_unchanged()
    assert same_results(results(cache), before)
    with pytest.raises(CacheError, match="rebuilt since this object was pickled"):
        pickle.loads(sent).check_unchanged()
    added = Cache.load(tmp_path / "c", ratios=[0.3])
    pickle.loads(pickle.dumps(added)).check_unchanged()


LOADER = """
import sys, time
from frameskip.cache import Cache
from frameskip.cache.build import build_cache
from frameskip.sources import MemorySource
from frameskip.testing import make_set

data = make_set(12, min_len=40, max_len=120, seed=3)
src = MemorySource([data.trajectory(i) for i in range(12)],
                   episode_indices=list(range(100, 112)), gripper_dims=[6])
for i in range(int(sys.argv[2])):
    build_cache(src, out=sys.argv[1], force=True, ratios=[0.1, 0.2, 0.5],
                config="full" if i % 2 else "avi")
    print(i, flush=True)
"""


def test_no_reader_sees_a_mix_of_two_builds(memory_source, tmp_path):
    """>= 1,000 loads during >= 20 alternating forced rebuilds: every load equals one of the
    two builds exactly, and none fails."""
    references = [
        results(Cache.build(memory_source, config=c, ratios=[0.1, 0.2, 0.5], out=tmp_path / c))
        for c in ("full", "avi")
    ]
    out = tmp_path / "shared"
    Cache.build(memory_source, config="avi", ratios=[0.1, 0.2, 0.5], out=out)
    script = tmp_path / "rebuild.py"
    script.write_text(textwrap.dedent(LOADER))
    builder = subprocess.Popen(
        [sys.executable, str(script), str(out), "24"], stdout=subprocess.PIPE, text=True
    )
    loads, seen, errors = 0, set(), []
    deadline = time.time() + 300
    while (builder.poll() is None or loads < 1000) and time.time() < deadline:
        try:
            cache = Cache.load(out)
            got = results(cache)
        except CacheError as err:
            errors.append(str(err))
            continue
        match = [i for i, ref in enumerate(references) if same_results(got, ref)]
        assert match, f"load {loads} returned arrays of no single build"
        seen.add(match[0])
        loads += 1
    rebuilt = builder.stdout.read().split()
    assert builder.wait() == 0 and len(rebuilt) == 24
    assert errors == [] and loads >= 1000 and seen == {0, 1}
    assert sorted(p.name for p in out.iterdir()) == ["CURRENT", read_pointer(out)]


# -- property-based: mutate a real cache; either refused, or exactly the original ----------------

MUTATIONS = ("flip", "truncate", "append", "zero", "swap")


@st.composite
def array_mutation(draw):
    kind = draw(st.sampled_from(MUTATIONS))
    return kind, draw(st.integers(0, 10**6)), draw(st.integers(1, 255))


JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 10**6) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner),
    max_leaves=5,
)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, (*prefix, i))


@pytest.fixture(scope="module")
def original(built_cache):
    cache = Cache.load(built_cache)
    files = sorted(cache.manifest["files"])
    manifest = json.loads((cache.generation_path / "manifest.json").read_text())
    return results(cache), files, manifest


def _fresh_copy(built_cache, tmp_path_factory):
    dst = tmp_path_factory.mktemp("fuzz") / "c"
    shutil.copytree(built_cache, dst, copy_function=shutil.copyfile)  # writable files
    return dst


def _outcome(root):
    try:
        return results(Cache.load(root))
    except CacheError:
        return None


@settings(max_examples=120, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzzed_arrays_are_refused_or_harmless(data, built_cache, original, tmp_path_factory):
    reference, files, _ = original
    root = _fresh_copy(built_cache, tmp_path_factory)
    gen = root / read_pointer(root)
    name = data.draw(st.sampled_from(files))
    kind, where, byte = data.draw(array_mutation())
    file = gen / name
    raw = bytearray(file.read_bytes())
    at = where % len(raw)
    if kind == "flip":
        raw[at] ^= byte
    elif kind == "truncate":
        raw = raw[:at]
    elif kind == "append":
        raw += bytes([byte]) * (1 + where % 9)
    elif kind == "zero":
        raw[at : at + 1 + where % 64] = bytes(len(raw[at : at + 1 + where % 64]))
    else:
        other = gen / data.draw(st.sampled_from(files))
        raw = bytearray(other.read_bytes())
    file.write_bytes(bytes(raw))
    got = _outcome(root)
    assert got is None or same_results(got, reference)


@settings(max_examples=150, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_fuzzed_manifests_are_refused_or_harmless(data, built_cache, original, tmp_path_factory):
    reference, _, manifest = original
    root = _fresh_copy(built_cache, tmp_path_factory)
    file = root / read_pointer(root) / "manifest.json"
    edited = json.loads(json.dumps(manifest))
    path = data.draw(st.sampled_from([p for p in _paths(edited) if p]))
    parent = edited
    for key in path[:-1]:
        parent = parent[key]
    if data.draw(st.booleans()) and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = data.draw(JSON_VALUES)
    file.write_text(json.dumps(edited))
    got = _outcome(root)
    assert got is None or same_results(got, reference)


@pytest.mark.parametrize("name", ["ratios/r0.5/frames.npy", "scores/vac.npy", "episodes.npy"])
@pytest.mark.parametrize("value", ["", "float", "<f8", "|b1", "object"])
def test_a_recorded_dtype_that_is_not_the_layouts_is_refused(cache_copy, name, value):
    file = cache_copy / read_pointer(cache_copy) / "manifest.json"
    manifest = json.loads(file.read_text())
    manifest["files"][name]["dtype"] = value
    file.write_text(json.dumps(manifest))
    with pytest.raises(CacheError, match=name.removesuffix(".npy")):
        Cache.load(cache_copy)


def test_headers_level_reads_no_array_content_and_structure_checks_the_episode_tables(
    cache_copy,
):
    # Same size and header, garbage values: only a level that reads the values can tell.
    file = array_file(cache_copy, "episodes")
    raw = bytearray(file.read_bytes())
    header = len(raw) - 8 * np.load(file).size
    raw[header:] = np.random.default_rng(0).bytes(len(raw) - header)
    file.write_bytes(bytes(raw))
    opened = Cache.load(cache_copy, verify="headers")
    assert opened.num_frames == Cache.load(cache_copy, verify="headers").num_frames
    for level in ("structure", "full"):
        with pytest.raises(CacheError, match="episodes.npy"):
            Cache.load(cache_copy, verify=level)
    with pytest.raises(CacheError, match="episodes.npy is not strictly ascending"):
        opened.verify("structure")


@pytest.mark.parametrize("preset", ["coverage", "idle-trim"])
def test_caches_of_the_new_selections_verify_and_add_ratios(memory_source, tmp_path, preset):
    """The count check knows each selection's rule: ``coverage`` keeps max(K_r, |F|),
    ``idle-trim`` the same moving frames at every ratio; a count off by one is refused."""
    cache = Cache.build(memory_source, config=preset, ratios=[0.1, 0.2, 1.0], out=tmp_path / "c")
    again = Cache.load(tmp_path / "c", verify="full").with_ratios([0.3], persist=True)
    counts = {r: np.diff(np.asarray(again.retained_global(r)[1])) for r in again.ratios}
    if preset == "idle-trim":
        assert np.array_equal(counts[0.1], counts[0.2]) and np.array_equal(counts[0.1], counts[0.3])
    reloaded, original = results(Cache.load(tmp_path / "c")), results(cache)
    assert all(np.array_equal(reloaded[k], original[k]) for k in original)
    # episode 0 keeps one frame fewer at 0.2 and episode 1 one more (same sizes)
    resave(tmp_path / "c", "ratios/r0.2/offsets", lambda v: np.r_[v[:1], v[1:2] - 1, v[2:]])
    with pytest.raises(CacheError, match="retained frames, which the pruning rule does not"):
        Cache.load(tmp_path / "c", verify="structure")


def test_ratios_whose_forced_keeps_exceed_their_budget_are_named(
    built_cache, memory_source, tmp_path
):
    from frameskip.prune import target_counts

    cache = Cache.load(built_cache)
    over = cache.over_budget()
    for ratio in cache.ratios:
        counts = np.diff(np.asarray(cache.retained_global(ratio)[1]))
        budget = target_counts(np.asarray(cache.lengths), ratio, cache.config.pruning.k_min)
        if ratio == 1.0 or not (counts > budget).any():
            assert ratio not in over
            continue
        assert over[ratio] == {
            "episodes": int((counts > budget).sum()),
            "kept": int(counts.sum()),
            "budget": int(budget.sum()),
        }
    assert over and 1.0 not in over  # this data's forced keeps exceed the smallest ratio's
    idle = Cache.build(memory_source, config="idle-trim", ratios=[0.1, 0.2], out=tmp_path / "i")
    assert idle.over_budget() == {}  # the same frames at every ratio: no budget applies
