"""The trainer: one training loop for every backend.

collect (a `Collector`: in-process or Ray actors) -> the learner group's update (advantages,
batch, `Learner.update` on every rank: `tagrl.rl.learner_group`), with progress on stderr, a
metrics log, atomic checkpoints, exact resumption and one JSON summary, all where the run's
plan (`tagrl.plan`) puts them. Backends differ only in where fragments come from and where
the other learners run.
"""

from __future__ import annotations

import contextlib
import copy
import signal
import threading
import time
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np
import torch

from tagrl.config import Config
from tagrl.errors import RunError
from tagrl.log import say
from tagrl.plan import Plan
from tagrl.resources import check_memory
from tagrl.rl.buffer import paper_layout_bytes, rollout_bytes
from tagrl.rl.checkpoint import CheckpointError, load_weights
from tagrl.rl.collector import Collector, InlineCollector
from tagrl.rl.learner_group import LearnerGroup, Peers, Update
from tagrl.rl.models import build_model, config_map_layout
from tagrl.rl.rollout import EpisodeStats, Fragment, Timings
from tagrl.run_dir import CHECKPOINT, RunDir, checkpoint_bytes
from tagrl.summary import Counters, summarize
from tagrl.warm_start import warm_start

# Builds the collector of a backend from the config, the run's plan and the envs' seed.
CollectorFactory = Callable[[Config, Plan, int], Collector]


def inline_collector(config: Config, plan: Plan, seed: int) -> Collector:
    """The inline backend's collector: one worker in this process over all E envs."""
    return InlineCollector(config, plan.schedule, seed)


class StopRequest:
    """SIGINT / SIGTERM ask the loop to stop at the next update boundary (a second SIGINT
    aborts at once), so an interrupted run still ends with a consistent checkpoint.
    `on_request` passes the request on (the driver of a learner actor tells the actor)."""

    def __init__(self, say: Callable[[str], None],
                 on_request: Callable[[], object] | None = None):
        self.requested = False
        self._say, self._on_request = say, on_request

    def request(self, why: str) -> None:
        self.requested = True
        self._say(f"{why}: finishing this update, then saving a checkpoint (Ctrl-C again "
                  "aborts)")
        if self._on_request is not None:
            self._on_request()

    def _handle(self, signum, frame) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.request(signal.Signals(signum).name)

    @contextlib.contextmanager
    def installed(self):
        if threading.current_thread() is not threading.main_thread():
            yield  # signals reach the main thread only
            return
        old = {sig: signal.signal(sig, self._handle) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)


class TrainObserver(Protocol):
    """Sees the loop without changing it (the service's metrics, its evaluation actor)."""

    def on_start(self, trainer: Trainer) -> None:
        """After the warm-up (or the resume), before the first update of this run."""
        ...

    def on_update(self, trainer: Trainer, record: dict, fragment: Fragment, collect_s: float,
                  learn_s: float) -> None:
        """After each update: its metrics record, the fragment it trained on, the seconds the
        learner spent getting the fragment and learning from it."""
        ...

    def on_end(self, trainer: Trainer, summary: dict) -> None:
        """After the last checkpoint; it may add its own keys to the summary."""
        ...


def projection(config: Config, env_steps: int, rate: float, elapsed_s: float = 0.0) -> str:
    """The progress line after a run's first update: how long the rest of its env-step budget
    will take at the first update's own rate (not counting the warm start and warm-up before
    it), and whether the time budget, of which `elapsed_s` is spent, stops it first (at what
    count)."""
    left = max(config.train.total_env_steps - env_steps, 0)
    seconds = left / max(rate, 1e-9)
    line = (f"projected: {config.train.total_env_steps:,} env-steps at {rate:,.0f}/s, about "
            f"{_duration(seconds)} more")
    budget = config.train.time_budget_s
    if budget and seconds > budget - elapsed_s:
        line += (f"; train.time_budget_s ({budget:g} s) stops it first, at about "
                 f"{env_steps + int(rate * max(budget - elapsed_s, 0.0)):,} env-steps")
    return line


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class Trainer:
    """Connects a collector, the model and the learner group, and runs the training loop.

    `plan` is the run's (`tagrl.plan.plan_run`; `tagrl.plan.inline_plan` for this process
    alone): its schedule, the learner's torch threads and its planned memory, checked against
    the memory available before anything is allocated; it goes to run.out_dir/plan.json.
    `self.model` (CPU) is what the collector acts with and the checkpoint stores; with a
    `device` other than the CPU the learners update a copy there, and its weights are copied
    back after each update. `peers` are the group's other data-parallel learners (None: a
    group of one).
    """

    def __init__(self, config: Config, plan: Plan, *,
                 make_collector: CollectorFactory = inline_collector, resume: bool = False,
                 device: str = "cpu", observers: Sequence[TrainObserver] = (),
                 peers: Peers | None = None):
        self.config, self.observers, self.plan = config, tuple(observers), plan
        self.schedule = plan.schedule
        check_memory(config, plan.memory)  # before anything is allocated

        cfg = config
        torch.set_num_threads(self.plan.learner_threads)
        seeds = np.random.SeedSequence(cfg.train.seed).generate_state(4)
        self._warm_start_seed = int(seeds[3])  # the planner's envs and the cloning's order
        self.model = build_model(cfg, int(seeds[0]))
        self.device = torch.device(device)
        learner_model = (self.model if self.device.type == "cpu"
                         else copy.deepcopy(self.model).to(self.device))
        self.learners = LearnerGroup(learner_model, cfg.ppo, int(seeds[1]), peers)
        self.learner = self.learners.learner  # rank 0: its weights are the run's
        self.last_update: Update | None = None
        self.stop = StopRequest(self._say)
        self.episodes = EpisodeStats(window=cfg.tagrl.num_envs)
        self.counters = Counters()
        self._skipped_in_row = 0
        needed = checkpoint_bytes(config, self.model)
        self.run_dir = RunDir(config)
        saved = self.run_dir.open(config, resume, self._say, needed, fits=self._restore)
        try:
            self.learners.load()
            self.collector = make_collector(cfg, self.plan, int(seeds[2]))
        except BaseException:
            self.run_dir.close()
            raise
        try:
            if saved is not None:
                self.collector.load_state_dict(saved[1]["collector"])
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """The collector closed and the run folder released (again: nothing more)."""
        self.collector.close()
        self.run_dir.close()

    def _restore(self, config: Config, state: dict) -> None:
        """A checkpoint's weights, optimiser state, episode statistics and counters, loaded
        into this run's parts; one that does not fit them is a CheckpointError, so that
        `CheckpointStore.load_newest` passes it over for an older one (whose state then
        overwrites whatever this one loaded)."""
        try:
            load_weights(self.model, state)
            if self.learner.model is not self.model:  # the learner's copy on its device
                self.learner.model.load_state_dict(self.model.state_dict())
            self.learner.load_state_dict(state["learner"])
            self.episodes.load_state_dict(state["episodes"])
            self.counters = Counters(**state["counters"])
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as exc:
            raise CheckpointError(f"its state does not fit this run ({exc!s:.200})") from None

    # ----------------------------------------------------------------------- sizes
    def buffer_report(self) -> dict[str, int]:
        cfg = self.config
        e, t_max, dtype = cfg.tagrl.num_envs, cfg.env.max_steps, cfg.train.tpm_dtype
        return {
            "buffer_bytes": self.collector.buffer_bytes,
            "buffer_bytes_full_episode": rollout_bytes(cfg.env, e, t_max,
                                                       config_map_layout(cfg), dtype),
            "paper_layout_bytes": paper_layout_bytes(cfg.env, e, self.schedule.steps),
            "paper_layout_bytes_full_episode": paper_layout_bytes(cfg.env, e, t_max),
        }

    # ----------------------------------------------------------------------- loop
    def run(self) -> dict:
        """Train until `train.total_env_steps`, `train.time_budget_s` or Ctrl-C / SIGTERM
        (which finish the current update and checkpoint); returns the JSON summary. The
        collector is closed and the folder released at the end."""
        try:
            return self._run()
        finally:
            self.close()

    def _run(self) -> dict:
        cfg, c = self.config, self.counters
        self.run_dir.start(cfg, c.updates, self.plan.to_dict())
        self._start, self._wall0 = time.perf_counter(), c.wall_s
        steps_at_start, updates_at_start = c.env_steps, c.updates
        self._timings = Timings()
        reduced_at_start = 0.0 if self.learner.reduce is None else self.learner.reduce.seconds
        if c.updates == 0 and c.warmup_env_steps == 0:
            if cfg.warm_start.planner_episodes:
                self._warm_start()
            sch = self.schedule
            self._say(f"warm-up: {sch.num_groups} groups, offsets up to {sch.max_offset} steps")
            c.warmup_env_steps = self.collector.warmup(self.model)
        budget = cfg.train.time_budget_s
        where = self.collector.describe()
        self._say(f"training: {cfg.tagrl.num_envs} envs x {self.schedule.steps} steps per update, "
                  f"until {cfg.train.total_env_steps:,} env-steps"
                  + (f" or {budget:g} s" if budget else "")
                  + f" ({where['backend']}, {where['workers']} rollout "
                  f"worker{'s' * (where['workers'] != 1)}, {where['mode']})")
        for observer in self.observers:
            observer.on_start(self)
        stop = self.stop
        last_log = time.perf_counter()
        with self.run_dir.metrics_log() as log_record, stop.installed():
            while (c.env_steps < cfg.train.total_env_steps and not stop.requested
                   and not (budget and time.perf_counter() - self._start >= budget)):
                before, steps_before = time.perf_counter(), c.env_steps
                record = self._one_update()
                log_record(record)
                if c.updates == updates_at_start + 1:
                    now = time.perf_counter()
                    rate = (c.env_steps - steps_before) / max(now - before, 1e-9)
                    self._say(projection(cfg, c.env_steps, rate, now - self._start))
                limit = cfg.train.max_skipped_updates
                if c.updates % cfg.train.checkpoint_every == 0 or self._skipped_in_row >= limit:
                    self.save()
                if self._skipped_in_row >= limit:  # the weights are the last good ones
                    raise RunError(f"{limit} updates in a row skipped "
                                   f"(train.max_skipped_updates = {limit}), the last for "
                                   f"{record['skipped']}; the last good weights are in "
                                   f"{self.run_dir.path / CHECKPOINT}")
                if time.perf_counter() - last_log >= cfg.train.log_every_s:
                    last_log = time.perf_counter()
                    self._progress(record)
        self.save()
        if self.learner.reduce is not None:
            self._timings.allreduce = self.learner.reduce.seconds - reduced_at_start
        if stop.requested:
            stopped = "interrupt"
        elif c.env_steps >= cfg.train.total_env_steps:
            stopped = "total_env_steps"
        else:
            stopped = "time_budget_s"
        summary = summarize(
            where={**where, "learners": self.learners.size},
            counters=c, episodes=self.episodes, timings=self._timings,
            buffers=self.buffer_report(), device=str(self.device),
            checkpoint=str(self.run_dir.path / CHECKPOINT), stopped=stopped,
            run_s=time.perf_counter() - self._start, steps_this_run=c.env_steps - steps_at_start,
            updates_this_run=c.updates - updates_at_start)
        for observer in self.observers:
            observer.on_end(self, summary)
        return summary

    def _warm_start(self) -> None:
        """Behaviour cloning from the planner (`tagrl.warm_start`) into the learner's model,
        then its weights to the acting model and the other learners."""
        steps = warm_start(self.learner.model, self.config, self._warm_start_seed, self._say)
        if self.learner.model is not self.model:
            self.model.load_state_dict(self.learner.model.state_dict())
        self.learners.load()
        self.counters.warm_start_env_steps = steps

    def _one_update(self) -> dict:
        """Collect one fragment, estimate advantages, update; returns the metrics record."""
        cfg, c = self.config, self.counters
        per_update = self.schedule.env_steps_per_update
        last = c.env_steps + per_update >= cfg.train.total_env_steps
        t_collect = time.perf_counter()
        fragment = self.collector.collect(self.model, c.updates, last=last)
        collect_s = time.perf_counter() - t_collect
        self._timings.add(fragment.timings)
        self.episodes.add(fragment.episodes)
        c.actor_restarts += len(fragment.restarted)
        c.warmup_env_steps += fragment.rewarm_env_steps
        lag = c.updates - fragment.policy_version
        t0 = time.perf_counter()
        update = self.last_update = self.learners.update(fragment)
        if update.skipped is None:
            self._skipped_in_row = 0
            if self.learner.model is not self.model:
                self.model.load_state_dict(self.learner.model.state_dict())
        else:
            self._skip(update.skipped)
        self._timings.batch += update.batch_s
        self._timings.update += update.update_s
        c.updates += 1
        c.env_steps += per_update
        c.policy_lag_max = max(c.policy_lag_max, lag)
        c.wall_s = self._wall0 + time.perf_counter() - self._start
        recent = self.episodes.mean_return()
        if recent is not None and (c.best_return is None or recent > c.best_return):
            c.best_return = recent
        record = {
            "update": c.updates, "env_steps": c.env_steps, "wall_s": round(c.wall_s, 3),
            "env_steps_per_s": round(c.env_steps / max(c.wall_s, 1e-9), 1),
            "return": recent, "found_probability": self.episodes.mean_found(),
            "episodes": self.episodes.finished, "policy_lag": lag, "skipped": update.skipped,
            **update.stats,
        }
        for observer in self.observers:
            observer.on_update(self, record, fragment, collect_s, time.perf_counter() - t0)
        return record

    def _skip(self, why: str) -> None:
        """An update with NaN/inf was dropped (the learner kept its state)."""
        c = self.counters
        c.skipped_updates += 1
        self._skipped_in_row += 1
        if c.skipped_updates == 1:
            self._say(f"update {c.updates + 1} skipped: {why}; weights and optimiser state "
                      "kept (counted in skipped_updates; logged once)")

    def request_stop(self) -> None:
        """Stop after the current update, as SIGINT does (for a trainer off the main thread)."""
        self.stop.request("stop requested")

    def save(self) -> None:
        """Atomically write this update's checkpoint (`RunDir.save`: the history under
        run.out_dir/checkpoints/, the newest also as run.out_dir/checkpoint.pt)."""
        c = self.counters
        state = {
            "model": self.model.state_dict(),
            "learner": self.learner.state_dict(),
            "collector": self.collector.state_dict(),
            "episodes": self.episodes.state_dict(),
            "counters": c.__dict__.copy(),
        }
        self.run_dir.save(self.config, state, c.updates, c.env_steps)

    def _progress(self, r: dict) -> None:
        ret = "-" if r["return"] is None else f"{r['return']:.3f}"
        found = "-" if r["found_probability"] is None else f"{r['found_probability']:.3f}"
        learned = ("skipped (non-finite)" if r["skipped"] else
                   f"kl {r['approx_kl']:.4f}  clip {r['clip_frac']:.3f}  "
                   f"ev {r['explained_variance']:.3f}")
        self._say(f"update {r['update']:5d}  env-steps {r['env_steps']:>11,}  "
                  f"{r['env_steps_per_s']:>9,.0f}/s  return {ret}  found {found}  {learned}")

    def _say(self, text: str) -> None:
        say(text)
