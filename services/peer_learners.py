"""The data-parallel learners of a Ray run (`ray.num_learners` N > 1): ranks 1..N-1 of the
run's `tagrl.rl.learner_group.LearnerGroup` as `PeerLearner` actors, `RayPeers` their
transport and placement (rank 0 is the group's own, in the driver or the learner actor).

Each learner trains on the fragments of a contiguous block of rollout actors
(`Schedule.learner_workers`). Rank 0's reach it as with one learner (in place, or through the
object store); a peer's go from its rollout actors to the peer through the object store, the
driver holding only their refs. Each update rank 0 starts the peers' updates on their parts and
runs its own, every rank the same step (`tagrl.rl.learner_group.learn`), and the N learners
all-reduce their gradients and batch statistics (`tagrl.rl.distributed`), so that together
they make the update one learner makes on the whole batch. Their weights stay equal: rank 0's
are broadcast to the rollout actors and checkpointed as with one learner, and a checkpoint
resumes with any N (`load` gives the peers rank 0's weights and optimiser state).

The learners set the group up themselves, as Ray Train's torch backend does: rank 0 names a
rendezvous address (its node's IP and a free port) and every learner joins a torch.distributed
process group there (gloo on CPUs, NCCL on GPUs). A peer that dies or hangs makes the others'
collective fail within `ray.fragment_timeout_s`; the run then ends with a `RunError` naming it,
the last checkpoint intact.
"""

from __future__ import annotations

import socket
import time
from typing import Any

import ray
import torch
from ray.util.placement_group import placement_group, remove_placement_group
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from services.actor_calls import ActorLost, get_within
from tagrl.config import Config, ConfigError, config_from_dict
from tagrl.errors import RunError, first_line
from tagrl.plan import Plan
from tagrl.rl.buffer import Rollout
from tagrl.rl.distributed import Reduce, Shard, join, leave
from tagrl.rl.learner_group import learn
from tagrl.rl.mappo import Learner
from tagrl.rl.models import build_model, config_map_layout
from tagrl.rl.rollout import Fragment, rss_bytes

PLACEMENT_TIMEOUT_S = 120.0


def backend(device: str) -> str:
    return "nccl" if device.startswith("cuda") else "gloo"


@ray.remote
class PeerLearner:
    """Learner `rank` of a group: a model and `Learner` over its envs' rows, updated with the
    others (rank 0 calls `update` once per update, with this learner's parts)."""

    def __init__(self, config: dict[str, Any], rank: int, envs: tuple[int, int],
                 worker_envs: list[tuple[int, int]], steps: int, gpu: bool, threads: int):
        cfg = config_from_dict(config)
        torch.set_num_threads(threads)
        self.rank, self.config = rank, cfg
        self.device = "cuda" if gpu and torch.cuda.is_available() else "cpu"
        self.envs, self.worker_envs = envs, worker_envs
        self.rollout = Rollout.allocate(cfg.env, envs[1] - envs[0], steps,
                                        config_map_layout(cfg), cfg.train.tpm_dtype)
        self.learner: Learner | None = None
        self.reduce: Reduce | None = None

    def ready(self) -> None:
        """Returns once the actor is built: a peer that cannot be is seen before the
        rendezvous would wait for it."""

    def join(self, address: str, world: int) -> None:
        """Join the group (returns when all N have)."""
        cfg = self.config
        self.reduce = join(address, self.rank, world, backend(self.device),
                           cfg.ray.fragment_timeout_s)
        model = build_model(cfg, seed=0).to(self.device)  # weights come from rank 0 (`load`)
        self.learner = Learner(model, cfg.ppo, seed=0,
                               shard=Shard(cfg.tagrl.num_envs, *self.envs), reduce=self.reduce)

    def load(self, state: tuple[dict[str, Any], dict[str, Any]]) -> None:
        """Rank 0's (model state, learner state)."""
        self.learner.model.load_state_dict(state[0])
        self.learner.load_state_dict(state[1])

    def update(self, *parts: Rollout) -> dict[str, Any]:
        """Copy in this learner's parts of the fragment (one per rollout actor, in order) and
        make the update with the group; returns what it cost (and `skipped`, as on rank 0)."""
        t0 = time.perf_counter()
        for (lo, _), part in zip(self.worker_envs, parts, strict=True):
            self.rollout.put(lo - self.envs[0], part)
        reduced = self.reduce.seconds
        result = learn(self.learner, self.rollout, self.config.ppo)
        return {"rank": self.rank, "busy_s": time.perf_counter() - t0,
                "allreduce_s": self.reduce.seconds - reduced, "rss_bytes": rss_bytes(),
                "skipped": result.skipped}


class RayPeers:
    """Ranks 1..N-1 (N = plan.learners > 1) as actors in one placement group: rank 0's `shard`
    and `reduce` for its `Learner`, and the peers' part of each update (`start`, `finish`);
    a `tagrl.rl.learner_group.Peers`."""

    def __init__(self, config: Config, plan: Plan, device: str = "cpu"):
        n = self.size = plan.learners
        if n < 2:
            raise ValueError(f"RayPeers: a group of {n} learner has no peers")
        self.envs = plan.learner_envs
        self.shard = Shard(plan.num_envs, *self.envs[0])
        self.peers: list[Any] = []
        self.reduce: Reduce | None = None
        self._timeout_s = config.ray.fragment_timeout_s
        gpus = plan.learner_gpus
        bundle = {"CPU": plan.peer_cpus, **({"GPU": gpus} if gpus else {})}
        self._pg = placement_group([bundle] * (n - 1), strategy=config.ray.placement_strategy)
        try:
            self._start(config, plan, device)
        except BaseException:
            self.close()
            raise

    def _start(self, config: Config, plan: Plan, device: str) -> None:
        n, cpus, gpus = self.size, plan.peer_cpus, plan.learner_gpus
        if not ray.wait([self._pg.ready()], timeout=PLACEMENT_TIMEOUT_S)[0]:
            raise ConfigError(f"ray.num_learners: {n - 1} more learners x {cpus:g} CPUs, "
                              f"{gpus:g} GPUs do not fit this cluster within "
                              f"{PLACEMENT_TIMEOUT_S:g} s")
        ranges = plan.worker_envs
        workers = plan.schedule.learner_workers(n)
        self.peers = [PeerLearner.options(
            num_cpus=cpus, num_gpus=gpus,
            scheduling_strategy=PlacementGroupSchedulingStrategy(
                self._pg, placement_group_bundle_index=r - 1),
        ).remote(config.to_dict(), r, self.envs[r], ranges[workers[r][0]:workers[r][1]],
                 plan.schedule.steps, gpus > 0, plan.peer_threads) for r in range(1, n)]
        self._results([p.ready.remote() for p in self.peers], "starting")
        address = f"{ray.util.get_node_ip_address()}:{_free_port()}"
        joined = [p.join.remote(address, n) for p in self.peers]
        self.reduce = join(address, 0, n, backend(device), self._timeout_s)
        self._results(joined, "joining the group")

    def load(self, learner: Learner) -> None:
        """Give every peer rank 0's weights and optimiser state (at the start and on resume)."""
        model = {k: v.cpu() for k, v in learner.model.state_dict().items()}
        state = ray.put((model, learner.state_dict()))
        self._results([p.load.remote(state) for p in self.peers], "loading")

    def start(self, fragment: Fragment) -> list[ray.ObjectRef]:
        """The peers' updates on their parts of `fragment`, begun."""
        return [p.update.remote(*parts)
                for p, parts in zip(self.peers, fragment.peer_parts, strict=True)]

    def finish(self, pending: list[ray.ObjectRef], failure: BaseException | None = None
               ) -> tuple[dict[str, Any], ...]:
        """The peers' reports; after rank 0's collective failed (`failure`), the RunError of
        the peer that died (found by waiting for each), or of the collective itself."""
        reports = tuple(self._results(pending, "an update"))
        if failure is not None:
            raise RunError(f"the learner group's all-reduce failed ({first_line(failure)}); "
                           "the last checkpoint in run.out_dir is intact and --auto-resume "
                           "continues from it") from None
        return reports

    def _results(self, refs: list[ray.ObjectRef], what: str) -> list[Any]:
        out = []
        for rank, ref in enumerate(refs, start=1):
            try:
                out.append(get_within(ref, self._timeout_s, what))
            except ActorLost as lost:
                raise RunError(f"learner {rank} {lost}; the last checkpoint in run.out_dir is "
                               "intact and --auto-resume continues from it (with any "
                               "ray.num_learners)") from None
        return out

    def close(self) -> None:
        for peer in self.peers:
            ray.kill(peer)
        self.peers = []
        leave()
        if self._pg is not None:
            remove_placement_group(self._pg)
            self._pg = None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("", 0))
        return s.getsockname()[1]
