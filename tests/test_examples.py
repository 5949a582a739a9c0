"""The examples run end to end (CPU, a few steps) and show the loss going down."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).parents[1] / "examples"


def run(script, *args, tmp_path):
    env = {
        **os.environ,
        "HF_HUB_OFFLINE": "1",
        "HF_DATASETS_CACHE": str(tmp_path / "hf"),
        "OMP_NUM_THREADS": "1",
    }
    cmd = [sys.executable, str(EXAMPLES / script), "--out", str(tmp_path / "work"), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)


def test_train_torch(tmp_path):
    result = run("train_torch.py", "--steps", "200", tmp_path=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "ratio 0.2" in result.stdout and "ratio 1.0" in result.stdout
    assert "loss over every frame" in result.stdout


def test_train_lerobot(tmp_path):
    pytest.importorskip("lerobot")
    result = run("train_lerobot.py", "--steps", "40", tmp_path=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    assert "ratio 0.2" in result.stdout and "fixed-batch loss (eval mode)" in result.stdout


@pytest.mark.skipif(
    importlib.util.find_spec("tensorflow") is None
    or importlib.util.find_spec("tensorflow_datasets") is None,
    reason="needs the 'rlds' extra",
)
def test_train_rlds(tmp_path):
    # find_spec, not importorskip: TensorFlow must not load into this process (it cannot
    # share one with the MuJoCo EGL context other tests create); the example runs apart.
    result = run("train_rlds.py", "--steps", "120", "--warmup", "30", tmp_path=tmp_path)
    assert result.returncode == 0, result.stdout + result.stderr[-3000:]
    assert "ratio 0.2" in result.stdout and "ratio 1.0" in result.stdout
    assert "loss over every frame" in result.stdout
