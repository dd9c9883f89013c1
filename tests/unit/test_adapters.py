"""The PettingZoo and RLlib adapters pass their frameworks' own API checks."""

from __future__ import annotations

import numpy as np
import pytest

from tagrl.env.pettingzoo import SearchParallelEnv

TINY = {"height": 9, "width": 7, "num_uavs": 2, "max_steps": 12, "sensor_radius": 2}


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_pettingzoo_parallel_api(mode):
    from pettingzoo.test import parallel_api_test

    parallel_api_test(SearchParallelEnv({**TINY, "action_mode": mode}), num_cycles=50)


def test_pettingzoo_seed_test():
    from pettingzoo.test import parallel_seed_test

    parallel_seed_test(lambda: SearchParallelEnv({**TINY, "start_mode": "random"}))


def test_pettingzoo_episode_contents():
    env = SearchParallelEnv(TINY)
    obs, _ = env.reset(seed=1)
    assert env.observation_space("uav_0").contains(obs["uav_0"])
    assert env.state_space.contains(env.state())
    total = 0.0
    for _ in range(TINY["max_steps"]):
        obs, rew, term, trunc, info = env.step({a: 0 for a in env.agents})
        total += rew["uav_0"]
        assert rew["uav_0"] == rew["uav_1"] >= 0
    assert all(term.values()) and not any(trunc.values()) and env.agents == []
    assert info["uav_0"]["episode_return"] == pytest.approx(total, rel=1e-5)
    assert info["uav_0"]["found_probability"] == pytest.approx(1 - np.exp(-total), rel=1e-5)
    assert obs["uav_0"]["vec"][-1] == 0.0  # final observation, not the reset one


def test_bad_env_config_names_the_key():
    with pytest.raises(ValueError, match=r"env\.hieght: unknown key"):
        SearchParallelEnv({"hieght": 3})


def test_rllib_multiagent_env_check():
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    from tagrl.env.rllib import SearchMultiAgentEnv

    env = SearchMultiAgentEnv(TINY)
    check_multiagent_environments(env)
    obs, _ = env.reset(seed=0)
    assert env.observation_spaces["uav_0"].contains(obs["uav_0"])
    for _ in range(TINY["max_steps"]):
        obs, _rew, term, trunc, _ = env.step({a: 1 for a in env.agents})
    assert term["__all__"] and not trunc["__all__"]
