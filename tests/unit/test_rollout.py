"""RolloutWorker: fragments, bootstrapping, termination, and G = 1 through the same path."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tagrl.config import Config, EnvConfig, PPOConfig
from tagrl.rl.collector import concat_states
from tagrl.rl.models import build_model, config_map_layout
from tagrl.rl.rollout import Episodes, RolloutWorker, as_tensors
from tagrl.rl.schedule import fragment_steps, group_offsets, worker_env_ids

ENV = EnvConfig(height=8, width=8, max_steps=10, sensor_radius=2)


def make(num_groups: int, num_envs: int = 6):
    cfg = Config(env=ENV, ppo=PPOConfig(hidden=16, conv_channels=(4,)))
    model = build_model(cfg, seed=0)
    offsets = group_offsets(num_envs, num_groups, ENV.max_steps)
    worker = RolloutWorker(ENV, np.arange(num_envs), offsets,
                           fragment_steps(ENV.max_steps, num_groups), seed=0,
                           map_layout=config_map_layout(cfg))
    return model, worker


def test_tagrl_fragment_fields():
    model, worker = make(num_groups=3)
    assert worker.warmup(model) == int(group_offsets(6, 3, 10).sum())
    ro = worker.collect(model).rollout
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
    lp, _, _ = model.evaluate(torch.from_numpy(ro.maps[0]), torch.from_numpy(ro.agent[0]),
                              torch.from_numpy(ro.state[0]), torch.from_numpy(ro.actions[0]))
    np.testing.assert_allclose(lp.detach().numpy(), ro.old_log_prob[0], rtol=1e-5, atol=1e-6)


def test_one_group_is_full_episodes():
    model, worker = make(num_groups=1)
    assert worker.warmup(model) == 0
    for _ in range(2):
        fragment = worker.collect(model)
        ro = fragment.rollout
        assert ro.steps == ENV.max_steps
        assert ro.terminated[-1].all() and not ro.terminated[:-1].any()
        assert not ro.truncated.any()
        ep = fragment.episodes
        np.testing.assert_array_equal(ep.env_id, np.arange(6))
        np.testing.assert_array_equal(ep.step, np.full(6, ENV.max_steps - 1))
        np.testing.assert_allclose(ep.ret, ro.rewards.sum(0), rtol=1e-5)


def test_collect_is_deterministic_by_seed():
    a_model, a = make(num_groups=2)
    b_model, b = make(num_groups=2)
    a.warmup(a_model)
    b.warmup(b_model)
    ra, rb = a.collect(a_model).rollout, b.collect(b_model).rollout
    np.testing.assert_array_equal(ra.actions, rb.actions)
    np.testing.assert_array_equal(ra.maps, rb.maps)


@pytest.mark.parametrize(("num_groups", "num_workers"), [(1, 1), (3, 3), (3, 6), (3, 4)])
@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_split_workers_collect_the_fragments_of_one(num_groups, num_workers, mode):
    """Envs split over workers (as over Ray actors) collect what one worker over all envs
    collects -- random starts and sampled actions included -- and their states concatenate.
    Tolerance: the networks' float sums can differ in the last bit between batch sizes
    (rtol 1e-5); discrete actions, episodes and env states are equal exactly, continuous
    env states to 1e-5."""
    env = EnvConfig(height=8, width=8, max_steps=10, sensor_radius=2, action_mode=mode,
                    start_mode="random")
    cfg = Config(env=env, ppo=PPOConfig(hidden=16, conv_channels=(4,)))
    model = build_model(cfg, seed=0)
    e, steps = 12, fragment_steps(env.max_steps, num_groups)
    offsets = group_offsets(e, num_groups, env.max_steps)
    layout = config_map_layout(cfg)
    whole = RolloutWorker(env, np.arange(e), offsets, steps, seed=5, map_layout=layout)
    parts = [RolloutWorker(env, ids, offsets[ids], steps, seed=5, map_layout=layout)
             for ids in worker_env_ids(e, num_groups, num_workers)]
    assert whole.warmup(model) == sum(p.warmup(model) for p in parts)
    for _ in range(3):
        full = whole.collect(model)
        split = [p.collect(model) for p in parts]
        for name, value in vars(full.rollout).items():
            joined = np.concatenate([getattr(f.rollout, name) for f in split], axis=1)
            np.testing.assert_allclose(joined, value, rtol=1e-5, atol=1e-6, err_msg=name)
        if mode == "discrete":  # sampled decisions are identical, not merely close
            np.testing.assert_array_equal(full.rollout.actions,
                                          np.concatenate([f.rollout.actions for f in split], 1))
        merged = Episodes.merge([f.episodes for f in split])
        for name, value in vars(full.episodes).items():
            np.testing.assert_array_equal(getattr(merged, name), value, err_msg=name)
    state = concat_states([p.state_dict() for p in parts])
    reference = whole.state_dict()
    np.testing.assert_array_equal(state["policy_draws"], reference["policy_draws"])
    tol = 0.0 if mode == "discrete" else 1e-5  # continuous controls carry the rounding on
    for name, value in reference["env"].items():
        np.testing.assert_allclose(state["env"][name], value, rtol=tol, atol=tol, err_msg=name)


def test_worker_env_ids_cover_groups():
    assert [list(x) for x in worker_env_ids(6, 3, 3)] == [[0, 1], [2, 3], [4, 5]]
    assert [list(x) for x in worker_env_ids(6, 3, 6)] == [[0], [1], [2], [3], [4], [5]]
    assert [list(x) for x in worker_env_ids(7, 2, 4)] == [[0, 1], [2, 3], [4, 5], [6]]
    assert [list(x) for x in worker_env_ids(5, 2, 1)] == [[0, 1, 2, 3, 4]]
    with pytest.raises(ValueError, match="num_workers"):
        worker_env_ids(4, 2, 5)
