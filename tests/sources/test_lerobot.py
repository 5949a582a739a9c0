from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from frameskip.sources import (
    DatasetNotFoundError,
    LeRobotV21Source,
    LeRobotV30Source,
    SourceError,
    open_source,
)
from frameskip.testing import (
    CAMERA_KEY,
    make_set,
    write_lerobot_v21_dataset,
    write_lerobot_v30_dataset,
)

pa = pytest.importorskip("pyarrow", reason="needs the 'data' extra")
pq = pytest.importorskip("pyarrow.parquet", reason="needs the 'data' extra")


def _expected(pick_place, ids=None):
    ids = range(len(pick_place)) if ids is None else ids
    return np.concatenate([pick_place[i]["actions"] for i in ids]).astype(np.float64)


def _edit_info(root: Path, fn) -> None:
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    fn(info)
    path.write_text(json.dumps(info))


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


# --------------------------------------------------------------------------- real lerobot output


def test_real_lerobot_dataset(lerobot_v30_real, pick_place):
    src = open_source(lerobot_v30_real)
    assert isinstance(src, LeRobotV30Source)
    assert src.format == "lerobot-v3.0"
    assert src.root == lerobot_v30_real
    assert src.fps == 10.0
    assert src.camera_keys == (CAMERA_KEY,)
    assert src.action_names == ("x", "y", "z", "roll", "pitch", "yaw", "gripper")
    assert src.gripper_dims == (6,)
    eps = src.episodes()
    lengths = [len(e["actions"]) for e in pick_place]
    assert [e.length for e in eps] == lengths
    assert [e.global_from for e in eps] == list(np.cumsum([0, *lengths[:-1]]))
    assert [e.task for e in eps] == [e["task"] for e in pick_place]
    table = src.read_actions()
    np.testing.assert_array_equal(table.actions, _expected(pick_place))
    np.testing.assert_array_equal(table.lengths, lengths)


def test_real_lerobot_metadata_agrees_with_lerobot(lerobot_v30_real):
    lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    ds = lerobot_dataset.LeRobotDataset("frameskip/demo_pick_place", root=lerobot_v30_real)
    meta = ds.meta.episodes
    src = open_source(lerobot_v30_real)
    eps = src.episodes()
    assert [e.length for e in eps] == list(meta["length"])
    assert [e.global_from for e in eps] == list(meta["dataset_from_index"])
    k = eps[3].global_from + 5
    item = ds[k]
    assert int(item["episode_index"]) == 3 and int(item["frame_index"]) == 5
    np.testing.assert_allclose(
        item["action"].numpy(), src.read_actions([3]).actions[5], rtol=0, atol=0
    )


def test_real_lerobot_reads_without_videos(lerobot_v30_real, copy_dataset, pick_place):
    root = copy_dataset(lerobot_v30_real)
    shutil.rmtree(root / "videos")
    src = open_source(root)
    np.testing.assert_array_equal(src.read_actions().actions, _expected(pick_place))
    assert src.camera_keys == (CAMERA_KEY,)


def test_real_lerobot_trajectories_with_state(lerobot_v30_real, pick_place):
    src = LeRobotV30Source(lerobot_v30_real, state_keys=("observation.state",))
    trajs = list(src.iter_trajectories(episodes=[6, 1]))
    assert [t.info.episode_index for t in trajs] == [1, 6]
    for t in trajs:
        ep = pick_place[t.info.episode_index]
        np.testing.assert_array_equal(t.actions, ep["actions"].astype(np.float64))
        np.testing.assert_array_equal(t.states["observation.state"], ep["state"].astype(np.float64))
        assert t.actions.dtype == np.float64


# --------------------------------------------------------------------------- v3.0 via pyarrow


def test_v30_multi_file_subset_needs_filtering(lerobot_v30, pick_place):
    src = open_source(lerobot_v30)
    assert len(list((lerobot_v30 / "data").glob("*/*.parquet"))) == 3
    table = src.read_actions([7, 1, 4])
    np.testing.assert_array_equal(table.episode_indices, [1, 4, 7])
    np.testing.assert_array_equal(table.actions, _expected(pick_place, [1, 4, 7]))
    starts = np.cumsum([0] + [len(e["actions"]) for e in pick_place])
    np.testing.assert_array_equal(table.global_from, starts[[1, 4, 7]])


def test_v30_iter_matches_read_actions(lerobot_v30):
    src = open_source(lerobot_v30)
    trajs = list(src.iter_trajectories())
    assert [t.info.episode_index for t in trajs] == list(range(8))
    np.testing.assert_array_equal(
        np.concatenate([t.actions for t in trajs]), src.read_actions().actions
    )


def test_fingerprints_agree_across_formats(lerobot_v30, lerobot_v21, robomimic_hdf5, pick_place):
    from frameskip.sources import MemorySource

    details = [
        open_source(p).fingerprint_details() for p in (lerobot_v30, lerobot_v21, robomimic_hdf5)
    ]
    details.append(MemorySource([e["actions"] for e in pick_place]).fingerprint_details())
    assert len({d["actions_sha"] for d in details}) == 1
    assert len({d["lengths_sha"] for d in details}) == 1
    assert len({d["format"] for d in details}) == 4


def test_fingerprint_changes_with_data(tmp_path, pick_place):
    eps = [dict(e) for e in pick_place[:3]]
    a = open_source(write_lerobot_v30_dataset(tmp_path / "a", eps)).fingerprint()
    eps[2] = dict(eps[2], actions=eps[2]["actions"].copy())
    eps[2]["actions"][4, 1] += 0.25
    b = open_source(write_lerobot_v30_dataset(tmp_path / "b", eps)).fingerprint()
    eps[1] = dict(eps[1], actions=eps[1]["actions"][:-1], state=eps[1]["state"][:-1])
    c = open_source(write_lerobot_v30_dataset(tmp_path / "c", eps)).fingerprint()
    assert len({a, b, c}) == 3


def test_variable_list_columns(tmp_path, pick_place):
    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place[:3], list_type="list")
    assert pa.types.is_list(
        pq.read_schema(next((root / "data").glob("*/*.parquet"))).field("action").type
    )
    np.testing.assert_array_equal(
        open_source(root).read_actions().actions, _expected(pick_place, range(3))
    )


def test_episodes_out_of_order_in_file(tmp_path, pick_place):
    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place[:3])
    path = root / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    ep = table["episode_index"].to_numpy()
    order = np.concatenate(
        [np.flatnonzero(ep == 2), np.flatnonzero(ep == 0), np.flatnonzero(ep == 1)]
    )
    pq.write_table(table.take(pa.array(order)), path)
    src = open_source(root)
    np.testing.assert_array_equal(src.read_actions().actions, _expected(pick_place, range(3)))
    trajs = list(src.iter_trajectories())
    np.testing.assert_array_equal(trajs[2].actions, pick_place[2]["actions"])


def test_other_action_key(lerobot_v30, pick_place):
    src = LeRobotV30Source(lerobot_v30, action_key="observation.state")
    assert src.action_key == "observation.state"
    assert src.gripper_dims == (6,)
    np.testing.assert_array_equal(
        src.read_actions([0]).actions, pick_place[0]["state"].astype(np.float64)
    )


def test_gripper_names_dict_and_absent(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)

    def motors(info):
        info["features"]["action"]["names"] = {
            "motors": ["j0", "j1", "j2", "j3", "j4", "j5", "Gripper"]
        }

    _edit_info(root, motors)
    src = open_source(root)
    assert src.gripper_dims == (6,)
    assert src.action_names[-1] == "Gripper"

    _edit_info(root, lambda i: i["features"]["action"].update(names=[f"j{k}" for k in range(7)]))
    assert open_source(root).gripper_dims is None
    _edit_info(root, lambda i: i["features"]["action"].update(names=None))
    assert open_source(root).gripper_dims is None
    assert open_source(root, gripper_dims=[-1]).gripper_dims == (6,)
    with pytest.raises(ValueError, match=rf"{root}.*D=7"):
        open_source(root, gripper_dims=[7])


def test_nan_actions_are_passed_through(tmp_path, pick_place):
    eps = [dict(e) for e in pick_place[:2]]
    eps[1] = dict(eps[1], actions=eps[1]["actions"].copy())
    eps[1]["actions"][3, 2] = np.nan
    shas = set()
    for writer in (write_lerobot_v30_dataset, write_lerobot_v21_dataset):
        src = open_source(writer(tmp_path / writer.__name__, eps))
        table = src.read_actions()
        assert np.isnan(table.actions).sum() == 1
        assert np.isnan(table.actions[len(eps[0]["actions"]) + 3, 2])  # where it was written
        shas.add(src.fingerprint_details()["actions_sha"])
    assert len(shas) == 1  # the NaN is hashed the same way from both layouts


# --------------------------------------------------------------------------- v2.1


@pytest.mark.parametrize("list_type", ["fixed", "list"])
def test_v21_read(tmp_path, pick_place, list_type):
    root = write_lerobot_v21_dataset(tmp_path / "ds", pick_place, list_type=list_type)
    src = open_source(root)
    assert isinstance(src, LeRobotV21Source)
    assert src.format == "lerobot-v2.1" and src.codebase_version == "v2.1"
    assert src.camera_keys == () and src.gripper_dims == (6,)
    lengths = [len(e["actions"]) for e in pick_place]
    assert [e.global_from for e in src.episodes()] == list(np.cumsum([0, *lengths[:-1]]))
    np.testing.assert_array_equal(src.read_actions().actions, _expected(pick_place))
    table = src.read_actions([5, 2])
    np.testing.assert_array_equal(table.actions, _expected(pick_place, [2, 5]))
    trajs = list(src.iter_trajectories([3], state_keys=["observation.state"]))
    np.testing.assert_array_equal(trajs[0].states["observation.state"], pick_place[3]["state"])


def test_v20_is_read_by_the_v21_reader(copy_dataset, lerobot_v21):
    root = copy_dataset(lerobot_v21)
    _edit_info(root, lambda i: i.update(codebase_version="v2.0"))
    src = open_source(root)
    assert isinstance(src, LeRobotV21Source) and src.codebase_version == "v2.0"


def test_v21_global_index_mismatch(copy_dataset, lerobot_v21):
    root = copy_dataset(lerobot_v21)
    path = root / "data" / "chunk-000" / "episode_000003.parquet"
    table = pq.read_table(path)
    shifted = pa.array(table["index"].to_numpy() + 5)
    pq.write_table(table.set_column(table.schema.get_field_index("index"), "index", shifted), path)
    src = open_source(root)
    with pytest.raises(ValueError, match=r"episode 3: .*episode_000003\.parquet starts at index"):
        src.read_actions()
    src.read_actions([0, 1, 2])


# --------------------------------------------------------------------------- bad input


def test_missing_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        open_source(tmp_path / "nope")
    with pytest.raises(DatasetNotFoundError, match="does not exist"):
        LeRobotV30Source(tmp_path / "nope")


def test_missing_info_json(tmp_path):
    (tmp_path / "ds" / "data").mkdir(parents=True)
    with pytest.raises(ValueError, match=r"no meta/info.json; expected one of.*LeRobot v3.0"):
        open_source(tmp_path / "ds")
    with pytest.raises(FileNotFoundError, match=r"meta/info.json"):
        LeRobotV21Source(tmp_path / "ds")


def test_invalid_info_json(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    (root / "meta" / "info.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"cannot parse .*info.json"):
        open_source(root)


def test_unsupported_version(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    _edit_info(root, lambda i: i.update(codebase_version="v1.6"))
    with pytest.raises(ValueError, match=r"unsupported codebase_version 'v1.6'.*expected one of"):
        open_source(root)
    with pytest.raises(ValueError, match="reads v3.0"):
        LeRobotV30Source(root)


def test_wrong_reader_for_version(lerobot_v21):
    with pytest.raises(ValueError, match="codebase_version 'v2.1'"):
        LeRobotV30Source(lerobot_v21)


def test_corrupt_v30_data_file(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    bad = root / "data" / "chunk-000" / "file-001.parquet"
    _truncate(bad)
    src = open_source(root)  # metadata is intact
    with pytest.raises(ValueError, match=rf"cannot read parquet file {bad}"):
        src.read_actions()
    np.testing.assert_array_equal(src.read_actions([0]).episode_indices, [0])
    with pytest.raises(ValueError, match=rf"cannot read parquet file {bad}"):
        list(src.iter_trajectories())


def test_corrupt_v30_first_data_file(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    bad = root / "data" / "chunk-000" / "file-000.parquet"
    bad.write_bytes(b"PAR1 this is not a parquet file")
    with pytest.raises(ValueError, match=rf"cannot read parquet file {bad}"):
        open_source(root).read_actions()


def test_corrupt_v30_episode_metadata(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    bad = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    _truncate(bad)
    with pytest.raises(ValueError, match=rf"cannot read parquet file {bad}"):
        open_source(root)


def test_corrupt_v21_episode_file(copy_dataset, lerobot_v21):
    root = copy_dataset(lerobot_v21)
    bad = root / "data" / "chunk-000" / "episode_000004.parquet"
    _truncate(bad)
    with pytest.raises(ValueError, match=rf"cannot read parquet file {bad}"):
        open_source(root).read_actions()


def test_missing_data_file(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    missing = root / "data" / "chunk-000" / "file-002.parquet"
    missing.unlink()
    with pytest.raises(FileNotFoundError, match=rf"data file {missing} is missing"):
        open_source(root).read_actions()


def test_missing_action_key_in_info(lerobot_v30):
    with pytest.raises(KeyError) as exc:
        open_source(lerobot_v30, action_key="actions")
    msg = str(exc.value)
    assert "'actions'" in msg and "available features: action, observation.state" in msg
    with pytest.raises(ValueError, match="available features"):
        open_source(lerobot_v30, action_key="actions")


def test_action_key_declared_but_missing_in_parquet(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    _edit_info(
        root,
        lambda i: i["features"].update(
            {"action.eef": {"dtype": "float32", "shape": [7], "names": None}}
        ),
    )
    src = open_source(root, action_key="action.eef")
    with pytest.raises(KeyError, match=r"'action.eef' not found in .*available columns: action"):
        src.read_actions()


def test_missing_state_key(lerobot_v30):
    with pytest.raises(KeyError, match="state key 'observation.joints'"):
        open_source(lerobot_v30, state_keys=["observation.joints"])
    src = open_source(lerobot_v30)
    with pytest.raises(KeyError, match="state key 'nope'"):
        list(src.iter_trajectories(state_keys=["nope"]))


def test_empty_v30_dataset(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    pq.write_table(pq.read_table(path).slice(0, 0), path)
    with pytest.raises(ValueError, match=rf"{root}: the dataset has zero episodes"):
        open_source(root)
    shutil.rmtree(root / "meta" / "episodes")
    _edit_info(root, lambda i: i.update(total_episodes=0))
    with pytest.raises(ValueError, match="zero episodes"):
        open_source(root)


def test_empty_v21_dataset(copy_dataset, lerobot_v21):
    root = copy_dataset(lerobot_v21)
    (root / "meta" / "episodes.jsonl").write_text("")
    with pytest.raises(ValueError, match="zero episodes"):
        open_source(root)


def test_v30_length_mismatch(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    lengths = table["length"].to_numpy().copy()
    lengths[4] += 1
    to_index = table["dataset_to_index"].to_numpy() + (np.arange(8) == 4)
    table = table.set_column(table.schema.get_field_index("length"), "length", pa.array(lengths))
    table = table.set_column(
        table.schema.get_field_index("dataset_to_index"), "dataset_to_index", pa.array(to_index)
    )
    pq.write_table(table, path)
    src = open_source(root)
    with pytest.raises(
        ValueError,
        match=r"episode 4: metadata length \d+ disagrees with \d+ data rows in .*file-001",
    ):
        src.read_actions()
    with pytest.raises(ValueError, match="episode 4"):
        list(src.iter_trajectories())
    src.read_actions([0, 7])


def test_v30_inconsistent_to_index(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    lengths = table["length"].to_numpy().copy()
    lengths[2] -= 1
    pq.write_table(
        table.set_column(table.schema.get_field_index("length"), "length", pa.array(lengths)), path
    )
    with pytest.raises(ValueError, match="episode 2: length"):
        open_source(root)


def test_v30_data_for_unlisted_episode(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    keep = pa.array(np.flatnonzero(table["episode_index"].to_numpy() != 2))
    pq.write_table(table.take(keep), path)
    with pytest.raises(ValueError, match="data rows for episode 2 which the episode metadata"):
        open_source(root).read_actions()


def test_v21_length_mismatch(copy_dataset, lerobot_v21):
    root = copy_dataset(lerobot_v21)
    path = root / "meta" / "episodes.jsonl"
    rows = [json.loads(line) for line in path.read_text().splitlines()]
    rows[6]["length"] -= 2
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(
        ValueError,
        match=r"episode 6: metadata length \d+ disagrees with \d+ data rows in .*episode_000006",
    ):
        open_source(root).read_actions()


def test_v21_bad_jsonl_line(copy_dataset, lerobot_v21):
    root = copy_dataset(lerobot_v21)
    path = root / "meta" / "episodes.jsonl"
    path.write_text(path.read_text() + '{"episode_index": 8}\n')
    with pytest.raises(ValueError, match=r"episodes.jsonl, line 9"):
        open_source(root)


def test_v21_duplicate_episode(copy_dataset, lerobot_v21):
    root = copy_dataset(lerobot_v21)
    path = root / "meta" / "episodes.jsonl"
    path.write_text(path.read_text() + path.read_text().splitlines()[0] + "\n")
    with pytest.raises(ValueError, match="episode 0 appears twice"):
        open_source(root)


def test_ragged_list_column(tmp_path):
    eps = [{"actions": np.zeros((3, 2), np.float32), "task": "t"}]
    root = write_lerobot_v30_dataset(tmp_path / "ds", eps, list_type="list")
    path = root / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    ragged = pa.array([[0.0, 1.0], [2.0], [3.0, 4.0]], type=pa.list_(pa.float32()))
    pq.write_table(table.set_column(0, "action", ragged), path)
    with pytest.raises(ValueError, match=r"column 'action' is ragged: row 1 has 1 values"):
        open_source(root).read_actions()


def test_width_disagrees_with_info(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    _edit_info(root, lambda i: i["features"]["action"].update(shape=[6], names=None))
    with pytest.raises(
        ValueError, match=r"7 values per row but meta/info.json declares shape \[6\]"
    ):
        open_source(root).read_actions()


def test_unknown_episode_request(lerobot_v30):
    src = open_source(lerobot_v30)
    with pytest.raises(KeyError, match=r"unknown episode id\(s\) 42"):
        src.read_actions([1, 42])


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda i: i["features"].update(action="float32"), "feature 'action' must be an object"),
        (lambda i: i["features"]["action"].update(shape=["7"]), "'shape' must be a list of non"),
        (lambda i: i["features"]["action"].update(shape=[7.5]), "'shape' must be a list of non"),
        (lambda i: i["features"]["action"].update(shape=7), "'shape' must be a list of non"),
        (lambda i: i["features"]["action"].update(dtype=3), "'dtype' must be a string"),
        (lambda i: i["features"]["action"].update(names="x"), "'names' must be a list or"),
        (lambda i: i.update(fps="30"), "field 'fps' must be int or float"),
        (lambda i: i.update(total_episodes=True), "field 'total_episodes' must be int"),
        (lambda i: i.update(codebase_version=3.0), "field 'codebase_version' must be str"),
    ],
)
def test_info_json_with_odd_types_is_refused_naming_the_field(
    copy_dataset, lerobot_v30, change, message
):
    root = copy_dataset(lerobot_v30)
    path = root / "meta" / "info.json"
    info = json.loads(path.read_text())
    change(info)
    path.write_text(json.dumps(info))
    with pytest.raises(SourceError, match=message) as err:
        open_source(root)
    assert "info.json" in str(err.value)


def test_v30_chunks_follow_the_frame_budget_not_the_data_files(tmp_path, pick_place):
    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place, episodes_per_file=3)
    source = open_source(root)
    lengths = [len(e["actions"]) for e in pick_place]
    budget = sum(lengths[:2])
    chunks = list(source.iter_action_chunks(max_frames=budget))
    ids = [c.episode_indices.tolist() for c in chunks]
    expected, held = [[]], 0  # consecutive episodes, as many as the budget holds
    for e, n in enumerate(lengths):
        if expected[-1] and held + n > budget:
            expected.append([])
            held = 0
        expected[-1].append(e)
        held += n
    assert ids == expected
    assert any(i[-1] % 3 != 2 for i in ids[:-1])  # some chunk ends inside a data file
    assert all(c.num_frames <= budget for c in chunks)
    whole = source.read_actions()
    np.testing.assert_array_equal(np.concatenate([c.actions for c in chunks]), whole.actions)
    for c in chunks:
        np.testing.assert_array_equal(c.lengths, whole.lengths[c.episode_indices])
        np.testing.assert_array_equal(c.global_from, whole.global_from[c.episode_indices])


def _rewrite_row_groups(root: Path, rows: int) -> None:
    """Rewrite every data file of ``root`` with row groups of ``rows`` rows."""
    for path in (root / "data").glob("*/*.parquet"):
        pq.write_table(pq.read_table(path), path, row_group_size=rows)


@pytest.mark.parametrize("reuse", [False, True])
def test_v30_chunks_from_tiny_batches_split_episodes_anywhere(tmp_path, pick_place, reuse):
    """Row groups of 37 rows and record batches of 1, 7 or 64 rows cut episodes at any
    row; every chunk still holds whole episodes, equal to a whole read."""
    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place, episodes_per_file=5)
    _rewrite_row_groups(root, 37)
    source = open_source(root)
    whole = source.read_actions()
    starts = whole.offsets[:-1]
    assert np.any(starts % 37 != 0)  # some episode starts inside a row group
    assert pq.ParquetFile(next((root / "data").glob("*/*.parquet"))).metadata.num_row_groups > 2
    for budget in (1, 150, 400, 10**6):
        for rows in (1, 7, 64):
            parts = [
                (c.episode_indices.copy(), c.actions.copy(), c.lengths.copy())
                for c in source.iter_action_chunks(budget, reuse, batch_rows=rows)
            ]
            ids = np.concatenate([p[0] for p in parts])
            np.testing.assert_array_equal(ids, whole.episode_indices)
            np.testing.assert_array_equal(np.concatenate([p[1] for p in parts]), whole.actions)
            np.testing.assert_array_equal(np.concatenate([p[2] for p in parts]), whole.lengths)
            assert all(p[2].sum() <= budget or p[2].size == 1 for p in parts)


def test_v30_chunks_of_one_big_file_hold_a_chunk_not_the_file(tmp_path):
    """Numpy's allocations while reading one data file chunk by chunk stay near two chunks
    (the alternating buffers), far below the file's actions as float64."""
    import tracemalloc

    data = make_set(120, min_len=200, max_len=400, seed=4)
    root = write_lerobot_v30_dataset(tmp_path / "ds", [data.trajectory(i) for i in range(120)])
    assert len(list((root / "data").glob("*/*.parquet"))) == 1
    source = open_source(root)
    budget = 4_000
    tracemalloc.start()
    try:
        for chunk in source.iter_action_chunks(budget, reuse_buffers=True, batch_rows=500):
            assert chunk.num_frames <= budget
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    file_bytes = data.actions.size * 8
    assert peak < file_bytes / 4, (peak, file_bytes)


def test_v30_chunks_of_a_file_out_of_order_are_read_whole_and_sorted(tmp_path, pick_place):
    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place, episodes_per_file=4)
    path = root / "data" / "chunk-000" / "file-001.parquet"  # episodes 4..7
    table = pq.read_table(path)
    ep = table["episode_index"].to_numpy()
    order = np.concatenate([np.flatnonzero(ep == e) for e in (4, 5, 7, 6)])
    pq.write_table(table.take(pa.array(order)), path, row_group_size=50)
    source = open_source(root)
    lengths = [len(e["actions"]) for e in pick_place]
    for budget in (lengths[0], sum(lengths[:5]), 10**6):
        chunks = [c.actions.copy() for c in source.iter_action_chunks(budget, batch_rows=16)]
        np.testing.assert_array_equal(np.concatenate(chunks), _expected(pick_place))


def test_v30_chunks_of_a_selection_skip_the_other_episodes_rows(tmp_path, pick_place):
    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place, episodes_per_file=4)
    _rewrite_row_groups(root, 23)
    source = LeRobotV30Source(root, episodes=[1, 2, 5, 7])
    chunks = list(source.iter_action_chunks(10**6, batch_rows=9))
    assert [c.episode_indices.tolist() for c in chunks] == [[1, 2, 5, 7]]
    np.testing.assert_array_equal(chunks[0].actions, _expected(pick_place, [1, 2, 5, 7]))


def test_v30_chunks_name_an_episode_whose_rows_disagree_with_its_length(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    path = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    lengths = table["length"].to_numpy().copy()
    lengths[4] += 1
    table = table.set_column(table.schema.get_field_index("length"), "length", pa.array(lengths))
    to_index = table["dataset_to_index"].to_numpy() + (np.arange(8) == 4)
    table = table.set_column(
        table.schema.get_field_index("dataset_to_index"), "dataset_to_index", pa.array(to_index)
    )
    pq.write_table(table, path)
    source = open_source(root)
    with pytest.raises(SourceError, match=r"episode 4: metadata length \d+ disagrees .*file-001"):
        list(source.iter_action_chunks(100, batch_rows=7))


def test_v30_chunks_name_a_corrupt_or_missing_data_file(copy_dataset, lerobot_v30):
    root = copy_dataset(lerobot_v30)
    bad = root / "data" / "chunk-000" / "file-001.parquet"
    _truncate(bad)
    with pytest.raises(SourceError, match=rf"cannot read parquet file {bad}"):
        list(open_source(root).iter_action_chunks(100))
    bad.unlink()
    with pytest.raises(DatasetNotFoundError, match=rf"data file {bad} is missing"):
        list(open_source(root).iter_action_chunks(100))


def test_v30_chunks_in_reused_buffers_hold_the_same_actions_and_alternate(tmp_path, pick_place):
    root = write_lerobot_v30_dataset(tmp_path / "ds", pick_place, episodes_per_file=2)
    source = open_source(root)
    lengths = [len(e["actions"]) for e in pick_place]
    fresh = [c.actions.copy() for c in source.iter_action_chunks(max_frames=sum(lengths[:2]))]
    assert len(fresh) >= 3
    seen = []
    for k, chunk in enumerate(source.iter_action_chunks(sum(lengths[:2]), reuse_buffers=True)):
        np.testing.assert_array_equal(chunk.actions, fresh[k])
        assert chunk.actions.dtype == np.float64 and chunk.actions.flags.c_contiguous
        seen.append(chunk.actions)
    # Chunk k reuses chunk k-2's memory, never chunk k-1's.
    assert np.shares_memory(seen[0], seen[2]) and not np.shares_memory(seen[1], seen[2])


@pytest.mark.parametrize("fixture", ["lerobot_v30", "lerobot_v21"])
def test_an_episode_selection_reads_lists_and_fingerprints_those_episodes(
    fixture, request, pick_place
):
    from frameskip.sources import MemorySource

    root = request.getfixturevalue(fixture)
    whole = open_source(root)
    part = open_source(root, episodes=[6, 1, 4, 1])
    assert part.selection == (1, 4, 6) and whole.selection is None
    assert part.total_episodes == whole.total_episodes == 8
    assert part.episode_ids().tolist() == [1, 4, 6] and part.num_frames == sum(
        len(pick_place[i]["actions"]) for i in (1, 4, 6)
    )
    assert [e.global_from for e in part.episodes()] == [
        whole.episodes()[i].global_from for i in (1, 4, 6)
    ]
    np.testing.assert_array_equal(part.read_actions().actions, _expected(pick_place, [1, 4, 6]))
    chunked = np.concatenate([t.actions for t in part.iter_action_chunks(max_frames=100)])
    np.testing.assert_array_equal(chunked, _expected(pick_place, [1, 4, 6]))
    assert [t.info.episode_index for t in part.iter_trajectories()] == [1, 4, 6]
    # The fingerprint covers those episodes alone (ids, lengths, actions).
    alone = MemorySource(
        [pick_place[i]["actions"] for i in (1, 4, 6)], episode_indices=[1, 4, 6]
    ).fingerprint_details()
    details = part.fingerprint_details()
    assert details["lengths_sha"] == alone["lengths_sha"]
    assert details["actions_sha"] == alone["actions_sha"]
    assert details["episodes"] == 3 and part.fingerprint() != whole.fingerprint()
    assert set(part.data_files()) <= set(whole.data_files())
    assert open_source(root, episodes=range(8)).selection is None  # all of them: the whole
    with pytest.raises(SourceError, match="unknown episode id"):
        open_source(root, episodes=[3, 99])
    with pytest.raises(ValueError, match="empty episode selection"):
        open_source(root, episodes=[])


def test_data_and_video_files_are_listed_from_the_metadata(lerobot_v30, lerobot_v30_real):
    source = open_source(lerobot_v30)
    assert source.data_files() == [
        lerobot_v30 / f"data/chunk-000/file-{i:03d}.parquet" for i in range(3)
    ]  # 3 episodes per file
    assert source.video_files() == [] and source.video_keys == ()
    assert open_source(lerobot_v30, episodes=[4]).data_files() == [
        lerobot_v30 / "data/chunk-000/file-001.parquet"
    ]
    real = open_source(lerobot_v30_real)
    assert real.video_keys == (CAMERA_KEY,)
    videos = real.video_files()
    assert videos and all(v.is_file() for v in videos)
    assert all(v.relative_to(lerobot_v30_real).parts[:2] == ("videos", CAMERA_KEY) for v in videos)
    assert all(f.is_file() for f in real.data_files())


def test_v21_video_files_follow_the_video_path_template(copy_dataset, lerobot_v21):
    root = copy_dataset(lerobot_v21)

    def add_camera(info):
        info["features"]["observation.images.top"] = {"dtype": "video", "shape": [8, 8, 3]}
        info["video_path"] = (
            "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        )

    _edit_info(root, add_camera)
    files = open_source(root, episodes=[2, 5]).video_files()
    assert files == [
        root / f"videos/chunk-000/observation.images.top/episode_{e:06d}.mp4" for e in (2, 5)
    ]
