"""RayCollector: the trainer's fragments from W Ray rollout actors (`tagrl train --backend ray`).

Actor w owns a contiguous range of envs (`tagrl.rl.schedule.worker_env_ids`: by default one
time-offset group each), all actors placed by one placement group. Per update the learner puts
the weights once (`ray.put`) and every actor collects T steps with them; the learner copies
the W fragments, as they arrive, into its own [T, E, ...] rollout -- the one copy it pays --
and trains on it with the same code as the inline backend.

sync: the learner waits for the fragments of its newest weights (policy lag 0; the same
fragments as `InlineCollector`). overlap: before the learner updates on fragment v, the actors
start fragment v+1 with the weights they have, so collection and update run at once (policy lag
1). The PPO ratio uses the log-probabilities that the behaviour policy recorded. A checkpoint
taken while a fragment is in flight stores the env state from the fragment's start and its
weights, and a resumed run collects that fragment again: resumption stays exact.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import ray
from ray.util.placement_group import placement_group, remove_placement_group
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from services.rollout_actor import RolloutActor, Weights, model_weights
from tagrl.config import Config, ConfigError
from tagrl.rl.buffer import Rollout
from tagrl.rl.collector import CollectorError, concat_states, slice_state
from tagrl.rl.models import ActorCritic, config_map_layout
from tagrl.rl.rollout import Episodes, Fragment, Timings
from tagrl.rl.schedule import fragment_steps, group_offsets, worker_env_ids

PLACEMENT_TIMEOUT_S = 120.0


def cpu_share(config: Config) -> float:
    """Ray CPUs per actor (rollout and evaluation): `ray.cpus_per_worker`, or the cluster's
    CPUs shared out (at most 1), rounded down to Ray's resource granularity of 1e-4."""
    if config.ray.cpus_per_worker:
        return config.ray.cpus_per_worker
    actors = config.ray.workers(config.tagrl.num_groups) + (
        1 if config.ray.eval_every_updates else 0)
    cpus = ray.cluster_resources().get("CPU", 0.0)
    return math.floor(min(1.0, cpus / actors) * 1e4) / 1e4


class RayCollector:
    """W `RolloutActor`s in one placement group behind the `Collector` interface; needs a
    connected Ray (`ray.init()`)."""

    def __init__(self, config: Config, seed: int):
        self._pg = None
        self.actors: list[Any] = []
        try:
            self._start(config, seed)
        except BaseException:
            self.close()
            raise

    def _start(self, config: Config, seed: int) -> None:
        e, g, t_max = config.tagrl.num_envs, config.tagrl.num_groups, config.env.max_steps
        self.mode = config.ray.mode
        self.num_workers = config.ray.workers(g)
        self.ranges = [(int(ids[0]), int(ids[-1]) + 1)
                       for ids in worker_env_ids(e, g, self.num_workers)]
        cpus = cpu_share(config)
        total = ray.cluster_resources().get("CPU", 0.0)
        if cpus <= 0 or cpus * self.num_workers > total + 1e-9:
            raise ConfigError(f"ray.cpus_per_worker: {self.num_workers} actors x {cpus:g} CPUs "
                              f"do not fit the cluster's {total:g} CPUs")
        nodes = sum(1 for n in ray.nodes() if n["Alive"])
        strategy = config.ray.placement_strategy
        if strategy == "STRICT_SPREAD" and nodes < self.num_workers:
            raise ConfigError(f"ray.placement_strategy: STRICT_SPREAD needs a node per rollout "
                              f"actor ({self.num_workers}); the cluster has {nodes} node"
                              f"{'s' * (nodes != 1)}")
        self._pg = placement_group([{"CPU": cpus}] * self.num_workers, strategy=strategy)
        ready, _ = ray.wait([self._pg.ready()], timeout=PLACEMENT_TIMEOUT_S)
        if not ready:
            raise ConfigError(
                f"ray.placement_strategy: {strategy} cannot place "
                f"{self.num_workers} actors x {cpus:g} CPUs on this cluster ({nodes} nodes, "
                f"{total:g} CPUs) within {PLACEMENT_TIMEOUT_S:g} s")
        offsets = group_offsets(e, g, t_max)
        steps = fragment_steps(t_max, g)
        threads = max(1, math.floor(cpus))
        cfg_dict = config.to_dict()
        self.actors = [
            RolloutActor.options(
                num_cpus=cpus,
                scheduling_strategy=PlacementGroupSchedulingStrategy(
                    self._pg, placement_group_bundle_index=w),
            ).remote(cfg_dict, w, np.arange(lo, hi), offsets[lo:hi], steps, seed, threads,
                     self.mode == "overlap")
            for w, (lo, hi) in enumerate(self.ranges)
        ]
        self.rollout = Rollout.allocate(config.env, e, steps, config_map_layout(config),
                                        config.train.tpm_dtype)
        self.buffer_bytes = self.rollout.nbytes
        self._weights: tuple[int, Weights, ray.ObjectRef] | None = None
        # The fragment in flight: (behaviour version, its weights, the actors' result refs).
        self._pending: tuple[int, Weights, list[ray.ObjectRef]] | None = None
        # Overlap mode, nothing in flight: the weights the next fragment is to be collected
        # with (kept at the last update, or read from a checkpoint taken with one in flight).
        self._next: tuple[int, Weights] | None = None
        self._broadcast_s = 0.0

    # ----------------------------------------------------------------------- Collector
    def warmup(self, model: ActorCritic) -> int:
        version, _, ref = self._put(model, 0)
        return sum(self._get([a.warmup.remote(ref, version) for a in self.actors], "warm-up"))

    def collect(self, model: ActorCritic, version: int, last: bool = False) -> Fragment:
        if self._pending is None:
            if self._next is not None:
                behaviour, weights = self._next
                self._next = None
                self._launch(behaviour, weights, ray.put(weights))
            else:
                self._launch(*self._put(model, version))
        behaviour, _, refs = self._pending
        self._pending = None
        if self.mode == "overlap":  # the next fragment is collected with today's weights
            if last:  # ... by a resumed run, if any: keep them for the checkpoint
                self._next = self._put(model, version)[:2]
            else:
                self._launch(*self._put(model, version))
        return self._gather(refs, behaviour)

    def state_dict(self) -> dict[str, Any]:
        in_flight = self._pending is not None
        parts = self._get([a.state_dict.remote(at_fragment_start=in_flight)
                           for a in self.actors], "state_dict")
        state = concat_states(parts)
        upcoming = self._pending[:2] if in_flight else self._next
        if upcoming is not None:
            state["pending"] = {"version": upcoming[0], "weights": upcoming[1]}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        state = dict(state)
        pending = state.pop("pending", None)
        if pending is not None:
            if self.mode != "overlap":
                raise ConfigError("ray.mode: this checkpoint has a fragment in flight; resume "
                                  "it with ray.mode overlap")
            weights = {k: np.asarray(v) for k, v in pending["weights"].items()}
            self._next = (int(pending["version"]), weights)
        self._get([a.load_state_dict.remote(slice_state(state, lo, hi))
                   for a, (lo, hi) in zip(self.actors, self.ranges, strict=True)], "resume")

    def describe(self) -> dict[str, Any]:
        return {"backend": "ray", "workers": self.num_workers, "mode": self.mode}

    def close(self) -> None:
        for actor in self.actors:
            ray.kill(actor)
        self.actors = []
        if self._pg is not None:
            remove_placement_group(self._pg)
            self._pg = None

    # ----------------------------------------------------------------------- internals
    @staticmethod
    def _get(refs: Any, what: str) -> Any:
        """ray.get, with actor deaths and errors inside actors as one-line CollectorErrors."""
        try:
            return ray.get(refs)
        except ray.exceptions.RayActorError as exc:
            reason = str(exc).strip().splitlines()[0]
            raise CollectorError(f"a rollout actor died during {what} ({reason}); the last "
                                 "checkpoint in run.out_dir is intact and --resume continues "
                                 "from it") from None
        except ray.exceptions.RayTaskError as exc:
            raise CollectorError(f"a rollout actor failed during {what}: "
                                 f"{type(exc.cause).__name__}: {exc.cause}") from None

    def _put(self, model: ActorCritic, version: int) -> tuple[int, Weights, ray.ObjectRef]:
        """The weights of `version` in the object store, put once per version."""
        if self._weights is None or self._weights[0] != version:
            t0 = time.perf_counter()
            weights = model_weights(model)
            self._weights = (version, weights, ray.put(weights))
            self._broadcast_s += time.perf_counter() - t0
        return self._weights

    def _launch(self, version: int, weights: Weights, ref: ray.ObjectRef) -> None:
        self._pending = (version, weights, [a.collect.remote(ref, version) for a in self.actors])

    def _gather(self, refs: list[ray.ObjectRef], behaviour: int) -> Fragment:
        """Copy the actors' fragments into the learner's rollout as they arrive."""
        tm = Timings(broadcast=self._broadcast_s)
        self._broadcast_s = 0.0
        index = {ref: w for w, ref in enumerate(refs)}
        episodes, workers = [], []
        remaining = list(refs)
        while remaining:
            t0 = time.perf_counter()
            done, remaining = ray.wait(remaining, num_returns=1)
            t1 = time.perf_counter()
            part: Fragment = self._get(done[0], "collection")
            lo, hi = self.ranges[index[done[0]]]
            for name, dst in vars(self.rollout).items():
                dst[:, lo:hi] = getattr(part.rollout, name)
            episodes.append(part.episodes)
            workers += part.workers
            tm.add(part.timings)
            tm.wait += t1 - t0
            tm.transfer += time.perf_counter() - t1
        workers.sort(key=lambda w: w.worker)
        return Fragment(self.rollout, Episodes.merge(episodes), behaviour, tm, tuple(workers))
