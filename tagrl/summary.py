"""A training run's JSON summary: the last stdout line of `tagrl train` (and of a Ray job)."""

from __future__ import annotations

import resource
from dataclasses import dataclass
from typing import Any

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


def peak_rss_bytes() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB


def summarize(*, where: dict[str, Any], counters: Counters, episodes: EpisodeStats,
              timings: Timings, buffers: dict[str, int], device: str, checkpoint: str,
              stopped: str, run_s: float, steps_this_run: int, updates_this_run: int
              ) -> dict[str, Any]:
    """The summary of a run that has stopped (`stopped` says why); `timings` and the
    `*_this_run` figures cover this process's part of it (a resumed run starts anew)."""
    c, tm = counters, timings
    network = tm.inference + tm.update
    transport = tm.transfer + tm.broadcast
    total = max(tm.env + tm.data + tm.batch + network + transport, 1e-9)
    return {
        **where,
        "env_steps": c.env_steps,
        "updates": c.updates,
        "warm_start_env_steps": c.warm_start_env_steps,
        "wall_s": round(c.wall_s, 3),
        "env_steps_per_s": round(steps_this_run / max(run_s, 1e-9), 1),
        **buffers,
        "best_return": c.best_return,
        "final_return": episodes.mean_return(),
        "final_found_probability": episodes.mean_found(),
        "policy_lag_max": c.policy_lag_max,
        "actor_restarts": c.actor_restarts,
        "skipped_updates": c.skipped_updates,
        "learner_device": device,
        "checkpoint": checkpoint,
        "stopped": stopped,
        # Busy seconds of every process by activity (idle waiting excluded) ...
        "time_fraction": {
            "network": round(network / total, 3),
            "env": round(tm.env / total, 3),
            "data": round((tm.data + tm.batch) / total, 3),
            "transport": round(transport / total, 3),
        },
        # ... and the learner's idle share of the run's wall time (fragments not ready).
        "learner_wait_fraction": round(tm.wait / max(run_s, 1e-9), 3),
        # Mean seconds per update of this run by activity; rollout activities (env,
        # inference, data) are summed over workers that run at once.
        "seconds_per_update": {k: round(v / max(updates_this_run, 1), 5)
                               for k, v in vars(tm).items()},
        "peak_rss_bytes": peak_rss_bytes(),
    }
