"""Statistics of repeated runs: intervals (Student t over seeds, percentile bootstrap over
many episodes), Welch's test between methods, paired differences on shared episodes, time to a
threshold, bands."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

RESAMPLES = 2000


def bootstrap_ci(values: Sequence[float], stat: Callable[[np.ndarray], float] = np.mean,
                 level: float = 0.95, seed: int = 0) -> tuple[float, float, float] | None:
    """(estimate, low, high): `stat` of `values` and its percentile bootstrap interval; None
    for no values. One value gives a zero-width interval."""
    x = np.asarray(values, np.float64)
    if x.size == 0:
        return None
    rng = np.random.default_rng(seed)
    boots = np.array([stat(x[rng.integers(0, x.size, x.size)]) for _ in range(RESAMPLES)])
    lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return float(stat(x)), float(lo), float(hi)


def t_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float] | None:
    """(mean, low, high): the Student-t interval of the mean of `values` (independent runs,
    e.g. seeds); None for no values, (x, x, x) for one (no interval: `fmt_seeds` says n=1)."""
    from scipy import stats

    x = np.asarray(values, np.float64)
    if x.size == 0:
        return None
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean
    half = float(stats.t.ppf((1 + level) / 2, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))
    return mean, mean - half, mean + half


def fmt_seeds(values: Sequence[float], digits: int = 3) -> str:
    """The mean of `values` over seeds with its 95% t-interval and n: "0.912 [0.874, 0.962]
    (t, n=5)"; one value is "0.912 (n=1)", none "-"."""
    ci = t_ci([v for v in values if v is not None])
    if ci is None:
        return "-"
    n = sum(v is not None for v in values)
    if n == 1:
        return f"{ci[0]:.{digits}f} (n=1)"
    return f"{ci[0]:.{digits}f} [{ci[1]:.{digits}f}, {ci[2]:.{digits}f}] (t, n={n})"


def fmt_ci(ci: Sequence[float] | None, digits: int = 3) -> str:
    """(estimate, low, high) as "0.912 [0.874, 0.962]"; None as "-"."""
    if ci is None:
        return "-"
    est, lo, hi = ci
    return f"{est:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """(t, one-sided p) of Welch's t-test that mean(a) > mean(b); (nan, nan) when either has
    fewer than two values or both have no spread."""
    from scipy import stats

    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if x.size < 2 or y.size < 2 or (x.std() == 0 and y.std() == 0):
        return float("nan"), float("nan")
    res = stats.ttest_ind(x, y, equal_var=False, alternative="greater")
    return float(res.statistic), float(res.pvalue)


def stratified_welch(strata: Sequence[tuple[Sequence[float], Sequence[float]]]
                     ) -> tuple[float, float, float]:
    """(difference, t, one-sided p) that a is ahead of b within strata (e.g. the cells of a
    grid, each with its own level): the mean over the K strata of mean(a_k) - mean(b_k), its
    variance sum(s2_a/n_a + s2_b/n_b) / K^2, and Welch-Satterthwaite degrees of freedom over
    the 2K variance terms. One stratum is Welch's test. (nan, nan, nan) when a stratum has a
    side with fewer than two values, none is given, or nothing varies."""
    from scipy import stats

    if not strata or any(len(a) < 2 or len(b) < 2 for a, b in strata):
        return float("nan"), float("nan"), float("nan")
    diffs, terms = [], []  # terms: (s2 / n, n - 1) of each side of each stratum
    for a, b in strata:
        x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
        diffs.append(x.mean() - y.mean())
        terms += [(x.var(ddof=1) / x.size, x.size - 1), (y.var(ddof=1) / y.size, y.size - 1)]
    var = sum(v for v, _ in terms)
    if var == 0:
        return float("nan"), float("nan"), float("nan")
    df = var**2 / sum(v * v / d for v, d in terms)
    diff = float(np.mean(diffs))
    t = diff / (np.sqrt(var) / len(strata))
    return diff, float(t), float(stats.t.sf(t, df))


def paired_difference(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """a[S, n] (a policy trained from S seeds) against b[n] (a baseline) on the same n
    episodes, NaN where a value is undefined (a time to find in an episode not found): the
    mean of a - b over the defined pairs, its 95% t-interval over the episodes (each the mean
    over its seeds: the episodes' sampling) and over the seeds (each seed's mean difference:
    the training's spread; None for one seed), and `pairs`. One interval alone is too
    narrow: the episodes are shared by every seed, the seeds by every episode."""
    diff = np.asarray(a, np.float64) - np.asarray(b, np.float64)[None, :]
    defined = np.isfinite(diff)
    if not defined.any():
        return {"difference": None, "over_episodes": None, "over_seeds": None, "pairs": 0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rows with no defined pair
        episodes = np.nanmean(diff, axis=0)
        seeds = np.nanmean(diff, axis=1)
    return {"difference": float(diff[defined].mean()),
            "over_episodes": t_ci(episodes[np.isfinite(episodes)]),
            "over_seeds": t_ci(seeds[np.isfinite(seeds)]) if diff.shape[0] > 1 else None,
            "pairs": int(defined.sum())}


def paired_verdict(paired: dict[str, Any], higher_is_better: bool) -> str:
    """better / worse: both intervals of `paired_difference` (the one there is, for one
    seed) on the same side of 0; else inconclusive."""
    cis = [paired[k] for k in ("over_episodes", "over_seeds") if paired[k] is not None]
    if not cis:
        return "inconclusive"
    if all(lo > 0 for _, lo, _ in cis):
        return "better" if higher_is_better else "worse"
    if all(hi < 0 for _, _, hi in cis):
        return "worse" if higher_is_better else "better"
    return "inconclusive"


def time_to_reach(x: Sequence[float], y: Sequence[float], target: float) -> float | None:
    """The first x at which the curve y reaches `target`, None if it never does."""
    for xi, yi in zip(x, y, strict=True):
        if yi is not None and yi >= target:
            return float(xi)
    return None


def band(curves: Sequence[tuple[Sequence[float], Sequence[float]]], grid: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and mean -/+ one standard deviation over curves (x, y) on `grid`, each curve
    carried as a step function (its last value so far; NaN before its first point or after
    its last)."""
    rows = []
    for x, y in curves:
        x = np.asarray(x, np.float64)
        y = np.asarray([np.nan if v is None else v for v in y], np.float64)
        idx = np.searchsorted(x, grid, side="right") - 1
        row = np.where((idx >= 0) & (grid <= x[-1]), y[np.clip(idx, 0, None)], np.nan)
        rows.append(row)
    values = np.asarray(rows)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # grid columns where no curve is
        mean = np.nanmean(values, axis=0)
        std = np.nanstd(values, axis=0)
    return mean, mean - std, mean + std
