"""The retained-frame store: the camera frames pruned batches can load, decoded once.

A pruned batch (ratio r < 1) only ever loads retained frames, plus the frames their camera
``delta_timestamps`` reach. :func:`build_store` decodes exactly those frames, once, with
LeRobot's own video decoder (``lerobot.datasets.video_utils``, the dataset's backend,
uint8 output), into one memory-mapped uint8 array per camera, or encoded as PNG (exact)
or JPEG (lossy, a fraction of the size) with an offsets table. ``FrameSkipDataset(...,
frames=STORE)`` then answers the video queries of pruned items from the store
(:class:`StoreServer`); everything else in the item (actions, padding, transforms, task)
is still LeRobot's own code, so items are equal to the base's.

A package of five modules: ``format`` (the layout on disk, the fingerprint, the checksums,
the loaded :class:`FrameStore`), ``codec`` (raw, png or jpeg frames through
``imagecodecs``; the error statistics of a lossy store), ``decode`` (LeRobot's decoder as
the store uses it), ``build`` (:func:`build_store`) and ``serve`` (:class:`StoreServer`,
:class:`LeRobotRows`).
Building and serving need ``lerobot`` (and torch); ``import frameskip`` does not load it.

A store directory (default ``<cache>.frames-r<ratio>`` beside the cache) holds immutable
generations behind one pointer, as a cache does (:mod:`frameskip.cache.format`): a build
writes a new generation into a temporary folder under the lock ``<store>.lock``, makes its
files read-only (0o444), renames it to ``gen-<build id>`` and then atomically replaces
``CURRENT``; older generations and what killed builds left are removed under the lock. A
load reads ``CURRENT`` once and opens every file inside the generation it names, so it
never pairs two builds::

    CURRENT              "gen-<build id>": the generation loads open
    gen-<build id>/
      manifest.json      format, build id, ratio, delta indices, size, cameras and shapes,
                         codec (name, quality, library), fingerprint; for png / jpeg the
                         parts' first frames and each camera's error against the decoded
                         video; ``files``: every file's size and xxh3-128 checksum
      episodes.npy       (E,) int64 episode indices, ascending; global_from.npy (E,) int64
      positions.npy      (N,) int64 cache-global index of each stored frame, ascending
      timestamps.npy     (N,) float64 the dataset's ``timestamp`` value of each stored frame
      cameras/<key>.xxh3.npy   (N,) uint64 xxh3-64 of each stored frame's bytes, checked
                               whenever the frame is read
      cameras/<key>.npy  raw: (N, C, H, W) uint8, what LeRobot's decoder returns with
                         ``return_uint8=True`` (resized, shorter side ``size``, if given)
      cameras/<key>.part-<p>.bin          png / jpeg: the frames of part p (one part per
                                          building rank) encoded, back to back
      cameras/<key>.part-<p>.offsets.npy  (n_p + 1,) int64 byte offsets of those frames

A load checks what :data:`VERIFY_LEVELS` says (by default every file's size and the
checksums of all files but the frames'); each frame is checked against its own checksum
when it is read, so a damaged frame is refused, naming the file and the frame, at the
first item that needs it.

The fingerprint names the dataset (the cache's action fingerprint and every video file's
size), the cache (config hash and a hash of the retained frames at the ratio), the
decoder (backend, tolerance, library versions, size) and the codec (name, quality); a
dataset or setting that differs is refused with the differing entries.
"""

from frameskip.framestore.build import BuildReport, build_store, open_lerobot
from frameskip.framestore.codec import CODECS, DEFAULT_QUALITY, Codec, CodecError
from frameskip.framestore.decode import resize
from frameskip.framestore.format import (
    STORE_FORMAT,
    VERIFY_LEVELS,
    FrameStore,
    StoreError,
    StoreMismatchError,
    default_store_path,
    delta_indices_of,
    describe,
    fingerprint,
    needed_frames,
    stores_of,
)
from frameskip.framestore.serve import LeRobotRows, StoreServer

__all__ = [
    "CODECS",
    "DEFAULT_QUALITY",
    "STORE_FORMAT",
    "VERIFY_LEVELS",
    "BuildReport",
    "Codec",
    "CodecError",
    "FrameStore",
    "LeRobotRows",
    "StoreError",
    "StoreMismatchError",
    "StoreServer",
    "build_store",
    "default_store_path",
    "delta_indices_of",
    "describe",
    "fingerprint",
    "needed_frames",
    "open_lerobot",
    "resize",
    "stores_of",
]
