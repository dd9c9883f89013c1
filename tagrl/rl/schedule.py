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
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from tagrl.config import Config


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

    With W = G each worker holds one time-offset group; with W < G, whole groups (W nearly
    equal runs of them); with W a multiple of G each group is split into W / G nearly equal
    parts; otherwise the envs are split into W nearly equal parts. (Any split collects the
    same fragments: envs draw from their own streams.)
    """
    if not 1 <= num_workers <= num_envs:
        raise ValueError(f"num_workers must be in [1, num_envs={num_envs}], got {num_workers}")
    envs = np.arange(num_envs, dtype=np.int64)
    group = env_groups(num_envs, num_groups)
    if num_workers < num_groups:
        return [envs[np.isin(group, run)]
                for run in np.array_split(np.arange(num_groups), num_workers)]
    if num_workers % num_groups:
        return np.array_split(envs, num_workers)
    per_group = num_workers // num_groups
    return [part for g in range(num_groups)
            for part in np.array_split(envs[group == g], per_group)]


@dataclass(frozen=True)
class Schedule:
    """The TAGRL schedule of one run, built once from its config (`Schedule.of`) and handed to
    the collectors, the trainer, the metrics observer and the memory planner, so that no one
    derives groups, offsets or the fragment length again.

    `num_workers` is how many rollout workers the envs are split over: one inline, the Ray
    backend's actors as the run's plan resolves them (`tagrl.plan`).
    """

    num_envs: int
    num_groups: int
    max_steps: int
    num_workers: int = 1

    def __post_init__(self) -> None:
        env_groups(self.num_envs, self.num_groups)  # raises on a G outside [1, E]
        worker_env_ids(self.num_envs, self.num_groups, self.num_workers)  # and a W outside

    @classmethod
    def of(cls, config: Config, num_workers: int = 1) -> Schedule:
        return cls(config.tagrl.num_envs, config.tagrl.num_groups, config.env.max_steps,
                   num_workers)

    @cached_property
    def groups(self) -> np.ndarray:
        """int64[E]: the time-offset group of each env."""
        return env_groups(self.num_envs, self.num_groups)

    @cached_property
    def offsets(self) -> np.ndarray:
        """int64[E]: each env's time offset (Eq. 21)."""
        return group_offsets(self.num_envs, self.num_groups, self.max_steps)

    @property
    def steps(self) -> int:
        """T: steps per env per update, ceil(t_max / G)."""
        return fragment_steps(self.max_steps, self.num_groups)

    @property
    def env_steps_per_update(self) -> int:
        return self.num_envs * self.steps

    @property
    def max_offset(self) -> int:
        return int(self.offsets.max(initial=0))

    @property
    def warmup_env_steps(self) -> int:
        """Env-steps the warm-up takes to bring every env to its offset."""
        return int(self.offsets.sum())

    @cached_property
    def envs_per_group(self) -> np.ndarray:
        """int64[G]."""
        return np.bincount(self.groups, minlength=self.num_groups)

    @cached_property
    def worker_ranges(self) -> list[tuple[int, int]]:
        """[lo, hi) env range of each of the `num_workers` rollout workers."""
        return [(int(ids[0]), int(ids[-1]) + 1)
                for ids in worker_env_ids(self.num_envs, self.num_groups, self.num_workers)]

    def learner_workers(self, num_learners: int) -> list[tuple[int, int]]:
        """[lo, hi) range of the rollout workers whose fragments each of `num_learners`
        data-parallel learners trains on: contiguous, as even as the workers allow, so that
        each learner's envs are one contiguous range too (`learner_envs`)."""
        if not 1 <= num_learners <= self.num_workers:
            raise ValueError(f"num_learners must be in [1, num_workers={self.num_workers}], "
                             f"got {num_learners}")
        cuts = np.array_split(np.arange(self.num_workers), num_learners)
        return [(int(c[0]), int(c[-1]) + 1) for c in cuts]

    def learner_envs(self, num_learners: int) -> list[tuple[int, int]]:
        """[lo, hi) env range of each data-parallel learner (its workers' envs)."""
        ranges = self.worker_ranges
        return [(ranges[lo][0], ranges[hi - 1][1]) for lo, hi in self.learner_workers(num_learners)]
