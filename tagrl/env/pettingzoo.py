"""PettingZoo `ParallelEnv` adapter (a thin layer over `SearchVecEnv` with E = 1).

Observations and the centralised state are `Dict(tpm=Box[H, W], vec=Box[D])`; every agent gets
the team reward r_t = -sum_u ln(1 - p_t^u). Episodes end terminated after `max_steps`.
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from tagrl.config import EnvConfig
from tagrl.env.single import SingleSearchEnv


def _dict_space(h: int, w: int, dim: int) -> spaces.Dict:
    return spaces.Dict(
        {
            "tpm": spaces.Box(0.0, 1.0, (h, w), np.float32),
            "vec": spaces.Box(-1.0, 1.0, (dim,), np.float32),
        }
    )


class SearchParallelEnv(ParallelEnv):
    """Multi-UAV target search, PettingZoo parallel API."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "tagrl_search_v0",
        "render_modes": [],
        "is_parallelizable": True,
    }

    def __init__(self, config: EnvConfig | dict[str, Any] | None = None):
        self._core = SingleSearchEnv(config)
        cfg = self._core.config
        self.possible_agents = list(self._core.agent_names)
        self.agents: list[str] = []
        self._obs_space = _dict_space(cfg.height, cfg.width, self._core.vec.agent_dim)
        self.state_space = _dict_space(cfg.height, cfg.width, self._core.vec.state_dim)
        self._action_spaces = {
            a: spaces.Box(-1.0, 1.0, (2,), np.float32) if self._core.continuous
            else spaces.Discrete(3)
            for a in self.possible_agents
        }

    @functools.cache  # noqa: B019 - PettingZoo asks for the same object
    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            for u, a in enumerate(self.possible_agents):
                self._action_spaces[a].seed(seed + 1 + u)
        obs = self._core.reset(seed=seed)
        self.agents = list(self.possible_agents)
        return self._observations(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        obs, reward, done, extra = self._core.step(actions)
        agents = self.agents
        observations = self._observations(obs)
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, done)
        truncations = dict.fromkeys(agents, False)
        infos = {a: dict(extra) for a in agents}
        if done:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def state(self) -> dict[str, np.ndarray]:
        tpm, vec = self._core.state()
        return {"tpm": tpm, "vec": vec}

    def _observations(self, obs) -> dict[str, dict[str, np.ndarray]]:
        out = {}
        for u, a in enumerate(self.possible_agents):
            tpm, vec = self._core.agent_obs(obs, u)
            out[a] = {"tpm": tpm, "vec": vec}
        return out


def parallel_env(config: EnvConfig | dict[str, Any] | None = None) -> SearchParallelEnv:
    """PettingZoo-style constructor."""
    return SearchParallelEnv(config)
