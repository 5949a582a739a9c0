"""`frameskip ab` end to end on the CPU: real LeRobot training (a small ACT) and held-out
evaluation, two arms x two seeds, killed with SIGKILL midway and run again."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

pytest.importorskip("lerobot")
pytest.importorskip("accelerate")

from frameskip.ab_cli import _split_args  # noqa: E402
from frameskip.testing.policies import SMALL_ACT_FLAGS  # noqa: E402

SMALL_ACT = [
    *SMALL_ACT_FLAGS,
    "--batch_size=4",
    "--num_workers=0",
    "--log_freq=1",
    "--wandb.enable=false",
]


def test_split_args_routes_flags():
    train, evaluation = _split_args(
        ["--policy.type=act", "--env.type=pusht", "--eval.n_episodes=5"]
    )
    assert train == ["--policy.type=act"] and evaluation == [
        "--env.type=pusht",
        "--eval.n_episodes=5",
    ]
    import click

    with pytest.raises(click.UsageError, match="--seed is set per run"):
        _split_args(["--seed=3"])
    with pytest.raises(click.UsageError, match="need --env.type"):
        _split_args(["--eval.n_episodes=5"])


def test_a_preset_keeping_another_share_is_planned_with_its_matched_random_arm(tmp_path):
    """idle-trim on data with long waits keeps far more than --ratios: `ab` scores the
    training episodes first, says what it keeps and adds random at that share."""
    import numpy as np
    from click.testing import CliRunner

    from frameskip.cli import main
    from frameskip.testing.datasets import make_pick_place_trajectories, write_lerobot_v30_dataset

    trajectories = make_pick_place_trajectories(n_episodes=6, seed=2)
    for traj in trajectories:
        for key in ("actions", "state", "phase"):
            x = traj[key]
            traj[key] = np.concatenate([np.repeat(x[:1], 50, 0), x, np.repeat(x[-1:], 50, 0)])
    folder = write_lerobot_v30_dataset(tmp_path / "data", trajectories)
    out = tmp_path / "study"
    args = ["ab", f"--dataset={folder}", f"--out={out}", "--preset=idle-trim", "--ratios=0.2"]
    result = CliRunner().invoke(main, [*args, "--seeds=1", "--steps=10", "--print-jobs"])
    assert result.exit_code == 0, result.output
    said = [line for line in result.output.splitlines() if "keeps" in line]
    assert len(said) == 1 and said[0].startswith("idle-trim@0.2 keeps 0.")
    share = float(said[0].split("keeps ")[1].split()[0])
    matched = f"random@{round(share, 2):g}"
    assert said[0].endswith(f"read against {matched}")
    jobs = [line for line in result.output.splitlines() if "-m frameskip.ab " in line]
    assert len(jobs) == 4  # full-frame, idle-trim@0.2, random@0.2 and the matched random
    names = sorted(p.name.split("-seed")[0] for p in (out / "runs").iterdir())
    assert names == sorted(
        ["full-frame", "idle-trim-r0.2", "random-r0.2", matched.replace("@", "-r")]
    )
    assert (out / "selections" / "idle-trim").is_dir()


def _attempts(run):
    path = run / "attempts.log"
    lines = path.read_text().splitlines() if path.exists() else []
    return [line.split(": ", 1)[0].split()[-1] for line in lines], lines


def test_ab_end_to_end_held_out_killed_and_resumed(lerobot_v30_real, tmp_path):
    out = tmp_path / "study"
    command = [
        sys.executable,
        "-m",
        "frameskip",
        "ab",
        f"--dataset={lerobot_v30_real}",
        f"--out={out}",
        "--preset=random",
        "--ratios=0.3",
        "--seeds=2",
        "--steps=3",
        "--warmup-steps=1",
        "--pruned-batches=2",
        "--save-freq=1",
        "--heldout-frames=6",
        *SMALL_ACT,
    ]
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
        "FRAMESKIP_CACHE_DIR": str(tmp_path / "caches"),
    }
    jobs = subprocess.run([*command, "--print-jobs"], capture_output=True, text=True, env=env)
    assert jobs.returncode == 0, jobs.stderr
    lines = jobs.stdout.splitlines()
    assert len(lines) == 4 and all("-m frameskip.ab " in line for line in lines)
    runs = sorted((out / "runs").iterdir())
    assert len(runs) == 4

    first = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 900
    killed_in = None
    while time.monotonic() < deadline and first.poll() is None:
        finished = [r for r in runs if (r / "result.json").is_file()]
        started = [r for r in runs if r not in finished and (r / "attempts.log").is_file()]
        last = "train/checkpoints/last/pretrained_model/train_config.json"
        if finished and started and (started[0] / last).is_file():
            killed_in = started[0]
            os.killpg(first.pid, signal.SIGKILL)  # the A/B and the run it is training
            break
        time.sleep(0.2)
    first.wait(timeout=60)
    assert killed_in is not None, "the A/B ended before it could be killed midway"
    done_before = {r for r in runs if (r / "result.json").is_file()}
    before = {r: _attempts(r)[0] for r in runs}

    second = subprocess.run(command, capture_output=True, text=True, env=env, timeout=1800)
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    assert f"{len(done_before)} of 4 runs finished before" in second.stdout
    for run in done_before:  # reused, not repeated
        assert _attempts(run)[0] == before[run]
    kinds, log = _attempts(killed_in)
    assert kinds[: len(before[killed_in])] == before[killed_in]
    if "eval" not in before[killed_in]:  # killed while training: resumed from its checkpoint
        assert kinds.count("train") == 2 and "--resume=true" in log[-2], log
    assert all((r / "result.json").is_file() for r in runs)

    text = second.stdout
    assert "loss (lower is better)" in text and "random@0.3" in text
    assert "proxy for task success" in text
    table = json.loads((out / "table.json").read_text())
    rows = {r["arm"]: r for r in table["metrics"]["loss"]["rows"]}
    assert rows["full-frame"]["seeds"] == [0, 1] and rows["random@0.3"]["seeds"] == [0, 1]
    assert rows["random@0.3"]["vs_full"]["n_seeds"] == 2
    result = json.loads((runs[0] / "result.json").read_text())
    assert len(result["scores"]["loss"]) == 1  # one held-out episode (the last of 8)
    again = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    assert "4 of 4 runs finished before; running 0" in again.stdout


@pytest.mark.slow
@pytest.mark.integration
def test_ab_evaluates_with_lerobot_eval_in_lerobots_metaworld_env(tmp_path):
    """Two arms x one seed trained two steps, each evaluated by ``lerobot-eval`` in LeRobot's
    own Meta-World environment (one episode, which that environment runs to its 500-step cap
    whatever ``--env.episode_length`` says): the table reads its success."""
    pytest.importorskip("metaworld")
    from frameskip.testing import make_metaworld_env_dataset

    data = make_metaworld_env_dataset(tmp_path / "data", n_episodes=4, length=20)
    out = tmp_path / "study"
    command = [
        sys.executable, "-m", "frameskip", "ab", f"--dataset={data}", f"--out={out}",
        "--preset=random", "--ratios=0.3", "--seeds=1", "--steps=2", "--warmup-steps=1",
        "--save-freq=1", *SMALL_ACT_FLAGS, "--batch_size=2", "--num_workers=0",
        "--wandb.enable=false", "--env.type=metaworld", "--env.task=pick-place-v3",
        "--env.episode_length=4", "--eval.n_episodes=1", "--eval.batch_size=1",
    ]  # fmt: skip
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "OMP_NUM_THREADS": "1",
        "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        "FRAMESKIP_CACHE_DIR": str(tmp_path / "caches"),
    }
    run = subprocess.run(command, capture_output=True, text=True, env=env, timeout=2400)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert "success" in run.stdout and "random@0.3" in run.stdout
    assert "proxy" not in run.stdout  # evaluated in the environment, not on held-out episodes
    for result in sorted((out / "runs").glob("*/result.json")):
        scores = json.loads(result.read_text())["scores"]
        assert list(scores) == ["success"] and len(scores["success"]) == 1
        info = json.loads((result.parent / "eval" / "eval_info.json").read_text())
        assert info["per_task"][0]["task_group"] == "pick-place-v3"
