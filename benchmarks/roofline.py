"""The learner against this machine's arithmetic limit (issue #39): the FLOPs of one PPO
update and of the rollout's inference per env-step (torch.utils.flop_counter), the time of
each phase, and the same machine's fp32 and bf16 GEMM and convolution peaks measured in the
same process; each phase's achieved GFLOP/s and its fraction of the GEMM peak in the dtype the
networks run in (`ppo.matmul_dtype`: bf16 under autocast, else fp32). A peak is the fastest
run of half a second's (reports before 2026-12-25 05:00 UTC took the median of --repeats,
which a busy spell of the host could set below a phase: 112% in paper-pool2-bf16host.md).

    python -m benchmarks.roofline [--config configs/paper.yaml] [--set KEY=VALUE ...]
        [--threads 2] [--repeats 5]
        [--against ppo.map_pool=2 | --against-grid 32] [--rounds 5] [--train-seconds 60]
        [--out docs/results/roofline/paper.md]

The batch is one update's: E x ceil(t_max / G) env-steps of real observations (random
actions), split as the learner splits it (minibatches, then chunks of ppo.chunk_mib). Phases
of the update, each timed on one chunk with gradients on (the median of --repeats) and
scaled to the update's chunks x epochs: the map encoder, the local view (crops and its
layer), the heads (actor trunk and head, critic), the loss, the backward pass of all of them,
the optimiser (clipping, two Adam steps). The rollout's inference per env-step: the map
preparation (scale, pad, quadtree layout) and the forward pass, on E envs at once.

--against SETS (comma-separated KEY=VALUE overrides) also times the whole update against the
same config with those overrides, in --rounds interleaved rounds in this process (the ratio of
each round, with its 95% t-interval); --against-grid N is --against env.height=N,env.width=N
(the FLOPs of the same networks with an encoder on a map N x N). --train-seconds S adds to
each round a whole inline training run of each (`tagrl train` processes, one after the other,
S seconds each; their steady env-steps/s as benchmarks.ray_throughput measures it), the
ratio of the two per round and its 95% t-interval: what a user's training gains. --out PATH
also writes the report, with its date and command, where a page copies its table from.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from tagrl.config import ConfigError, config_from_dict, load_config
from tagrl.env import SearchVecEnv
from tagrl.rl.mappo import Batch, Learner, mappo_loss
from tagrl.rl.models import build_model
from tagrl.results.stats import fmt_ci, t_ci


def run_times(fn: Callable[[], object], least: int, seconds: float = 0.0) -> list[float]:
    """Seconds of each of `fn`'s runs after a warm-up: at least `least` of them, and more until
    `seconds` have passed."""
    fn()  # warm-up
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < least or time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return times


def median_s(fn: Callable[[], object], repeats: int) -> float:
    return float(np.median(run_times(fn, repeats)))


def flops(fn: Callable[[], object]) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def best_s(fn: Callable[[], object]) -> float:
    """The fastest of `fn`'s runs in half a second (at least 3): a peak is the best rate the
    machine reaches, and a median of a few runs of a shared host put a phase above it."""
    return min(run_times(fn, 3, 0.5))


def peaks() -> dict[str, float]:
    """GFLOP/s of a 1024^3 matmul and of a 3x3 convolution (8 x 64 x 64 x 64 -> 64 channels)
    in fp32 and bf16 (small enough for a CPU without bf16 units, where bf16 is emulated at a
    few percent of fp32), each its fastest run (`best_s`)."""
    out = {}
    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
        a = torch.randn(1024, 1024, dtype=dtype)
        b = torch.randn(1024, 1024, dtype=dtype)
        out[f"gemm {name}"] = 2 * 1024**3 / best_s(lambda a=a, b=b: a @ b) / 1e9
        x = torch.randn(8, 64, 64, 64, dtype=dtype)
        w = torch.randn(64, 64, 3, 3, dtype=dtype)
        conv = lambda x=x, w=w: torch.nn.functional.conv2d(x, w, padding=1)  # noqa: E731
        out[f"conv {name}"] = flops(conv) / best_s(conv) / 1e9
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
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override of the config (repeatable)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--against", default="", metavar="KEY=VALUE[,...]",
                    help="also time the update against the config with these overrides")
    ap.add_argument("--against-grid", type=int, default=0,
                    help="--against env.height=N,env.width=N")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds of that")
    ap.add_argument("--train-seconds", type=float, default=0.0,
                    help="with --against: also S-second inline training runs of each per round")
    ap.add_argument("--out", default="", metavar="PATH",
                    help="also write the report (its tables markdown) to PATH, with the date "
                         "and command, for the pages that copy it")
    args = ap.parse_args()
    if args.against_grid < 0 or args.rounds < 2 or args.train_seconds < 0:
        ap.error("--against-grid and --train-seconds must be >= 0 and --rounds >= 2")
    against = [x for x in args.against.split(",") if x]
    if args.against_grid:
        against += [f"env.height={args.against_grid}", f"env.width={args.against_grid}"]
    if args.train_seconds and not against:
        ap.error("--train-seconds needs --against or --against-grid")
    torch.set_num_threads(args.threads)
    try:
        config = load_config(args.config, args.set)
        other = config_from_dict(config.to_dict(), against) if against else None
    except (ConfigError, OSError) as err:
        raise SystemExit(f"roofline: {err}") from None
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

    # the phases run as the update runs them: under bf16 autocast where ppo.matmul_dtype says
    def encoder():
        with model.autocast():
            return actor.encoder(maps)

    def encoder_local():
        with model.autocast():
            return actor.encoder(maps), actor.local_features(maps, part.agent)

    def heads():
        z, loc = encoder_local()
        with model.autocast():
            out = actor.policy(z, part.agent, maps, loc)
            return out, critic(z if critic.encoder is None else critic.encoder(maps),
                               part.state, model._critic_local(maps, part.state, loc))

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
    peak = peaks()
    dtype = "bf16" if cfg.matmul_dtype == "bfloat16" else "fp32"
    gemm = peak[f"gemm {dtype}"]  # the peak of the dtype the networks' GEMMs run in

    report: list[str] = []

    def emit(line: str = "") -> None:
        print(line, flush=True)
        report.append(line)

    name = " ".join([args.config, *args.set])
    emit(f"{name}: E {e}, {rows:,} env-steps per update ({cfg.epochs} epochs x "
         f"{cfg.num_minibatches} minibatches, chunks of {chunk:,} rows: {chunks:.1f} chunk "
         f"passes), {args.threads} torch threads\n")
    emit("Peaks, measured here: " + ", ".join(f"{k} {v:,.1f} GFLOP/s" for k, v in peak.items()))
    emit(f"\n| phase | MFLOP per env-step | ms per update | GFLOP/s | of the {dtype} GEMM peak |")
    emit("|---|---:|---:|---:|---:|")
    total_s = total_f = 0.0
    for name in phases:
        s, f = phases[name]
        scale = chunks if name != "optimiser" else cfg.epochs * cfg.num_minibatches
        total_s, total_f = total_s + s * scale, total_f + f * scale
        rate = f / s / 1e9 if s > 0 else 0.0
        emit(f"| update: {name} | {f * scale / rows / 1e6:.2f} | {1e3 * s * scale:,.0f} "
             f"| {rate:.1f} | {rate / gemm:.0%} |")
    emit(f"| update: the phases' sum | {total_f / rows / 1e6:.2f} | {1e3 * total_s:,.0f} "
         f"| {total_f / total_s / 1e9:.1f} | {total_f / total_s / 1e9 / gemm:.0%} |")
    emit(f"| update: Learner.update as a whole | {update_flops / rows / 1e6:.2f} "
         f"| {1e3 * update_s:,.0f} | {update_flops / update_s / 1e9:.1f} "
         f"| {update_flops / update_s / 1e9 / gemm:.0%} |")
    for name, (s, f) in inference.items():
        rate = f / s / 1e9 if s > 0 else 0.0
        emit(f"| inference: {name} | {f / e / 1e6:.3f} | {1e3 * s * rows / e:,.0f} "
             f"| {rate:.1f} | {rate / gemm:.0%} |")
    emit("\n(inference's ms per update: its time per env-step of E envs times the update's "
         "env-steps / E)")
    if other is not None:
        compare(args.config, args.set, against, (learner, batch), other, args.rounds,
                args.train_seconds, emit)
    if args.out:
        when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        command = " ".join(["python -m benchmarks.roofline", *sys.argv[1:]])
        Path(args.out).write_text(f"Measured {when} by `{command}`.\n\n" + "\n".join(report)
                                  + "\n")


def compare(path: str, sets: list[str], against: list[str], base: tuple[Learner, Batch],
            other, rounds: int, train_seconds: float,
            emit: Callable[[str], None] = print) -> None:
    """`Learner.update` of the config (`base`: `path` with `sets`) against `other` (the same
    with `against` too), in interleaved rounds: each round's time ratio (base / other: the
    other's speed-up), their mean with its 95% t-interval; with `train_seconds`, each round
    also trains each inline and their env-steps/s ratio."""
    from benchmarks.ray_throughput import train_run

    learner, batch = base
    other_batch, _, _ = update_batch(other)
    other_learner = Learner(build_model(other, 0), other.ppo, seed=0)
    other_learner.update(other_batch)  # warm-up, as the base one was
    label = " ".join(against)
    updates, trains = [], []
    for r in range(rounds):
        t0 = time.perf_counter()
        learner.update(batch)
        t1 = time.perf_counter()
        other_learner.update(other_batch)
        t2 = time.perf_counter()
        updates.append((t1 - t0) / (t2 - t1))
        line = (f"round {r + 1}: update {t1 - t0:.3f} s, with {label} {t2 - t1:.3f} s, "
                f"ratio {updates[-1]:.2f}")
        if train_seconds:
            rates = [train_run("inline", path, train_seconds, *s)["steady_env_steps_per_s"]
                     for s in (sets, [*sets, *against])]
            trains.append(rates[1] / rates[0])
            line += (f"; inline training {rates[0]:,.0f} env-steps/s, with {label} "
                     f"{rates[1]:,.0f}, ratio {trains[-1]:.2f}")
        emit(line)
    emit(f"\n| with {label}, against without | ratio (95% t over {rounds} interleaved "
         "rounds) |\n|---|---|")
    emit(f"| the update's speed-up (time without / with) | {fmt_ci(t_ci(updates), 2)} |")
    if trains:
        emit(f"| inline training's env-steps/s (with / without; {train_seconds:g} s runs) "
             f"| {fmt_ci(t_ci(trains), 2)} |")


if __name__ == "__main__":
    main()
