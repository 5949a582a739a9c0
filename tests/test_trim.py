"""Trimming near-static frames (frameskip.trim): the plan on arrays, then real LeRobot v3.0
datasets with video written through LeRobot's own writer and read back by LeRobot."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from frameskip.testing.policies import SMALL_ACT_FLAGS
from frameskip.trim import TRIM_FILE, plan_trim, temp_folders, write_trimmed

HEAD, TAIL = 12, 20


def _targets(length: int, still: list[tuple[int, int]]) -> np.ndarray:
    """(T, 2) absolute targets that move by 1 per frame except inside ``still`` runs."""
    step = np.ones(length)
    for lo, hi in still:
        step[lo:hi] = 0.0
    x = np.cumsum(step)
    return np.stack([x, -x], axis=1)


def test_plan_cuts_head_and_tail_and_shortens_long_internal_runs():
    a = _targets(100, [(0, 10), (40, 60), (70, 74), (90, 100)])
    plan = plan_trim(a, [100])
    (row,) = plan.rows()
    # frames 0-9 hold (frame 10 moves), frames 90-99 hold
    assert (row["head"], row["tail"], row["internal"]) == (10, 10, 0)
    assert plan.kept_ranges(0) == [[10, 90]]
    short = plan_trim(a, [100], internal=6)
    # the 20-frame pause (frames 40-59) keeps its first 3 and last 3 frames
    assert short.kept_ranges(0) == [[10, 43], [57, 90]]
    assert short.rows()[0]["internal"] == 14
    assert plan_trim(a, [100], internal=0).rows()[0]["internal"] == 20  # the 4-frame stop stays
    assert short.settings == {
        "signal": "change",
        "threshold": 0.05,
        "min_run": 5,
        "internal": 6,
        "percentile": 95.0,
    }


def test_plan_drops_episodes_that_never_move_and_names_bad_input():
    moving = _targets(30, [])
    still = np.zeros((20, 2))
    plan = plan_trim(np.concatenate([moving, still]), [30, 20], [4, 9])
    assert plan.dropped.tolist() == [False, True]
    assert [r["episode_index"] for r in plan.rows()] == [4, 9]
    with pytest.raises(ValueError, match="N = 50 frames"):
        plan_trim(np.zeros((49, 2)), [30, 20])
    with pytest.raises(ValueError, match="internal must be"):
        plan_trim(moving, [30], internal=-1)


@pytest.fixture(scope="module")
def idle_dataset(tmp_path_factory, hf_offline):
    """A LeRobot v3.0 dataset (real lerobot, AV1 video) whose episodes wait before and after."""
    pytest.importorskip("lerobot")
    from frameskip.testing import make_lerobot_demo_dataset

    root = tmp_path_factory.mktemp("idle") / "ds"
    return make_lerobot_demo_dataset(
        root, n_episodes=3, image_size=32, idle_head=HEAD, idle_tail=TAIL
    )


def _plan_of(root):
    from frameskip.sources import open_source

    source = open_source(root)
    table = source.read_actions()
    return plan_trim(
        table.actions, table.lengths, table.episode_indices, gripper_dims=source.gripper_dims
    )


@pytest.mark.integration
def test_trimmed_dataset_is_read_by_lerobot_with_the_sources_frames(idle_dataset, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    plan = _plan_of(idle_dataset)
    assert all(r["head"] >= HEAD and r["tail"] >= TAIL for r in plan.rows())
    out = write_trimmed(idle_dataset, plan, tmp_path / "trimmed")
    src = LeRobotDataset("frameskip/ds", root=idle_dataset)
    new = LeRobotDataset("frameskip/trimmed", root=out)
    record = json.loads((out / TRIM_FILE).read_text())
    assert record["criterion"]["threshold"] == 0.05 and record["frames"]["kept"] == len(new)
    assert new.meta.total_episodes == 3 and len(new) == int(plan.keep.sum())
    diffs = []
    for written in record["written"]:
        ep = new.meta.episodes[written["episode_index"]]
        src_ep = src.meta.episodes[written["source_episode_index"]]
        source_frames = [t for a, b in written["kept_source_frames"] for t in range(a, b)]
        assert int(ep["length"]) == len(source_frames)
        first = source_frames[0]
        for j, t in enumerate(source_frames):
            a = new[int(ep["dataset_from_index"]) + j]
            b = src[int(src_ep["dataset_from_index"]) + t]
            for key in ("observation.state", "action"):
                assert np.array_equal(a[key].numpy(), b[key].numpy()), (key, j)
            assert a["task"] == b["task"]
            # renumbered from 0 at the dataset's frame rate: the source's minus the cut head
            shifted = float(b["timestamp"]) - first / src.fps  # float32 timestamps
            assert float(a["timestamp"]) == pytest.approx(shifted, abs=1e-6)
            key = "observation.images.front"
            diffs.append(np.abs(a[key].numpy() - b[key].numpy()).mean())
    # re-encoding a decoded AV1 video: a generation of codec loss, never a different frame
    assert float(np.mean(diffs)) < 0.01 and float(np.max(diffs)) < 0.03
    # statistics were recomputed from the kept frames only
    kept_actions = np.concatenate([new[i]["action"].numpy()[None] for i in range(len(new))])
    assert np.allclose(new.meta.stats["action"]["mean"], kept_actions.mean(axis=0), atol=1e-5)


@pytest.mark.integration
def test_trim_refuses_to_write_over_or_into_its_source(idle_dataset, tmp_path):
    plan = _plan_of(idle_dataset)
    for bad in (idle_dataset, idle_dataset / "trimmed", idle_dataset.parent):
        with pytest.raises((ValueError, FileExistsError), match="outside its source|exists"):
            write_trimmed(idle_dataset, plan, bad)
    taken = tmp_path / "taken"
    taken.mkdir()
    with pytest.raises(FileExistsError, match="already exists"):
        write_trimmed(idle_dataset, plan, taken)
    other = _plan_of(idle_dataset)
    object.__setattr__(other, "segments", other.segments.slice(0, 2))
    with pytest.raises(ValueError, match="made for other episodes"):
        write_trimmed(idle_dataset, other, tmp_path / "other")


KILLED = textwrap.dedent(
    """
    import sys
    import frameskip.trim as trim
    from frameskip.sources import open_source

    source = open_source(sys.argv[1])
    table = source.read_actions()
    plan = trim.plan_trim(table.actions, table.lengths, table.episode_indices)
    real = trim._write_episode

    def slow(*args, **kwargs):
        real(*args, **kwargs)
        print("episode written", flush=True)
        import time
        time.sleep(60)

    trim._write_episode = slow
    trim.write_trimmed(sys.argv[1], plan, sys.argv[2])
    """
)


@pytest.mark.integration
def test_a_killed_trim_leaves_nothing_that_loads_and_the_next_one_finishes(idle_dataset, tmp_path):
    out = tmp_path / "trimmed"
    proc = subprocess.Popen(
        [sys.executable, "-c", KILLED, str(idle_dataset), str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "episode written"  # mid-write
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert not out.exists() and temp_folders(out)  # only a temporary folder was left
    write_trimmed(idle_dataset, _plan_of(idle_dataset), out)
    assert (out / TRIM_FILE).is_file() and not temp_folders(out)


@pytest.mark.integration
@pytest.mark.slow
def test_unpatched_lerobot_train_runs_on_a_trimmed_dataset(idle_dataset, tmp_path):
    pytest.importorskip("accelerate")
    out = write_trimmed(idle_dataset, _plan_of(idle_dataset), tmp_path / "trimmed")
    args = [
        "--dataset.repo_id=frameskip/trimmed",
        f"--dataset.root={out}",
        *SMALL_ACT_FLAGS,
        "--batch_size=4",
        "--steps=2",
        "--log_freq=1",
        "--save_checkpoint=false",
        f"--output_dir={tmp_path / 'train'}",
        "--wandb.enable=false",
        "--num_workers=0",
    ]
    start = time.time()
    run = subprocess.run(
        [sys.executable, "-m", "lerobot.scripts.lerobot_train", *args],
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert run.returncode == 0, run.stderr[-4000:]
    assert "End of training" in run.stdout + run.stderr, time.time() - start
