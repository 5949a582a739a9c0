"""Task-progress importance: a prior density over normalised progress ``p_t = t / (T - 1)``."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from frameskip.registry import Registry
from frameskip.segments import Segments


def progress(segments: Segments) -> np.ndarray:
    """``p_t = t / (T - 1)`` per frame in [0, 1]; 0 for a one-frame trajectory. (N,)."""
    denom = segments.per_frame(np.maximum(segments.lengths - 1, 1))
    return segments.t / denom


class ProgressPrior(Protocol):
    """Anything with a density over progress values in [0, 1]."""

    def density(self, p: np.ndarray) -> np.ndarray: ...

    def to_dict(self) -> dict: ...


@dataclass(frozen=True)
class GaussianPrior:
    """``exp(-(p - 0.5)^2 / sigma2)``: assumes critical stages sit mid-trajectory."""

    sigma2: float = 0.2
    center: float = 0.5

    def density(self, p: np.ndarray) -> np.ndarray:
        return np.exp(-((np.asarray(p, dtype=np.float64) - self.center) ** 2) / self.sigma2)

    def to_dict(self) -> dict:
        return {"kind": "gaussian", "sigma2": self.sigma2, "center": self.center}


@dataclass(frozen=True)
class GMMPrior:
    """1-D Gaussian mixture ``q(p) = sum_m w_m N(p; mu_m, var_m)`` over progress."""

    weights: tuple[float, ...]
    means: tuple[float, ...]
    variances: tuple[float, ...]

    def density(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)[..., None]
        w = np.asarray(self.weights)
        mu = np.asarray(self.means)
        var = np.asarray(self.variances)
        comp = np.exp(-((p - mu) ** 2) / (2 * var)) / np.sqrt(2 * np.pi * var)
        return comp @ w

    def to_dict(self) -> dict:
        return {
            "kind": "gmm",
            "weights": list(self.weights),
            "means": list(self.means),
            "variances": list(self.variances),
        }

    @classmethod
    def from_dict(cls, data: dict) -> GMMPrior:
        return cls(tuple(data["weights"]), tuple(data["means"]), tuple(data["variances"]))


def fit_gmm_prior(
    progress_values: Sequence[float] | np.ndarray, n_components: int = 3, seed: int = 0
) -> GMMPrior:
    """Fit a seeded 1-D GMM (scikit-learn) to stage-centre progress values in [0, 1].

    Needs at least ``n_components`` distinct values. A tiny variance floor (``reg_covar``
    1e-4) keeps repeated values from collapsing a component to a spike.
    """
    from sklearn.mixture import GaussianMixture

    values = np.asarray(progress_values, dtype=np.float64).ravel()
    if values.size == 0 or not np.isfinite(values).all():
        raise ValueError("GMM-TPI needs finite stage-centre progress values; got none or NaN")
    if values.min() < 0 or values.max() > 1:
        raise ValueError(
            f"stage-centre progress values must lie in [0, 1], got {values.min()}..{values.max()}"
        )
    distinct = np.unique(values).size
    if distinct < n_components:
        raise ValueError(
            f"GMM-TPI with {n_components} components needs at least {n_components} distinct "
            f"stage-centre progress values, got {distinct}"
        )
    gmm = GaussianMixture(
        n_components=n_components, covariance_type="full", random_state=seed, reg_covar=1e-4
    )
    gmm.fit(values[:, None])
    order = np.argsort(gmm.means_.ravel())
    return GMMPrior(
        weights=tuple(float(x) for x in gmm.weights_[order]),
        means=tuple(float(x) for x in gmm.means_.ravel()[order]),
        variances=tuple(float(x) for x in gmm.covariances_.ravel()[order]),
    )


def tpi_raw(segments: Segments, prior: ProgressPrior) -> np.ndarray:
    """``q(p_t) / max_s q(p_s)`` within each trajectory: (N,) (before min-max normalisation)."""
    q = prior.density(progress(segments))
    peak = np.maximum.reduceat(q, segments.starts)
    peak = segments.per_frame(peak)
    return np.divide(q, peak, out=np.zeros_like(q), where=peak > 0)


TABLE_VALUES = 1 << 21
"""Most values :func:`tpi_normalised` keeps in its per-length tables (16 MiB); when a call
would exceed it the tables start afresh."""

_tables: dict[tuple[Any, float], dict[int, np.ndarray]] = {}


def tpi_normalised(
    segments: Segments, prior: ProgressPrior, uniform: float, out: np.ndarray | None = None
) -> np.ndarray:
    """:func:`tpi_raw` min-max normalised within each trajectory: (N,) (into ``out`` if given).

    The values depend on the trajectory length only, so for a hashable prior (the built-in
    ones) they are computed once per distinct length, kept in a bounded per-process table
    and gathered: the same numbers, without evaluating the prior on every frame.
    ``uniform`` is the value of a constant (one-frame) trajectory.
    """
    try:
        table = _tables.setdefault((prior, uniform), {})
    except TypeError:  # an unhashable prior: evaluate it on every frame
        return segments.minmax(tpi_raw(segments, prior), uniform, out=out)
    lengths, inverse = np.unique(segments.lengths, return_inverse=True)
    missing = [int(n) for n in lengths if int(n) not in table]
    if missing:
        if sum(missing) + _table_size() > TABLE_VALUES:
            _tables.clear()
            if int(lengths.sum()) > TABLE_VALUES:  # too many distinct lengths to keep
                return segments.minmax(tpi_raw(segments, prior), uniform, out=out)
            table = _tables.setdefault((prior, uniform), {})
            missing = [int(n) for n in lengths]
        layout = Segments.from_lengths(missing)
        values = layout.minmax(tpi_raw(layout, prior), uniform)
        for i, n in enumerate(missing):
            table[n] = values[layout.offsets[i] : layout.offsets[i + 1]]
    flat = np.concatenate([table[int(n)] for n in lengths])
    starts = np.zeros(lengths.size, dtype=np.int64)
    np.cumsum(lengths[:-1], out=starts[1:])
    index = segments.per_frame(starts[inverse])
    index += segments.t
    return np.take(flat, index, out=out)


def _table_size() -> int:
    return sum(len(v) for table in list(_tables.values()) for v in list(table.values()))


# -- priors by name (``importance.tpi_prior``) ----------------------------------------------

PriorBuilder = Callable[[Any, "np.ndarray | None"], ProgressPrior]
"""``builder(importance_config, stage_progress)``: the prior a config names; ``stage_progress``
holds the annotated stage-centre progress values in [0, 1] (None when there are none)."""

PRIORS: Registry[PriorBuilder] = Registry("importance.tpi_prior")


@PRIORS.register("gaussian")
def _gaussian_prior(cfg: Any, stage_progress: np.ndarray | None = None) -> ProgressPrior:
    return GaussianPrior(sigma2=cfg.tpi_sigma2)


@PRIORS.register("gmm")
def _gmm_prior(cfg: Any, stage_progress: np.ndarray | None = None) -> ProgressPrior:
    if stage_progress is None:
        raise ValueError(
            "importance.tpi_prior is 'gmm' but no fitted prior and no stage annotations were "
            "given; pass tpi_prior=frameskip.fit_gmm_prior(...), or annotations to the cache "
            "builder (--annotations FILE; `frameskip annotate` proposes them)"
        )
    return fit_gmm_prior(stage_progress, cfg.gmm_components, cfg.gmm_seed)


def prior_from_config(cfg: Any, stage_progress: np.ndarray | None = None) -> ProgressPrior:
    """The prior ``cfg.tpi_prior`` names (``cfg`` an :class:`ImportanceConfig`), fitted to
    ``stage_progress`` where the prior needs data (``gmm``)."""
    return PRIORS[cfg.tpi_prior](cfg, stage_progress)
