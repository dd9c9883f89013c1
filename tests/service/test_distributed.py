"""Data-parallel learners (tagrl.rl.distributed) compute one learner's update: N processes over
gloo on 127.0.0.1, each holding some envs' rows, against one learner on the whole batch."""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
from pathlib import Path

import pytest
import torch

from tagrl.rl.distributed import Shard, join, leave
from tagrl.rl.mappo import Learner, NonFiniteError
from tagrl.rl.models import ActorCritic
from tests.support.net import free_port
from tests.support.batches import CFG, SPEC, random_batch

T, E = 4, 7  # a [T, E] batch of 28 rows; minibatches of 9 cross the shards unevenly
SHARDS = [(0, 2), (2, 7)]
UPDATES = 3
# float32 sums in another order: after 3 updates (36 Adam steps) the weights differ by 3e-8
WEIGHT_ATOL = 1e-5
CFG3 = dataclasses.replace(CFG, num_minibatches=3)


def batches(poison: int | None = None) -> list:
    out = [random_batch(b=T * E, seed=k) for k in range(UPDATES)]
    if poison is not None:  # a NaN in env `poison`'s rows of the second batch
        out[1].advantages[poison] = float("nan")
    return out


def rows_of(lo: int, hi: int) -> torch.Tensor:
    return torch.tensor([t * E + e for t in range(T) for e in range(lo, hi)])


def run_learner(batch_list, shard=None, reduce=None) -> tuple[dict, list]:
    torch.manual_seed(0)
    model = ActorCritic(SPEC, CFG3)
    learner = Learner(model, CFG3, seed=0, shard=shard, reduce=reduce)
    stats = []
    for batch in batch_list:
        if shard is not None:
            batch = batch.select(rows_of(shard.lo, shard.hi))
        try:
            stats.append(learner.update(batch))
        except NonFiniteError as exc:
            stats.append(str(exc))
    return model.state_dict(), stats


def rank_main(rank: int, port: int, poison: int | None, out: str) -> None:
    torch.set_num_threads(1)
    reduce = join(f"127.0.0.1:{port}", rank, len(SHARDS), "gloo", timeout_s=60)
    try:
        state = run_learner(batches(poison), Shard(E, *SHARDS[rank]), reduce)
        torch.save((*state, reduce.seconds), out)
    finally:
        leave()


def run_group(tmp_path: Path, poison: int | None = None) -> list[tuple]:
    ctx = mp.get_context("spawn")
    port = free_port()
    paths = [str(tmp_path / f"rank{r}.pt") for r in range(len(SHARDS))]
    procs = [ctx.Process(target=rank_main, args=(r, port, poison, paths[r]))
             for r in range(len(SHARDS))]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        if p.is_alive():
            p.kill()
    assert [p.exitcode for p in procs] == [0] * len(procs)
    return [torch.load(p, weights_only=False) for p in paths]


def test_shard_maps_global_rows_to_its_own():
    shard = Shard(E, 2, 7)
    rows = torch.tensor([0, 9, 3, 27, 8, 14])  # (t, e): (0,0) (1,2) (0,3) (3,6) (1,1) (2,0)
    assert shard.local_rows(rows).tolist() == [5, 1, 19]  # (1,2) (0,3) (3,6) at width 5


def test_two_learners_compute_one_learners_updates(tmp_path):
    weights, stats = run_learner(batches())
    for rank_weights, rank_stats, seconds in run_group(tmp_path):
        for k, v in weights.items():
            torch.testing.assert_close(rank_weights[k], v, rtol=0, atol=WEIGHT_ATOL)
        for one, many in zip(stats, rank_stats, strict=True):
            assert many == pytest.approx(one, rel=1e-4, abs=1e-6)
        assert seconds > 0


def test_a_non_finite_batch_on_one_learner_skips_the_update_on_all(tmp_path):
    weights, stats = run_learner(batches(poison=0))
    assert isinstance(stats[1], str)
    (w0, s0, _), (w1, s1, _) = run_group(tmp_path, poison=0)  # env 0 is rank 0's
    assert "advantages" in s0[1] and "another learner" in s1[1]
    for k, v in weights.items():
        torch.testing.assert_close(w0[k], v, rtol=0, atol=WEIGHT_ATOL)
        torch.testing.assert_close(w1[k], w0[k], rtol=0, atol=0)
