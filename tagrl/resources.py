"""What a run needs from its machine, checked before anything is allocated or written.

The paper's OC-MAPPO ran out of memory at t_max = 500, E = 512: a full-episode buffer grows with
E * t_max, TAGRL's with E * t_max / G. Planning the bytes first turns that into one line that
names the settings to lower, instead of a machine swapping to death or an OOM kill.
"""

from __future__ import annotations

import math
import os
import resource
import shutil
import tempfile
from pathlib import Path

import torch

from tagrl.config import Config, ConfigError
from tagrl.env.motion import belief_bytes
from tagrl.rl.buffer import rollout_bytes
from tagrl.rl.mappo import chunk_rows
from tagrl.rl.models import ActorCritic, config_map_layout, map_layout, model_spec
from tagrl.rl.schedule import Schedule, fragment_steps

MiB = 2**20
_CGROUP_V2 = Path("/sys/fs/cgroup")
_CGROUP_V1 = Path("/sys/fs/cgroup/memory")


def available_memory_bytes() -> int:
    """MemAvailable, lowered to what the process's cgroup (container) limit and its address
    space limit (RLIMIT_AS, e.g. `tagrl reproduce --memory-cap-gb`) leave."""
    available = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                available = int(line.split()[1]) * 1024
    except OSError:
        pass
    if available is None:  # not Linux: the physical memory
        available = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    for limit_file, usage_file in ((_CGROUP_V2 / "memory.max", _CGROUP_V2 / "memory.current"),
                                   (_CGROUP_V1 / "memory.limit_in_bytes",
                                    _CGROUP_V1 / "memory.usage_in_bytes")):
        try:
            limit = limit_file.read_text().strip()
            usage = int(usage_file.read_text())
        except (OSError, ValueError):
            continue
        if limit.isdigit() and int(limit) < 2**60:
            available = min(available, int(limit) - usage)
    soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    if soft != resource.RLIM_INFINITY:
        available = min(available, soft - _address_space_bytes())
    return max(available, 0)


def _address_space_bytes() -> int:
    """This process's virtual memory size (VmSize), what RLIMIT_AS counts."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


# What a training process holds besides the buffer, measured on the 2-core dev machine (torch
# 2.13 CPU, numba 0.68) with `python -m benchmarks.memory --plan`: the runtime (python, torch,
# numba and tagrl imported, the trainer built and its first steps taken: threads, the networks
# and optimisers, compiled kernels; 60-90 MiB less since the learner's Adam stopped importing
# torch._dynamo, tagrl/rl/adam.py) ...
RUNTIME_BYTES = 370 * MiB
# ... per env, about 8 float32 maps: the env's TPM arrays and the inference pass's input and
# activations for one step of E envs ...
ENV_MAPS = 8
# ... and per update chunk (ppo.chunk_mib of float32 maps), about 4 times its maps: the chunk's
# gathered copy, its float32 cast and the encoder's input and its gradient ...
# (RSS also counts the libraries' file-backed pages, 270-300 MiB of the runtime here; with the
# page cache of a fresh install 0.15-0.4 GB more; the kernel can drop those under pressure.)
CHUNK_MAPS = 4
# ... plus the networks themselves (`network_plan`): weights, gradients and Adam's two moments
# per parameter, and every layer's output for the chunk's rows, kept for the backward pass
# with its gradient (and, without gradients, for the E rows of a rollout step).
PARAM_COPIES = 4


def network_plan(config: Config) -> tuple[int, int]:
    """(parameters, activation floats per env-step of a forward pass) of the run's networks.
    The parameters are counted on networks built on the meta device (shapes, no memory), so a
    width nobody could train is refused before it is allocated; the activations on a real
    forward pass of one env-step, once the weights and a map are known to fit (past that they
    alone refuse the plan, and 0 is returned for what was not counted)."""
    spec = model_spec(config)
    available = available_memory_bytes()
    one_step = 32 * 4 * config.env.height * config.env.width  # a map, its indices, activations
    if one_step > available:
        return 0, 0  # the grid alone does not fit: the maps refuse the plan
    with torch.device("meta"):
        params = sum(p.numel() for p in ActorCritic(spec, config.ppo).parameters())
    if 4 * PARAM_COPIES * params + one_step > available:
        return params, 0
    model = ActorCritic(spec, config.ppo)
    floats = [0]

    def count(module: torch.nn.Module, inputs: object, output: object) -> None:
        for t in output if isinstance(output, tuple) else (output,):
            if isinstance(t, torch.Tensor):
                floats[0] += t.numel()

    for m in model.modules():
        if not any(True for _ in m.children()):
            m.register_forward_hook(count)
    n = config.env.num_uavs
    actions = torch.zeros(1, n, 2) if spec.continuous else torch.zeros(1, n, dtype=torch.long)
    with torch.no_grad():
        maps = model.prepare_maps(torch.zeros(1, config.env.height, config.env.width))
        model.evaluate(maps, torch.zeros(1, n, spec.agent_dim), torch.zeros(1, spec.state_dim),
                       actions)
    return params, floats[0]


def planned_memory(config: Config, schedule: Schedule | None = None) -> dict[str, int]:
    """Bytes the training process's RSS peaks at, by part: `process_bytes` (the runtime and
    the envs' per-step arrays), `buffer_bytes` (the `Rollout` of T/G steps per env, exactly
    what it allocates), `network_bytes` (parameters, gradients, optimiser moments),
    `update_bytes` (one chunk of a minibatch's forward and backward pass, and the batch's
    maps pooled once where a local view keeps their cells) and
    `warm_start_bytes` (the planner's whole episodes and their envs, while they are cloned:
    `tagrl.warm_start`); `total_bytes` is their sum. Arithmetic only: nothing of the size of
    E is allocated, so a count too large to plan is refused like any other. `python -m
    benchmarks.memory --plan` compares it with measured peaks. (With the Ray backend this is
    the learner's process; each rollout actor holds its share of the buffer on its own node,
    and Ray's object store, which holds fragments in transit, spills to disk instead of
    failing.)"""
    cfg = config
    steps = (schedule.steps if schedule is not None
             else fragment_steps(cfg.env.max_steps, cfg.tagrl.num_groups))
    e = cfg.tagrl.num_envs
    demos = cfg.warm_start.planner_episodes  # whole episodes, held beside the buffer
    params, activations = network_plan(cfg)
    layout = config_map_layout(cfg)  # as stored and trained on (pooled without a local view)
    map_f32 = 4 * math.prod(layout)
    grid, levels = (cfg.env.height, cfg.env.width), len(cfg.ppo.conv_channels)
    # every cell (padded), as the envs, the planner and the rollout's prepare pass hold them
    cells_f32 = 4 * math.prod(map_layout(grid, levels, cfg.ppo.map_pool))
    # maps stored with their cells but read pooled: pooled once per update (`Batch.pooled`)
    pooled = map_layout(grid, levels, cfg.ppo.map_pool, cells=False)
    pooled_f32 = 0 if pooled == layout else 4 * math.prod(pooled)
    buffer, demo_buffer = (rollout_bytes(cfg.env, n, t, layout, cfg.train.tpm_dtype)
                           for n, t in ((e, steps), (demos, cfg.env.max_steps)))
    per_env, shared = belief_bytes(cfg.env)
    minibatch_rows = max(1, e * steps // cfg.ppo.num_minibatches)
    rows = min(minibatch_rows, chunk_rows(math.prod(layout), cfg.ppo.chunk_mib, minibatch_rows))
    process = RUNTIME_BYTES + e * (ENV_MAPS * cells_f32 + 4 * activations + per_env) + shared
    network = 4 * PARAM_COPIES * params
    # bf16 autocast (ppo.matmul_dtype) also keeps a bf16 cast of the chunk's maps for backward
    chunk_maps = CHUNK_MAPS * map_f32 + (map_f32 // 2 if cfg.ppo.matmul_dtype == "bfloat16" else 0)
    update = rows * (chunk_maps + 2 * 4 * activations) + e * steps * pooled_f32
    warm = demos and demo_buffer + demos * (ENV_MAPS * cells_f32 + per_env
                                            + cfg.env.max_steps * pooled_f32)
    return {"process_bytes": process, "buffer_bytes": buffer, "network_bytes": network,
            "update_bytes": update, "warm_start_bytes": warm,
            "total_bytes": process + buffer + network + update + warm}


def check_memory(config: Config, plan: dict[str, int], available: int | None = None
                 ) -> dict[str, int]:
    """`plan` (`planned_memory`'s, as a run's plan holds it), or a ConfigError naming the
    settings of `config` that size it when it does not fit the available memory."""
    available = available_memory_bytes() if available is None else available
    if plan["total_bytes"] > available:
        cfg = config
        net = plan.get("network_bytes", 0)
        if net > plan["buffer_bytes"] + plan["warm_start_bytes"]:  # the networks' widths
            raise ConfigError(
                f"ppo.hidden: networks of width {cfg.ppo.hidden} (ppo.hidden), conv channels "
                f"{list(cfg.ppo.conv_channels)} (ppo.conv_channels) and local view "
                f"{cfg.ppo.local_view} (ppo.local_view) plan {plan['total_bytes'] / MiB:,.0f} "
                f"MiB (weights, gradients and optimiser state {net / MiB:,.0f} MiB; update "
                f"chunk {plan['update_bytes'] / MiB:,.0f} MiB) but {available / MiB:,.0f} MiB "
                "are available; lower them")
        raise ConfigError(
            f"tagrl.num_envs: {cfg.tagrl.num_envs} envs x {cfg.env.max_steps} steps "
            f"(env.max_steps) / {cfg.tagrl.num_groups} groups (tagrl.num_groups) plan "
            f"{plan['total_bytes'] / MiB:,.0f} MiB (rollout buffer "
            f"{plan['buffer_bytes'] / MiB:,.0f} MiB with {cfg.train.tpm_dtype} maps, "
            f"train.tpm_dtype; update chunk {plan['update_bytes'] / MiB:,.0f} MiB, "
            f"ppo.chunk_mib; process {plan['process_bytes'] / MiB:,.0f} MiB) but "
            f"{available / MiB:,.0f} MiB are available; lower tagrl.num_envs or "
            "env.max_steps, raise tagrl.num_groups, or set train.tpm_dtype=float16")
    return plan


def check_run_dir(out_dir: Path, needed_bytes: int) -> None:
    """The run directory (or, before the run creates it, its nearest existing parent) takes a
    file and has room for about `needed_bytes`; otherwise a ConfigError, and nothing written."""
    existing = out_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    try:
        if not existing.is_dir():
            raise NotADirectoryError(20, "not a directory")
        with tempfile.TemporaryFile(dir=existing) as probe:  # gone when closed
            probe.write(b"\0" * 4096)
            probe.flush()
            os.fsync(probe.fileno())
    except OSError as exc:
        where = "" if existing == out_dir else f" ({existing} is)"
        raise ConfigError(f"run.out_dir: {out_dir} is not writable{where}: {exc.strerror}"
                          ) from None
    free = shutil.disk_usage(existing).free
    if free < needed_bytes:
        raise ConfigError(f"run.out_dir: {out_dir} has {free / MiB:,.1f} MiB free; the run's "
                          f"checkpoints need about {needed_bytes / MiB:,.1f} MiB")
