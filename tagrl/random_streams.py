"""Counter-based random streams, one per env, keyed by (seed, purpose, global env index).

Every random number of training -- start poses, the hidden target's walk, the policy's action
samples -- is draw `counter` of env `env_id`'s stream: SplitMix64 output number
`counter * K + k + 1` of a stream whose seed hashes (key, env_id). An env therefore draws the
same numbers whichever worker steps it and whoever its neighbours are, so one process over
all E envs and G Ray actors over E/G envs each produce the same fragments, and a stream's whole
state is its `counters[E]` array: it concatenates across workers like any other per-env field.
(numpy's `Generator` keeps one stream per object: its draws depend on how envs are grouped.)
"""

from __future__ import annotations

import hashlib

import numpy as np
from numba import njit

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


@njit(cache=True, inline="always")
def _mix(z):
    """SplitMix64's finaliser (a bijection of uint64 with full avalanche)."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def _bits(key, env_id, position):
    seed = _mix(key ^ _mix(np.uint64(env_id) + _GOLDEN))
    return _mix(seed + (np.uint64(position) + np.uint64(1)) * _GOLDEN)


@njit(cache=True, nogil=True)
def fill_uniform(key, env_ids, counters, bits, out):
    """out float[E, K]: draw counters[e] of env_ids[e]'s stream, uniform in (0, 1): the top
    `bits` bits n give (n + 0.5) / 2^bits, exact in out's type for bits = 52 (float64) and 23
    (float32), so never 0 or 1."""
    k_count = out.shape[1]
    shift, scale = np.uint64(64 - bits), 2.0 ** -bits
    for e in range(out.shape[0]):
        base = np.uint64(counters[e]) * np.uint64(k_count)
        for k in range(k_count):
            z = _bits(key, env_ids[e], base + np.uint64(k))
            out[e, k] = (float(z >> shift) + 0.5) * scale


def stream_key(seed: int, purpose: str) -> np.uint64:
    """A 64-bit key for one purpose ("env-start", "policy", ...) of one seed."""
    digest = hashlib.blake2b(f"{int(seed)}/{purpose}".encode(), digest_size=8).digest()
    return np.uint64(int.from_bytes(digest, "little"))


class EnvStreams:
    """Random streams of E envs for one purpose: `draw(k)` gives float[E, k] and advances the
    counters of the envs in `advance` (all by default)."""

    def __init__(self, seed: int, purpose: str, env_ids: np.ndarray):
        self.purpose = purpose
        self.key = stream_key(seed, purpose)
        self.env_ids = np.ascontiguousarray(env_ids, dtype=np.int64)
        self.counters = np.zeros(len(self.env_ids), np.int64)

    def reseed(self, seed: int) -> None:
        """A new key and counters from zero: the streams of `seed` from their start."""
        self.key = stream_key(seed, self.purpose)
        self.counters[:] = 0

    def draw(self, k: int, advance: np.ndarray | None = None,
             dtype: type = np.float64) -> np.ndarray:
        """uniforms [E, k] in (0, 1); then counters += 1 where `advance` (bool[E]) or all."""
        out = self._fill(self.env_ids, self.counters, k, dtype)
        if advance is None:
            self.counters += 1
        else:
            self.counters += advance
        return out

    def draw_for(self, mask: np.ndarray, k: int, dtype: type = np.float64) -> np.ndarray:
        """uniforms [M, k] of the M envs in `mask` (bool[E]): the rows `draw` would give
        them, without drawing for the others; their counters += 1."""
        out = self._fill(self.env_ids[mask], self.counters[mask], k, dtype)
        self.counters += mask
        return out

    def _fill(self, env_ids: np.ndarray, counters: np.ndarray, k: int, dtype: type
              ) -> np.ndarray:
        out = np.empty((len(env_ids), k), dtype)
        fill_uniform(self.key, env_ids, counters, 23 if out.dtype == np.float32 else 52, out)
        return out
