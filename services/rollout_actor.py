"""RolloutActor: a Ray actor around one `tagrl.rl.rollout.RolloutWorker`.

Actor w steps a contiguous range of the E envs (by default one time-offset group) with its own
copy of the policy. Weights arrive as an object ref to a dict of numpy arrays, put once per
policy version by the learner and read zero-copy from the node's object store; they are loaded
only when the version changes. An actor on the learner's node writes its fragments into the
learner's buffers in shared memory (`services.shared_rollouts`) and returns only what ended and
what it cost; elsewhere a returned `Fragment` is copied once into the object store, and the
learner reads its arrays zero-copy.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Any

import numba
import numpy as np
import ray
import torch

from services.shared_rollouts import SharedSpec, map_rollouts
from tagrl.config import config_from_dict
from tagrl.rl.models import build_model, config_map_layout
from tagrl.rl.rollout import Fragment, RolloutWorker

Weights = dict[str, np.ndarray]


def model_weights(model: torch.nn.Module) -> Weights:
    """A model's state_dict as numpy arrays (what travels through the object store)."""
    return {k: v.detach().cpu().numpy().copy() for k, v in model.state_dict().items()}


@ray.remote
class RolloutActor:
    """One rollout worker in its own process. `snapshot` (pipelined mode) keeps the state at the
    start of each fragment, so that a checkpoint taken while one is in flight can redo it."""

    def __init__(self, config: dict[str, Any], worker: int, env_ids: np.ndarray,
                 offsets: np.ndarray, steps: int, seed: int, threads: int, snapshot: bool,
                 shared: SharedSpec | None = None):
        torch.set_num_threads(threads)
        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        cfg = config_from_dict(config)
        self.model = build_model(cfg, seed=0)  # weights arrive with every call
        self.worker = RolloutWorker(cfg.env, env_ids, offsets, steps, seed=seed,
                                    map_layout=config_map_layout(cfg),
                                    tpm_dtype=cfg.train.tpm_dtype, worker=worker)
        self.version = -1
        self.snapshot = snapshot
        self.start_state: dict[str, Any] | None = None
        # the learner's buffers, [T, E_w, ...] views of this actor's envs, if on its node
        self.slots = None
        if shared is not None and shared.node_id == ray.get_runtime_context().get_node_id():
            lo, hi = int(env_ids[0]), int(env_ids[-1]) + 1
            self.slots = [r.envs(lo, hi) for r in map_rollouts(cfg, shared)]

    def _load(self, weights: Weights, version: int) -> None:
        if version != self.version:
            self.model.load_state_dict({k: torch.tensor(v) for k, v in weights.items()})
            self.version = version

    def warmup(self, weights: Weights, version: int) -> int:
        self._load(weights, version)
        return self.worker.warmup(self.model)

    def collect(self, weights: Weights, version: int, slot: int = 0) -> Fragment:
        """The next fragment; with the learner's buffers mapped, written into buffer `slot`
        and returned without its rollout."""
        self._load(weights, version)
        if self.snapshot:
            self.start_state = self.worker.state_dict()
        if self.slots is None:
            return self.worker.collect(self.model, version)
        fragment = self.worker.collect(self.model, version, into=self.slots[slot])
        return dataclasses.replace(fragment, rollout=None)

    @ray.method(num_returns=2)
    def collect_apart(self, weights: Weights, version: int) -> tuple[Fragment, Any]:
        """The next fragment, its rollout as a second object: for a learner other than the
        caller, which gets only the rollout's ref."""
        fragment = self.collect(weights, version)
        return dataclasses.replace(fragment, rollout=None), fragment.rollout

    def state_dict(self, at_fragment_start: bool = False) -> dict[str, Any]:
        """The worker's state now, or at the start of the last fragment."""
        if at_fragment_start:
            if self.start_state is None:
                raise RuntimeError("RolloutActor.state_dict: no fragment started")
            return self.start_state
        return self.worker.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.worker.load_state_dict(state)

    def where(self) -> dict[str, Any]:
        """Node id and process id (placement checks, fault injection)."""
        return {"node_id": ray.get_runtime_context().get_node_id(), "pid": os.getpid()}
