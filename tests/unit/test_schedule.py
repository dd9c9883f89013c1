"""The TAGRL schedule against Eq. 21 written as a loop, and warm-up on a real env."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from tagrl.config import EnvConfig
from tagrl.env import SearchVecEnv
from tagrl.rl.schedule import (
    Schedule,
    env_groups,
    fragment_steps,
    group_offsets,
    warmup_masks,
    worker_env_ids,
)


@pytest.mark.parametrize(("e", "g", "t"), [(256, 5, 200), (10, 3, 50), (7, 7, 13), (5, 1, 9),
                                           (257, 5, 819)])
def test_group_offsets_eq21(e, g, t):
    offsets = group_offsets(e, g, t)
    ref = [math.floor(t * math.floor(i * g / e) / g) for i in range(e)]
    np.testing.assert_array_equal(offsets, ref)
    assert len(set(ref)) == g and offsets.min() == 0


def test_paper_setting():
    offsets = group_offsets(256, 5, 200)
    values, counts = np.unique(offsets, return_counts=True)
    np.testing.assert_array_equal(values, [0, 40, 80, 120, 160])
    assert counts.sum() == 256 and counts.max() - counts.min() <= 1
    assert fragment_steps(200, 5) == 40 and fragment_steps(50, 1) == 50
    assert fragment_steps(201, 5) == 41


def test_bad_group_count():
    with pytest.raises(ValueError, match="num_groups"):
        group_offsets(4, 5, 10)


def test_warmup_puts_each_env_at_its_offset_and_stays_staggered():
    cfg = EnvConfig(height=9, width=9, max_steps=10, sensor_radius=2)
    env = SearchVecEnv(cfg, num_envs=6, seed=0)
    env.reset()
    offsets = group_offsets(6, 3, cfg.max_steps)
    zeros = np.zeros((6, 2), np.int64)
    for mask in warmup_masks(offsets):
        env.step(zeros, active=mask)
    np.testing.assert_array_equal(env.step_count, offsets)
    for _ in range(5 * fragment_steps(cfg.max_steps, 3)):
        env.step(zeros)
    np.testing.assert_array_equal(env.step_count, (offsets + 20) % cfg.max_steps)


@pytest.mark.parametrize(("e", "g", "t", "w"), [(256, 5, 200, 5), (10, 3, 50, 6), (7, 7, 13, 2),
                                                (5, 1, 9, 1)])
def test_schedule_value_is_the_functions(e, g, t, w):
    s = Schedule(e, g, t, w)
    np.testing.assert_array_equal(s.offsets, group_offsets(e, g, t))
    assert s.steps == fragment_steps(t, g) and s.env_steps_per_update == e * s.steps
    assert s.max_offset == group_offsets(e, g, t).max()
    assert s.warmup_env_steps == sum(1 for m in warmup_masks(s.offsets) for x in m if x)
    assert s.envs_per_group.sum() == e and len(s.envs_per_group) == g
    ranges = s.worker_ranges
    assert len(ranges) == w and ranges[0][0] == 0 and ranges[-1][1] == e
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ranges))


def test_schedule_of_a_config_and_its_errors():
    from tagrl.config import load_config

    s = Schedule.of(load_config("configs/paper.yaml"), num_workers=10)
    assert (s.num_envs, s.num_groups, s.max_steps, s.num_workers) == (256, 5, 200, 10)
    with pytest.raises(ValueError, match="num_groups"):
        Schedule(4, 5, 10)
    with pytest.raises(ValueError, match="num_workers"):
        Schedule(4, 2, 10, 5)


def test_fewer_workers_than_groups_hold_whole_groups():
    """W < G (the default on a cluster with fewer CPUs than groups): runs of whole groups."""
    parts = worker_env_ids(20, 5, 2)
    groups = env_groups(20, 5)
    assert [sorted(set(groups[p])) for p in parts] == [[0, 1, 2], [3, 4]]
    assert np.array_equal(np.concatenate(parts), np.arange(20))
