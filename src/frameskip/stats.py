"""Paired comparisons over training seeds: the statistics every FrameSkip A/B reads.

numpy (and scipy's t quantile where it imports; no torch). The design they assume: every
arm is trained with the same seeds (same initialisation and data order per seed; only the
FrameSkip view differs) and every checkpoint is evaluated on the same episodes, so a
comparison is paired by seed and crossed by episode.

* :func:`t_quantile`: Student-t quantiles for integer degrees of freedom (scipy's, or an
  exact series for the CDF inverted by bisection to float precision without it).
* :func:`seed_interval`: a mean over seeds with its 95% Student-t interval.
* :func:`minimum_detectable_effect`: the smallest true paired difference a two-sided 5%
  paired t-test over these seeds detects at 80% power.
* :func:`paired_delta`: the paired difference of two arms over their common seeds: t-interval
  over the per-seed differences, crossed bootstrap (seeds and episodes drawn once per
  replicate, shared by both arms and every seed) and MDE.
* :func:`bootstrap_delta`: the unpaired two-level bootstrap, for contrast.
* :func:`reading`: positive / no evidence / worse from a paired difference's t-interval.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

CONFIDENCE = 0.95
BOOTSTRAP = 4000
"""Bootstrap replicates by default."""
POWER = 0.8
POSITIVE, NO_EVIDENCE, WORSE = "positive", "no evidence", "worse"


def _check_df(df) -> int:
    if isinstance(df, bool) or not isinstance(df, (int, np.integer)) or df < 1:
        raise ValueError(f"degrees of freedom must be an integer >= 1, got {df!r}")
    return int(df)


def t_cdf(x: float, df: int) -> float:
    """P(T <= x) for Student's t with ``df`` (integer >= 1) degrees of freedom.

    The finite trigonometric series of the two-sided probability A = P(|T| < |x|) with
    theta = atan(|x| / sqrt(df)): odd df, A = (2/pi)(theta + sin cos (1 + 2/3 cos^2 + ...));
    even df, A = sin (1 + 1/2 cos^2 + 3/8 cos^4 + ...), ``(df - 1) // 2`` terms after the 1.
    """
    df = _check_df(df)
    if math.isnan(x):
        return float("nan")
    if math.isinf(x):
        return 1.0 if x > 0 else 0.0
    theta = math.atan(abs(x) / math.sqrt(df))
    s, c2 = math.sin(theta), math.cos(theta) ** 2
    if df % 2:
        total, term = 1.0, 1.0
        for k in range(1, (df - 1) // 2):  # 2/3, 2*4/(3*5), ...
            term *= c2 * (2 * k) / (2 * k + 1)
            total += term
        a = 2 / math.pi * (theta + (s * math.cos(theta) * total if df > 1 else 0.0))
    else:
        total, term = 1.0, 1.0
        for k in range(1, df // 2):  # 1/2, 1*3/(2*4), ...
            term *= c2 * (2 * k - 1) / (2 * k)
            total += term
        a = s * total
    a = min(1.0, a)
    return 0.5 + 0.5 * a if x >= 0 else 0.5 - 0.5 * a


def t_quantile(df: int, q: float = 0.975) -> float:
    """The ``q`` quantile of Student's t with ``df`` (integer >= 1) degrees of freedom,
    e.g. t_quantile(2) = 4.302652729749462. ``q`` in (0, 1).

    scipy's value where scipy imports (scikit-learn, a FrameSkip dependency, brings it; the
    published tables were computed with it), else :func:`t_quantile_series`, which agrees
    with it to about 1e-15 relative."""
    df = _check_df(df)
    _check_level(q)
    try:
        from scipy.stats import t
    except ImportError:  # pragma: no cover - scipy comes with scikit-learn
        return t_quantile_series(df, q)
    return float(t.ppf(q, df))


def _check_level(q) -> None:
    if not 0.0 < q < 1.0:
        raise ValueError(f"a quantile level must be in (0, 1), got {q!r}")


def t_quantile_series(df: int, q: float = 0.975) -> float:
    """:func:`t_quantile` from :func:`t_cdf` alone (pure Python): bisection until the bracket
    stops shrinking, i.e. to float precision."""
    df = _check_df(df)
    _check_level(q)
    if q == 0.5:
        return 0.0
    if q < 0.5:
        return -t_quantile_series(df, 1.0 - q)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < q:
        lo, hi = hi, hi * 2.0
    while True:
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            return hi if abs(t_cdf(hi, df) - q) <= abs(t_cdf(lo, df) - q) else lo
        if t_cdf(mid, df) < q:
            lo = mid
        else:
            hi = mid


def t_power_quantile(df: int, power: float = POWER) -> float:
    """The one-sided Student-t quantile at ``power`` (the detectable-effect formula's)."""
    return t_quantile(df, power)


def seed_interval(values: Sequence[float]) -> dict:
    """Mean over seeds with its 95% Student-t interval.

    Returns ``{"mean", "lo", "hi", "half", "n_seeds"}``; with fewer than 2 values the
    interval entries are None (and the mean NaN for none)."""
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    n = x.size
    mean = float(x.mean()) if n else float("nan")
    if n < 2:
        return {"mean": mean, "lo": None, "hi": None, "half": None, "n_seeds": int(n)}
    half = t_quantile(n - 1) * float(x.std(ddof=1)) / math.sqrt(n)
    return {"mean": mean, "lo": mean - half, "hi": mean + half, "half": half, "n_seeds": int(n)}


def minimum_detectable_effect(per_seed: Sequence[float], power: float = POWER) -> float | None:
    """Smallest true paired difference a two-sided 5% paired t-test over these seeds detects
    with probability ``power``: ``(t_{0.975, n-1} + t_{power, n-1}) * sd / sqrt(n)``, sd the
    observed SD of the per-seed differences (same unit as they are). None with fewer than 2
    seeds."""
    x = np.asarray(per_seed, dtype=np.float64).reshape(-1)
    n = x.size
    if n < 2:
        return None
    sd = float(x.std(ddof=1))
    return (t_quantile(n - 1) + t_power_quantile(n - 1, power)) * sd / math.sqrt(n)


def _stack(runs, what: str) -> np.ndarray:
    """Per-seed arrays -> (S, T, E) float64: a (E,) array is one task, (T, E) as is."""
    arrays = [np.asarray(r, dtype=np.float64) for r in runs]
    if not arrays:
        raise ValueError(f"{what}: no seeds")
    arrays = [a[None, :] if a.ndim == 1 else a for a in arrays]
    shapes = {a.shape for a in arrays}
    if len(shapes) != 1 or arrays[0].ndim != 2 or 0 in arrays[0].shape:
        raise ValueError(
            f"{what}: every seed needs one non-empty (tasks, episodes) array of the same "
            f"shape, got {sorted(shapes)}"
        )
    return np.stack(arrays)


def bootstrap_delta(
    arm: Sequence[np.ndarray], baseline: Sequence[np.ndarray], reps: int = BOOTSTRAP, seed: int = 0
) -> dict:
    """Unpaired difference of task-averaged scores (arm - baseline), two-level bootstrap.

    Each argument is a list over seeds of (tasks, episodes) arrays (bool success or any
    per-episode score); seeds are resampled within each arm, then episodes within each seed
    and task. Returns ``{"mean", "lo", "hi"}``: the point difference and the 2.5% / 97.5%
    bootstrap quantiles."""
    rng = np.random.default_rng(seed)

    def draws(runs) -> np.ndarray:
        x = _stack(runs, "bootstrap_delta")  # (S, T, E)
        n_seeds, n_tasks, n_eps = x.shape
        seeds = rng.integers(0, n_seeds, size=(reps, n_seeds))
        eps = rng.integers(0, n_eps, size=(reps, n_seeds, n_tasks, n_eps))
        picked = x[seeds[:, :, None, None], np.arange(n_tasks)[None, None, :, None], eps]
        return picked.mean(axis=(1, 2, 3))  # (reps,)

    point = float(np.mean([np.mean(r) for r in arm]) - np.mean([np.mean(r) for r in baseline]))
    diffs = draws(arm) - draws(baseline)
    lo, hi = np.quantile(diffs, [0.025, 0.975])
    return {"mean": point, "lo": float(lo), "hi": float(hi)}


def crossed_bootstrap(diff: np.ndarray, reps: int = BOOTSTRAP, seed: int = 0) -> np.ndarray:
    """Replicates of the mean of paired differences ``diff`` (S, T, E): each draws S seeds
    and, per task, E episodes once (the same episodes for every seed). (reps,) float64."""
    diff = np.asarray(diff, dtype=np.float64)
    if diff.ndim != 3 or 0 in diff.shape:
        raise ValueError(
            f"paired differences must be a non-empty (S, T, E) array, got {diff.shape}"
        )
    rng = np.random.default_rng(seed)
    n_seeds, n_tasks, n_eps = diff.shape
    pick_seeds = rng.integers(0, n_seeds, size=(reps, n_seeds))
    draws = np.empty(reps)
    for lo_rep in range(0, reps, 250):  # bounded temporaries: (250, S, T, E)
        n_rep = min(250, reps - lo_rep)
        eps = rng.integers(0, n_eps, size=(n_rep, 1, n_tasks, n_eps))
        seeds_ = pick_seeds[lo_rep : lo_rep + n_rep, :, None, None]
        draws[lo_rep : lo_rep + n_rep] = diff[
            seeds_, np.arange(n_tasks)[None, None, :, None], eps
        ].mean(axis=(1, 2, 3))
    return draws


def paired_delta(
    arm: Mapping[int, np.ndarray | Sequence[float]],
    baseline: Mapping[int, np.ndarray | Sequence[float]],
    reps: int = BOOTSTRAP,
    seed: int = 0,
) -> dict | None:
    """Paired difference of task-averaged scores (arm - baseline) over the common seeds.

    Each argument maps a training seed to its (tasks, episodes) array (a (episodes,) array is
    one task) of the *same* evaluation episodes: bool success, or any per-episode score.
    Returns the mean per-seed difference, its 95% Student-t interval over seeds (``t_lo``,
    ``t_hi``, ``t_half``; None with one seed), the 95% crossed bootstrap interval
    (``boot_lo``, ``boot_hi``, see :func:`crossed_bootstrap`), the minimum detectable effect
    at 80% power (``mde``), the SD of the per-seed differences (``sd``), ``n_seeds``,
    ``seeds`` and ``per_seed``. None without a common seed.
    """
    seeds = sorted(set(arm) & set(baseline))
    if not seeds:
        return None
    a = _stack([arm[k] for k in seeds], "paired arm")
    b = _stack([baseline[k] for k in seeds], "paired baseline")
    if a.shape != b.shape:
        raise ValueError(f"paired arms need the same episodes: {a.shape} vs {b.shape}")
    diff = a - b  # (S, T, E)
    per_seed = diff.mean(axis=(1, 2))
    stat = seed_interval(per_seed)
    lo, hi = np.quantile(crossed_bootstrap(diff, reps=reps, seed=seed), [0.025, 0.975])
    n_seeds = diff.shape[0]
    return {
        "mean": float(per_seed.mean()),
        "t_lo": stat["lo"],
        "t_hi": stat["hi"],
        "t_half": stat["half"],
        "boot_lo": float(lo),
        "boot_hi": float(hi),
        "mde": minimum_detectable_effect(per_seed),
        "sd": float(per_seed.std(ddof=1)) if n_seeds > 1 else None,
        "n_seeds": n_seeds,
        "seeds": seeds,
        "per_seed": [float(x) for x in per_seed],
    }


def reading(p: Mapping | None, higher_is_better: bool = True) -> str:
    """``positive`` when the paired 95% t-interval lies on the better side of 0, ``worse``
    when it lies on the other, else ``no evidence`` (also with one seed or no pairing).
    ``higher_is_better`` False for losses and errors (a negative difference is better)."""
    if not p or p.get("t_lo") is None or p.get("t_hi") is None:
        return NO_EVIDENCE
    lo, hi = (p["t_lo"], p["t_hi"]) if higher_is_better else (-p["t_hi"], -p["t_lo"])
    if lo > 0:
        return POSITIVE
    if hi < 0:
        return WORSE
    return NO_EVIDENCE
