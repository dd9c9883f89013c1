"""Slow, independent references of the paper's equations: plain Python loops, float64.

Nothing here imports tagrl's kernels: the tests compare the numba kernels against these, and
`benchmarks.env_throughput`'s naive per-cell loop is `diffuse_ref` compiled.
"""

from __future__ import annotations

import math

import numpy as np


def diffuse_ref(tpm: np.ndarray) -> np.ndarray:
    """Eq. 1: each cell the mean of its in-bounds 3x3 neighbourhood (nine loads per cell)."""
    e_count, h, w = tpm.shape
    out = np.zeros((e_count, h, w), np.float64)
    for e in range(e_count):
        for i in range(h):
            for j in range(w):
                total, count = 0.0, 0
                for m in range(i - 1, i + 2):
                    for n in range(j - 1, j + 2):
                        if 0 <= m < h and 0 <= n < w:
                            total += float(tpm[e, m, n])
                            count += 1
                out[e, i, j] = total / count
    return out


def footprint_ref(x: float, y: float, radius: int, h: int, w: int) -> np.ndarray:
    """Cells whose centres (j + 0.5, i + 0.5) lie within `radius` of (x, y)."""
    out = np.zeros((h, w), bool)
    for i in range(h):
        for j in range(w):
            out[i, j] = math.hypot(j + 0.5 - x, i + 0.5 - y) <= radius + 1e-12
    return out


def detection_ref(tpm: np.ndarray, footprint: np.ndarray, precision: float) -> float:
    """Eq. 5 on one map: sum over the footprint of precision * TPM."""
    h, w = tpm.shape
    return sum(precision * float(tpm[i, j]) for i in range(h) for j in range(w) if footprint[i, j])


def bayes_ref(tpm: np.ndarray, footprint: np.ndarray, tp: float) -> np.ndarray:
    """Eq. 2 on one map, cell by cell inside the footprint."""
    out = tpm.astype(np.float64).copy()
    h, w = tpm.shape
    for i in range(h):
        for j in range(w):
            if footprint[i, j]:
                v = float(tpm[i, j])
                out[i, j] = v * tp / (tp * v + (1 - tp) * (1 - v))
    return out


def move_ref(x, y, a, v, turn, accel, max_turn, max_accel, min_speed, max_speed, w, h):
    """Eq. 3, semi-implicit Euler: speed and heading first, then position; clamp to the area."""
    v = min(max(v + accel * max_accel, min_speed), max_speed)
    a = a + turn * max_turn
    a = (a + math.pi) % (2 * math.pi) - math.pi
    x = min(max(x + v * math.cos(a), 0.0), w)
    y = min(max(y + v * math.sin(a), 0.0), h)
    return x, y, a, v


def step_ref(tpm, uavs, controls, *, radius, p_miss, precision, max_turn, max_accel,
             min_speed, max_speed):
    """Algorithm 2 on one env: diffuse; per UAV move, detect, reward, Bayes update.

    uavs: list of [x, y, heading, speed]; controls: list of (turn, accel). Returns
    (tpm float64[H, W], uavs, reward, [p per UAV]).
    """
    h, w = tpm.shape
    m = diffuse_ref(tpm[None])[0]
    reward, ps, out = 0.0, [], []
    for (x, y, a, v), (turn, accel) in zip(uavs, controls, strict=True):
        x, y, a, v = move_ref(x, y, a, v, turn, accel, max_turn, max_accel, min_speed,
                              max_speed, w, h)
        fp = footprint_ref(x, y, radius, h, w)
        p = detection_ref(m, fp, precision)
        reward += -math.log(1 - min(p, 1 - 1e-6))
        m = bayes_ref(m, fp, p_miss)
        ps.append(p)
        out.append([x, y, a, v])
    return m, out, reward, ps
