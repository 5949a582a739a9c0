"""LeRobot's own training script, patched by frameskip-lerobot-train, trains through FrameSkip."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from frameskip.testing.environment import offline_hub_env, without_modules_env
from frameskip.testing.policies import SMALL_ACT_FLAGS
from frameskip.training import RatioSchedule
from frameskip.training.lerobot_train import FLAG_HELP, parse_flags, split_argv, usage

pytest.importorskip("lerobot")
pytest.importorskip("accelerate")

POLICY = list(SMALL_ACT_FLAGS)


def test_split_argv():
    ours, rest = split_argv(["--frameskip.cache=/c", "--steps=3", "--frameskip.warmup_steps=2"])
    assert ours == {"cache": "/c", "warmup_steps": "2"} and rest == ["--steps=3"]
    with pytest.raises(SystemExit, match="--frameskip.cache=VALUE"):
        split_argv(["--frameskip.cache"])


def test_parse_flags():
    cache, schedule, build = parse_flags({"ratio": "0.3", "warmup_steps": "7"})
    assert cache is None and build == {}
    assert schedule == RatioSchedule(warmup_steps=7, pruned_ratio=0.3)
    cache, schedule, build = parse_flags({"preset": "avi", "force": "true"})
    assert build == {"preset": "avi", "force": True} and schedule == RatioSchedule()
    assert parse_flags({"cache": "/c", "pruned_ratio": "0.4"})[:2] == (
        "/c",
        RatioSchedule(pruned_ratio=0.4),
    )
    with pytest.raises(SystemExit, match="--frameskip.preset applies when the training dataset"):
        parse_flags({"cache": "/c", "preset": "full"})
    with pytest.raises(SystemExit, match="name the same value"):
        parse_flags({"ratio": "0.3", "pruned_ratio": "0.2"})
    with pytest.raises(SystemExit, match="unknown flags"):
        parse_flags({"ratios": "0.3"})
    with pytest.raises(ValueError, match="nope"):
        parse_flags({"preset": "nope"})
    with pytest.raises(ValueError, match="--frameskip.force must be true or false"):
        parse_flags({"force": "maybe"})


def train_cli(args, env, timeout=300) -> subprocess.CompletedProcess:
    """``frameskip-lerobot-train ARGS`` in a subprocess with ``env``."""
    command = [sys.executable, "-m", "frameskip.training.lerobot_train", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=timeout, env=env)


def test_help_lists_every_flag_of_ours():
    with pytest.raises(SystemExit, match="unknown flags") as err:
        parse_flags({"zz": "1"})
    valid = str(err.value).split("valid: ")[1].split(", ")
    listed = [flag.split("=")[0] for flag, _ in FLAG_HELP]
    assert sorted(listed) == sorted(v for v in valid if v != "--frameskip.pruned_ratio")
    assert all(flag in usage() for flag in listed) and "pretrained_backbone_weights=null" in usage()


def test_help_shows_our_flags_first_then_lerobots(tmp_path):
    env = {**os.environ, **offline_hub_env(tmp_path)}
    done = train_cli(["--help"], env)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith(usage())
    ours, _, theirs = done.stdout.partition("lerobot-train flags (LeRobot's own):")
    assert "--frameskip.warmup_steps" in ours and "--dataset.repo_id" not in ours
    assert "dataset.repo_id" in theirs  # LeRobot's own help follows
    # Without LeRobot our flags are still listed, and LeRobot's absence in one line.
    bare = without_modules_env(tmp_path / "bare", ["lerobot", "torch"], env)
    done = train_cli(["-h"], bare)
    assert done.returncode == 0 and done.stdout.startswith(usage()), done.stderr
    assert done.stdout.splitlines()[-1] == (
        "(not listed: `frameskip-lerobot-train` needs lerobot: pip install 'frameskip[lerobot]')"
    )


PROBE = """
import sys
from frameskip.training.lerobot_train import main
try:
    main(sys.argv[1:])
finally:
    print(sorted(m for m in ("torch", "lerobot") if m in sys.modules))
"""


@pytest.mark.parametrize(
    "args, why",
    [
        (
            ["--dataset.repo_id=lerobot/pushtt"],
            "the Hugging Face Hub is offline (HF_HUB_OFFLINE=1)",
        ),
        (["--dataset.repo_id", "lerobot/pushtt"], "the Hugging Face Hub is offline"),
        (["--dataset.repo_id=not a repo"], "'not a repo' is not a LeRobot repo id"),
    ],
)
def test_a_dataset_that_cannot_be_had_is_refused_before_torch_loads(args, why, tmp_path):
    env = {**os.environ, **offline_hub_env(tmp_path)}
    command = [sys.executable, "-c", PROBE, *args, "--policy.type=act"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 1
    (line,) = done.stderr.splitlines()
    assert line.startswith("Error: ") and why in line, done.stderr
    if "offline" in why:
        assert line.startswith(
            f"Error: LeRobot dataset lerobot/pushtt is not on disk at {tmp_path}"
        )
    assert done.stdout.strip() == "[]"  # neither torch nor LeRobot was imported


def test_a_failed_backbone_download_is_one_line(lerobot_v30_real, tmp_path):
    """ACT's default ImageNet backbone, with download.pytorch.org unreachable (a proxy that
    refuses connections) and nothing in torch's cache: one line naming the way out."""
    env = {
        **os.environ,
        **offline_hub_env(tmp_path / "hf"),
        "TORCH_HOME": str(tmp_path / "torch"),
        "https_proxy": "http://127.0.0.1:9",
        "HTTPS_PROXY": "http://127.0.0.1:9",
        "FRAMESKIP_CACHE_DIR": str(tmp_path / "caches"),
        "OMP_NUM_THREADS": "1",
    }
    args = [
        "--dataset.repo_id=demo/pick_place",
        f"--dataset.root={lerobot_v30_real}",
        *[a for a in POLICY if "pretrained_backbone_weights" not in a],
        "--steps=1",
        f"--output_dir={tmp_path / 'out'}",
    ]
    done = train_cli(args, env, timeout=600)
    assert done.returncode == 1, done.stderr[-3000:]
    last = done.stderr.splitlines()[-1]
    assert last.startswith(
        "Error: the policy's pretrained backbone weights could not be downloaded from "
        "https://download.pytorch.org/models/resnet18"
    ), done.stderr[-3000:]
    assert last.endswith(
        "offline, pass --policy.pretrained_backbone_weights=null (the backbone "
        "then trains from scratch)"
    )
    assert "Traceback" not in done.stderr


RECORDING = """
import json, sys
from frameskip.training import dataset as ds_mod
from frameskip.training.lerobot_train import main
original = ds_mod.FrameSkipDataset.__getitems__
def recording(self, items):
    samples = original(self, items)
    with open({record!r}, "a") as fh:
        for (index, ratio), sample in zip(items, samples):
            row = [int(index), float(ratio), int(sample["index"]),
                   int(sample["episode_index"]), int(sample["frame_index"])]
            fh.write(json.dumps(row) + "\\n")
    return samples
ds_mod.FrameSkipDataset.__getitems__ = recording
main(sys.argv[1:])
"""


def test_lerobot_train_scores_the_training_dataset_when_no_cache_is_given(
    lerobot_v30_real, tmp_path, monkeypatch
):
    import shutil
    import uuid

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from frameskip import Cache
    from frameskip.sources import lerobot_home
    from frameskip.training.lerobot_train import training_cache

    repo_id = f"local/train_{uuid.uuid4().hex[:8]}"
    shutil.copytree(lerobot_v30_real, lerobot_home() / repo_id)  # where LeRobot looks
    record = tmp_path / "fetched.jsonl"
    args = [
        "--frameskip.warmup_steps=1",
        "--frameskip.ratio=0.3",
        "--frameskip.pruned_batches=2",
        f"--dataset.repo_id={repo_id}",
        "--dataset.episodes=[0,2,5,7]",
        *POLICY,
        "--batch_size=4",
        "--steps=3",
        "--log_freq=1",
        "--save_checkpoint=false",
        f"--output_dir={tmp_path / 'out'}",
        "--wandb.enable=false",
        "--num_workers=0",
    ]
    user_cache = tmp_path / "user-cache"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "FRAMESKIP_CACHE_DIR": str(user_cache)}
    script = RECORDING.replace("{record!r}", repr(str(record)))
    run = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=600, env=env
    )
    assert run.returncode == 0, run.stderr[-4000:]
    assert "End of training" in run.stderr + run.stdout
    assert f"FrameSkip: scoring {repo_id} (4 selected episodes" in run.stderr + run.stdout
    (built,) = [p for p in user_cache.glob("*/*") if (p / "CURRENT").is_file()]
    assert "-episodes-" in built.name
    cache = Cache.load(built)
    recorded = cache.manifest["dataset"]
    assert recorded["repo_id"] == repo_id and recorded["subset"] is True
    assert recorded["requested_root"] is None
    assert cache.episodes.tolist() == [0, 2, 5, 7] and {0.3, 1.0} <= set(cache.ratios)
    fetched = [json.loads(line) for line in record.read_text().splitlines()]
    assert len(fetched) >= 12 and {f[3] for f in fetched} <= {0, 2, 5, 7}
    schedule = RatioSchedule(warmup_steps=1, pruned_ratio=0.3, pruned_batches=2)
    for step in range(3):
        assert {f[1] for f in fetched[step * 4 : step * 4 + 4]} == {schedule.ratio(step)}
    for _, ratio, _, episode, frame in fetched:
        if ratio < 1.0:  # a pruned batch loads a frame the cache keeps at that ratio
            assert frame in cache.retained(episode, ratio).tolist(), (episode, frame)
    # The next run (or another rank) finds the same cache and reuses it.
    monkeypatch.setenv("FRAMESKIP_CACHE_DIR", str(user_cache))
    dataset = LeRobotDataset(repo_id, episodes=[0, 2, 5, 7])
    again = training_cache(dataset, schedule)
    assert again.path == built and again.generation == cache.generation
    shutil.rmtree(lerobot_home() / repo_id)


def test_lerobot_train_script_fetches_scheduled_ratios(lerobot_v30_real, lerobot_cache, tmp_path):
    record = tmp_path / "fetched.jsonl"
    script = textwrap.dedent(
        f"""
        import json, sys
        from frameskip.training import dataset as ds_mod
        from frameskip.training.lerobot_train import main
        original = ds_mod.FrameSkipDataset.__getitems__
        def recording(self, items):
            samples = original(self, items)
            with open({str(record)!r}, "a") as fh:
                for (index, ratio), sample in zip(items, samples):
                    fh.write(json.dumps([int(index), float(ratio), int(sample["index"])]) + "\\n")
            return samples
        ds_mod.FrameSkipDataset.__getitems__ = recording
        main(sys.argv[1:])
        """
    )
    args = [
        f"--frameskip.cache={lerobot_cache.path}",
        "--frameskip.warmup_steps=1",
        "--frameskip.pruned_batches=2",
        "--frameskip.full_batches=1",
        "--dataset.repo_id=demo/pick_place",
        f"--dataset.root={lerobot_v30_real}",
        *POLICY,
        "--batch_size=4",
        "--steps=4",
        "--log_freq=1",
        "--save_checkpoint=false",
        f"--output_dir={tmp_path / 'out'}",
        "--wandb.enable=false",
        "--num_workers=0",
    ]
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    run = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=600, env=env
    )
    assert run.returncode == 0, run.stderr[-4000:]
    assert "End of training" in run.stderr + run.stdout
    fetched = [json.loads(line) for line in record.read_text().splitlines()]
    schedule = RatioSchedule(warmup_steps=1, pruned_batches=2, full_batches=1)
    assert len(fetched) >= 16
    for step in range(4):
        batch = fetched[step * 4 : step * 4 + 4]
        assert {r for _, r, _ in batch} == {schedule.ratio(step)}
    # Each item is the frame the cache retains for it (LeRobot's own global ``index``).
    for i, r, j in fetched:
        assert j == (i if r == 1.0 else lerobot_cache.remap_global(i, r)), (i, r, j)
    assert any(i != j for i, r, j in fetched[4:16] if r == 0.2)  # pruned batches do remap


TWO_RUNS = """
import json, sys
import lerobot.scripts.lerobot_train as train_module
from frameskip.training import dataset as ds_mod
from frameskip.training.lerobot_train import main
patched = ("make_train_eval_datasets", "EpisodeAwareSampler", "MetricsTracker")
unpatched = {name: getattr(train_module, name) for name in patched}
original = ds_mod.FrameSkipDataset.__getitems__
fetched = []
def recording(self, items):
    fetched.append([[int(i), float(r)] for i, r in items])
    return original(self, items)
ds_mod.FrameSkipDataset.__getitems__ = recording
runs = json.loads(sys.argv[1])
for n, args in enumerate(runs["runs"]):
    for name, value in unpatched.items():  # the next main() patches LeRobot afresh
        setattr(train_module, name, value)
    print(f"=== run {n}", file=sys.stderr, flush=True)
    main(args)
    with open(runs["record"] + f".{n}", "w") as fh:
        json.dump(fetched, fh)
    fetched.clear()
"""


def _progress_by_step(log: str) -> dict[int, str]:
    """LeRobot's periodic lines: step -> our ``fs_view:.. fs_seen:..`` fields."""
    import re

    found = re.findall(r"step:(\d+) .*?(fs_view:\S+ fs_seen:\S+)", log)
    return {int(step): fields for step, fields in found}


def test_resume_continues_the_schedule_and_the_log_of_an_uninterrupted_run(
    lerobot_v30_real, lerobot_cache, tmp_path
):
    """Six steps in one go (checkpoints after steps 3 and 6), then LeRobot's ``--resume``
    from the step-3 checkpoint: steps 4-6 fetch the same (index, ratio) batches, across an
    epoch boundary (73 frames, batches of 16), and log the same view and seen share."""
    out = tmp_path / "out"
    common = [
        f"--frameskip.cache={lerobot_cache.path}",
        "--frameskip.warmup_steps=2",
        "--frameskip.pruned_batches=2",
        "--frameskip.full_batches=1",
    ]
    first = [
        *common,
        "--dataset.repo_id=demo/pick_place",
        f"--dataset.root={lerobot_v30_real}",
        "--dataset.episodes=[0]",
        *POLICY,
        "--batch_size=16",
        "--steps=6",
        "--save_freq=3",
        "--log_freq=1",
        f"--output_dir={out}",
        "--wandb.enable=false",
        "--num_workers=0",
    ]
    config = out / "checkpoints" / "000003" / "pretrained_model" / "train_config.json"
    second = [*common, "--resume=true", f"--config_path={config}"]
    record = tmp_path / "fetched"
    spec = json.dumps({"runs": [first, second], "record": str(record)})
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    run = subprocess.run(
        [sys.executable, "-c", TWO_RUNS, spec], capture_output=True, text=True, timeout=900, env=env
    )
    log = run.stderr + run.stdout
    assert run.returncode == 0, log[-4000:]
    whole = json.loads((tmp_path / "fetched.0").read_text())
    resumed = json.loads((tmp_path / "fetched.1").read_text())
    # accelerate's loader fetches one batch ahead: 6 trained + 1, then 3 trained + 1
    assert len(whole) == 7 and len(resumed) == 4
    assert resumed == whole[3:]  # same indices, same ratios
    schedule = RatioSchedule(warmup_steps=2, pruned_batches=2, full_batches=1)
    assert [{r for _, r in b} for b in whole] == [{schedule.ratio(s)} for s in range(7)]
    assert [len(b) for b in whole] == [16, 16, 16, 16, 9, 16, 16]  # epoch 1 from step 6
    first_log, second_log = log.split("=== run 1")
    before, after = _progress_by_step(first_log), _progress_by_step(second_log)
    assert sorted(before) == [1, 2, 3, 4, 5, 6] and sorted(after) == [4, 5, 6]
    assert {s: before[s] for s in (4, 5, 6)} == after
    assert before[2].startswith("fs_view:full") and before[3].startswith("fs_view:0.20")
    assert before[5].startswith("fs_view:full")  # the view of the step just trained
    assert "FrameSkip: pruned ratio 0.2:" in first_log and "2 warmup steps" in first_log
    assert f"FrameSkip: cache {lerobot_cache.path}" in first_log
