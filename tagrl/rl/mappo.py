"""MAPPO: the clipped PPO loss and the learner's update (math only; no process, no I/O).

Data path: `Rollout` -> `compute_gae` -> `make_batch` (flattened `[B = T*E, ...]` tensors) ->
`Learner.update` (epochs x minibatches of `mappo_loss`). The critic is centralised over the
env's state, so values and advantages are per env-step and shared by its N agents.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import torch

from tagrl.config import PPOConfig
from tagrl.rl.adam import FusedAdam
from tagrl.rl.buffer import Rollout
from tagrl.rl.distributed import Reduce, Shard
from tagrl.rl.gae import compute_gae
from tagrl.rl.models import ActorCritic


class NonFiniteError(ArithmeticError):
    """An update met NaN or infinity; the learner's state is as it was before it."""


# the loss terms an update reports (means over its minibatches)
LOSS_TERMS = ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac")


def chunk_rows(map_size: int, chunk_mib: int, rows: int) -> int:
    """Env-steps that one forward/backward pass takes at most: as many as fill `chunk_mib`
    MiB with float32 maps of `map_size` cells (what the encoders compute in), at least 1;
    all `rows` when `chunk_mib` is 0."""
    if chunk_mib == 0:
        return max(1, rows)
    return max(1, chunk_mib * 2**20 // (4 * map_size))


@dataclass(frozen=True)
class Batch:
    """A rollout flattened over T*E env-steps, with its advantage estimates."""

    maps: torch.Tensor  # [B, *config_map_layout] float32 | float16: prepared TPMs
    agent: torch.Tensor  # [B, N, Da]
    state: torch.Tensor  # [B, Ds]
    actions: torch.Tensor  # [B, N] int64 | [B, N, 2] float32
    old_log_prob: torch.Tensor  # [B, N]
    old_values: torch.Tensor  # [B] denormalised
    advantages: torch.Tensor  # [B]
    returns: torch.Tensor  # [B] lambda-returns, denormalised (the critic's target)
    # [B, *pooled_layout] float32: `maps` as the encoders read them, where the maps keep the
    # cells a local view crops and the encoders pool them (`with_pooled_maps`), else None
    pooled: torch.Tensor | None = None

    @property
    def size(self) -> int:
        return self.old_values.shape[0]

    def _fields(self) -> Iterator[torch.Tensor | None]:
        return (getattr(self, f) for f in self.__dataclass_fields__)

    def select(self, idx: torch.Tensor) -> Batch:
        return Batch(*(None if x is None else x[idx] for x in self._fields()))

    def chunk_rows(self, chunk_mib: int) -> int:
        """`chunk_rows` of this batch's maps: env-steps per chunk of an update."""
        return chunk_rows(self.maps[0].numel(), chunk_mib, self.size)

    def to(self, device: torch.device) -> Batch:
        """The batch on `device` (itself where it already is)."""
        return Batch(*(None if x is None else x.to(device) for x in self._fields()))

    def with_pooled_maps(self, model: ActorCritic, rows: int) -> Batch:
        """The batch with `pooled` computed, `rows` env-steps at a time, where its maps keep
        cells that `model`'s encoders pool: once for all the epochs that read them (pooling
        is a memory-bound pass that costs about what the GEMMs it shrinks save); itself where
        the maps are the encoders' input already."""
        enc = model.actor.encoder
        if self.pooled is not None or self.maps.shape[-1] == enc.pooled_layout[2]:
            return self  # map_pool 1 included: its pooled layout is the cells'
        pooled = torch.cat([enc.pooled(part) for part in self.maps.split(rows)])
        return dataclasses.replace(self, pooled=pooled)


def _non_finite_fields(batch: Batch, rows: int) -> list[str]:
    """The floating-point fields of `batch` that hold NaN or infinity, `rows` env-steps at a
    time. A NaN or infinity anywhere makes a sum non-finite, so a finite sum clears a part
    with no temporaries (`isfinite` of a whole map field made temporaries larger than the
    buffer, and took 20x longer); a non-finite sum (maybe only an overflow) is confirmed
    element by element."""
    def finite(part: torch.Tensor) -> bool:
        return bool(torch.isfinite(part.sum())) or bool(torch.isfinite(part).all())

    fields = {f: getattr(batch, f) for f in batch.__dataclass_fields__}
    return [f for f, x in fields.items() if x is not None and x.is_floating_point()
            and not all(finite(part) for part in x.split(rows))]


def make_batch(rollout: Rollout, gamma: float, lam: float) -> Batch:
    """GAE over the fragment, then flatten [T, E, ...] -> [T*E, ...] (views where possible)."""
    advantages, returns = compute_gae(rollout.rewards, rollout.old_values, rollout.next_values,
                                      rollout.terminated, rollout.truncated, gamma, lam)

    def flat(a: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(a.reshape(-1, *a.shape[2:]))

    return Batch(
        maps=flat(rollout.maps), agent=flat(rollout.agent), state=flat(rollout.state),
        actions=flat(rollout.actions), old_log_prob=flat(rollout.old_log_prob),
        old_values=flat(rollout.old_values), advantages=flat(advantages),
        returns=flat(returns),
    )


@dataclass(frozen=True)
class LossOut:
    """The loss and its terms (tensors), plus diagnostics (floats)."""

    loss: torch.Tensor
    policy_loss: torch.Tensor
    value_loss: torch.Tensor
    entropy: torch.Tensor
    approx_kl: float
    clip_frac: float


def mappo_loss(model: ActorCritic, mb: Batch, cfg: PPOConfig) -> LossOut:
    """Clipped surrogate + value_coef * value loss - entropy_coef * entropy on one minibatch.

    `mb.advantages` are already normalised if configured; the value loss compares the critic's
    normalised output with the normalised return (ValueNorm).
    """
    maps = mb.maps.float()  # already in the encoders' layout; shared by actor and critic
    log_prob, entropy, values = model.evaluate(maps, mb.agent, mb.state, mb.actions, mb.pooled)
    log_ratio = log_prob - mb.old_log_prob  # [M, N]
    ratio = log_ratio.exp()
    adv = mb.advantages.unsqueeze(1)  # [M, 1]: the env-step's advantage, shared by its agents
    surrogate = torch.min(ratio * adv, ratio.clamp(1.0 - cfg.clip, 1.0 + cfg.clip) * adv)
    policy_loss = -surrogate.mean()
    target = model.value_norm.normalize(mb.returns)
    value_loss = 0.5 * (values - target).pow(2).mean()
    entropy_mean = entropy.mean()
    loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy_mean
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean().item()
        clip_frac = ((ratio - 1.0).abs() > cfg.clip).float().mean().item()
    return LossOut(loss, policy_loss, value_loss, entropy_mean, approx_kl, clip_frac)


def chunked_backward(loss: Callable[[torch.Tensor], tuple[torch.Tensor, dict[str, float]]],
                     idx: torch.Tensor, rows: int, total: int, names: tuple[str, ...]
                     ) -> tuple[torch.Tensor, dict[str, float]]:
    """Backpropagate `loss` over the rows `idx` of a minibatch of `total` rows, in chunks of
    at most `rows`: each chunk's loss, weighted by its share of the minibatch, goes backward
    alone, so one chunk's copy and activations are alive at a time, and the gradients add up
    to the minibatch's. `loss(part)` gives a chunk's loss and its float terms `names`.
    Returns the (detached) loss and the terms, weighted the same way."""
    total_loss = torch.zeros((), device=idx.device)
    terms = dict.fromkeys(names, 0.0)
    for part in idx.split(rows) if len(idx) else ():  # a shard may hold none of them
        weight = len(part) / total  # 1.0 for one chunk: the same floats as no split
        value, parts = loss(part)
        (value * weight).backward()
        total_loss += value.detach() * weight
        for k in names:
            terms[k] += weight * parts[k]
    return total_loss, terms


def explained_variance(pred: torch.Tensor, target: torch.Tensor,
                       var: Callable[[torch.Tensor], torch.Tensor | float] = torch.Tensor.var
                       ) -> float:
    """1 - Var(target - pred) / Var(target); nan when the target is constant. `var` is the
    (unbiased) variance of a tensor: over a learner group, of all learners' rows."""
    v = var(target)
    return float("nan") if v == 0 else float(1.0 - var(target - pred) / v)


class Learner:
    """Owns the optimisers and the minibatch order; `update(batch)` is one PPO iteration.

    One of N data-parallel learners (`tagrl.rl.distributed`) holds the rows `shard` of the
    batch and sums with the others through `reduce`: the same update as one learner's on the
    whole batch, up to the order of float additions. Without them, one learner."""

    def __init__(self, model: ActorCritic, cfg: PPOConfig, seed: int,
                 shard: Shard | None = None, reduce: Reduce | None = None):
        if (shard is None) != (reduce is None):
            raise ValueError("Learner: a shard and a reduce go together")
        self.model, self.cfg = model, cfg
        self.shard, self.reduce = shard, reduce
        self.actor_opt = FusedAdam(model.actor.parameters(), lr=cfg.actor_lr, eps=1e-5)
        self.critic_opt = FusedAdam(model.critic.parameters(), lr=cfg.critic_lr, eps=1e-5)
        self.rng = np.random.default_rng(seed)

    def update(self, batch: Batch) -> dict[str, float]:
        """One PPO iteration on `batch`. Non-finite data, a non-finite loss or gradient raise
        `NonFiniteError` with the model, optimisers and minibatch order as they were before
        (on every learner of a group, which decide together)."""
        batch = batch.to(next(self.model.parameters()).device)
        bad = _non_finite_fields(batch, batch.chunk_rows(self.cfg.chunk_mib))
        if self.reduce is not None:
            flag = self.reduce.sum(torch.tensor([float(bool(bad))], device=batch.maps.device))
            if flag.item() and not bad:
                raise NonFiniteError("non-finite values in another learner's batch")
        if bad:
            raise NonFiniteError(f"non-finite values in the batch's {', '.join(bad)}")
        saved = self._snapshot()
        try:
            return self._update(batch)
        except NonFiniteError:
            self._restore(saved)
            raise

    def _update(self, batch: Batch) -> dict[str, float]:
        cfg, model = self.cfg, self.model
        adv = batch.advantages
        if cfg.adv_norm and self.reduce is None:
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        elif cfg.adv_norm:
            n, mean, var = self._moments(adv)
            adv = (adv - mean) / (math.sqrt(var) + 1e-8)
        rows = batch.chunk_rows(cfg.chunk_mib)
        batch = dataclasses.replace(batch, advantages=adv).with_pooled_maps(model, rows)
        if self.reduce is None:
            model.value_norm.update(batch.returns)
        else:
            n, mean, var = self._moments(batch.returns)
            model.value_norm.update_moments(mean, var * (n - 1) / n + mean * mean)
        sums = dict.fromkeys(LOSS_TERMS, 0.0)
        count = 0
        # the minibatches split all learners' rows: T * E of them
        size = (batch.size if self.shard is None
                else batch.size // self.shard.width * self.shard.num_envs)
        mb_size = max(1, size // cfg.num_minibatches)
        for epoch in range(cfg.epochs):
            order = torch.from_numpy(self.rng.permutation(size)).to(batch.advantages.device)
            for start in range(0, size - mb_size + 1, mb_size):
                self.actor_opt.zero_grad()
                self.critic_opt.zero_grad()
                idx = order[start:start + mb_size]
                if self.shard is not None:
                    idx = self.shard.local_rows(idx)
                loss, terms = self._backward(batch, idx, rows, mb_size)
                if self.reduce is not None:
                    loss, terms = self._sum_gradients(loss, terms)
                actor_norm = torch.nn.utils.clip_grad_norm_(model.actor.parameters(),
                                                            cfg.max_grad_norm)
                critic_norm = torch.nn.utils.clip_grad_norm_(model.critic.parameters(),
                                                             cfg.max_grad_norm)
                # one check (and one device sync, which .item() pays anyway) per step
                if not torch.isfinite(loss + actor_norm + critic_norm):
                    raise NonFiniteError(f"non-finite loss or gradient in epoch {epoch + 1}, "
                                         f"minibatch {start // mb_size + 1}")
                self.actor_opt.step()
                self.critic_opt.step()
                for k, v in terms.items():
                    sums[k] += v
                count += 1
        stats = {k: v / count for k, v in sums.items()}
        stats["explained_variance"] = (
            explained_variance(batch.old_values, batch.returns) if self.reduce is None else
            explained_variance(batch.old_values, batch.returns, lambda x: self._moments(x)[2]))
        return stats

    def _moments(self, x: torch.Tensor) -> tuple[float, float, float]:
        """(count, mean, unbiased variance) of x over all learners' rows, in float64."""
        x = x.double()
        sums = self.reduce.sum(torch.stack([torch.tensor(float(x.numel()), dtype=x.dtype,
                                                         device=x.device),
                                            x.sum(), (x * x).sum()]))
        n, s1, s2 = sums.tolist()
        mean = s1 / n
        return n, mean, (s2 - n * mean * mean) / (n - 1) if n > 1 else float("nan")

    def _sum_gradients(self, loss: torch.Tensor, terms: dict[str, float]
                       ) -> tuple[torch.Tensor, dict[str, float]]:
        """Every learner's gradients, loss and terms summed over the group in one all-reduce
        (each learner weighted its rows by their share of the whole minibatch, so the sums
        are the minibatch's); a parameter keeps no gradient if no learner gave it one, as
        Adam then skips it on one learner too."""
        params = list(self.model.parameters())
        device = loss.device
        flat = torch.cat([
            *((p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1)
              for p in params),
            torch.tensor([float(p.grad is not None) for p in params], device=device),
            loss.reshape(1).to(device),
            torch.tensor([terms[k] for k in LOSS_TERMS], device=device)])
        self.reduce.sum(flat)
        at = 0
        for p in params:
            p.grad = flat[at:at + p.numel()].view_as(p).clone()
            at += p.numel()
        has = flat[at:at + len(params)].tolist()
        for p, given in zip(params, has, strict=True):
            if not given:
                p.grad = None
        at += len(params)
        summed = flat[at + 1:].tolist()
        return flat[at], dict(zip(LOSS_TERMS, summed, strict=True))

    def _backward(self, batch: Batch, idx: torch.Tensor, rows: int, total: int
                  ) -> tuple[torch.Tensor, dict[str, float]]:
        """Gradients of this learner's rows `idx` of a minibatch of `total` rows
        (`chunked_backward` of `mappo_loss`)."""

        def loss(part: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
            out = mappo_loss(self.model, batch.select(part), self.cfg)
            return out.loss, {"policy_loss": out.policy_loss.item(),
                              "value_loss": out.value_loss.item(),
                              "entropy": out.entropy.item(),
                              "approx_kl": out.approx_kl, "clip_frac": out.clip_frac}

        return chunked_backward(loss, idx, rows, total, LOSS_TERMS)

    def _snapshot(self) -> tuple[dict, dict]:
        """Copies of the weights (value normaliser included) and optimiser/RNG state."""
        weights = {k: v.detach().clone() for k, v in self.model.state_dict().items()}
        return weights, copy.deepcopy(self.state_dict())

    def _restore(self, saved: tuple[dict, dict]) -> None:
        self.model.load_state_dict(saved[0])
        self.load_state_dict(saved[1])

    def state_dict(self) -> dict:
        return {
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.rng.bit_generator.state = state["rng"]
