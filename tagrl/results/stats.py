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


def paired_difference(a: np.ndarray, b: np.ndarray, seed: int = 0) -> dict[str, Any]:
    """a[S, n] (a policy trained from S seeds) against b[n] (a baseline) or b[Sb, n] (another
    policy, from Sb seeds of its own) on the same n episodes, NaN where a value is undefined
    (a time to find in an episode not found).

    `difference`: the mean of a - b over the defined pairs (with b[Sb, n]: over every seed of
    a with every seed of b, episode by episode). `crossed`: (difference, low, high), its 95%
    interval from a two-way bootstrap that resamples the seeds and the episodes together
    (both with replacement, RESAMPLES times, the seeds of a and of b each from their own; the
    statistic recomputed on each resampled table), so it carries the training's spread and
    the episodes' sampling at once: the episodes are shared by every seed, the seeds by every
    episode, and an interval over one alone is too narrow. (Resampling both is slightly
    conservative: it counts the seed-by-episode interaction twice.) `crossed_90`: the 90%
    interval, for an equivalence test. Also, for reading, the 95% t-intervals over the
    episodes (each the mean over its seeds) and over the seeds of a (None for one seed); and
    `pairs`, `seeds`."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    b_seeds = 1 if b.ndim == 1 else b.shape[0]
    # diff[S * Sb, n]: every seed of a with every seed of b (row s * Sb + t)
    diff = (a[:, None, :] - b.reshape(b_seeds, -1)[None, :, :]).reshape(-1, a.shape[1])
    defined = np.isfinite(diff)
    seeds_n, episodes_n = a.shape[0], diff.shape[1]
    out: dict[str, Any] = {"difference": None, "crossed": None, "crossed_90": None,
                           "over_episodes": None, "over_seeds": None, "pairs": 0,
                           "seeds": int(seeds_n)}
    if not defined.any():
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rows with no defined pair
        episodes = np.nanmean(diff, axis=0)
        seeds = np.nanmean(diff.reshape(seeds_n, -1), axis=1)
    estimate = float(diff[defined].mean())
    values, mask = np.where(defined, diff, 0.0), defined.astype(np.float64)
    rng = np.random.default_rng(seed)
    seed_counts = rng.multinomial(seeds_n, np.full(seeds_n, 1.0 / seeds_n), RESAMPLES)
    episode_counts = rng.multinomial(episodes_n, np.full(episodes_n, 1.0 / episodes_n),
                                     RESAMPLES)
    if b.ndim == 2:  # each pair of seeds counts as often as both were drawn
        b_counts = rng.multinomial(b_seeds, np.full(b_seeds, 1.0 / b_seeds), RESAMPLES)
        seed_counts = (seed_counts[:, :, None] * b_counts[:, None, :]).reshape(RESAMPLES, -1)
    # each resample's sum over its table and count of defined pairs: counts_s^T D counts_e
    sums = ((seed_counts @ values) * episode_counts).sum(axis=1)
    counts = ((seed_counts @ mask) * episode_counts).sum(axis=1)
    boots = sums[counts > 0] / counts[counts > 0]
    lo95, hi95, lo90, hi90 = np.quantile(boots, [0.025, 0.975, 0.05, 0.95])
    out.update(difference=estimate, crossed=(estimate, float(lo95), float(hi95)),
               crossed_90=(float(lo90), float(hi90)),
               over_episodes=t_ci(episodes[np.isfinite(episodes)]),
               over_seeds=t_ci(seeds[np.isfinite(seeds)]) if seeds_n > 1 else None,
               pairs=int(defined.sum()))
    return out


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
