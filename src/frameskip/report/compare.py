"""How much two caches agree: Jaccard overlap of their retained sets (numpy only).

For one episode and ratio, with retained sets A and B, ``J = |A ∩ B| / |A ∪ B|``. Two empty
sets are defined to agree completely: ``J(∅, ∅) = 1.0`` (neither keeps anything, so they
choose the same). The *overall* overlap of a ratio pools every episode's frames:
``sum_e |A_e ∩ B_e| / sum_e |A_e ∪ B_e|`` (frames are told apart by episode and timestep), so
long episodes weigh more; the per-episode values give the mean, median and minimum.

Caches are compared on the episodes both hold; an episode with different lengths in the two
means they were built for different data, which is an error.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

logger = logging.getLogger(__name__)


def jaccard(a, b) -> float:
    """``|a ∩ b| / |a ∪ b|`` of two collections of frame indices; 1.0 when both are empty."""
    a = np.unique(np.asarray(a, dtype=np.int64))
    b = np.unique(np.asarray(b, dtype=np.int64))
    union = np.union1d(a, b).size
    if union == 0:
        return 1.0
    return float(np.intersect1d(a, b, assume_unique=True).size / union)


def _with_missing(cache, ratios):
    """``cache`` with ``ratios`` pruned in memory from its stored scores where missing."""
    missing = [r for r in ratios if r not in cache.ratios]
    if missing:
        logger.info("%s: pruning ratios %s from the stored scores", cache.path, missing)
    return cache.with_ratios(missing)


def per_episode_overlap(
    indices_a: np.ndarray,
    offsets_a: np.ndarray,
    indices_b: np.ndarray,
    offsets_b: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Intersection sizes, union sizes and Jaccard values per episode: three (E,) arrays.

    Both selections cover the same E episodes in the same order; ``indices_*`` are
    within-episode timesteps, sorted and unique within each episode, delimited by
    ``offsets_*`` (E + 1,). Vectorised: one sorted intersection over all episodes.
    """
    offsets_a = np.asarray(offsets_a, dtype=np.int64)
    offsets_b = np.asarray(offsets_b, dtype=np.int64)
    if offsets_a.shape != offsets_b.shape:
        raise ValueError(
            f"the selections cover {offsets_a.size - 1} and {offsets_b.size - 1} episodes"
        )
    n = offsets_a.size - 1
    count_a, count_b = np.diff(offsets_a), np.diff(offsets_b)
    ia = np.asarray(indices_a, dtype=np.int64)
    ib = np.asarray(indices_b, dtype=np.int64)
    top = 1 + max(int(ia.max()) if ia.size else 0, int(ib.max()) if ib.size else 0)
    key_a = np.repeat(np.arange(n, dtype=np.int64), count_a) * top + ia
    key_b = np.repeat(np.arange(n, dtype=np.int64), count_b) * top + ib
    shared = np.intersect1d(key_a, key_b, assume_unique=True)
    inter = np.bincount(shared // top, minlength=n).astype(np.int64)
    union = count_a + count_b - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        values = np.where(union > 0, inter / np.maximum(union, 1), 1.0)
    return inter, union, values


@dataclass(frozen=True)
class RatioAgreement:
    """Agreement of two caches at one ratio."""

    ratio: float
    kept_a: int
    kept_b: int
    intersection: int
    union: int
    per_episode: np.ndarray
    """(E,) Jaccard per compared episode."""

    @property
    def overall(self) -> float:
        return 1.0 if self.union == 0 else self.intersection / self.union

    @property
    def mean(self) -> float:
        return float(self.per_episode.mean()) if self.per_episode.size else 1.0

    @property
    def median(self) -> float:
        return float(np.median(self.per_episode)) if self.per_episode.size else 1.0

    @property
    def min(self) -> float:
        return float(self.per_episode.min()) if self.per_episode.size else 1.0

    @property
    def identical(self) -> int:
        """Episodes whose retained sets are the same."""
        return int(np.count_nonzero(self.per_episode == 1.0))


@dataclass(frozen=True)
class Comparison:
    """The agreement of cache A and cache B on their common episodes."""

    label_a: str
    label_b: str
    name_a: str
    name_b: str
    episodes: np.ndarray
    lengths: np.ndarray
    ratios: list[float]
    agreements: dict[float, RatioAgreement]
    notes: list[str] = field(default_factory=list)

    TABLE_COLUMNS = (
        "ratio",
        "kept A",
        "kept B",
        "shared",
        "Jaccard",
        "ep. mean",
        "ep. min",
        "same",
    )
    TABLE_CAPTION = (
        "Jaccard |A∩B|/|A∪B| pooled over all frames; ep.: over the per-episode values; "
        "same: episodes whose retained sets are equal"
    )

    def table(self) -> list[list[str]]:
        """Rows of :attr:`TABLE_COLUMNS`, one per ratio, as text."""
        rows = []
        for r in self.ratios:
            a = self.agreements[r]
            rows.append(
                [
                    f"{r:g}",
                    f"{a.kept_a:,}",
                    f"{a.kept_b:,}",
                    f"{a.intersection:,}",
                    f"{a.overall:.3f}",
                    f"{a.mean:.3f}",
                    f"{a.min:.3f}",
                    f"{a.identical}/{self.episodes.size}",
                ]
            )
        return rows

    def episode_table(self) -> tuple[list[str], list[list[str]]]:
        """(columns, rows): per episode its length and the Jaccard value at every ratio."""
        columns = ["episode", "frames"] + [f"J @ {r:g}" for r in self.ratios]
        rows = [
            [str(int(e)), str(int(t))]
            + [f"{self.agreements[r].per_episode[i]:.3f}" for r in self.ratios]
            for i, (e, t) in enumerate(zip(self.episodes.tolist(), self.lengths.tolist()))
        ]
        return columns, rows

    def to_text(self) -> str:
        """A plain-text table (for logs and files)."""
        rows = [list(self.TABLE_COLUMNS)] + self.table()
        widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
        lines = [f"A: {self.label_a}", f"B: {self.label_b}", *self.notes]
        lines += ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in rows]
        return "\n".join(lines)


def cache_name(cache) -> str:
    """``<preset> (<config hash>[, VAC <encoder>])``."""
    preset = cache.manifest.get("config", {}).get("preset", "?")
    vac = cache.manifest.get("vac", {}).get("key", {}).get("encoder", "off")
    extra = "" if vac == "off" else f", VAC {vac}"
    return f"{preset} ({cache.config_hash[:8]}{extra})"


def cache_label(cache) -> str:
    """``<preset> (<config hash>) <path>``."""
    return f"{cache_name(cache)} {cache.path}"


def compare_caches(cache_a, cache_b, ratios: Sequence[float] | None = None) -> Comparison:
    """Jaccard agreement of the retained sets of two caches of the same dataset.

    ``ratios`` default to the ratios below 1.0 cached in both; a ratio one cache lacks is
    pruned from its stored scores in memory. Raises ValueError when the caches share no
    episode, give a common episode different lengths, or share no ratio.
    """
    ep_a, ep_b = np.asarray(cache_a.episodes), np.asarray(cache_b.episodes)
    common, pos_a, pos_b = np.intersect1d(ep_a, ep_b, assume_unique=True, return_indices=True)
    if common.size == 0:
        raise ValueError(f"the caches {cache_a.path} and {cache_b.path} share no episode")
    len_a = np.asarray(cache_a.lengths)[pos_a]
    len_b = np.asarray(cache_b.lengths)[pos_b]
    if np.any(len_a != len_b):
        i = int(np.argmax(len_a != len_b))
        raise ValueError(
            f"the caches were built for different data: episode {int(common[i])} has "
            f"{int(len_a[i])} frames in {cache_a.path} and {int(len_b[i])} in {cache_b.path}"
        )
    notes = []
    if common.size < max(ep_a.size, ep_b.size):
        notes.append(
            f"compared on the {common.size} common episodes (A has {ep_a.size}, B {ep_b.size})"
        )
    if cache_a.fingerprint != cache_b.fingerprint and common.size == ep_a.size == ep_b.size:
        notes.append("the dataset fingerprints differ (same episode lengths, other actions?)")
    if ratios is None:
        ratios = sorted(set(cache_a.ratios) & set(cache_b.ratios) - {1.0})
        if not ratios:
            raise ValueError(
                f"the caches share no ratio below 1.0 (A: {cache_a.ratios}, B: {cache_b.ratios});"
                " pass the ratios to compare"
            )
    ratios = sorted({float(r) for r in ratios})
    cache_a, cache_b = (_with_missing(c, ratios) for c in (cache_a, cache_b))
    agreements = {}
    for ratio in ratios:
        ia, oa = _select(cache_a.view(ratio), pos_a)
        ib, ob = _select(cache_b.view(ratio), pos_b)
        inter, union, values = per_episode_overlap(ia, oa, ib, ob)
        agreements[ratio] = RatioAgreement(
            ratio=ratio,
            kept_a=int(oa[-1]),
            kept_b=int(ob[-1]),
            intersection=int(inter.sum()),
            union=int(union.sum()),
            per_episode=values,
        )
    return Comparison(
        label_a=cache_label(cache_a),
        label_b=cache_label(cache_b),
        name_a=cache_name(cache_a),
        name_b=cache_name(cache_b),
        episodes=common,
        lengths=len_a,
        ratios=ratios,
        agreements=agreements,
        notes=notes,
    )


def _select(view, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The view's indices and offsets restricted to the episodes at ``positions`` (ascending)."""
    offsets = np.asarray(view.offsets, dtype=np.int64)
    counts = np.diff(offsets)
    if positions.size == counts.size:
        return np.asarray(view.indices, dtype=np.int64), offsets
    keep = np.zeros(counts.size, dtype=bool)
    keep[positions] = True
    mask = np.repeat(keep, counts)
    out = np.zeros(positions.size + 1, dtype=np.int64)
    np.cumsum(counts[positions], out=out[1:])
    return np.asarray(view.indices, dtype=np.int64)[mask], out


__all__ = [
    "Comparison",
    "RatioAgreement",
    "cache_label",
    "cache_name",
    "compare_caches",
    "jaccard",
    "per_episode_overlap",
]
