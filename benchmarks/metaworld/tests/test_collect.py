"""Stage events from the simulator's signals, annotation files, expert rollouts."""

import numpy as np
import pytest
from frameskip_metaworld.collect import annotation_subset, stage_events, write_annotations
from frameskip_metaworld.config import CollectSpec

from frameskip.annotations import load_annotations


def _signals(length=30, grasp_info_at=12, touch=(10, 25), close_at=9, success_at=20):
    t = np.arange(length)
    success = t >= success_at
    grasp = (t >= grasp_info_at) & (t < 24) if grasp_info_at is not None else np.zeros(length, bool)
    touching = (t >= touch[0]) & (t < touch[1])
    gripper = np.where((t >= close_at) & (t <= success_at), 1.0, 0.0)
    gripper[success_at + 1 :] = -1.0
    return success, grasp, touching, gripper


def test_events_from_info():
    events, sources = stage_events(*_signals())
    assert events == {"success": 20, "grasp": 12, "release": 25}
    assert sources == {"success": "info", "grasp": "info", "release": "contact"}


def test_events_fall_back_to_contact_and_command():
    success, _, touching, gripper = _signals(grasp_info_at=None)
    events, sources = stage_events(success, np.zeros(30, bool), touching, gripper)
    assert events["grasp"] == 10 and sources["grasp"] == "contact"
    events, sources = stage_events(success, np.zeros(30, bool), np.zeros(30, bool), gripper)
    assert events == {"success": 20, "grasp": 9, "release": 21}
    assert sources["grasp"] == "command" and sources["release"] == "contact"
    # a gripper that never moves gives no grasp / release
    events, _ = stage_events(success, np.zeros(30, bool), touching, np.zeros(30))
    assert events == {"success": 20}


def test_annotation_file_from_info(tmp_path):
    eps = []
    for i in range(40):
        events, _ = stage_events(*_signals(success_at=15 + i % 5))
        eps.append({"episode_index": i, "length": 30, "events": events})
    subset = annotation_subset(40, 0.05, seed=0)
    assert len(subset) == 2 and np.array_equal(subset, annotation_subset(40, 0.05, seed=0))
    path = write_annotations(eps, subset, tmp_path / "stages.yaml")
    ann = load_annotations(path)
    assert [e.episode_index for e in ann.episodes] == subset.tolist()
    ep = ann.episodes[0]
    assert [s.label for s in ep.stages] == ["grasp", "success", "release"]
    assert ep.stages[0].frame == 12 and ep.length == 30
    assert ann.fit_prior(n_components=3, seed=0) is not None
    assert len(annotation_subset(5, 0.05, seed=1)) == 1


def test_expert_rollout_records_clean_clipped_actions_and_pauses():
    pytest.importorskip("metaworld")
    from frameskip_metaworld.collect import rollout_expert
    from frameskip_metaworld.sim import make_env

    env = make_env("pick-place-v3")
    spec = CollectSpec(tasks=("pick-place-v3",), noise=0.2, tail=6)
    a = rollout_expert(env, "pick-place-v3", 0, spec, render=False)
    b = rollout_expert(env, "pick-place-v3", 0, spec, render=False)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert a.success_step is not None and a.length == a.success_step + 1 + spec.tail
    assert np.abs(a.actions).max() <= 1.0
    assert np.all(a.actions[a.success_step + 1 :, 3] == -1.0)  # the release tail
    paused = CollectSpec(tasks=("pick-place-v3",), pause_rate=3.0, pause_len=(4, 4))
    c = rollout_expert(env, "pick-place-v3", 0, paused, render=False)
    assert c.pauses and all(n == 4 for _, n in c.pauses)
    start = c.pauses[0][0]
    assert np.all(c.actions[start : start + 4, :3] == 0.0)


def test_closed_is_relative_to_the_initial_command():
    # assembly's expert: 0 (open) -> 0.6 (closed) -> -1 (the release tail)
    t = np.arange(40)
    gripper = np.where(t < 12, 0.0, 0.6)
    gripper[31:] = -1.0
    none = np.zeros(40, bool)
    events, sources = stage_events(t >= 30, none, none, gripper)
    assert events == {"success": 30, "grasp": 12, "release": 31}
    assert sources["grasp"] == "command"


def test_slow_segments_and_jitters_are_seeded_and_recorded_as_executed():
    pytest.importorskip("metaworld")
    from frameskip_metaworld.collect import rollout_expert
    from frameskip_metaworld.sim import make_env

    env = make_env("pick-place-v3")
    spec = CollectSpec(
        tasks=("pick-place-v3",),
        slow_rate=6.0,
        slow_len=(6, 6),
        slow_speed=(0.3, 0.3),
        jitter_rate=6.0,
        jitter_len=(4, 4),
        jitter_scale=0.25,
        max_steps=400,
    )
    a = rollout_expert(env, "pick-place-v3", 1, spec, render=False)
    b = rollout_expert(env, "pick-place-v3", 1, spec, render=False)
    np.testing.assert_array_equal(a.actions, b.actions)
    assert a.slow == b.slow and a.jitters == b.jitters
    assert a.slow and a.jitters and spec.regime == "teleop-like"
    for start, n, speed in a.slow:
        assert n == 6 and speed == pytest.approx(0.3)
        assert np.abs(a.actions[start : start + n, :3]).max() <= 0.3 + 1e-6
    for start, n in a.jitters:
        xyz = a.actions[start : start + n, :3]
        np.testing.assert_allclose(np.linalg.norm(xyz, axis=1), 0.25, rtol=1e-5)
        np.testing.assert_allclose(xyz[:2], -xyz[2:], rtol=1e-5)  # out and back
        assert np.all(a.actions[start : start + n, 3] == a.actions[start - 1, 3])
    # a spec without the new kinds draws nothing for them: pause-only attempts unchanged
    paused = CollectSpec(tasks=("pick-place-v3",), pause_rate=3.0)
    c = rollout_expert(env, "pick-place-v3", 0, paused, render=False)
    assert not c.slow and not c.jitters and c.pauses


def test_collection_without_video_and_in_parallel_workers(tmp_path, hf_offline):
    pytest.importorskip("metaworld")
    pytest.importorskip("lerobot")
    import json

    from frameskip_metaworld.collect import collect

    spec = CollectSpec(tasks=("pick-place-v3", "bin-picking-v3"), demos_per_task=2, video=False)
    one = collect(spec, tmp_path / "one", workers=1)
    two = collect(spec, tmp_path / "two", workers=2)
    info = json.loads((one.dataset / "meta" / "info.json").read_text())
    assert not any(k.startswith("observation.images.") for k in info["features"])
    assert one.info["video"] is False and one.info["seconds"]["simulate_and_render"] == 0.0
    assert not (one.dataset / "videos").exists()
    keys = ("task", "seed", "length", "events", "pauses")
    assert [{k: e[k] for k in keys} for e in one.episodes] == [
        {k: e[k] for k in keys} for e in two.episodes
    ]
    assert two.info["workers"] == 2


def test_a_collection_using_evaluation_seeds_is_refused(tmp_path):
    from frameskip_metaworld.collect import Collection
    from frameskip_metaworld.config import BenchConfig, EvalSpec
    from frameskip_metaworld.runner import check_seeds_disjoint

    cfg = BenchConfig(eval=EvalSpec(seed=1000, episodes=10))
    ok = Collection(tmp_path, {"episodes": [{"seed": 3}], "per_task": {"a": {"failed_seeds": [4]}}})
    check_seeds_disjoint(ok, cfg)
    bad = Collection(
        tmp_path, {"episodes": [{"seed": 3}], "per_task": {"a": {"failed_seeds": [1004]}}}
    )
    with pytest.raises(ValueError, match=r"seeds \[1004\].*evaluation seeds \(1000\.\.1009\)"):
        check_seeds_disjoint(bad, cfg)


def test_idle_head_and_hold_are_recorded_still_and_labelled():
    pytest.importorskip("metaworld")
    from frameskip_metaworld.collect import rollout_expert
    from frameskip_metaworld.sim import make_env

    env = make_env("pick-place-v3")
    plain = CollectSpec(tasks=("pick-place-v3",), tail=6)
    idle = CollectSpec(tasks=("pick-place-v3",), tail=6, idle_head=(7, 7), idle_hold=(9, 9))
    b = rollout_expert(env, "pick-place-v3", 0, idle, render=False)
    # the head precedes the expert, the hold follows the release tail
    assert b.idle_head == [(0, 7)] and b.idle_hold == [(b.length - 9, 9)]
    assert b.success_step is not None and b.length == b.success_step + 1 + 6 + 9
    assert np.all(b.actions[:7] == [0.0, 0.0, 0.0, 0.0])  # zero xyz, the gripper as at rest
    assert np.all(b.actions[-9:] == [0.0, 0.0, 0.0, -1.0])  # still, the gripper open
    # the specs without idle keep their identity (the key omits unset settings)
    assert "idle_head" not in plain.key() and idle.key()["idle_hold"] == (9, 9)
    assert idle.regime == "idle-heavy" and plain.regime == "scripted"


@pytest.mark.slow
@pytest.mark.integration
def test_a_dataset_with_lerobots_metaworld_env_features(tmp_path, hf_offline):
    pytest.importorskip("metaworld")
    from frameskip_metaworld.collect import write_lerobot_env_dataset
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.envs.configs import MetaworldEnv

    root = write_lerobot_env_dataset(tmp_path / "ds", task="pick-place-v3", demos=1)
    ds = LeRobotDataset("frameskip/metaworld_lerobot_env", root=root)
    env = MetaworldEnv(task="pick-place-v3")
    shapes = {env.features_map[k]: tuple(f.shape) for k, f in env.features.items()}
    for key, shape in shapes.items():
        feature = ds.meta.features[key]["shape"]
        assert tuple(feature) == shape, key
    item = ds[0]
    assert item["observation.image"].shape == (3, 480, 480) and item["task"] == "pick-place-v3"
    with pytest.raises(FileExistsError):
        write_lerobot_env_dataset(root, demos=1)
