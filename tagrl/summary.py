"""A training run's JSON summary: the last stdout line of `tagrl train` (and of a Ray job),
typed (`Summary`) and checked field by field when it is read back (`Summary.from_dict`)."""

from __future__ import annotations

import dataclasses
import json
import resource
from dataclasses import dataclass
from typing import Any

from tagrl.errors import RunError
from tagrl.records import read_record
from tagrl.rl.rollout import EpisodeStats, Timings


@dataclass
class Counters:
    """What a run has done so far; checkpointed, so a resumed run goes on counting."""

    env_steps: int = 0
    warmup_env_steps: int = 0
    warm_start_env_steps: int = 0  # the planner's, for behaviour cloning (warm_start)
    updates: int = 0
    wall_s: float = 0.0
    best_return: float | None = None
    policy_lag_max: int = 0
    actor_restarts: int = 0
    skipped_updates: int = 0  # updates dropped for NaN/inf (still counted in `updates`)


class SummaryError(RunError):
    """A summary that is not one tagrl writes (a bad or old file, a foreign line)."""


@dataclass(frozen=True)
class Summary:
    """What a training run did, as it stopped. Counts cover the whole run (a resumed one
    goes on counting); `env_steps_per_s`, `time_fraction`, `learner_wait_fraction` and
    `seconds_per_update` cover this process's part of it."""

    backend: str  # inline | ray
    workers: int  # rollout workers
    mode: str  # sync | overlap
    learners: int
    env_steps: int
    updates: int
    warm_start_env_steps: int  # the planner's, for behaviour cloning
    wall_s: float
    env_steps_per_s: float
    buffer_bytes: int  # the [T, E, ...] rollout the learner trains on
    buffer_bytes_full_episode: int  # the same at T = t_max (G = 1)
    paper_layout_bytes: int  # the paper's memory formula, E * T * (obs * N + state)
    paper_layout_bytes_full_episode: int
    best_return: float | None  # None: no episode ended
    final_return: float | None
    final_found_probability: float | None
    policy_lag_max: int
    actor_restarts: int
    skipped_updates: int
    learner_device: str
    checkpoint: str  # the newest checkpoint's path
    stopped: str  # total_env_steps | time_budget_s | interrupt
    time_fraction: dict[str, float]  # busy seconds of every process by activity
    learner_wait_fraction: float  # the learner's idle share of the wall time
    seconds_per_update: dict[str, float]  # by activity
    peak_rss_bytes: int  # of the learner's process
    learner: str | None = None  # Ray: where the first learner ran (driver | actor)
    evaluations: int | None = None  # rows of the evaluation actor (ray.eval_every_updates)

    def to_dict(self) -> dict[str, Any]:
        """The JSON object (the optional fields only where set)."""
        return {k: v for k, v in dataclasses.asdict(self).items()
                if v is not None or k not in _OPTIONAL}

    @classmethod
    def from_dict(cls, d: Any, source: str = "summary") -> Summary:
        """`d` checked against every field's type, or a SummaryError naming the field."""
        return read_record(cls, d, source, SummaryError)

    @classmethod
    def from_json(cls, text: str, source: str = "summary") -> Summary:
        try:
            d = json.loads(text)
        except ValueError:
            raise SummaryError(f"{source}: not JSON: {text[:80]!r}") from None
        return cls.from_dict(d, source)


_OPTIONAL = {f.name for f in dataclasses.fields(Summary) if f.default is None}


def peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB


def summarize(*, where: dict[str, Any], counters: Counters, episodes: EpisodeStats,
              timings: Timings, buffers: dict[str, int], device: str, checkpoint: str,
              stopped: str, run_s: float, steps_this_run: int, updates_this_run: int
              ) -> dict[str, Any]:
    """The summary of a run that has stopped (`stopped` says why), as its JSON object;
    `timings` and the `*_this_run` figures cover this process's part of it (a resumed run
    starts anew)."""
    c, tm = counters, timings
    network = tm.inference + tm.update
    transport = tm.transfer + tm.broadcast
    total = max(tm.env + tm.data + tm.batch + network + transport, 1e-9)
    return Summary(
        **where,
        env_steps=c.env_steps,
        updates=c.updates,
        warm_start_env_steps=c.warm_start_env_steps,
        wall_s=round(c.wall_s, 3),
        env_steps_per_s=round(steps_this_run / max(run_s, 1e-9), 1),
        **buffers,
        best_return=c.best_return,
        final_return=episodes.mean_return(),
        final_found_probability=episodes.mean_found(),
        policy_lag_max=c.policy_lag_max,
        actor_restarts=c.actor_restarts,
        skipped_updates=c.skipped_updates,
        learner_device=device,
        checkpoint=checkpoint,
        stopped=stopped,
        # Busy seconds of every process by activity (idle waiting excluded) ...
        time_fraction={
            "network": round(network / total, 3),
            "env": round(tm.env / total, 3),
            "data": round((tm.data + tm.batch) / total, 3),
            "transport": round(transport / total, 3),
        },
        # ... and the learner's idle share of the run's wall time (fragments not ready).
        learner_wait_fraction=round(tm.wait / max(run_s, 1e-9), 3),
        # Mean seconds per update of this run by activity; rollout activities (env,
        # inference, data) are summed over workers that run at once.
        seconds_per_update={k: round(v / max(updates_this_run, 1), 5)
                            for k, v in vars(tm).items()},
        peak_rss_bytes=peak_rss_bytes(),
    ).to_dict()
