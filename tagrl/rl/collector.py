"""The trainer's source of fragments: one interface, an in-process and a Ray implementation.

The trainer (`tagrl.train.Trainer`) runs one loop -- collect, advantages, update, log,
checkpoint -- against a `Collector`. `InlineCollector` is one `RolloutWorker` over all E envs in
the trainer's process; the Ray service's `RayCollector` is a set of Ray actors, each a
`RolloutWorker` over some of the envs, whose fragments it concatenates along E. Both return the
same `Fragment` ([T, E, ...], envs in index order) and the same partition-free state
(per-env arrays over all E envs), so a checkpoint of one resumes under the other.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from tagrl.config import Config, ConfigError
from tagrl.errors import RunError
from tagrl.rl.models import ActorCritic, config_map_layout
from tagrl.rl.rollout import Fragment, RolloutWorker
from tagrl.rl.schedule import Schedule


class CollectorError(RunError):
    """Collection failed for good (a rollout worker kept dying); the last checkpoint stands."""


class Collector(Protocol):
    """Where fragments come from. `version` is the number of learner updates behind `model`."""

    buffer_bytes: int  # bytes of the [T, E, ...] rollout that the learner trains on

    def warmup(self, model: ActorCritic) -> int:
        """Bring every env to its time offset (Eq. 21); returns the env-steps taken."""
        ...

    def collect(self, model: ActorCritic, version: int, last: bool = False) -> Fragment:
        """The next [T, E, ...] fragment. Collected with `model` (sync) or, pipelined, with the
        weights of an earlier call (see `Fragment.policy_version`); `last` says no fragment
        follows, so none is started."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """What resumes collection exactly: per-env arrays over all E envs (and, pipelined,
        the weights of a fragment in flight)."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...

    def describe(self) -> dict[str, Any]:
        """backend, workers, mode for the summary."""
        ...

    def close(self) -> None: ...


class InlineCollector:
    """One `RolloutWorker` over all E envs in this process (`--backend inline`)."""

    def __init__(self, config: Config, schedule: Schedule, seed: int):
        self.worker = RolloutWorker(config.env, np.arange(schedule.num_envs), schedule.offsets,
                                    schedule.steps, seed=seed,
                                    map_layout=config_map_layout(config),
                                    tpm_dtype=config.train.tpm_dtype)
        self.buffer_bytes = self.worker.rollout.nbytes

    def warmup(self, model: ActorCritic) -> int:
        return self.worker.warmup(model)

    def collect(self, model: ActorCritic, version: int, last: bool = False) -> Fragment:
        return self.worker.collect(model, version)

    def state_dict(self) -> dict[str, Any]:
        return self.worker.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("pending") is not None:
            raise ConfigError("--backend: this checkpoint has a fragment in flight (ray.mode "
                              "overlap); resume it with --backend ray")
        self.worker.load_state_dict(state)

    def describe(self) -> dict[str, Any]:
        return {"backend": "inline", "workers": 1, "mode": "sync"}

    def close(self) -> None:
        pass


def concat_states(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Worker states of consecutive env ranges -> one state over all their envs (every leaf is
    a per-env array, joined along axis 0)."""
    first = parts[0]
    if isinstance(first, dict):
        return {k: concat_states([p[k] for p in parts]) for k in first}
    return np.concatenate([np.asarray(p) for p in parts])


def slice_state(state: dict[str, Any], lo: int, hi: int) -> dict[str, Any]:
    """The part of a state over all envs that belongs to envs lo..hi-1."""
    if isinstance(state, dict):
        return {k: slice_state(v, lo, hi) for k, v in state.items()}
    return np.asarray(state)[lo:hi]
