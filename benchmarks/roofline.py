"""The learner against this machine's arithmetic limit (issue #39): the FLOPs of one PPO
update and of the rollout's inference per env-step (torch.utils.flop_counter), the time of
each phase, and the same machine's fp32 and bf16 GEMM and convolution peaks measured in the
same process; each phase's achieved GFLOP/s and its fraction of the fp32 GEMM peak.

    python -m benchmarks.roofline [--config configs/paper.yaml] [--threads 2] [--repeats 5]
        [--against-grid 32 --rounds 5]

The batch is one update's: E x ceil(t_max / G) env-steps of real observations (random
actions), split as the learner splits it (minibatches, then chunks of ppo.chunk_mib). Phases
of the update, each timed on one chunk with gradients on (the median of --repeats) and
scaled to the update's chunks x epochs: the map encoder, the local view (crops and its
layer), the heads (actor trunk and head, critic), the loss, the backward pass of all of them,
the optimiser (clipping, two Adam steps). The rollout's inference per env-step: the map
preparation (scale, pad, quadtree layout) and the forward pass, on E envs at once.

--against-grid N also times the whole update against the same config on an N x N grid, in
--rounds interleaved rounds in this process (the ratio of each round, with its 95% t-interval):
the FLOPs of the same networks with an encoder reading the map pooled to N x N, which is what a
pooled encoder would save (the trunks are unchanged; the pooling, once per env-step, is not
timed).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from tagrl.config import config_from_dict, load_config
from tagrl.env import SearchVecEnv
from tagrl.rl.mappo import Batch, Learner, mappo_loss
from tagrl.rl.models import build_model
from tagrl.stats import fmt_ci, t_ci


def median_s(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def flops(fn: Callable[[], object]) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def peaks(repeats: int) -> dict[str, float]:
    """GFLOP/s of a 1024^3 matmul and of a 3x3 convolution (8 x 64 x 64 x 64 -> 64 channels)
    in fp32 and bf16 (small enough for a CPU without bf16 units, where bf16 is emulated at a
    few percent of fp32)."""
    out = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        a = torch.randn(1024, 1024, dtype=dtype)
        b = torch.randn(1024, 1024, dtype=dtype)
        out[f"gemm {name}"] = 2 * 1024**3 / median_s(lambda a=a, b=b: a @ b, repeats) / 1e9
        x = torch.randn(8, 64, 64, 64, dtype=dtype)
        w = torch.randn(64, 64, 3, 3, dtype=dtype)
        conv = lambda x=x, w=w: torch.nn.functional.conv2d(x, w, padding=1)  # noqa: E731
        out[f"conv {name}"] = flops(conv) / median_s(conv, repeats) / 1e9
    return out


def update_batch(config, seed: int = 0) -> tuple[Batch, torch.Tensor, torch.Tensor]:
    """One update's batch of real observations (prepared maps), and one env-step's maps and
    agent features of the E envs for the inference figures."""
    e, g, t_max = config.tagrl.num_envs, config.tagrl.num_groups, config.env.max_steps
    steps = -(-t_max // g)
    env = SearchVecEnv(config.env, e, seed=seed)
    model = build_model(config, seed)
    rng = np.random.default_rng(seed)
    obs = env.reset()
    maps, agent, state = [], [], []
    for _ in range(steps):
        with torch.no_grad():
            maps.append(model.prepare_maps(torch.from_numpy(obs.tpm)))
        agent.append(torch.from_numpy(obs.agent.copy()))
        state.append(torch.from_numpy(obs.state.copy()))
        obs, *_ = env.step(rng.integers(0, 3, (e, config.env.num_uavs)))
    b, n = e * steps, config.env.num_uavs
    batch = Batch(maps=torch.cat(maps), agent=torch.cat(agent), state=torch.cat(state),
                  actions=torch.from_numpy(rng.integers(0, 3, (b, n))),
                  old_log_prob=torch.full((b, n), -1.1), old_values=torch.zeros(b),
                  advantages=torch.from_numpy(rng.standard_normal(b).astype(np.float32)),
                  returns=torch.from_numpy(rng.random(b).astype(np.float32)))
    return batch, torch.from_numpy(obs.tpm.copy()), torch.from_numpy(obs.agent.copy())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="configs/paper.yaml")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--against-grid", type=int, default=0,
                    help="also time the update against the config on an N x N grid")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds of that")
    args = ap.parse_args()
    if args.against_grid < 0 or args.rounds < 2:
        ap.error("--against-grid must be >= 0 and --rounds >= 2")
    torch.set_num_threads(args.threads)
    config = load_config(args.config)
    cfg = config.ppo
    batch, tpm, agent_now = update_batch(config)
    model = build_model(config, 0)
    learner = Learner(model, cfg, seed=0)
    rows = batch.size
    mb = rows // cfg.num_minibatches
    chunk = min(batch.chunk_rows(cfg.chunk_mib), mb)
    chunks = cfg.epochs * rows / chunk  # chunk-sized passes in an update (the last is smaller)
    part = batch.select(torch.arange(chunk))
    maps = part.maps.float()
    actor, critic = model.actor, model.critic

    def encoder():
        return actor.encoder(maps)

    def encoder_local():
        return actor.encoder(maps), actor.local_features(maps, part.agent)

    def heads():
        z, loc = encoder_local()
        out = actor.policy(z, part.agent, maps, loc)
        return out, critic(z if critic.encoder is None else critic.encoder(maps), part.state,
                           model._critic_local(maps, part.state, loc))

    def loss():
        return mappo_loss(model, part, cfg).loss

    def backward():
        model.zero_grad(set_to_none=True)
        loss().backward()

    def optimiser():
        torch.nn.utils.clip_grad_norm_(actor.parameters(), cfg.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(critic.parameters(), cfg.max_grad_norm)
        learner.actor_opt.step()
        learner.critic_opt.step()

    backward()  # gradients for the optimiser's figure
    # each stage runs the ones before it: a phase is the difference to the stage before
    stages = (("encoder", encoder), ("local view", encoder_local), ("heads", heads),
              ("loss", loss), ("backward", backward))
    phases, before = {}, (0.0, 0)
    for name, fn in stages:
        now = (median_s(fn, args.repeats), flops(fn))
        phases[name] = (max(0.0, now[0] - before[0]), now[1] - before[1])
        before = now
    phases["optimiser"] = (median_s(optimiser, args.repeats), flops(optimiser))
    update_s = median_s(lambda: learner.update(batch), max(1, args.repeats // 2))
    update_flops = flops(lambda: learner.update(batch))

    e = config.tagrl.num_envs
    with torch.no_grad():
        prep = lambda: model.prepare_maps(tpm)  # noqa: E731
        prepared = prep()
        state_now = torch.zeros(e, model.spec.state_dim)
        uniform = torch.rand(e, config.env.num_uavs, model.noise_width)
        fwd = lambda: model.act_value(prepared, agent_now, state_now, uniform)  # noqa: E731
        inference = {"map preparation": (median_s(prep, args.repeats), flops(prep)),
                     "forward (act + value)": (median_s(fwd, args.repeats), flops(fwd))}
    peak = peaks(args.repeats)
    gemm = peak["gemm fp32"]

    print(f"{args.config}: E {e}, {rows:,} env-steps per update ({cfg.epochs} epochs x "
          f"{cfg.num_minibatches} minibatches, chunks of {chunk:,} rows: {chunks:.1f} chunk "
          f"passes), {args.threads} torch threads\n")
    print("Peaks, measured here: " + ", ".join(f"{k} {v:,.1f} GFLOP/s" for k, v in peak.items()))
    print("\n| phase | MFLOP per env-step | ms per update | GFLOP/s | of the fp32 GEMM peak |")
    print("|---|---:|---:|---:|---:|")
    total_s = total_f = 0.0
    for name in phases:
        s, f = phases[name]
        scale = chunks if name != "optimiser" else cfg.epochs * cfg.num_minibatches
        total_s, total_f = total_s + s * scale, total_f + f * scale
        rate = f / s / 1e9 if s > 0 else 0.0
        print(f"| update: {name} | {f * scale / rows / 1e6:.2f} | {1e3 * s * scale:,.0f} "
              f"| {rate:.1f} | {rate / gemm:.0%} |")
    print(f"| update: the phases' sum | {total_f / rows / 1e6:.2f} | {1e3 * total_s:,.0f} "
          f"| {total_f / total_s / 1e9:.1f} | {total_f / total_s / 1e9 / gemm:.0%} |")
    print(f"| update: Learner.update as a whole | {update_flops / rows / 1e6:.2f} "
          f"| {1e3 * update_s:,.0f} | {update_flops / update_s / 1e9:.1f} "
          f"| {update_flops / update_s / 1e9 / gemm:.0%} |")
    for name, (s, f) in inference.items():
        rate = f / s / 1e9 if s > 0 else 0.0
        print(f"| inference: {name} | {f / e / 1e6:.3f} | {1e3 * s * rows / e:,.0f} "
              f"| {rate:.1f} | {rate / gemm:.0%} |")
    print("\n(inference's ms per update: its time per env-step of E envs times the update's "
          "env-steps / E)")
    if args.against_grid:
        against_grid(config, learner, batch, args.against_grid, args.rounds)


def against_grid(config, learner: Learner, batch: Batch, grid: int, rounds: int) -> None:
    """`Learner.update` of `config` against the same config on a grid x grid map, in
    interleaved rounds: each round's time ratio, and their mean with its 95% t-interval."""
    small = config_from_dict(config.to_dict(), [f"env.height={grid}", f"env.width={grid}"])
    small_batch, _, _ = update_batch(small)
    small_learner = Learner(build_model(small, 0), small.ppo, seed=0)
    small_learner.update(small_batch)  # warm-up, as the full one was
    ratios = []
    for r in range(rounds):
        t0 = time.perf_counter()
        learner.update(batch)
        t1 = time.perf_counter()
        small_learner.update(small_batch)
        t2 = time.perf_counter()
        ratios.append((t1 - t0) / (t2 - t1))
        print(f"round {r + 1}: update {config.env.height}x{config.env.width} {t1 - t0:.3f} s, "
              f"{grid}x{grid} {t2 - t1:.3f} s, ratio {ratios[-1]:.2f}", flush=True)
    print(f"update time {config.env.height}x{config.env.width} / {grid}x{grid}: "
          f"{fmt_ci(t_ci(ratios), 2)} (95% t over {rounds} interleaved rounds)")


if __name__ == "__main__":
    main()
