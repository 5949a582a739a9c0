"""Fixtures of the harness tests: the smoke pipeline, run once per session."""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def hf_offline(tmp_path_factory):
    """Keep every Hugging Face / LeRobot cache inside the test tmp dir, offline."""
    from frameskip.testing.environment import offline_hub

    with offline_hub(tmp_path_factory.mktemp("hf")) as base:
        yield base


@pytest.fixture(scope="session", autouse=True)
def headless_gl():
    """Render offscreen (EGL) unless the environment chose a backend."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory, hf_offline):
    """``frameskip bench run --config smoke`` end to end, through the click group."""
    pytest.importorskip("metaworld")
    pytest.importorskip("lerobot")
    from click.testing import CliRunner
    from frameskip_metaworld.cli import bench

    out = tmp_path_factory.mktemp("bench") / "smoke"
    result = CliRunner().invoke(bench, ["run", "--config", "smoke", "--out", str(out)])
    assert result.exit_code == 0, result.output + repr(result.exception)
    return out, result.output
