"""The TAGRL schedule: time-offset groups (Eq. 21), warm-up plan and fragment length.

E envs are split into G groups; group g starts at time offset floor(t_max * g / G). A warm-up
runs the current policy until every env sits at its offset; afterwards each update collects
`fragment_steps` = ceil(t_max / G) steps from every env with one policy, so the batch mixes all
phases of an episode while holding E * t_max / G steps instead of E * t_max. G = 1 is the
full-episode OC-MAPPO baseline through the same code path.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np


def env_groups(num_envs: int, num_groups: int) -> np.ndarray:
    """int64[E]: env i is in group floor(i * G / E)."""
    if not 1 <= num_groups <= num_envs:
        raise ValueError(f"num_groups must be in [1, num_envs={num_envs}], got {num_groups}")
    return (np.arange(num_envs) * num_groups) // num_envs


def group_offsets(num_envs: int, num_groups: int, max_steps: int) -> np.ndarray:
    """int64[E]: env i starts at floor(max_steps * floor(i * G / E) / G) (Eq. 21)."""
    return (max_steps * env_groups(num_envs, num_groups)) // num_groups


def fragment_steps(max_steps: int, num_groups: int) -> int:
    """Steps per env per update: ceil(t_max / G)."""
    return math.ceil(max_steps / num_groups)


def warmup_masks(offsets: np.ndarray) -> Iterator[np.ndarray]:
    """bool[E] per warm-up step k: the envs still short of their offset (offset > k)."""
    for k in range(int(offsets.max(initial=0))):
        yield offsets > k


def worker_env_ids(num_envs: int, num_groups: int, num_workers: int) -> list[np.ndarray]:
    """Contiguous int64 env-index ranges of `num_workers` workers that cover 0..E-1.

    With W = G each worker holds one time-offset group; with W a multiple of G each group is
    split into W / G nearly equal parts; otherwise the envs are split into W nearly equal
    parts. (Any split collects the same fragments: envs draw from their own streams.)
    """
    if not 1 <= num_workers <= num_envs:
        raise ValueError(f"num_workers must be in [1, num_envs={num_envs}], got {num_workers}")
    envs = np.arange(num_envs, dtype=np.int64)
    if num_workers % num_groups:
        return np.array_split(envs, num_workers)
    group = env_groups(num_envs, num_groups)
    per_group = num_workers // num_groups
    return [part for g in range(num_groups)
            for part in np.array_split(envs[group == g], per_group)]
