"""RolloutWorker: fragments, bootstrapping, termination, and G = 1 through the same path."""

from __future__ import annotations

import numpy as np
import torch

from tagrl.config import Config, EnvConfig, PPOConfig
from tagrl.rl.rollout import RolloutWorker, as_tensors
from tagrl.rl.schedule import fragment_steps, group_offsets
from tagrl.rl.models import build_model

ENV = EnvConfig(height=8, width=8, max_steps=10, sensor_radius=2)


def make(num_groups: int, num_envs: int = 6):
    cfg = Config(env=ENV, ppo=PPOConfig(hidden=16, conv_channels=(4,)))
    model = build_model(cfg, seed=0)
    offsets = group_offsets(num_envs, num_groups, ENV.max_steps)
    worker = RolloutWorker(ENV, offsets, fragment_steps(ENV.max_steps, num_groups), seed=0)
    return model, worker


def test_tagrl_fragment_fields():
    model, worker = make(num_groups=3)
    assert worker.warmup(model) == int(group_offsets(6, 3, 10).sum())
    ro = worker.collect(model)
    assert ro.steps == 4 and ro.num_envs == 6
    # Terminations happen exactly where an env's clock reaches t_max.
    t = (group_offsets(6, 3, 10)[None, :] + np.arange(1, 5)[:, None]) % 10 == 0
    np.testing.assert_array_equal(ro.terminated, t)
    # Last step truncated unless terminated; no truncation inside the fragment.
    np.testing.assert_array_equal(ro.truncated[-1], ~ro.terminated[-1])
    assert not ro.truncated[:-1].any()
    # next_values: the next row's value, 0 at termination, the critic's bootstrap at the end.
    inner = ~ro.terminated[:-1]
    np.testing.assert_array_equal(ro.next_values[:-1][inner], ro.old_values[1:][inner])
    np.testing.assert_array_equal(ro.next_values[ro.terminated], 0.0)
    maps, _, state = as_tensors(model, worker.obs)
    boot = model.value(maps, state).numpy()
    live = ~ro.terminated[-1]
    np.testing.assert_allclose(ro.next_values[-1][live], boot[live], rtol=1e-6)
    assert (ro.rewards >= 0).all() and (ro.rewards > 0).any()
    # Stored log-probs are the policy's.
    maps = model.prepare_maps(torch.from_numpy(ro.tpm[0]))
    lp, _ = model.evaluate_actions(maps, torch.from_numpy(ro.agent[0]),
                                   torch.from_numpy(ro.actions[0]))
    np.testing.assert_allclose(lp.detach().numpy(), ro.old_log_prob[0], rtol=1e-5, atol=1e-6)


def test_one_group_is_full_episodes():
    model, worker = make(num_groups=1)
    assert worker.warmup(model) == 0
    for _ in range(2):
        ro = worker.collect(model)
        assert ro.steps == ENV.max_steps
        assert ro.terminated[-1].all() and not ro.terminated[:-1].any()
        assert not ro.truncated.any()
    assert worker.episodes.finished == 12


def test_collect_is_deterministic_by_seed():
    a_model, a = make(num_groups=2)
    b_model, b = make(num_groups=2)
    a.warmup(a_model)
    b.warmup(b_model)
    ra, rb = a.collect(a_model), b.collect(b_model)
    np.testing.assert_array_equal(ra.actions, rb.actions)
    np.testing.assert_array_equal(ra.tpm, rb.tpm)
