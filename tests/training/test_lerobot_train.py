"""LeRobot's own training script, patched by frameskip-lerobot-train, trains through FrameSkip."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from frameskip.training import RatioSchedule
from frameskip.training.lerobot_train import split_argv

pytest.importorskip("lerobot")
pytest.importorskip("accelerate")

POLICY = [
    "--policy.type=act",
    "--policy.device=cpu",
    "--policy.push_to_hub=false",
    "--policy.pretrained_backbone_weights=null",
    "--policy.chunk_size=8",
    "--policy.n_action_steps=8",
    "--policy.dim_model=32",
    "--policy.n_heads=2",
    "--policy.dim_feedforward=64",
    "--policy.n_encoder_layers=1",
    "--policy.n_decoder_layers=1",
    "--policy.n_vae_encoder_layers=1",
    "--policy.latent_dim=4",
]


def test_split_argv():
    ours, rest = split_argv(["--frameskip.cache=/c", "--steps=3", "--frameskip.warmup_steps=2"])
    assert ours == {"cache": "/c", "warmup_steps": "2"} and rest == ["--steps=3"]
    with pytest.raises(SystemExit, match="--frameskip.cache=VALUE"):
        split_argv(["--frameskip.cache"])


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
