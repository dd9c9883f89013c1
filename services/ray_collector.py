"""RayCollector: the trainer's fragments from W Ray rollout actors (`tagrl train --backend ray`).

Actor w owns a contiguous range of envs (`tagrl.rl.schedule.worker_env_ids`; how many actors,
their groups and CPUs: the run's plan, `tagrl.plan`), all placed by one placement group.
Per update the learner puts the weights once (`ray.put`) and every actor collects T steps with
them into the learner's [T, E, ...] rollout: actors on the learner's node write their envs'
slice in place (`services.shared_rollouts`: the learner's buffers in shared memory), others
return theirs through the object store and the learner copies them in as they arrive. The
learner trains on that rollout with the same code as the inline backend. With data-parallel
learners (`ray.num_learners`, `services.peer_learners`) that rollout holds only the first
learner's actors' envs; the other actors return their rollouts as objects of their own, whose
refs the fragment hands on (`Fragment.peer_parts`) to the learners that train on them.

sync: the learner waits for the fragments of its newest weights (policy lag 0; the same
fragments as `InlineCollector`). overlap: before the learner updates on fragment v, the actors
start fragment v+1 with the weights they have, so collection and update run at once (policy lag
1). The PPO ratio uses the log-probabilities that the behaviour policy recorded. A checkpoint
taken while a fragment is in flight stores the env state from the fragment's start and its
weights, and a resumed run collects that fragment again: resumption stays exact.

Faults: an actor that dies (`RayActorError`: killed, OOM, its node gone) or returns nothing
for `ray.fragment_timeout_s` is replaced by a new one in its placement-group bundle (Ray moves
the bundle if the node is gone), warmed up to its group's time offset with the newest weights;
its share of the fragments in flight is collected again by the replacement, so a fragment is
never half used or counted twice. More than `ray.max_restarts` failures of one actor end the run
(`CollectorError`) with the last checkpoint intact.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import ray
from ray.util.placement_group import placement_group, remove_placement_group
from ray.util.scheduling_strategies import PlacementGroupSchedulingStrategy

from services import ray_cluster
from services.actor_calls import ActorLost, get_within
from services.rollout_actor import RolloutActor, Weights, model_weights
from services.shared_rollouts import SharedRollouts
from tagrl.config import Config, ConfigError
from tagrl.log import LOG
from tagrl.plan import Plan
from tagrl.rl.buffer import Rollout
from tagrl.rl.collector import CollectorError, concat_states, slice_state
from tagrl.rl.models import ActorCritic, config_map_layout
from tagrl.rl.rollout import Episodes, Fragment, Timings

PLACEMENT_TIMEOUT_S = 120.0
# Allowance for a (new) actor's process to start, import and compile its kernels, on top of
# the work of a call; a warm-up is up to G - 1 fragments' worth of steps.
ACTOR_START_S = 120.0


class RayCollector:
    """W `RolloutActor`s in one placement group behind the `Collector` interface; needs a
    connected Ray (`ray.init()`)."""

    def __init__(self, config: Config, plan: Plan, seed: int):
        self._pg = None
        self._shared: SharedRollouts | None = None
        self.actors: list[Any] = []
        try:
            self._start(config, plan, seed)
        except BaseException:
            self.close()
            raise

    def _start(self, config: Config, plan: Plan, seed: int) -> None:
        schedule = plan.schedule
        g = schedule.num_groups
        self.mode = plan.mode
        self.num_workers = plan.workers
        self.ranges = list(plan.worker_envs)
        cpus, strategy = plan.actor_cpus, config.ray.placement_strategy
        self._pg = placement_group([{"CPU": cpus}] * self.num_workers, strategy=strategy)
        ready, _ = ray.wait([self._pg.ready()], timeout=PLACEMENT_TIMEOUT_S)
        if not ready:
            here = ray_cluster.probe()
            raise ConfigError(
                f"ray.placement_strategy: {strategy} cannot place {self.num_workers} actors x "
                f"{cpus:g} CPUs on this cluster ({here.nodes} nodes, {here.cpus:g} CPUs) "
                f"within {PLACEMENT_TIMEOUT_S:g} s")
        offsets, steps = schedule.offsets, schedule.steps
        cfg_dict = config.to_dict()
        self._cpus = cpus
        self._actor_args = [(cfg_dict, w, np.arange(lo, hi), offsets[lo:hi], steps, seed,
                             plan.actor_threads, self.mode == "overlap")
                            for w, (lo, hi) in enumerate(self.ranges)]
        self.max_restarts, self.timeout_s = config.ray.max_restarts, config.ray.fragment_timeout_s
        # calls other than a fragment: warm-ups (up to G fragments) and state, queued behind one
        self._call_timeout_s = self.timeout_s * g + ACTOR_START_S
        self.restarts = [0] * self.num_workers  # per actor, over the run
        self.relaunched_parts = 0  # actors' shares of fragments collected again after a fault
        # In shared memory where /dev/shm has room, one rollout per fragment in flight (the
        # actors fill the next while the learner trains on this one); otherwise one, which
        # the parts are copied into when they are gathered, after the previous update.
        # With data-parallel learners (ray.num_learners) these hold only the first learner's
        # envs, 0..own-1, of its actors 0..W0-1; the other actors' parts go to their learners.
        self.learner_workers = schedule.learner_workers(plan.learners)
        self.own_workers = self.learner_workers[0][1]
        own = self.ranges[self.own_workers - 1][1]
        self._shared = (SharedRollouts.create(config, ray.get_runtime_context().get_node_id(),
                                              own, steps, 2 if self.mode == "overlap" else 1)
                        if config.ray.shared_memory else None)
        if self._shared is None:
            self.rollouts = [Rollout.allocate(config.env, own, steps, config_map_layout(config),
                                              config.train.tpm_dtype)]
        else:
            self.rollouts = self._shared.rollouts
            self._actor_args = [(*args, self._shared.spec if w < self.own_workers else None)
                                for w, args in enumerate(self._actor_args)]
        self._launched = 0  # fragments launched: fragment i goes into rollout i % len
        self.in_place: set[int] = set()  # actors whose last part was written into shared memory
        self.actors = [self._new_actor(w) for w in range(self.num_workers)]
        self.buffer_bytes = self.rollouts[0].nbytes
        self._weights: tuple[int, Weights, ray.ObjectRef] | None = None
        # Fragments in flight, oldest first (overlap: the one being gathered and the next).
        self._in_flight: deque[_InFlight] = deque()
        # Overlap mode, nothing in flight: the weights the next fragment is to be collected
        # with (kept at the last update, or read from a checkpoint taken with one in flight).
        self._next: tuple[int, Weights] | None = None
        self._broadcast_s = 0.0
        self._restarted: list[int] = []  # since the last fragment
        self._rewarm_env_steps = 0

    def _new_actor(self, w: int) -> Any:
        return RolloutActor.options(
            num_cpus=self._cpus,
            scheduling_strategy=PlacementGroupSchedulingStrategy(
                self._pg, placement_group_bundle_index=w),
        ).remote(*self._actor_args[w])

    # ----------------------------------------------------------------------- Collector
    def warmup(self, model: ActorCritic) -> int:
        version, _, ref = self._put(model, 0)
        # an actor replaced meanwhile was warmed up by its replacement (counted there)
        return sum(self._all(lambda a, w: a.warmup.remote(ref, version), "warm-up", redo=False))

    def collect(self, model: ActorCritic, version: int, last: bool = False) -> Fragment:
        if not self._in_flight:
            if self._next is not None:
                behaviour, weights = self._next
                self._next = None
                self._launch(behaviour, weights, ray.put(weights))
            else:
                self._launch(*self._put(model, version))
        if self.mode == "overlap":  # the next fragment is collected with today's weights
            if last:  # ... by a resumed run, if any: keep them for the checkpoint
                self._next = self._put(model, version)[:2]
            else:
                self._launch(*self._put(model, version))
        return self._gather(self._in_flight[0])

    def state_dict(self) -> dict[str, Any]:
        in_flight = bool(self._in_flight)
        parts = self._all(lambda a, w: a.state_dict.remote(at_fragment_start=in_flight),
                          "state_dict")
        state = concat_states(parts)
        upcoming = ((self._in_flight[0].version, self._in_flight[0].weights) if in_flight
                    else self._next)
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
        parts = [slice_state(state, lo, hi) for lo, hi in self.ranges]
        self._all(lambda a, w: a.load_state_dict.remote(parts[w]), "resume")

    def describe(self) -> dict[str, Any]:
        return {"backend": "ray", "workers": self.num_workers, "mode": self.mode}

    def close(self) -> None:
        for actor in self.actors:
            ray.kill(actor)
        self.actors = []
        if self._pg is not None:
            remove_placement_group(self._pg)
            self._pg = None
        if self._shared is not None:
            self._shared.close()
            self._shared = None

    # ----------------------------------------------------------------------- failures
    def _all(self, call: Callable[..., ray.ObjectRef], what: str, redo: bool = True) -> list:
        """`call(actor, w)` on every actor, then the results in actor order; a failed actor
        is replaced and, with `redo`, called again (else its result is 0)."""
        def launch(w: int) -> ray.ObjectRef:
            return call(self.actors[w], w)

        refs = [launch(w) for w in range(self.num_workers)]
        out = []
        for w, ref in enumerate(refs):
            result = self._result(w, ref, what)
            while result is _REPLACED and redo:
                result = self._result(w, launch(w), what)
            out.append(0 if result is _REPLACED else result)
        return out

    def _result(self, w: int, ref: ray.ObjectRef, what: str) -> Any:
        """Actor w's result of `ref`; if the actor died or hung, it is replaced and the result
        is `_REPLACED`. An error raised inside the actor (a bug, not a fault) ends the run."""
        timeout = self.timeout_s if what == "collection" else self._call_timeout_s
        try:
            return get_within(ref, timeout, what)
        except ActorLost as lost:
            self._replace(w, str(lost))
        except ray.exceptions.RayTaskError as exc:
            raise CollectorError(f"a rollout actor failed during {what}: "
                                 f"{type(exc.cause).__name__}: {exc.cause}") from None
        return _REPLACED

    def _replace(self, w: int, reason: str) -> None:
        """A new actor w in the old one's bundle, warmed up to its group's time offset with the
        newest weights, with the fragments in flight relaunched on it: the old actor's share of
        them is dropped, never half used. More than `ray.max_restarts` end the run."""
        lo, hi = self.ranges[w]
        self.restarts[w] += 1
        n, limit = self.restarts[w], self.max_restarts
        if n > limit:
            raise CollectorError(f"rollout actor {w} (envs {lo}..{hi - 1}) {reason}, failure "
                                 f"{n} > ray.max_restarts = {limit}; the last checkpoint in "
                                 "run.out_dir is intact and --resume continues from it")
        LOG.warning(f"rollout actor {w} (envs {lo}..{hi - 1}) {reason}: restarting it "
                    f"({n} of ray.max_restarts = {limit})")
        ray.kill(self.actors[w], no_restart=True)
        self.actors[w] = self._new_actor(w)
        self._restarted.append(w)
        if self._weights is not None:
            version, _, ref = self._weights
            steps = self._result(w, self.actors[w].warmup.remote(ref, version), "warm-up")
            if steps is _REPLACED:
                return  # it failed again: its replacement warmed up and relaunched
            self._rewarm_env_steps += steps
        for flight in self._in_flight:
            self._collect(w, flight)
            self.relaunched_parts += 1

    # ----------------------------------------------------------------------- internals
    def _put(self, model: ActorCritic, version: int) -> tuple[int, Weights, ray.ObjectRef]:
        """The weights of `version` in the object store, put once per version."""
        if self._weights is None or self._weights[0] != version:
            t0 = time.perf_counter()
            weights = model_weights(model)
            self._weights = (version, weights, ray.put(weights))
            self._broadcast_s += time.perf_counter() - t0
        return self._weights

    def _launch(self, version: int, weights: Weights, ref: ray.ObjectRef) -> None:
        slot = self._launched % len(self.rollouts)
        self._launched += 1
        flight = _InFlight(version, weights, ref, slot, [None] * self.num_workers,
                           [None] * self.num_workers)
        for w in range(self.num_workers):
            self._collect(w, flight)
        self._in_flight.append(flight)

    def _collect(self, w: int, flight: _InFlight) -> None:
        """Start actor w's part of `flight`: into this learner's rollout, or (another
        learner's actor) with its rollout as an object of its own."""
        actor = self.actors[w]
        if w < self.own_workers:
            flight.parts[w] = actor.collect.remote(flight.ref, flight.version, flight.slot)
        else:
            flight.parts[w], flight.data[w] = actor.collect_apart.remote(flight.ref,
                                                                         flight.version)

    def _gather(self, flight: _InFlight) -> Fragment:
        """Copy the actors' parts of `flight` into the learner's rollout as they arrive (a
        replaced actor's part: the one its replacement collects)."""
        tm = Timings(broadcast=self._broadcast_s)
        self._broadcast_s = 0.0
        episodes, workers = [], []
        waiting = set(range(self.num_workers))
        while waiting:
            refs = {flight.parts[w]: w for w in waiting}
            t0 = time.perf_counter()
            done, _ = ray.wait(list(refs), num_returns=1, timeout=self.timeout_s)
            t1 = time.perf_counter()
            tm.wait += t1 - t0
            if not done:
                for w in sorted(waiting):
                    self._replace(w, f"returned no fragment for {self.timeout_s:g} s "
                                     "(ray.fragment_timeout_s)")
                continue
            w = refs[done[0]]
            part = self._result(w, done[0], "collection")
            if part is _REPLACED:
                continue
            if w >= self.own_workers:
                pass  # another learner's part: its rollout stays in the object store for it
            elif part.rollout is None:  # written in place
                self.in_place.add(w)
            else:
                self.in_place.discard(w)
                self.rollouts[flight.slot].put(self.ranges[w][0], part.rollout)
            episodes.append(part.episodes)
            workers += part.workers
            tm.add(part.timings)
            tm.transfer += time.perf_counter() - t1
            waiting.discard(w)
        self._in_flight.popleft()
        workers.sort(key=lambda x: x.worker)
        restarted, self._restarted = tuple(self._restarted), []
        rewarm, self._rewarm_env_steps = self._rewarm_env_steps, 0
        peer_parts = tuple(tuple(flight.data[lo:hi]) for lo, hi in self.learner_workers[1:])
        return Fragment(self.rollouts[flight.slot], Episodes.merge(episodes), flight.version,
                        tm, tuple(workers), restarted, rewarm, peer_parts)


@dataclass
class _InFlight:
    """A fragment being collected: its behaviour weights (and their object ref), the rollout it
    fills and each actor's part."""

    version: int
    weights: Weights
    ref: ray.ObjectRef
    slot: int  # the learner's rollout it goes into
    parts: list[ray.ObjectRef]  # each actor's Fragment
    data: list[ray.ObjectRef | None]  # the rollouts of other learners' actors' parts


_REPLACED = object()  # `_result` of an actor that failed and was replaced
