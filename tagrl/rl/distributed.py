"""Data-parallel learners: which part of the batch a learner holds and the sums they share.

N learners each hold the env-steps of a contiguous range of the E envs (`Shard`) and compute
the update one learner would compute on the whole batch: the same minibatch order (a
permutation of all T*E rows, drawn from the same seed on every learner), each learner the
gradient of its rows of a minibatch weighted by their share of it, the gradients summed over
learners (`Reduce.sum`), and batch statistics (advantage and value normalisation, explained
variance) from summed moments. What differs from one learner is only the order of float
additions. `Reduce` is `torch.distributed` over a process group (gloo on the CPU, NCCL on GPUs),
set up by the learners themselves from a rendezvous address (`join`).
"""

from __future__ import annotations

import datetime
import time
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Shard:
    """A learner's rows of a [T, E] batch: envs lo..hi-1 of num_envs, all T steps, flattened
    [T, hi - lo] like `make_batch`."""

    num_envs: int
    lo: int
    hi: int

    @property
    def width(self) -> int:
        return self.hi - self.lo

    def local_rows(self, rows: torch.Tensor) -> torch.Tensor:
        """Global rows (t * E + e) -> the local rows (t * (hi - lo) + e - lo) of those that
        are this shard's, in their order."""
        env = rows % self.num_envs
        mine = rows[(env >= self.lo) & (env < self.hi)]
        return (mine // self.num_envs) * self.width + (mine % self.num_envs - self.lo)


class Reduce:
    """Sums over the learners of this process's group (`join`), with the seconds they took."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def sum(self, x: torch.Tensor) -> torch.Tensor:
        """x summed elementwise over the learners (in place; returned)."""
        t0 = time.perf_counter()
        dist.all_reduce(x, op=dist.ReduceOp.SUM)
        self.seconds += time.perf_counter() - t0
        return x


def join(address: str, rank: int, world: int, backend: str, timeout_s: float) -> Reduce:
    """Join the learners' process group at `address` (host:port of rank 0's store); every
    learner calls this, rank 0 first or not. A collective that waits longer than `timeout_s`
    for another learner fails instead of hanging."""
    dist.init_process_group(backend, init_method=f"tcp://{address}", rank=rank,
                            world_size=world, timeout=datetime.timedelta(seconds=timeout_s))
    return Reduce()


def leave() -> None:
    """Leave the process group (if this process joined one)."""
    if dist.is_initialized():
        dist.destroy_process_group()
