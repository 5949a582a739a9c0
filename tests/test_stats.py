"""Paired statistics against known answers (closed forms and scipy values written in)."""

import math

import numpy as np
import pytest

from frameskip.stats import (
    NO_EVIDENCE,
    POSITIVE,
    WORSE,
    bootstrap_delta,
    crossed_bootstrap,
    minimum_detectable_effect,
    paired_delta,
    reading,
    seed_interval,
    t_cdf,
    t_quantile,
    t_quantile_series,
)

# scipy.stats.t.ppf(q, df), scipy 1.x
SCIPY_PPF = {
    (1, 0.975): 12.706204736174694,
    (2, 0.975): 4.302652729749462,
    (3, 0.975): 3.1824463052837078,
    (5, 0.975): 2.5705818356363146,
    (15, 0.975): 2.131449545559776,
    (1, 0.8): 1.3763819204711738,
    (2, 0.8): 1.0606601717798214,
    (3, 0.8): 0.9784723123633042,
    (5, 0.8): 0.9195437802408271,
    (15, 0.8): 0.8662449731949518,
}
SCIPY_10000 = 1.960201239890626  # t.ppf(0.975, 10000), near the normal 1.959964


@pytest.mark.parametrize(("df", "q"), sorted(SCIPY_PPF))
def test_t_quantile_matches_scipy(df, q):
    assert t_quantile(df, q) == SCIPY_PPF[(df, q)]  # scipy's own value, to the bit
    assert t_quantile_series(df, q) == pytest.approx(SCIPY_PPF[(df, q)], rel=1e-13)


def test_t_quantile_closed_forms_and_symmetry():
    # df = 1 is Cauchy: tan(pi (q - 1/2)); df = 2: (2q - 1) / sqrt(2 q (1 - q)).
    for q in (0.6, 0.9, 0.975, 0.999):
        for quantile in (t_quantile, t_quantile_series):
            assert quantile(1, q) == pytest.approx(math.tan(math.pi * (q - 0.5)), rel=1e-12)
            assert quantile(2, q) == pytest.approx((2 * q - 1) / math.sqrt(2 * q * (1 - q)))
            assert quantile(7, 1 - q) == pytest.approx(-quantile(7, q))
    assert t_quantile_series(9, 0.5) == 0.0
    assert t_quantile_series(10_000) == pytest.approx(SCIPY_10000, rel=1e-12)


def test_t_cdf_known_values():
    assert t_cdf(1.5, 4) == pytest.approx(0.896, abs=1e-15)  # df 4 is rational at t = 1.5
    assert t_cdf(-2.0, 7) == pytest.approx(0.042809664281488025, rel=1e-12)  # scipy
    assert t_cdf(0.0, 3) == 0.5 and t_cdf(math.inf, 3) == 1.0 and t_cdf(-math.inf, 2) == 0.0


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "3"])
def test_bad_degrees_of_freedom_name_the_value(bad):
    for quantile in (t_quantile, t_quantile_series):
        with pytest.raises(ValueError, match=f"integer >= 1, got {bad!r}"):
            quantile(bad)


def test_bad_quantile_level():
    for quantile in (t_quantile, t_quantile_series):
        with pytest.raises(ValueError, match=r"in \(0, 1\), got 1.0"):
            quantile(3, 1.0)


def test_seed_interval_by_hand():
    stat = seed_interval([0.5, 0.6, 0.7])  # sd 0.1, n 3
    assert stat["mean"] == pytest.approx(0.6)
    assert stat["half"] == pytest.approx(4.302652729749462 * 0.1 / math.sqrt(3), rel=1e-12)
    assert (stat["lo"], stat["hi"]) == pytest.approx((0.6 - stat["half"], 0.6 + stat["half"]))
    one = seed_interval([0.4])
    assert one["half"] is None and one["mean"] == 0.4 and one["n_seeds"] == 1
    assert math.isnan(seed_interval([])["mean"])


def test_minimum_detectable_effect_by_hand():
    x = [0.1, -0.05, 0.02, 0.08, -0.01, 0.04]
    sd = float(np.std(x, ddof=1))
    expected = (2.5705818356363146 + 0.9195437802408271) * sd / math.sqrt(6)
    assert minimum_detectable_effect(x) == pytest.approx(expected, rel=1e-12)
    assert minimum_detectable_effect(x * 4) < minimum_detectable_effect(x)
    assert minimum_detectable_effect([0.1]) is None


def test_paired_delta_known_answer_and_pairing():
    # Three seeds, one task, four episodes; the arm adds one success per seed on episode 0.
    base = {0: [0, 0, 1, 1], 1: [0, 1, 1, 1], 2: [0, 0, 0, 1]}
    arm = {k: [1, *v[1:]] for k, v in base.items()}
    arm[2] = [1, 1, 0, 1]  # and a second one for seed 2
    p = paired_delta(arm, base, reps=400)
    assert p["per_seed"] == pytest.approx([0.25, 0.25, 0.5])
    assert p["mean"] == pytest.approx(1 / 3)
    sd = float(np.std([0.25, 0.25, 0.5], ddof=1))
    half = 4.302652729749462 * sd / math.sqrt(3)
    assert (p["t_lo"], p["t_hi"]) == pytest.approx((1 / 3 - half, 1 / 3 + half))
    assert p["sd"] == pytest.approx(sd) and p["seeds"] == [0, 1, 2]
    assert 0 <= p["boot_lo"] < p["mean"] < p["boot_hi"] <= 1  # differences lie in [0, 1]
    assert paired_delta({0: [1]}, {1: [0]}) is None
    with pytest.raises(ValueError, match="same episodes"):
        paired_delta({0: [1, 0]}, {0: [1, 0, 1]})
    with pytest.raises(ValueError, match="same shape"):
        paired_delta({0: [1, 0], 1: [1]}, {0: [1, 0], 1: [1]})


def test_crossed_bootstrap_shares_the_episode_draw_across_seeds():
    # Seeds identical: the seed draw changes nothing, so the replicates are those of a
    # one-level episode bootstrap of the shared row, here with 2 episodes of values 0 and 1:
    # means 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4.
    diff = np.tile(np.array([[[0.0, 1.0]]]), (5, 1, 1))
    draws = crossed_bootstrap(diff, reps=4000, seed=1)
    values, counts = np.unique(draws, return_counts=True)
    assert values.tolist() == [0.0, 0.5, 1.0]
    assert counts / 4000 == pytest.approx([0.25, 0.5, 0.25], abs=0.03)
    with pytest.raises(ValueError, match=r"\(S, T, E\) array, got \(2,\)"):
        crossed_bootstrap(np.zeros(2))


def test_bootstrap_delta_unpaired():
    arm = [np.ones((2, 50), bool) for _ in range(3)]
    base = [np.zeros((2, 50), bool) for _ in range(3)]
    assert bootstrap_delta(arm, base, reps=200) == {"mean": 1.0, "lo": 1.0, "hi": 1.0}


def test_reading():
    assert reading({"t_lo": 0.01, "t_hi": 0.2}) == POSITIVE
    assert reading({"t_lo": -0.3, "t_hi": -0.1}) == WORSE
    assert reading({"t_lo": -0.1, "t_hi": 0.2}) == NO_EVIDENCE
    assert reading({"t_lo": None, "t_hi": None}) == NO_EVIDENCE and reading(None) == NO_EVIDENCE
    assert reading({"t_lo": -0.3, "t_hi": -0.1}, higher_is_better=False) == POSITIVE
