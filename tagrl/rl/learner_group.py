"""The learners of a run, as one group with one `update`: rank 0 in this process and, with
data-parallel learners (`ray.num_learners` N > 1), ranks 1..N-1 wherever a transport runs
them (`Peers`: the Ray service's learner actors).

    group = LearnerGroup(model, ppo, seed, peers=None)
    result = group.update(fragment)   # an `Update`: the stats, or why it was skipped

Every rank makes the same step on its rows (`learn`): advantages and the batch
(`make_batch`), then `Learner.update`; an update with NaN/inf is dropped and the learner keeps
its weights and optimiser state (the check is all-reduced, so all ranks drop it together).
Rank 0's weights are the run's: the rollout workers act with them and the checkpoint stores
them; `load` gives the others rank 0's state (at the start and on resume, with any N).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import torch

from tagrl.config import PPOConfig
from tagrl.rl.buffer import Rollout
from tagrl.rl.distributed import Reduce, Shard
from tagrl.rl.mappo import Learner, NonFiniteError, make_batch
from tagrl.rl.rollout import Fragment


@dataclass(frozen=True)
class Update:
    """What one learner's update made of its rows."""

    stats: dict[str, float]  # the loss terms and diagnostics; {} when skipped
    skipped: str | None  # why it was dropped (a non-finite value), None when it was made
    batch_s: float  # advantages and the batch
    update_s: float  # the update itself (the gradients' all-reduce included)
    reports: tuple[dict[str, Any], ...] = field(default=())  # the other ranks' (rank, busy_s...)


def learn(learner: Learner, rollout: Rollout, ppo: PPOConfig) -> Update:
    """One rank's step on its rollout[T, E_rank]: GAE and the batch, then the update, or its
    skip on a non-finite value (the learner's state kept)."""
    t0 = time.perf_counter()
    batch = make_batch(rollout, ppo.gamma, ppo.lam)
    t1 = time.perf_counter()
    try:
        stats, skipped = learner.update(batch), None
    except NonFiniteError as exc:
        stats, skipped = {}, str(exc)
    return Update(stats, skipped, t1 - t0, time.perf_counter() - t1)


class Peers(Protocol):
    """Ranks 1..N-1 of a group, run by a transport (the Ray service's `RayPeers`)."""

    size: int  # N, rank 0 included
    shard: Shard  # rank 0's rows of the batch
    reduce: Reduce  # the sums rank 0 shares with them

    def load(self, learner: Learner) -> None:
        """Give every peer rank 0's weights and optimiser state."""
        ...

    def start(self, fragment: Fragment) -> Any:
        """Begin the peers' updates on their parts of `fragment`; a handle for `finish`."""
        ...

    def finish(self, pending: Any, failure: BaseException | None = None
               ) -> tuple[dict[str, Any], ...]:
        """The peers' reports of the update begun by `start`; with the `failure` rank 0's
        update raised (a collective that failed), a RunError naming what was lost."""
        ...


class LearnerGroup:
    """Every learner of a run: rank 0 (`learner`, updating `model`) here, the others `peers`
    (None: a group of one)."""

    def __init__(self, model: torch.nn.Module, ppo: PPOConfig, seed: int,
                 peers: Peers | None = None):
        self.ppo, self.peers = ppo, peers
        self.size = 1 if peers is None else peers.size
        self.learner = Learner(model, ppo, seed=seed,
                               shard=None if peers is None else peers.shard,
                               reduce=None if peers is None else peers.reduce)

    def load(self) -> None:
        """Rank 0's weights and optimiser state to every other rank."""
        if self.peers is not None:
            self.peers.load(self.learner)

    def update(self, fragment: Fragment) -> Update:
        """One update of the group on `fragment` (rank 0's rollout here, the others' parts
        handed on by reference): the same step on every rank."""
        if self.peers is None:
            return learn(self.learner, fragment.rollout, self.ppo)
        pending = self.peers.start(fragment)
        try:
            result = learn(self.learner, fragment.rollout, self.ppo)
        except RuntimeError as exc:  # a collective failed: a peer is gone or stuck
            self.peers.finish(pending, exc)
            raise
        t0 = time.perf_counter()
        others = self.peers.finish(pending)
        return Update(result.stats, result.skipped, result.batch_s,
                      result.update_s + time.perf_counter() - t0, others)

