"""The multi-ratio cache of compressed views: build once, load memory-mapped and verified.

* :mod:`frameskip.cache.format` — the on-disk layout (generations behind a ``CURRENT``
  pointer), the manifest schema and checksums.
* :mod:`frameskip.cache.store` — :class:`Cache`, the loaded read-only store: lookups,
  remapping, re-pruning from stored scores, verification.
* :mod:`frameskip.cache.build` — the build: read, score, prune, write a generation.
"""

from frameskip.cache.build import (
    DEFAULT_RATIOS,
    add_ratios,
    build_cache,
    default_cache_dir,
    default_cache_path,
)
from frameskip.cache.format import (
    CACHE_FORMAT,
    SCORE_FIELDS,
    CacheError,
    CacheMismatchError,
    ratio_key,
)
from frameskip.cache.store import VERIFY_LEVELS, BuildTimings, Cache, describe

__all__ = [
    "CACHE_FORMAT",
    "DEFAULT_RATIOS",
    "SCORE_FIELDS",
    "VERIFY_LEVELS",
    "BuildTimings",
    "Cache",
    "CacheError",
    "CacheMismatchError",
    "add_ratios",
    "build_cache",
    "default_cache_dir",
    "default_cache_path",
    "describe",
    "ratio_key",
]
