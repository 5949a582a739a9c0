"""The A/B's plan (arms, run digests, commands), resumption rules and paired table."""

import json
import sys

import numpy as np
import pytest

from frameskip.ab import (
    FULL_FRAME,
    MATCH_TOLERANCE,
    Arm,
    Study,
    control_for,
    default_held_out,
    default_warmup,
    digest,
    eval_command,
    nearest_match,
    plan_arms,
    read_config,
    selection_ratios,
    study_table,
    table_lines,
    train_command,
)


def _study(tmp_path, **kw):
    base = dict(
        dataset="me/data",
        root=None,
        out=str(tmp_path),
        arms=tuple(plan_arms(["avi"], [0.2])),
        seeds=(0, 1),
        steps=100,
        warmup_steps=20,
        pruned_batches=5,
        full_batches=1,
        save_freq=10,
        train_args=("--policy.type=act",),
        eval_args=(),
        train_episodes=(0, 1, 2),
        held_out=(3,),
    )
    return Study(**{**base, **kw})


def test_plan_arms():
    arms = plan_arms(["avi", "random"], [0.5, 0.2])
    assert [a.name for a in arms] == [FULL_FRAME, "avi@0.2", "random@0.2", "avi@0.5", "random@0.5"]
    assert [a.name for a in plan_arms(["avi"], [0.2], random=False)] == [FULL_FRAME, "avi@0.2"]
    with pytest.raises(ValueError, match="unknown preset 'nope'"):
        plan_arms(["nope"], [0.2])
    with pytest.raises(ValueError, match=r"must be in \(0, 1\).*got 1.0"):
        plan_arms(["avi"], [1.0])


def test_a_preset_that_keeps_another_share_gets_random_at_that_share():
    shares = {("idle-trim", 0.2): 0.612, ("full", 0.2): 0.23, ("full", 0.5): 0.5}
    arms = plan_arms(["idle-trim", "full"], [0.2, 0.5], achieved=shares)
    names = [a.name for a in arms]
    assert names == [
        FULL_FRAME,
        "idle-trim@0.2",
        "full@0.2",
        "random@0.2",
        "random@0.61",  # idle-trim's matched control; full@0.2 is within 0.05 of random@0.2
        "idle-trim@0.5",
        "full@0.5",
        "random@0.5",
    ]
    by_name = {a.name: a for a in arms}
    assert control_for(by_name["idle-trim@0.2"], arms).name == "random@0.61"
    assert control_for(by_name["full@0.2"], arms).name == "random@0.2"
    # idle-trim@0.5 keeps 0.612 too (no share given for it: taken as its ratio, 0.5)
    assert control_for(by_name["idle-trim@0.5"], arms).name == "random@0.5"
    assert control_for(by_name["random@0.2"], arms) is None
    assert control_for(by_name[FULL_FRAME], arms) is None
    # a share within the tolerance of 1.0 is read against full-frame; --no-random: none added
    near_all = plan_arms(["idle-trim"], [0.2], achieved={("idle-trim", 0.2): 0.97})
    assert [a.name for a in near_all] == [FULL_FRAME, "idle-trim@0.2", "random@0.2"]
    assert control_for(near_all[1], near_all).name == FULL_FRAME
    alone = plan_arms(["idle-trim"], [0.2], random=False, achieved={("idle-trim", 0.2): 0.6})
    assert [a.name for a in alone] == [FULL_FRAME, "idle-trim@0.2"]
    assert control_for(alone[1], alone) is None
    # the measured share is not part of the arm's identity (run digests are unchanged)
    assert Arm("full", 0.2, 0.23) == Arm("full", 0.2) and MATCH_TOLERANCE == 0.05


def test_nearest_match_is_the_closest_share_within_the_tolerance():
    assert nearest_match(0.27, [0.1, 0.2, 0.3]) == 2
    assert nearest_match(0.25, [0.3, 0.2]) == 1  # a tie goes to the smaller share
    assert nearest_match(0.2, [0.2, 0.2]) == 0  # then to the first
    assert nearest_match(0.26, [0.2]) is None  # 0.06 away: beyond MATCH_TOLERANCE
    assert nearest_match(0.25, [0.2]) == 0  # exactly the tolerance away: matched
    assert nearest_match(0.5, []) is None


def test_the_table_reads_a_preset_against_its_matched_random_arm():
    rng = np.random.default_rng(1)
    arms = plan_arms(["idle-trim"], [0.2], achieved={("idle-trim", 0.2): 0.61})
    results = []
    for seed in range(4):
        base = rng.random(20)
        shifts = {FULL_FRAME: 0.0, "idle-trim@0.2": 0.3, "random@0.2": 0.0, "random@0.61": 0.1}
        for arm, shift in shifts.items():
            results.append({"arm": arm, "seed": seed, "scores": {"success": list(base + shift)}})
    table = study_table(arms, results, reps=200)
    rows = {r["arm"]: r for r in table["metrics"]["success"]["rows"]}
    trim = rows["idle-trim@0.2"]
    assert trim["achieved"] == 0.61 and trim["control"] == "random@0.61"
    assert trim["vs_random"]["mean"] == pytest.approx(0.2)  # 0.3 - 0.1, not 0.3 - 0.0
    text = "\n".join(table_lines(table, proxy=False))
    assert "vs random@0.61 +0.200" in text and "0.610" in text
    unmatched = plan_arms(["idle-trim"], [0.2], random=False, achieved={("idle-trim", 0.2): 0.61})
    table = study_table(unmatched, [r for r in results if r["arm"] != "random@0.61"], reps=200)
    text = "\n".join(table_lines(table, proxy=False))
    assert "vs random: none within 0.05 of its share" in text


def test_selection_ratios_measures_each_presets_share_on_the_training_episodes(tmp_path):
    from frameskip.cache import Cache
    from frameskip.testing.datasets import make_pick_place_trajectories, write_lerobot_v30_dataset

    trajectories = make_pick_place_trajectories(n_episodes=5, seed=3)
    for traj in trajectories:  # an operator who waits 60 frames before and after the task
        for key in ("actions", "state", "phase"):
            x = traj[key]
            traj[key] = np.concatenate([np.repeat(x[:1], 60, 0), x, np.repeat(x[-1:], 60, 0)])
    folder = write_lerobot_v30_dataset(tmp_path / "data", trajectories)
    shares = selection_ratios(
        folder, ["idle-trim", "random", "full"], [0.2], [0, 1, 2, 3], tmp_path / "sel"
    )
    assert set(shares) == {("idle-trim", 0.2), ("full", 0.2)}  # random keeps its ratio
    trim = Cache.load(tmp_path / "sel" / "idle-trim")
    assert trim.num_episodes == 4  # the held-out episode is not scored
    kept = trim.view(0.2).offsets[-1] / trim.lengths.sum()
    assert shares[("idle-trim", 0.2)] == pytest.approx(kept)
    idle = 120 * 4 / trim.lengths.sum()
    assert 1 - idle - 0.1 < shares[("idle-trim", 0.2)] < 1 - idle + 0.1  # the waits are cut
    assert abs(shares[("idle-trim", 0.2)] - 0.2) > MATCH_TOLERANCE
    assert shares[("full", 0.2)] >= 0.2 - 0.01


def test_runs_are_named_by_their_config_digest(tmp_path):
    study = _study(tmp_path)
    runs = study.runs()
    assert len(runs) == 3 * 2 and len(set(runs)) == 6
    again = _study(tmp_path).runs()
    assert again == runs  # the same study finds the same runs
    changed = _study(tmp_path, steps=200).runs()
    assert not set(changed) & set(runs)
    config = read_config(runs[0])
    assert runs[0].name.endswith(digest(config)) and config["arm"] == FULL_FRAME
    assert config["schedule"]["warmup_steps"] == 0  # full-frame: no warmup in its schedule
    (runs[1] / "config.json").write_text(json.dumps({**config, "seed": 7}))
    with pytest.raises(ValueError, match="does not match the run's digest"):
        read_config(runs[1])


def test_same_seed_and_flags_per_seed_only_the_view_differs(tmp_path):
    study = _study(tmp_path)
    runs = study.runs()
    commands = {(c["arm"], c["seed"]): train_command(r, c) for r in runs for c in [read_config(r)]}
    full, avi = commands[(FULL_FRAME, 1)], commands[("avi@0.2", 1)]
    assert "--seed=1" in full and "--seed=1" in avi and "--dataset.episodes=[0,1,2]" in avi
    differ = {a.split("=")[0] for a in set(full) ^ set(avi)}
    assert differ == {
        "--frameskip.preset",
        "--frameskip.ratio",
        "--frameskip.warmup_steps",
        "--output_dir",
        "--job_name",
    }
    run = runs[2]
    checkpoint = run / "train" / "checkpoints" / "last" / "pretrained_model"
    checkpoint.mkdir(parents=True)
    (checkpoint / "train_config.json").write_text("{}")
    resumed = train_command(run, read_config(run))
    assert (
        "--resume=true" in resumed
        and f"--config_path={checkpoint / 'train_config.json'}" in resumed
    )
    assert "--frameskip.ratio=0.2" in resumed and not any("--seed" in a for a in resumed)
    held = eval_command(run, read_config(run))
    assert held[:3] == [sys.executable, "-m", "frameskip.training.lerobot_heldout"]
    assert "--episodes=3" in held


def test_env_evaluation_uses_lerobot_eval_with_one_seed(tmp_path):
    study = _study(tmp_path, eval_args=("--env.type=metaworld", "--eval.n_episodes=10"))
    run = study.runs()[0]
    command = eval_command(run, read_config(run))
    assert command[2] == "lerobot.scripts.lerobot_eval" and "--env.type=metaworld" in command
    assert "--seed=1000" in command


def test_defaults():
    assert default_held_out(40) == [36, 37, 38, 39] and default_held_out(3) == [2]
    with pytest.raises(ValueError, match="at least 2 episodes, the dataset has 1"):
        default_held_out(1)
    assert default_warmup(100) == 20 and default_warmup(100_000) == 5000


def test_study_table_pairs_by_seed_against_full_frame_and_random():
    rng = np.random.default_rng(0)
    arms = plan_arms(["avi"], [0.2])
    results = []
    for seed in range(4):
        base = rng.random(20)
        for arm, shift in ((FULL_FRAME, 0.0), ("avi@0.2", -0.2), ("random@0.2", 0.0)):
            results.append({"arm": arm, "seed": seed, "scores": {"loss": list(base + shift)}})
    table = study_table(arms, results, reps=200)
    rows = {r["arm"]: r for r in table["metrics"]["loss"]["rows"]}
    assert "vs_full" not in rows[FULL_FRAME]
    avi = rows["avi@0.2"]
    assert avi["vs_full"]["mean"] == pytest.approx(-0.2)
    assert avi["vs_full"]["reading"] == "positive"  # a lower loss is better
    assert avi["vs_random"]["reading"] == "positive" and "vs_random" not in rows["random@0.2"]
    assert rows["random@0.2"]["vs_full"]["reading"] == "no evidence"
    text = "\n".join(table_lines(table, proxy=True))
    assert "loss (lower is better)" in text and "proxy for task success" in text
    assert "avi@0.2" in text and "MDE" in text


def test_arm_name():
    assert Arm("avi", 1.0).name == FULL_FRAME and Arm("avi+tpi", 0.25).name == "avi+tpi@0.25"


def test_unfinished_runs_are_submitted_through_submitit(tmp_path, monkeypatch):
    submitit = pytest.importorskip("submitit")
    import frameskip.ab as ab

    runs = [tmp_path / "runs" / name for name in ("a", "b", "c")]
    for run in runs:
        run.mkdir(parents=True)
    (runs[1] / "result.json").write_text("{}")  # finished: not submitted again
    ran = []
    monkeypatch.setattr(ab, "run_one", lambda run: ran.append(run) or {"run": run})
    jobs = ab.submit_slurm(runs, tmp_path / "jobs", {"timeout_min": 5}, cluster="debug")
    assert all(isinstance(j, submitit.Job) for j in jobs)
    assert [j.result()["run"] for j in jobs] == [str(runs[0]), str(runs[2])]
    assert ran == [str(runs[0]), str(runs[2])]


def test_episode_successes_read_lerobot_evals_own_file(tmp_path):
    from frameskip.ab import episode_successes

    info = {  # LeRobot 0.6's eval_info.json, as lerobot-eval writes it
        "per_task": [
            {"task_group": "a", "task_id": 0, "metrics": {"successes": [True, False]}},
            {"task_group": "b", "task_id": 0, "metrics": {"successes": [False, True, True]}},
        ],
        "per_group": {},
        "overall": {"pc_success": 60.0},
    }
    assert episode_successes(info, tmp_path) == [1.0, 0.0, 0.0, 1.0, 1.0]
    assert episode_successes({"per_episode": [{"success": True}]}, tmp_path) == [1.0]
    for bad in ({"overall": {}}, {"per_task": [{"metrics": {}}]}, [], {"per_task": []}):
        with pytest.raises(ValueError, match=str(tmp_path)):
            episode_successes(bad, tmp_path)


def test_accelerate_launches_the_training_module_with_the_users_arguments(tmp_path):
    study = _study(tmp_path, accelerate="--multi_gpu --num_processes=4")
    run = study.runs()[0]
    command = train_command(run, read_config(run))
    launch = [sys.executable, "-m", "accelerate.commands.launch"]
    head = [*launch, "--multi_gpu", "--num_processes=4", "-m", "frameskip.training.lerobot_train"]
    assert command[:7] == head
    assert "--frameskip.ratio=1.0" in command and "--seed=0" in command
    # the same view and seed as without accelerate: only the launcher differs
    plain = train_command(run, {**read_config(run), "accelerate": None})
    assert command[7:] == plain[3:]
