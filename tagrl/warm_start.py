"""A warm start for PPO: behaviour cloning from the planner (`warm_start.planner_episodes`).

The receding-horizon planner (`tagrl.baselines.PlannerPolicy`) searches better than PPO gets
on its own within a budget (issue #16: 0.902 against 0.887-0.890 expected detections on the
held-out suite, with PPO's curve flat for the last half of its samples). Before the first PPO
update the trainer lets the planner fly whole episodes in envs of its own, stores them in a
`Rollout` -- the buffer PPO trains from, so the same `Batch` and the same `evaluate` pass --
with each env-step's Monte-Carlo return (GAE with lambda 1 over zero values), and fits the
actor to the planner's actions (their log-likelihood) and the critic to those returns (so
that PPO's first advantages come from a critic of about the cloned policy's value, not from a
random one that would undo the cloning).
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import torch

from tagrl.baselines import PlannerPolicy
from tagrl.config import Config
from tagrl.env import SearchVecEnv
from tagrl.rl.adam import FusedAdam
from tagrl.rl.buffer import Rollout
from tagrl.rl.mappo import Batch, chunked_backward, make_batch
from tagrl.rl.models import ActorCritic, config_map_layout

CLONE_TERMS = ("nll", "value_loss", "entropy")  # the cloning's per-epoch means


def planner_demonstrations(config: Config, model: ActorCritic, seed: int,
                           say: Callable[[str], None] = lambda _: None) -> Batch:
    """`warm_start.planner_episodes` whole episodes of the planner, one per env of a
    `SearchVecEnv` seeded by `seed`, as a batch of E * t_max env-steps: maps in `model`'s
    layout, the planner's actions, and returns = the discounted (ppo.gamma) reward-to-go."""
    cfg = config
    e, t_max = cfg.warm_start.planner_episodes, cfg.env.max_steps
    env = SearchVecEnv(cfg.env, num_envs=e, seed=seed)
    planner = PlannerPolicy(cfg.env, e)
    ro = Rollout.allocate(cfg.env, e, t_max, config_map_layout(cfg), cfg.train.tpm_dtype)
    device = next(model.parameters()).device
    obs = env.reset()
    last_say = time.perf_counter()
    for t in range(t_max):
        actions = planner.act(obs)
        with torch.no_grad():  # on the model's device (the learner's, maybe a GPU)
            ro.maps[t] = model.prepare_maps(torch.from_numpy(obs.tpm).to(device)).cpu().numpy()
        ro.agent[t], ro.state[t], ro.actions[t] = obs.agent, obs.state, actions
        obs, ro.rewards[t], ro.terminated[t], _ = env.step(actions)
        if time.perf_counter() - last_say >= cfg.train.log_every_s:
            last_say = time.perf_counter()
            say(f"warm start: planner at step {t + 1} of {t_max} in {e} envs")
    if not ro.terminated[-1].all():  # fixed-length episodes: every env ends at t_max
        raise AssertionError("planner_demonstrations: an episode outlived env.max_steps")
    # zero values and lambda 1: the advantage is the Monte-Carlo return itself
    return make_batch(ro, cfg.ppo.gamma, 1.0)


def behaviour_clone(model: ActorCritic, batch: Batch, config: Config, seed: int,
                    say: Callable[[str], None] = lambda _: None) -> dict[str, float]:
    """Fit `model` to `batch` (`planner_demonstrations`) for warm_start.epochs: minimise
    -log pi(a | o) + ppo.value_coef * the value loss (the normalised return, as PPO's
    critic reads it; the value normaliser first takes in the returns), minibatches of
    warm_start.minibatch env-steps in an order drawn from `seed`. Returns the last epoch's
    means, `nll` (per agent), `value_loss` and `entropy`, and for discrete actions the final
    weights' `agreement`: the share of decisions where the policy's mode is the planner's."""
    ws, ppo = config.warm_start, config.ppo
    device = next(model.parameters()).device
    batch = batch.to(device)
    model.value_norm.update(batch.returns)
    target = model.value_norm.normalize(batch.returns)
    actor_opt = FusedAdam(model.actor.parameters(), lr=ws.lr, eps=1e-5)
    critic_opt = FusedAdam(model.critic.parameters(), lr=ws.lr, eps=1e-5)
    rng = np.random.default_rng(seed)
    rows = batch.chunk_rows(ppo.chunk_mib)
    batch = batch.with_pooled_maps(model, rows)  # once for the epochs

    def clone_loss(part: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        mb = batch.select(part)
        log_prob, entropy, values = model.evaluate(mb.maps.float(), mb.agent, mb.state,
                                                   mb.actions, mb.pooled)
        nll = -log_prob.mean()
        value_loss = 0.5 * (values - target[part]).pow(2).mean()
        return nll + ppo.value_coef * value_loss, {
            "nll": nll.item(), "value_loss": value_loss.item(),
            "entropy": entropy.mean().item()}

    stats: dict[str, float] = {}
    for epoch in range(ws.epochs):
        stats = dict.fromkeys(CLONE_TERMS, 0.0)
        order = torch.from_numpy(rng.permutation(batch.size)).to(device)
        for idx in order.split(ws.minibatch):
            actor_opt.zero_grad()
            critic_opt.zero_grad()
            _, terms = chunked_backward(clone_loss, idx, rows, len(idx), CLONE_TERMS)
            for k in CLONE_TERMS:
                stats[k] += terms[k] * len(idx) / batch.size
            torch.nn.utils.clip_grad_norm_(model.actor.parameters(), ppo.max_grad_norm)
            torch.nn.utils.clip_grad_norm_(model.critic.parameters(), ppo.max_grad_norm)
            actor_opt.step()
            critic_opt.step()
        say(f"warm start: cloning epoch {epoch + 1}/{ws.epochs}  nll {stats['nll']:.4f}  "
            f"value loss {stats['value_loss']:.4f}  entropy {stats['entropy']:.4f}")
    if not model.spec.continuous:
        same = sum(int((model.act(batch.maps[part].float(), batch.agent[part], None)[0]
                        == batch.actions[part]).sum())
                   for part in torch.arange(batch.size, device=device).split(rows))
        stats["agreement"] = same / batch.actions.numel()
        say(f"warm start: the policy's mode is the planner's action in "
            f"{stats['agreement']:.1%} of its decisions")
    return stats


def warm_start(model: ActorCritic, config: Config, seed: int,
               say: Callable[[str], None] = lambda _: None) -> int:
    """Planner demonstrations (envs seeded from `seed`), then behaviour cloning (minibatch
    order from `seed` + 1) into `model`; returns the planner's env-steps."""
    e, t_max = config.warm_start.planner_episodes, config.env.max_steps
    say(f"warm start: the planner flies {e} episodes of {t_max} steps")
    t0 = time.perf_counter()
    batch = planner_demonstrations(config, model, seed, say)
    t1 = time.perf_counter()
    say(f"warm start: {batch.size:,} planner env-steps in {t1 - t0:.0f} s; cloning them for "
        f"{config.warm_start.epochs} epochs")
    behaviour_clone(model, batch, config, seed + 1, say)
    say(f"warm start: cloned in {time.perf_counter() - t1:.0f} s")
    return batch.size
