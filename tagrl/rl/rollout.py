"""RolloutWorker: a `SearchVecEnv` plus the current policy -> `Fragment`s. No Ray.

A worker owns some of the E envs, named by their global indices, with their time offsets: the
local trainer gives one worker all E envs with the offsets of Eq. 21; the Ray service gives each
worker one time-offset group (or a slice of one). `warmup` runs the policy until every env sits
at its offset; `collect` then fills T = ceil(t_max / G) steps, marks the last step truncated
(unless terminated) and bootstraps it from the critic. All randomness is drawn from per-env
streams (`tagrl.random_streams`), so the fragments of a split run concatenate to those of one
worker over all envs.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np
import torch

from tagrl.config import EnvConfig
from tagrl.env import SearchObs, SearchVecEnv
from tagrl.random_streams import EnvStreams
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
    allreduce: float = 0.0  # of `update`: data-parallel learners' all-reduces (ray.num_learners)
    wait: float = 0.0  # the learner idle, waiting for fragments (Ray backend)
    transfer: float = 0.0  # fragments from the object store into the learner's buffer
    broadcast: float = 0.0  # weights into the object store, once per policy version

    def add(self, other: Timings) -> None:
        for f in dataclasses.fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


@dataclass(frozen=True)
class Episodes:
    """Episodes that ended during one collection, in (step, env) order."""

    step: np.ndarray  # [K] int64: fragment step at whose end the episode terminated
    env_id: np.ndarray  # [K] int64: global env index
    ret: np.ndarray  # [K] float64: episode return R
    found: np.ndarray  # [K] float64: 1 - exp(-R), the paper's found-probability

    @classmethod
    def from_steps(cls, steps: list[tuple[np.ndarray, ...]]) -> Episodes:
        """From (step, env_id, ret, found) arrays of consecutive steps."""
        if not steps:
            return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0))
        return cls(*(np.concatenate(column) for column in zip(*steps, strict=True)))

    @classmethod
    def merge(cls, parts: list[Episodes]) -> Episodes:
        """One record of several workers' episodes, in the (step, env) order of one worker."""
        cat = [np.concatenate([getattr(p, f.name) for p in parts])
               for f in dataclasses.fields(cls)]
        order = np.lexsort((cat[1], cat[0]))
        return cls(*(a[order] for a in cat))


def rss_bytes() -> int:
    """Resident set size of this process now (Linux /proc; 0 where there is none)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:
        return 0


@dataclass(frozen=True)
class WorkerStats:
    """What one rollout worker's part of a fragment cost it (for metrics)."""

    worker: int  # the worker's index in its collector
    env_lo: int  # its envs are env_lo .. env_hi - 1
    env_hi: int
    busy_s: float  # seconds collecting this fragment
    idle_s: float  # seconds between the end of its previous collection and this one
    rss_bytes: int  # its process's resident set size after collecting


@dataclass(frozen=True)
class Fragment:
    """One collection: T steps of a worker's envs, what ended in them, who acted, what it cost."""

    rollout: Rollout | None  # [T, E_w, ...]; None: written in place into its reader's buffer
    episodes: Episodes
    policy_version: int  # the learner update whose weights acted (0: the initial weights)
    timings: Timings = field(default_factory=Timings)
    workers: tuple[WorkerStats, ...] = ()  # one per worker that collected it
    restarted: tuple[int, ...] = ()  # workers that failed and were restarted for it
    rewarm_env_steps: int = 0  # env-steps the restarted workers took to warm up again
    # Data-parallel learners: per learner after the first, its workers' parts (opaque handles,
    # Ray object refs of their rollouts), which this fragment's `rollout` does not hold.
    peer_parts: tuple[tuple[object, ...], ...] = ()


class EpisodeStats:
    """Finished episodes: the most recent `window` returns and found-probabilities."""

    def __init__(self, window: int):
        self.returns: deque[float] = deque(maxlen=window)
        self.found: deque[float] = deque(maxlen=window)
        self.finished = 0

    def add(self, episodes: Episodes) -> None:
        self.returns.extend(episodes.ret.tolist())
        self.found.extend(episodes.found.tolist())
        self.finished += len(episodes.ret)

    def mean_return(self) -> float | None:
        return float(np.mean(self.returns)) if self.returns else None

    def mean_found(self) -> float | None:
        return float(np.mean(self.found)) if self.found else None

    def state_dict(self) -> dict:
        return {"returns": list(self.returns), "found": list(self.found),
                "finished": self.finished}

    def load_state_dict(self, state: dict) -> None:
        self.returns.clear()
        self.returns.extend(state["returns"])
        self.found.clear()
        self.found.extend(state["found"])
        self.finished = state["finished"]


def as_tensors(model: ActorCritic, obs: SearchObs
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(prepared maps, agent, state) of an observation; agent and state are zero-copy views."""
    return (model.prepare_maps(torch.from_numpy(obs.tpm)), torch.from_numpy(obs.agent),
            torch.from_numpy(obs.state))


class PolicySampler:
    """Samples a model's actions for E envs from their per-env "policy" streams."""

    def __init__(self, seed: int, env_ids: np.ndarray):
        self.streams = EnvStreams(seed, "policy", env_ids)

    def act(self, model: ActorCritic, obs: SearchObs, advance: np.ndarray | None = None
            ) -> tuple[torch.Tensor, torch.Tensor]:
        """(actions, log_prob); the streams of envs in `advance` (default all) move on."""
        maps, agent, _ = as_tensors(model, obs)
        return model.act(maps, agent, self._uniforms(model, agent, advance))

    def act_value(self, model: ActorCritic, obs: SearchObs
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """(actions, log_prob, denormalised values, prepared maps) of every env."""
        maps, agent, state = as_tensors(model, obs)
        uniform = self._uniforms(model, agent, None)
        return (*model.act_value(maps, agent, state, uniform), maps)

    def _uniforms(self, model: ActorCritic, agent: torch.Tensor, advance: np.ndarray | None
                  ) -> torch.Tensor:
        e, n = agent.shape[:2]
        u = self.streams.draw(n * model.noise_width, advance, np.float32)
        return torch.from_numpy(u).view(e, n, -1)


class RolloutWorker:
    """Steps some envs with a policy and writes fragments into its own preallocated `Rollout`.

    env_ids int[E_w]: the envs' global indices (their random streams); offsets int[E_w]: their
    time offsets after warm-up; map_layout: the networks' (`tagrl.rl.models.map_layout`).
    """

    def __init__(self, config: EnvConfig, env_ids: np.ndarray, offsets: np.ndarray, steps: int,
                 seed: int, map_layout: tuple[int, int, int], tpm_dtype: str = "float32",
                 worker: int = 0):
        self.env_ids = np.asarray(env_ids, np.int64)
        self.offsets = np.asarray(offsets)
        if self.offsets.shape != self.env_ids.shape:
            raise ValueError(f"RolloutWorker: {len(self.offsets)} offsets for "
                             f"{len(self.env_ids)} envs")
        self.env = SearchVecEnv(config, num_envs=len(self.env_ids), seed=seed,
                                env_ids=self.env_ids)
        self.sampler = PolicySampler(seed, self.env_ids)
        self.rollout = Rollout.allocate(config, len(self.env_ids), steps, map_layout, tpm_dtype)
        self.obs: SearchObs | None = None
        self.worker = worker
        self._idle_since = time.perf_counter()

    def warmup(self, model: ActorCritic) -> int:
        """Reset, then run the policy until each env reaches its offset; returns env-steps.

        Offsets are below t_max, so no episode ends during a warm-up."""
        self.obs = self.env.reset()
        steps = 0
        for mask in warmup_masks(self.offsets):
            actions, _ = self.sampler.act(model, self.obs, advance=mask)
            self.obs, _, _, _ = self.env.step(actions.numpy(), active=mask)
            steps += int(mask.sum())
        self._idle_since = time.perf_counter()
        return steps

    def collect(self, model: ActorCritic, policy_version: int = 0,
                into: Rollout | None = None) -> Fragment:
        """Fill the rollout (or `into`, [T, E_w, ...] views of a buffer its reader owns) with T
        steps from every env; its arrays are valid until the next call (copy what you keep)."""
        if self.obs is None:
            raise RuntimeError("RolloutWorker.collect: call warmup() or load_state_dict() first")
        ro, tm = (self.rollout if into is None else into), Timings()
        start = time.perf_counter()
        ended: list[tuple[np.ndarray, ...]] = []
        for t in range(ro.steps):
            t0 = time.perf_counter()
            actions, log_prob, values, maps = self.sampler.act_value(model, self.obs)
            t1 = time.perf_counter()
            ro.maps[t] = maps.numpy()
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
            if terminated.any():
                ended.append((np.full(int(terminated.sum()), t), self.env_ids[terminated],
                              info.episode_return[terminated],
                              info.found_probability[terminated]))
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
        episodes = Episodes.from_steps(ended)
        tm.inference += t1 - t0
        tm.data += time.perf_counter() - t1
        end = time.perf_counter()
        stats = WorkerStats(self.worker, int(self.env_ids[0]), int(self.env_ids[-1]) + 1,
                            end - start, start - self._idle_since, rss_bytes())
        self._idle_since = end
        return Fragment(ro, episodes, policy_version, tm, (stats,))

    def state_dict(self) -> dict:
        """Everything needed to continue exactly, as per-env arrays [E_w, ...]: the env state
        and the policy streams' counters."""
        return {"env": self.env.state_dict(),
                "policy_draws": self.sampler.streams.counters.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.env.load_state_dict(state["env"])
        self.obs = self.env.obs
        self.sampler.streams.counters[...] = np.asarray(state["policy_draws"])


class ModelPolicy:
    """A trained `ActorCritic` as a `tagrl.baselines.Policy` (for `evaluate`)."""

    def __init__(self, model: ActorCritic, seed: int = 0, greedy: bool = False):
        self.model, self.greedy, self.seed = model, greedy, seed
        self.sampler: PolicySampler | None = None

    def act(self, obs: SearchObs) -> np.ndarray:
        if self.greedy:
            maps, agent, _ = as_tensors(self.model, obs)
            return self.model.act(maps, agent, None)[0].numpy()
        if self.sampler is None:
            self.sampler = PolicySampler(self.seed, np.arange(len(obs.tpm)))
        return self.sampler.act(self.model, obs)[0].numpy()

    def episode_end(self, done: np.ndarray) -> None:
        pass
