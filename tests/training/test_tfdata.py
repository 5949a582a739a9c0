"""The tf.data integration (``frameskip.training.tfdata``): its cases run in a fresh process.

TensorFlow and a Mesa EGL context cannot live in one process: importing TensorFlow after
MuJoCo created an EGL context segfaults, and so does creating the context after
TensorFlow. Other modules of this suite render MuJoCo through EGL, so the cases in
``tfdata_cases.py`` run in a child pytest process of their own; its per-case report is
shown when one fails.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

CASES = Path(__file__).with_name("tfdata_cases.py")


@pytest.mark.skipif(
    importlib.util.find_spec("tensorflow") is None
    or importlib.util.find_spec("tensorflow_datasets") is None,
    reason="needs the 'rlds' extra",
)
def test_tfdata_cases_in_a_fresh_process(tmp_path):
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    cmd = [sys.executable, "-m", "pytest", "-q", "-rfE", "-p", "no:cacheprovider", str(CASES)]
    cmd += ["--basetemp", str(tmp_path / "cases")]
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1200)
    summary = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""
    assert done.returncode == 0, done.stdout[-6000:] + done.stderr[-2000:]
    assert " passed" in summary and "failed" not in summary, summary
    print(summary)
