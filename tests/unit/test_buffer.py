"""Rollout storage: layout, dtypes and byte accounting against the paper's formulas."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tagrl.config import EnvConfig
from tagrl.rl.buffer import Rollout, packed_bytes, paper_layout_bytes, rollout_bytes
from tagrl.rl.models import map_layout

LAYOUT_64 = map_layout((64, 64), 2)  # (8, 8, 64): no padding


def test_layout_and_dtypes():
    cfg = EnvConfig(height=7, width=5, num_uavs=3)
    ro = Rollout.allocate(cfg, num_envs=4, steps=6, map_layout=map_layout((7, 5), 1))
    assert ro.maps.shape == (6, 4, 2, 2, 16) and ro.maps.dtype == np.float32  # padded to 8x8
    assert ro.agent.shape == (6, 4, 3, 3 * 4 + 3 + 1)
    assert ro.state.shape == (6, 4, 3 * 4 + 1)
    assert ro.actions.shape == (6, 4, 3) and ro.actions.dtype == np.int64
    assert ro.old_log_prob.shape == (6, 4, 3)
    for name in ["old_values", "rewards", "next_values"]:
        assert getattr(ro, name).shape == (6, 4)
    assert ro.terminated.dtype == ro.truncated.dtype == np.bool_
    cont = Rollout.allocate(EnvConfig(action_mode="continuous"), 2, 3, LAYOUT_64)
    assert cont.actions.shape == (3, 2, 2, 2) and cont.actions.dtype == np.float32


@pytest.mark.parametrize("dtype", ["float32", "float16"])
def test_bytes_reported_are_bytes_allocated(dtype):
    cfg = EnvConfig(height=17, width=23, num_uavs=2)
    layout = map_layout((17, 23), 2)
    ro = Rollout.allocate(cfg, num_envs=10, steps=9, map_layout=layout, tpm_dtype=dtype)
    manual = sum(a.nbytes for a in ro.__dict__.values())
    assert ro.nbytes == manual == rollout_bytes(cfg, 10, 9, layout, dtype)


def test_float16_halves_the_map_term():
    cfg = EnvConfig(height=64, width=64)
    full = rollout_bytes(cfg, 256, 40, LAYOUT_64, "float32")
    half = rollout_bytes(cfg, 256, 40, LAYOUT_64, "float16")
    assert full - half == 256 * 40 * 64 * 64 * 2


def test_paper_formula():
    """E * T * (size(obs) * N + size(state)), float32, each with its own TPM."""
    cfg = EnvConfig(height=64, width=64, num_uavs=2, observe_time=False)
    obs, state = 64 * 64 + 2 * 4 + 2, 64 * 64 + 2 * 4
    assert paper_layout_bytes(cfg, 256, 200) == 4 * 256 * 200 * (obs * 2 + state)
    # TAGRL with G = 5 stores a fifth; tagrl's shared map needs about a third of that again.
    tagrl = rollout_bytes(cfg, 256, 40, LAYOUT_64, "float32")
    assert paper_layout_bytes(cfg, 256, 40) * 5 == paper_layout_bytes(cfg, 256, 200)
    assert tagrl < paper_layout_bytes(cfg, 256, 40) / 2.5


def test_a_rollout_over_one_buffer_is_views_at_aligned_offsets():
    """`Rollout.over` lays the fields of `allocate` out in one byte buffer (what the learner's
    shared-memory buffers are) and `envs` gives an actor's slice: writes go through."""
    cfg = EnvConfig(height=6, width=6)
    args = (cfg, 5, 3, map_layout((6, 6), 1), "float16")
    size = packed_bytes(*args)
    buffer = np.zeros(size, np.uint8)
    ro, ref = Rollout.over(buffer, *args), Rollout.allocate(*args)
    assert size >= ref.nbytes and size % 64 == 0
    for f in dataclasses.fields(Rollout):
        a, b = getattr(ro, f.name), getattr(ref, f.name)
        assert a.shape == b.shape and a.dtype == b.dtype and np.shares_memory(a, buffer)
        assert (a.ctypes.data - buffer.ctypes.data) % 64 == 0  # a mapped file: page-aligned
    part = ro.envs(2, 4)
    part.rewards[1] = 7.0
    part.maps[0, 1] = 1.0
    assert ro.rewards[1, 2:4].tolist() == [7.0, 7.0] and ro.rewards.sum() == 14.0
    assert ro.maps[0, 3].min() == 1.0 and ro.maps[0, 2].max() == 0.0
