"""Statistics of repeated runs: bootstrap confidence intervals, time to a threshold, bands."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence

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
