"""RolloutWorker: a `SearchVecEnv` plus the current policy -> `Rollout` fragments. No Ray.

A worker owns E envs with given time offsets: the local trainer gives one worker all E envs
with the offsets of Eq. 21; the Ray service gives each worker one time-offset group. `warmup`
runs the policy until every env sits at its offset; `collect` then fills T = ceil(t_max / G)
steps, marks the last step truncated (unless terminated) and bootstraps it from the critic.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from tagrl.config import EnvConfig
from tagrl.env import SearchObs, SearchVecEnv
from tagrl.rl.buffer import Rollout
from tagrl.rl.models import ActorCritic
from tagrl.rl.schedule import warmup_masks


@dataclass
class Timings:
    """Seconds per activity of training iterations, accumulated by whoever does it."""

    env: float = 0.0  # SearchVecEnv.step
    inference: float = 0.0  # policy and value forward passes during collection
    data: float = 0.0  # writing the rollout, bootstrapping
    batch: float = 0.0  # GAE and flattening into a Batch
    update: float = 0.0  # the learner's forward/backward passes and optimiser steps


class EpisodeStats:
    """Finished episodes: the most recent `window` returns and found-probabilities."""

    def __init__(self, window: int):
        self.returns: deque[float] = deque(maxlen=window)
        self.found: deque[float] = deque(maxlen=window)
        self.finished = 0

    def add(self, returns: np.ndarray, found: np.ndarray) -> None:
        self.returns.extend(returns.tolist())
        self.found.extend(found.tolist())
        self.finished += len(returns)

    def mean_return(self) -> float | None:
        return float(np.mean(self.returns)) if self.returns else None

    def mean_found(self) -> float | None:
        return float(np.mean(self.found)) if self.found else None


def as_tensors(model: ActorCritic, obs: SearchObs
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(prepared maps, agent, state) of an observation; agent and state are zero-copy views."""
    return (model.prepare_maps(torch.from_numpy(obs.tpm)), torch.from_numpy(obs.agent),
            torch.from_numpy(obs.state))


class RolloutWorker:
    """Steps E envs with a policy and writes fragments into its own preallocated `Rollout`."""

    def __init__(self, config: EnvConfig, offsets: np.ndarray, steps: int, seed: int,
                 tpm_dtype: str = "float32"):
        self.env = SearchVecEnv(config, num_envs=len(offsets), seed=seed)
        self.offsets = np.asarray(offsets)
        self.rollout = Rollout.allocate(config, len(offsets), steps, tpm_dtype)
        self.generator = torch.Generator().manual_seed(seed)
        self.episodes = EpisodeStats(window=len(offsets))
        self.obs: SearchObs | None = None

    def warmup(self, model: ActorCritic) -> int:
        """Reset, then run the policy until each env reaches its offset; returns env-steps."""
        self.obs = self.env.reset()
        steps = 0
        for mask in warmup_masks(self.offsets):
            maps, agent, _ = as_tensors(model, self.obs)
            actions, _ = model.act(maps, agent, self.generator)
            self.obs, _, terminated, info = self.env.step(actions.numpy(), active=mask)
            self._record(terminated, info)
            steps += int(mask.sum())
        return steps

    def collect(self, model: ActorCritic, timings: Timings | None = None) -> Rollout:
        """Fill the rollout with T steps from every env; returns it (valid until next call).

        Adds the seconds spent to `timings` if given."""
        if self.obs is None:
            raise RuntimeError("RolloutWorker.collect: call warmup() first")
        ro, tm = self.rollout, timings if timings is not None else Timings()
        for t in range(ro.steps):
            t0 = time.perf_counter()
            maps, agent, state = as_tensors(model, self.obs)
            actions, log_prob = model.act(maps, agent, self.generator)
            values = model.value(maps, state)
            t1 = time.perf_counter()
            ro.tpm[t] = self.obs.tpm
            ro.agent[t] = self.obs.agent
            ro.state[t] = self.obs.state
            ro.actions[t] = actions.numpy()
            ro.old_log_prob[t] = log_prob.numpy()
            ro.old_values[t] = values.numpy()
            t2 = time.perf_counter()
            self.obs, reward, terminated, info = self.env.step(ro.actions[t])
            t3 = time.perf_counter()
            ro.rewards[t] = reward
            ro.terminated[t] = terminated
            self._record(terminated, info)
            tm.inference += t1 - t0
            tm.data += (t2 - t1) + (time.perf_counter() - t3)
            tm.env += t3 - t2
        t0 = time.perf_counter()
        maps, _, state = as_tensors(model, self.obs)
        last_values = model.value(maps, state).numpy()
        t1 = time.perf_counter()
        ro.truncated[:-1] = False
        ro.truncated[-1] = ~ro.terminated[-1]
        ro.next_values[:-1] = ro.old_values[1:]
        ro.next_values[-1] = last_values
        ro.next_values[ro.terminated] = 0.0
        tm.inference += t1 - t0
        tm.data += time.perf_counter() - t1
        return ro

    def _record(self, terminated: np.ndarray, info) -> None:
        if terminated.any():
            self.episodes.add(info.episode_return[terminated],
                              info.found_probability[terminated])

    def state_dict(self) -> dict:
        """Everything needed to continue exactly: env state, sampler RNG, episode window."""
        return {
            "env": self.env.state_dict(),
            "generator": self.generator.get_state(),
            "episodes": {"returns": list(self.episodes.returns),
                         "found": list(self.episodes.found),
                         "finished": self.episodes.finished},
        }

    def load_state_dict(self, state: dict) -> None:
        self.env.load_state_dict(state["env"])
        self.obs = self.env.obs
        self.generator.set_state(state["generator"])
        ep = state["episodes"]
        self.episodes.returns.clear()
        self.episodes.returns.extend(ep["returns"])
        self.episodes.found.clear()
        self.episodes.found.extend(ep["found"])
        self.episodes.finished = ep["finished"]


class ModelPolicy:
    """A trained `ActorCritic` as a `tagrl.baselines.Policy` (for `evaluate`)."""

    def __init__(self, model: ActorCritic, seed: int = 0, greedy: bool = False):
        self.model, self.greedy = model, greedy
        self.generator = torch.Generator().manual_seed(seed)

    def act(self, obs: SearchObs) -> np.ndarray:
        maps, agent, _ = as_tensors(self.model, obs)
        return self.model.act(maps, agent, self.generator, greedy=self.greedy)[0].numpy()

    def episode_end(self, done: np.ndarray) -> None:
        pass
