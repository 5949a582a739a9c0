import math

import numpy as np
import pytest

from frameskip.config import ImportanceConfig
from frameskip.cues.tpi import (
    PRIORS,
    GaussianPrior,
    GMMPrior,
    fit_gmm_prior,
    prior_from_config,
    progress,
    tpi_normalised,
    tpi_raw,
)
from frameskip.segments import Segments


def test_progress():
    seg = Segments.from_lengths([5, 1, 2])
    np.testing.assert_allclose(progress(seg), [0, 0.25, 0.5, 0.75, 1, 0, 0, 1])


def test_gaussian_prior_known_answer():
    seg = Segments.from_lengths([5])
    expected = [math.exp(-((p - 0.5) ** 2) / 0.2) for p in (0, 0.25, 0.5, 0.75, 1)]
    np.testing.assert_allclose(tpi_raw(seg, GaussianPrior(0.2)), expected)


def test_gmm_prior_density_is_normalised_to_peak_within_trajectory():
    prior = GMMPrior(weights=(0.5, 0.5), means=(0.2, 0.8), variances=(0.01, 0.01))
    seg = Segments.from_lengths([11])
    tpi = tpi_raw(seg, prior)
    assert tpi.max() == pytest.approx(1.0)
    assert np.argmax(tpi) in (2, 8)
    assert tpi[5] < 0.2


def test_fit_gmm_prior_finds_stage_clusters_and_is_seeded():
    rng = np.random.default_rng(0)
    values = np.clip(np.concatenate([rng.normal(c, 0.02, 40) for c in (0.2, 0.5, 0.85)]), 0, 1)
    a, b = fit_gmm_prior(values, 3, seed=0), fit_gmm_prior(values, 3, seed=0)
    assert a == b
    np.testing.assert_allclose(a.means, [0.2, 0.5, 0.85], atol=0.02)
    assert sum(a.weights) == pytest.approx(1.0)
    assert GMMPrior.from_dict(a.to_dict()) == a


@pytest.mark.parametrize(
    "values, message",
    [
        ([], "got none"),
        ([0.1, np.nan, 0.3], "got none or NaN"),
        ([0.1, 1.2, 0.5], r"\[0, 1\]"),
        ([0.3, 0.3, 0.6], "at least 3 distinct"),
    ],
)
def test_fit_gmm_prior_rejects_bad_values(values, message):
    with pytest.raises(ValueError, match=message):
        fit_gmm_prior(values, 3)


def test_priors_by_name():
    assert PRIORS.names() == ("gaussian", "gmm")
    assert prior_from_config(ImportanceConfig(tpi_sigma2=0.3)) == GaussianPrior(sigma2=0.3)
    gmm_cfg = ImportanceConfig(tpi_prior="gmm", gmm_components=2, gmm_seed=1)
    with pytest.raises(ValueError, match="no fitted prior and no stage annotations"):
        prior_from_config(gmm_cfg)
    values = np.array([0.2, 0.21, 0.19, 0.8, 0.82, 0.79])
    fitted = prior_from_config(gmm_cfg, values)
    assert fitted == fit_gmm_prior(values, 2, seed=1)
    np.testing.assert_allclose(fitted.means, [0.2, 0.8], atol=0.02)
    with pytest.raises(ValueError, match="unknown importance.tpi_prior 'beta'; valid: gaussian"):
        PRIORS["beta"]


@pytest.mark.parametrize(
    "lengths",
    [[5, 1, 5, 2, 5, 5, 1, 7] * 30, list(range(1, 40)), [1] * 50, [300] * 20 + [4]],
)
@pytest.mark.parametrize(
    "prior", [GaussianPrior(0.2), GMMPrior((0.3, 0.7), (0.25, 0.8), (0.01, 0.02))]
)
def test_tpi_normalised_equals_the_per_frame_computation_exactly(lengths, prior):
    seg = Segments.from_lengths(lengths)
    expect = seg.minmax(tpi_raw(seg, prior), 0.25)
    np.testing.assert_array_equal(tpi_normalised(seg, prior, 0.25), expect)


class _UnhashablePrior(GaussianPrior):
    __hash__ = None  # type: ignore[assignment]


def test_tpi_normalised_without_the_table_gives_the_same_values(monkeypatch):
    import frameskip.cues.tpi as tpi_module

    seg = Segments.from_lengths([9, 3, 9, 1, 30, 3])
    expect = seg.minmax(tpi_raw(seg, GaussianPrior(0.3)), 1.0)
    np.testing.assert_array_equal(tpi_normalised(seg, _UnhashablePrior(0.3), 1.0), expect)
    monkeypatch.setattr(tpi_module, "TABLE_VALUES", 40)  # the table cannot hold these lengths
    np.testing.assert_array_equal(tpi_normalised(seg, GaussianPrior(0.3), 1.0), expect)
    monkeypatch.setattr(tpi_module, "TABLE_VALUES", 60)  # it can after starting afresh
    np.testing.assert_array_equal(tpi_normalised(seg, GaussianPrior(0.3), 1.0), expect)
    assert tpi_module._table_size() <= 60
