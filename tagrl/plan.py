"""A run's plan: every number the config leaves to the machine, resolved once.

    plan_run(config, backend, cluster) -> Plan

The config says what to train; the plan says where: the rollout workers and the time-offset
groups each holds, the Ray CPUs of each actor and the torch threads of each process, the
learners and where the first one runs, and the memory the learner's process will take. A run
makes it once, prints it as a progress line (once the run's parts passed their checks) and
writes it to run.out_dir/plan.json; every part of the run takes its numbers from it
(`tagrl.train.Trainer` takes it whole), and nothing rewrites the config. It is a pure
function of the config and the cluster's size (`Cluster`; the service measures a Ray
cluster's), so it is tested without starting Ray.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Any

from tagrl.config import Config, ConfigError
from tagrl.rl.schedule import Schedule

BACKENDS = ("inline", "ray")


@dataclass(frozen=True)
class Cluster:
    """What the plan needs to know of where it runs: the cluster's Ray CPUs, GPUs and live
    nodes, the cores of this machine (where the driver's learner runs) and the CPUs of the
    largest node with a GPU (where a learner actor would run; 0: none)."""

    cpus: float
    gpus: float
    nodes: int
    learner_cores: int
    gpu_node_cpus: int = 0

    @classmethod
    def this_machine(cls) -> Cluster:
        cores = os.cpu_count() or 1
        return cls(cpus=float(cores), gpus=0.0, nodes=1, learner_cores=cores)


@dataclass(frozen=True)
class Plan:
    """Where a run's work goes (`plan_run`). Env ranges are [lo, hi)."""

    backend: str  # inline | ray
    mode: str  # sync | overlap
    num_envs: int
    num_groups: int
    max_steps: int  # t_max
    workers: int  # rollout workers (W): 1 inline, actors on Ray
    worker_envs: tuple[tuple[int, int], ...]  # [W] each worker's envs
    worker_groups: tuple[tuple[int, ...], ...]  # [W] the time-offset groups each one steps
    actor_cpus: float  # Ray CPUs of each rollout actor and the evaluation actor (0 inline)
    actor_threads: int  # torch and numba threads of each of those actors
    learners: int  # data-parallel learners (N)
    learner_envs: tuple[tuple[int, int], ...]  # [N] each learner's envs
    learner_threads: int  # torch threads of the first learner
    peer_cpus: float  # Ray CPUs of each learner after the first
    peer_threads: int  # ... and its torch threads
    learner_gpus: float  # GPUs of each learner
    learner_in: str  # the first learner runs in: "process" (inline), "driver" or "actor"
    evaluation: bool  # an evaluation actor follows the checkpoints (Ray only)
    memory: dict[str, int]  # the learner's process, by part (`tagrl.resources.planned_memory`)

    @property
    def schedule(self) -> Schedule:
        return Schedule(self.num_envs, self.num_groups, self.max_steps, self.workers)

    def line(self) -> str:
        """The plan in one progress line."""
        def groups(gs: tuple[int, ...]) -> str:
            return str(gs[0]) if len(gs) == 1 else f"{gs[0]}-{gs[-1]}"

        threads = f"{self.learner_threads} torch thread{'s' * (self.learner_threads != 1)}"
        if self.backend == "inline":
            where = f"1 worker in this process, {threads}"
        else:
            held = ", ".join(groups(g) for g in self.worker_groups)
            learners = (f"1 learner in the {self.learner_in} ({threads}" if self.learners == 1
                        else f"{self.learners} learners (the first in the {self.learner_in}, "
                             f"{threads}")
            where = (f"{self.workers} rollout actor{'s' * (self.workers != 1)} x "
                     f"{self.actor_cpus:g} CPUs (groups {held}), {learners}"
                     + (f", {self.learner_gpus:g} GPUs each" if self.learner_gpus else "")
                     + ")" + (", an evaluation actor" if self.evaluation else ""))
        return (f"plan: {self.backend} {self.mode}, {self.num_envs} envs in {self.num_groups} "
                f"groups; {where}; learner memory "
                f"{self.memory['total_bytes'] / 2**20:,.0f} MiB")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Plan:
        def tuples(x: Any) -> Any:
            return tuple(tuples(v) for v in x) if isinstance(x, list | tuple) else x

        return cls(**{k: (v if k == "memory" else tuples(v)) for k, v in d.items()})


def inline_plan(config: Config) -> Plan:
    """The plan of a run of `config` in this process alone (the inline backend)."""
    return plan_run(config, "inline", Cluster.this_machine())


def plan_run(config: Config, backend: str, cluster: Cluster) -> Plan:
    """The plan of `config` on `backend` in `cluster`, or a ConfigError naming the setting that
    cannot be met there."""
    if backend not in BACKENDS:
        raise ConfigError(f"--backend: {backend!r} is not one of {', '.join(BACKENDS)}")
    ray_cfg, g = config.ray, config.tagrl.num_groups
    learners = ray_cfg.num_learners
    if backend == "inline":
        if ray_cfg.mode != "sync":
            raise ConfigError("ray.mode: overlap pipelines Ray actors; use --backend ray")
        if learners != 1:
            raise ConfigError("ray.num_learners: data-parallel learners are Ray actors; use "
                              "--backend ray")
        workers, actor_cpus = 1, 0.0
    else:
        gpus = ray_cfg.learner_num_gpus
        if gpus * learners > cluster.gpus:
            raise ConfigError(f"ray.learner_num_gpus: {gpus:g} GPUs asked for each of "
                              f"{learners} learner{'s' * (learners != 1)}, the cluster has "
                              f"{cluster.gpus:g}")
        # One actor per group, at most one per CPU: more actors than cores cost each update
        # more in per-call overhead and Ray's background threads than they gain in steps.
        workers = ray_cfg.num_rollout_workers or min(g, max(1, int(cluster.cpus)))
        if learners > workers:
            raise ConfigError(f"ray.num_learners: {learners} learners need as many rollout "
                              f"actors, and ray.num_rollout_workers 0 gives {workers} here "
                              "(min(G, CPUs)); set ray.num_rollout_workers")
        actor_cpus = _actor_cpus(config, workers, cluster)
        if actor_cpus <= 0 or actor_cpus * workers > cluster.cpus + 1e-9:
            raise ConfigError(f"ray.cpus_per_worker: {workers} actors x {actor_cpus:g} CPUs "
                              f"do not fit the cluster's {cluster.cpus:g} CPUs")
        if ray_cfg.placement_strategy == "STRICT_SPREAD" and cluster.nodes < workers:
            raise ConfigError(f"ray.placement_strategy: STRICT_SPREAD needs a node per rollout "
                              f"actor ({workers}); the cluster has {cluster.nodes} node"
                              f"{'s' * (cluster.nodes != 1)}")
    schedule = Schedule(config.tagrl.num_envs, g, config.env.max_steps, workers)
    # Several learners on one node share its cores unless train.torch_threads says otherwise;
    # a learner actor (learner_num_gpus) runs on a node with a GPU.
    in_actor = backend == "ray" and ray_cfg.learner_num_gpus > 0
    cores = (cluster.gpu_node_cpus if in_actor else 0) or cluster.learner_cores
    threads = config.train.torch_threads or max(1, cores // learners)
    peer_cpus = ray_cfg.learner_num_cpus or actor_cpus
    groups = schedule.groups
    return Plan(
        backend=backend, mode=ray_cfg.mode, num_envs=schedule.num_envs, num_groups=g,
        max_steps=schedule.max_steps, workers=workers,
        worker_envs=tuple(schedule.worker_ranges),
        worker_groups=tuple(tuple(int(x) for x in sorted(set(groups[lo:hi])))
                            for lo, hi in schedule.worker_ranges),
        actor_cpus=actor_cpus, actor_threads=max(1, math.floor(actor_cpus)),
        learners=learners, learner_envs=tuple(schedule.learner_envs(learners)),
        learner_threads=threads, peer_cpus=peer_cpus,
        peer_threads=(max(1, math.floor(ray_cfg.learner_num_cpus))
                      if ray_cfg.learner_num_cpus else threads),
        learner_gpus=ray_cfg.learner_num_gpus,
        learner_in="process" if backend == "inline" else "actor" if in_actor else "driver",
        evaluation=backend == "ray" and ray_cfg.eval_every_updates > 0,
        memory=_memory(config, schedule))


def _actor_cpus(config: Config, workers: int, cluster: Cluster) -> float:
    """Ray CPUs per actor (rollout, evaluation, and learners after the first unless
    `ray.learner_num_cpus` sizes them): `ray.cpus_per_worker`, or the cluster's CPUs shared
    out (at most 1), rounded down to Ray's resource granularity of 1e-4."""
    ray_cfg = config.ray
    if ray_cfg.cpus_per_worker:
        return ray_cfg.cpus_per_worker
    peers = 0 if ray_cfg.learner_num_cpus else ray_cfg.num_learners - 1
    actors = workers + peers + (1 if ray_cfg.eval_every_updates else 0)
    return math.floor(min(1.0, cluster.cpus / actors) * 1e4) / 1e4


def _memory(config: Config, schedule: Schedule) -> dict[str, int]:
    """`tagrl.resources.planned_memory`, imported when a plan is made: it sizes the networks
    (torch), which the command line's parser does not need."""
    from tagrl.resources import planned_memory

    return planned_memory(config, schedule)
