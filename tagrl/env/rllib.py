"""RLlib `MultiAgentEnv` adapter (new API stack), a thin layer over `SearchVecEnv` with E = 1.

Use as `PPOConfig().environment(SearchMultiAgentEnv, env_config={...EnvConfig fields...})`.
RLlib's default models are MLPs over a flat vector, so an observation is
concat(tpm.ravel(), agent_vec) in one `Box`. Every agent gets the team reward.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from ray.rllib.env.multi_agent_env import MultiAgentEnv

from tagrl.env.single import SingleSearchEnv


class SearchMultiAgentEnv(MultiAgentEnv):
    """Multi-UAV target search for RLlib; `config` holds `EnvConfig` fields."""

    def __init__(self, config: dict[str, Any] | None = None):
        super().__init__()
        self._core = SingleSearchEnv(config)
        cfg = self._core.config
        self.possible_agents = list(self._core.agent_names)
        self.agents = list(self.possible_agents)
        obs_dim = cfg.height * cfg.width + self._core.vec.agent_dim
        obs_space = spaces.Box(-1.0, 1.0, (obs_dim,), np.float32)
        act_space = (
            spaces.Box(-1.0, 1.0, (2,), np.float32) if self._core.continuous else spaces.Discrete(3)
        )
        self.observation_spaces = dict.fromkeys(self.possible_agents, obs_space)
        self.action_spaces = dict.fromkeys(self.possible_agents, act_space)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs = self._core.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return self._observations(obs), {a: {} for a in self.agents}

    def step(self, action_dict: dict[str, Any]):
        obs, reward, done, extra = self._core.step(action_dict)
        agents = self.agents
        rewards = dict.fromkeys(agents, reward)
        terminateds = {**dict.fromkeys(agents, done), "__all__": done}
        truncateds = {**dict.fromkeys(agents, False), "__all__": False}
        infos = {a: dict(extra) for a in agents}
        observations = self._observations(obs)
        if done:
            self.agents = []
        return observations, rewards, terminateds, truncateds, infos

    def _observations(self, obs) -> dict[str, np.ndarray]:
        tpm = obs.tpm[0].ravel()
        return {
            a: np.concatenate([tpm, obs.agent[0, u]]) for u, a in enumerate(self.possible_agents)
        }
