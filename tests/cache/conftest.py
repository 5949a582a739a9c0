import shutil
from pathlib import Path

import pytest

from frameskip.cache import Cache
from frameskip.sources import MemorySource
from frameskip.testing import make_set

RATIOS = (0.1, 0.2, 0.5)


def memory_source_of(n: int = 12, seed: int = 3) -> MemorySource:
    data = make_set(n, min_len=40, max_len=120, seed=seed)
    return MemorySource(
        [data.trajectory(i) for i in range(n)],
        episode_indices=list(range(100, 100 + n)),
        gripper_dims=[6],
    )


@pytest.fixture
def memory_source():
    return memory_source_of()


@pytest.fixture(scope="session")
def built_cache(tmp_path_factory) -> Path:
    """One real cache, built once; tests copy it before damaging it."""
    root = tmp_path_factory.mktemp("built") / "c"
    Cache.build(memory_source_of(), ratios=RATIOS, out=root)
    return root


@pytest.fixture
def cache_copy(built_cache, tmp_path):
    """A private copy of :func:`built_cache` (and its generation folder), its files
    writable (a build leaves them read-only) so that tests can damage them."""
    dst = tmp_path / "c"
    shutil.copytree(built_cache, dst, symlinks=True, copy_function=shutil.copyfile)
    return dst
