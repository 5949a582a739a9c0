"""The positive control: a selection that knows where the simulator saw the decisive events.

For every episode, the frames within ``window`` of its recorded stage events (grasp, release,
success; see :func:`frameskip_metaworld.collect.stage_events`) rank first, the closest to an
event first, and the rest of the episode's K_r frames are drawn uniformly at random
(``frameskip.selection.random_keys``, seeded by the training seed). The number of frames each
episode keeps is the library's K_r (``frameskip.prune.target_counts``) with nothing forced, so
the oracle spends exactly the budget of ``random``. It answers "can any selection at this
ratio help this learner?": if keeping the frames around the events does not beat random, no
cue that finds them can.

The cache is written with the library's own writer in its usual layout (scores of the
``random`` preset, the oracle's views), so training reads it like any other arm's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

EVENTS: tuple[str, ...] = ("grasp", "release", "success")


def oracle_key(segments, events: Sequence[Mapping[str, int]], window: int, seed: int) -> np.ndarray:
    """Ranking key (N,): ``2 + (window + 1 - d) / (window + 1)`` for frames at distance
    ``d <= window`` of an event of their episode (``events[i]`` for trajectory i, stage ->
    frame), else a uniform [0, 1) draw; higher is kept first."""
    from frameskip.selection import random_keys

    if len(events) != segments.n_trajectories:
        raise ValueError(f"{len(events)} event records for {segments.n_trajectories} trajectories")
    key = random_keys(segments, seed)
    dist = np.full(segments.n_frames, np.iinfo(np.int64).max, dtype=np.int64)
    starts, lengths = segments.starts, segments.lengths
    for i, ev in enumerate(events):
        frames = [int(ev[name]) for name in EVENTS if name in ev]
        if not frames:
            continue
        t = np.arange(int(lengths[i]))
        d = np.min(np.abs(t[:, None] - np.asarray(frames)[None, :]), axis=1)
        dist[starts[i] : starts[i] + lengths[i]] = d
    near = dist <= window
    key[near] = 2.0 + (window + 1 - dist[near]) / (window + 1)
    return key


def event_records(collection, episode_indices: Sequence[int]) -> list[dict[str, int]]:
    """The stage events of each dataset episode, in ``episode_indices`` order; raises naming
    the episode the collection does not describe."""
    by_index = {int(ep["episode_index"]): ep.get("events", {}) for ep in collection.episodes}
    out = []
    for idx in episode_indices:
        if int(idx) not in by_index:
            raise ValueError(f"episode {int(idx)} is not in {collection.root}/collection.json")
        out.append({k: int(v) for k, v in by_index[int(idx)].items()})
    return out


def build_oracle_cache(
    collection, fs_config, *, ratios: Sequence[float], out: Path, window: int, seed: int
):
    """Write (always anew: it is cheap) the oracle's cache for training seed ``seed`` at
    ``out`` and return it loaded."""
    from frameskip.api import score_and_prune_batch
    from frameskip.cache.build import BuildRequest, ScoringInputs, write_from_scores
    from frameskip.cache.store import BuildTimings
    from frameskip.fileio import locked
    from frameskip.prune import select_views

    req = BuildRequest.resolve(collection.dataset, config=fs_config, ratios=list(ratios), out=out)
    table = req.table
    inputs = ScoringInputs.prepare(req.source, req.config, table)
    result = score_and_prune_batch(table.actions, table.lengths, [1.0], **inputs.kwargs(table))
    segments = result.scores.segments
    events = event_records(collection, table.episode_indices)
    key = oracle_key(segments, events, window, seed)
    views = select_views(
        key, None, segments, req.ratios, k_min=req.config.pruning.k_min, max_gap=None
    )
    with locked(req.path):
        return write_from_scores(req, inputs, result.scores, None, BuildTimings(), views)
