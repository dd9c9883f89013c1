"""The planner warm start (`warm_start.planner_episodes`): its demonstrations against a replay
of the planner with plain-loop returns, the cloning's fit, and the trainer's use of it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tagrl.baselines import PlannerPolicy
from tagrl.config import ConfigError
from tagrl.env import SearchVecEnv
from tagrl.rl.models import build_model
from tests.support.runs import inline_trainer
from tagrl.warm_start import behaviour_clone, planner_demonstrations
from tests.support.configs import tiny, tiny_config
from tests.support.runs import checkpoint_weights

# an odd grid; the envs start at random positions so that the episodes differ
SMALL = tiny("env.height=9", "env.width=11", "env.max_steps=12", "env.start_mode=random",
             "warm_start.planner_episodes=6")


def test_demonstrations_are_the_planners_episodes_with_their_returns(tmp_path):
    cfg = tiny_config(tmp_path, *SMALL)
    model = build_model(cfg, seed=0)
    batch = planner_demonstrations(cfg, model, seed=11)
    e, t_max, n = 6, cfg.env.max_steps, cfg.env.num_uavs
    assert batch.size == e * t_max and batch.actions.shape == (e * t_max, n)
    # the same planner on envs of the same seed, step by step
    env, planner = SearchVecEnv(cfg.env, num_envs=e, seed=11), PlannerPolicy(cfg.env, e)
    obs, rewards = env.reset(), []
    for t in range(t_max):
        actions = planner.act(obs)
        rows = slice(t * e, (t + 1) * e)  # batch rows are time-major: step t's e envs
        np.testing.assert_array_equal(batch.actions[rows].numpy(), actions)
        np.testing.assert_array_equal(batch.agent[rows].numpy(), obs.agent)
        np.testing.assert_array_equal(batch.state[rows].numpy(), obs.state)
        np.testing.assert_array_equal(batch.maps[rows],
                                      model.prepare_maps(torch.from_numpy(obs.tpm)))
        obs, reward, _, _ = env.step(actions)
        rewards.append(reward.astype(np.float64))
    gamma = cfg.ppo.gamma
    for env_i in range(e):  # the discounted reward-to-go by a plain loop
        for t in range(t_max):
            ref = sum(gamma ** (k - t) * rewards[k][env_i] for k in range(t, t_max))
            assert batch.returns[t * e + env_i].item() == pytest.approx(ref, rel=1e-5)


def test_cloning_fits_the_planners_actions_and_returns(tmp_path):
    sets = [*SMALL, "warm_start.planner_episodes=16", "warm_start.minibatch=32", "ppo.hidden=64",
            "warm_start.lr=0.003"]
    model = build_model(tiny_config(tmp_path, *sets), seed=0)
    batch = planner_demonstrations(tiny_config(tmp_path, *sets), model, seed=3)
    once = behaviour_clone(model, batch, tiny_config(tmp_path, *sets, "warm_start.epochs=1"),
                           seed=0)
    lines: list[str] = []
    more = behaviour_clone(model, batch, tiny_config(tmp_path, *sets, "warm_start.epochs=40"),
                           seed=0, say=lines.append)
    assert len(lines) == 41 and "the planner's action in" in lines[-1]
    assert more["nll"] < once["nll"] and more["value_loss"] < once["value_loss"]
    assert more["agreement"] > max(once["agreement"], 0.8)  # chance: 1/3
    # the value normaliser has taken in the returns (ValueNorm: debiased running moments)
    mean = model.value_norm.denormalize(torch.zeros(1)).item()
    assert mean == pytest.approx(batch.returns.mean().item(), rel=0.05)


def test_trainer_clones_first_and_counts_the_planners_steps(tmp_path, capsys):
    sets = [*SMALL, "train.total_env_steps=96"]
    summary = inline_trainer(tiny_config(tmp_path / "a", *sets)).run()
    assert summary["warm_start_env_steps"] == 6 * 12
    assert summary["env_steps"] == 96  # PPO's own, as without a warm start
    err = capsys.readouterr().err
    assert err.index("warm start: the planner flies 6 episodes") < err.index("warm-up:")
    # the same run again gives the same weights; without the warm start, others
    inline_trainer(tiny_config(tmp_path / "b", *sets)).run()
    cold = inline_trainer(tiny_config(tmp_path / "c", *sets, "warm_start.planner_episodes=0")).run()
    assert cold["warm_start_env_steps"] == 0
    weights = {k: checkpoint_weights(tmp_path / k) for k in "abc"}
    assert all(torch.equal(weights["a"][k], weights["b"][k]) for k in weights["a"])
    assert not all(torch.equal(weights["a"][k], weights["c"][k]) for k in weights["a"])


def test_bad_warm_start_settings_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"warm_start\.planner_episodes: must be in \[0, "):
        tiny_config(tmp_path, "warm_start.planner_episodes=-1")
    with pytest.raises(ConfigError, match=r"warm_start\.minibatch: must be >= 1"):
        tiny_config(tmp_path, "warm_start.minibatch=0")
