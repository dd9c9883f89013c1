"""Rollout storage: preallocated, time-major `[T, E, ...]`, one TPM per env-step.

The paper sizes the buffer as E * T * (size(obs) * N + size(state)) for OC-MAPPO and
E * T/G * (...) for TAGRL, with obs and state each carrying a full TPM. tagrl stores the map
once per env-step (the N agents and the critic share it), optionally as float16, and reports
the bytes it allocated beside the paper's layout. The map is stored as the networks read it
(`tagrl.rl.models.config_map_layout`: padded quadtree patches, the same cells reordered, or
averaged over ppo.map_pool blocks where no local view crops the cells): the rollout computes
that layout for its own forward pass anyway, and the learner then trains on the buffer
without rearranging (or pooling) a map again.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from tagrl.config import EnvConfig
from tagrl.env import observation_sizes


@dataclass(frozen=True)
class Rollout:
    """One fragment of T steps from E envs with N agents."""

    maps: np.ndarray  # [T, E, *config_map_layout] float32 | float16: TPM of s_t, agents and critic
    agent: np.ndarray  # [T, E, N, Da] float32: actor features of s_t
    state: np.ndarray  # [T, E, Ds] float32: critic features of s_t
    actions: np.ndarray  # [T, E, N] int64 (discrete) | [T, E, N, 2] float32 (continuous)
    old_log_prob: np.ndarray  # [T, E, N] float32: log pi_old(a_t | o_t)
    old_values: np.ndarray  # [T, E] float32: V_old(s_t), denormalised
    rewards: np.ndarray  # [T, E] float32: team reward r_t
    terminated: np.ndarray  # [T, E] bool: s_{t+1} is terminal (episode over)
    truncated: np.ndarray  # [T, E] bool: the fragment ends at t while the episode goes on
    next_values: np.ndarray  # [T, E] float32: V_old(s_{t+1}) of the true next state, 0 if term.

    @classmethod
    def allocate(cls, config: EnvConfig, num_envs: int, steps: int,
                 map_layout: tuple[int, int, int], tpm_dtype: str = "float32") -> Rollout:
        layout = _layout(config, num_envs, steps, map_layout, tpm_dtype)
        return cls(**{name: np.zeros(shape, dtype) for name, (shape, dtype) in layout.items()})

    @classmethod
    def over(cls, buffer: np.ndarray, config: EnvConfig, num_envs: int, steps: int,
             map_layout: tuple[int, int, int], tpm_dtype: str = "float32") -> Rollout:
        """The fields as views into `buffer` (uint8, at least `packed_bytes` long: e.g. a
        file mapped by several processes), one after another at 64-byte boundaries."""
        fields, offset = {}, 0
        for name, (shape, dtype) in _layout(config, num_envs, steps, map_layout,
                                            tpm_dtype).items():
            size = math.prod(shape) * dtype.itemsize
            fields[name] = buffer[offset:offset + size].view(dtype).reshape(shape)
            offset = _aligned(offset + size)
        return cls(**fields)

    def envs(self, lo: int, hi: int) -> Rollout:
        """Views of envs lo..hi-1 of every field ([T, hi - lo, ...]; writes go through)."""
        return Rollout(**{f.name: getattr(self, f.name)[:, lo:hi]
                          for f in dataclasses.fields(self)})

    def put(self, lo: int, part: Rollout) -> None:
        """Copy `part` ([T, E_p, ...], envs lo..lo+E_p-1 of this rollout) into its place."""
        for f in dataclasses.fields(self):
            getattr(self, f.name)[:, lo:lo + part.num_envs] = getattr(part, f.name)

    @property
    def steps(self) -> int:
        return self.rewards.shape[0]

    @property
    def num_envs(self) -> int:
        return self.rewards.shape[1]

    @property
    def nbytes(self) -> int:
        """Bytes actually allocated by the fields."""
        return sum(getattr(self, f.name).nbytes for f in dataclasses.fields(self))


def paper_layout_bytes(config: EnvConfig, num_envs: int, steps: int) -> int:
    """The paper's E * T * (size(obs) * N + size(state)) in float32 bytes, obs = (TPM, poses,
    id[, time]), state = (TPM, poses[, time]), each with its own copy of the map."""
    da, ds = observation_sizes(config)
    cells = config.height * config.width
    return 4 * num_envs * steps * ((cells + da) * config.num_uavs + cells + ds)


def _layout(config: EnvConfig, num_envs: int, steps: int, map_layout: tuple[int, int, int],
            tpm_dtype: str) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """(shape, dtype) of each field of a [T, E, ...] rollout."""
    t, e, n = steps, num_envs, config.num_uavs
    da, ds = observation_sizes(config)
    f32 = np.dtype(np.float32)
    continuous = config.action_mode == "continuous"
    return {
        "maps": ((t, e, *map_layout), np.dtype(tpm_dtype)),
        "agent": ((t, e, n, da), f32),
        "state": ((t, e, ds), f32),
        "actions": ((t, e, n, 2), f32) if continuous else ((t, e, n), np.dtype(np.int64)),
        "old_log_prob": ((t, e, n), f32),
        "old_values": ((t, e), f32),
        "rewards": ((t, e), f32),
        "terminated": ((t, e), np.dtype(np.bool_)),
        "truncated": ((t, e), np.dtype(np.bool_)),
        "next_values": ((t, e), f32),
    }


def rollout_bytes(config: EnvConfig, num_envs: int, steps: int,
                  map_layout: tuple[int, int, int], tpm_dtype: str) -> int:
    """What `Rollout.allocate` allocates for these arguments, computed, not allocated (a
    plan for a huge grid must be refusable)."""
    layout = _layout(config, num_envs, steps, map_layout, tpm_dtype)
    return sum(math.prod(shape) * dtype.itemsize for shape, dtype in layout.values())


def _aligned(offset: int) -> int:
    return -(-offset // 64) * 64


def packed_bytes(config: EnvConfig, num_envs: int, steps: int,
                 map_layout: tuple[int, int, int], tpm_dtype: str) -> int:
    """Bytes of a buffer that `Rollout.over` lays these fields out in (with alignment)."""
    offset = 0
    for shape, dtype in _layout(config, num_envs, steps, map_layout, tpm_dtype).values():
        offset = _aligned(offset + math.prod(shape) * dtype.itemsize)
    return offset
