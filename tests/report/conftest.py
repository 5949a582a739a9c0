"""Caches of the shared test datasets, built once per session for the report tests."""

from __future__ import annotations

import pytest

RATIOS = [0.1, 0.2, 0.5]


@pytest.fixture(scope="session", autouse=True)
def report_extra():
    pytest.importorskip("matplotlib")
    pytest.importorskip("jinja2")


@pytest.fixture(scope="session")
def real_full(lerobot_v30_real, tmp_path_factory):
    """Preset ``full`` on the LeRobot v3.0 dataset with an AV1 video camera."""
    from frameskip import Cache

    out = tmp_path_factory.mktemp("report-caches") / "full"
    return Cache.build(lerobot_v30_real, ratios=RATIOS, out=out, config="full")


@pytest.fixture(scope="session")
def real_avi(lerobot_v30_real, tmp_path_factory):
    from frameskip import Cache

    out = tmp_path_factory.mktemp("report-caches") / "avi"
    return Cache.build(lerobot_v30_real, ratios=RATIOS, out=out, config="avi")


@pytest.fixture(scope="session")
def real_random(lerobot_v30_real, tmp_path_factory):
    from frameskip import Cache

    out = tmp_path_factory.mktemp("report-caches") / "random"
    return Cache.build(lerobot_v30_real, ratios=RATIOS, out=out, config="random")


@pytest.fixture(scope="session")
def memory_cache(pick_place, tmp_path_factory):
    """A cache of in-memory trajectories: no dataset root, so no tasks and no frames."""
    from frameskip import Cache

    actions = [ep["actions"] for ep in pick_place]
    out = tmp_path_factory.mktemp("report-caches") / "memory"
    return Cache.build(actions, ratios=RATIOS, out=out, config="full")
