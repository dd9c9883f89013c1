"""One env seen per agent: the shared core of the PettingZoo and RLlib adapters.

Wraps a `SearchVecEnv` with E = 1 and translates between per-agent dicts and the env's arrays.
Framework-free: the adapters add only their frameworks' spaces and signatures.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tagrl.config import EnvConfig, env_config_from_dict
from tagrl.env.search import SearchObs, SearchVecEnv


def as_env_config(config: EnvConfig | dict[str, Any] | None) -> EnvConfig:
    """Accept an `EnvConfig` or a plain mapping of its fields (validated, unknown keys named)."""
    if isinstance(config, EnvConfig):
        config.validate()
        return config
    return env_config_from_dict(dict(config or {}))


class SingleSearchEnv:
    """A single search env addressed by agent names `uav_0 .. uav_{N-1}`."""

    def __init__(self, config: EnvConfig | dict[str, Any] | None = None):
        self.config = as_env_config(config)
        self.vec = SearchVecEnv(self.config, num_envs=1)
        self.agent_names = [f"uav_{i}" for i in range(self.config.num_uavs)]
        self.continuous = self.vec.continuous
        self._actions = (
            np.zeros((1, self.config.num_uavs, 2), np.float32)
            if self.continuous
            else np.zeros((1, self.config.num_uavs), np.int64)
        )
        self._last: SearchObs = self.vec.obs

    def reset(self, seed: int | None = None) -> SearchObs:
        self._last = self.vec.reset(seed=seed)
        return self._last

    def step(self, actions: dict[str, Any]) -> tuple[SearchObs, float, bool, dict[str, Any]]:
        """Per-agent actions -> (obs of env 0, team reward, terminated, info)."""
        missing = [a for a in self.agent_names if a not in actions]
        if missing:
            raise ValueError(f"actions: missing an action for {', '.join(missing)}")
        for u, name in enumerate(self.agent_names):
            self._actions[0, u] = actions[name]
        obs, reward, terminated, info = self.vec.step(self._actions)
        done = bool(terminated[0])
        extra = {
            "detection_p": float(info.detection_p[0].sum()),
            "found_probability": float(self.vec.running_found_probability()[0]),
        }
        if done:
            obs = info.final_obs
            extra["episode_return"] = float(info.episode_return[0])
            extra["found_probability"] = float(info.found_probability[0])
            if self.config.true_target:
                extra["target_found"] = bool(info.target_found[0])
                extra["time_to_find"] = int(info.time_to_find[0])
        self._last = obs
        return obs, float(reward[0]), done, extra

    def agent_obs(self, obs: SearchObs, u: int) -> tuple[np.ndarray, np.ndarray]:
        """Copies of (tpm[H, W], agent_vec[Da]) of agent u in env 0."""
        return obs.tpm[0].copy(), obs.agent[0, u].copy()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of (tpm[H, W], state_vec[Ds]) of the last observation."""
        return self._last.tpm[0].copy(), self._last.state[0].copy()
