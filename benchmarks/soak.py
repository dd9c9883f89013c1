"""Soak: the Ray service on the smoke scenario for minutes, optionally with a rollout actor
SIGKILLed every minute, watching memory and the fragment ledger.

    python -m benchmarks.soak [--minutes 10] [--chaos] [--kill-every-s 60] [--out DIR]

Runs the smoke scenario through `services.run.Run` on the Ray backend (E = 256, G = 5, the
actors the plan gives this machine) on an embedded Ray, checkpointing every 20 updates, and reports:
- RSS per role over time (the learner's own process and every rollout actor's, from the
  fragments they return), one line per minute, and the drift of each role's mean RSS between
  the first minute after warm-up and the last minute (target: within 5%);
- the fragment ledger: parts received from actors vs parts trained on (updates x actors), the
  parts of each update from distinct actors (none twice, none missing), the shares of
  fragments in flight that a fault dropped and a replacement collected again, and env-steps
  = updates x E x T;
- actor restarts (and with --chaos the kills that caused them: Ray's state API gives the
  PID of a random rollout actor, which gets SIGKILL).
The last stdout line is the JSON of the whole report.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

SMOKE = ("configs/smoke.yaml", ["tagrl.num_envs=256", "train.checkpoint_every=20",
                                "train.log_every_s=1e9", "train.total_env_steps=10000000000"])


class Ledger:
    """A TrainObserver: RSS samples per role and worker, and the fragment bookkeeping."""

    def __init__(self) -> None:
        self.workers = 0  # rollout actors, from the run's schedule
        self.t0 = time.perf_counter()
        self.samples: list[tuple[float, int, dict[int, int]]] = []  # (t, learner, rollout)
        self.parts_received = 0
        self.duplicate_parts = 0
        self.missing_parts = 0
        self.restarts = 0
        self.env_steps_per_update = 0

    def on_start(self, trainer) -> None:
        self.t0 = time.perf_counter()
        self.env_steps_per_update = trainer.schedule.env_steps_per_update
        self.workers = trainer.schedule.num_workers

    def on_update(self, trainer, record, fragment, collect_s, learn_s) -> None:
        from services.metrics import rss_bytes

        ids = [w.worker for w in fragment.workers]
        self.parts_received += len(ids)
        self.duplicate_parts += len(ids) - len(set(ids))
        self.missing_parts += self.workers - len(set(ids))
        self.restarts += len(fragment.restarted)
        self.samples.append((time.perf_counter() - self.t0, rss_bytes(),
                             {w.worker: w.rss_bytes for w in fragment.workers}))

    def on_end(self, trainer, summary) -> None:
        pass


class Chaos(threading.Thread):
    """Every `every_s`, SIGKILL a random live rollout actor (its PID from Ray's state API)."""

    def __init__(self, collector, every_s: float):
        super().__init__(daemon=True)
        self.collector, self.every_s = collector, every_s
        self.kills: list[float] = []
        self.stop = threading.Event()

    def run(self) -> None:
        from ray.util import state as ray_state

        t0 = time.perf_counter()
        while not self.stop.wait(self.every_s):
            actors = list(self.collector.actors)
            if not actors:
                return
            info = ray_state.get_actor(random.choice(actors)._actor_id.hex())
            if info is not None and info.state == "ALIVE" and info.pid:
                os.kill(info.pid, signal.SIGKILL)
                self.kills.append(round(time.perf_counter() - t0, 1))


def mib(x: float) -> float:
    return round(x / 2**20, 1)


def report(ledger: Ledger, summary: dict, chaos: Chaos | None, warmup_s: float,
           relaunched: int) -> dict:
    samples = ledger.samples
    end = samples[-1][0]
    first = [s for s in samples if warmup_s <= s[0] < warmup_s + 60]
    last = [s for s in samples if s[0] >= end - 60]

    def mean_rss(window, role):
        if role == "learner":
            values = [s[1] for s in window]
        else:
            values = [sum(s[2].values()) / len(s[2]) for s in window]
        return sum(values) / max(len(values), 1)

    drift = {role: round(mean_rss(last, role) / max(mean_rss(first, role), 1) - 1, 4)
             for role in ("learner", "rollout")}
    updates = summary["updates"]
    return {
        "minutes": round(end / 60, 2), "updates": updates, "env_steps": summary["env_steps"],
        "env_steps_per_s": summary["env_steps_per_s"],
        "env_steps_consistent": summary["env_steps"] == updates * ledger.env_steps_per_update,
        "parts_received": ledger.parts_received, "parts_trained": updates * ledger.workers,
        "parts_relaunched": relaunched,
        "duplicate_parts": ledger.duplicate_parts, "missing_parts": ledger.missing_parts,
        "actor_restarts": summary["actor_restarts"], "kills": chaos.kills if chaos else [],
        "rss_mib_first_minute": {r: mib(mean_rss(first, r)) for r in ("learner", "rollout")},
        "rss_mib_last_minute": {r: mib(mean_rss(last, r)) for r in ("learner", "rollout")},
        "rss_drift": drift,
        "rss_flat_within_5pct": all(abs(v) <= 0.05 for v in drift.values()),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--chaos", action="store_true", help="SIGKILL a rollout actor "
                        "every --kill-every-s seconds")
    parser.add_argument("--kill-every-s", type=float, default=60.0)
    parser.add_argument("--warmup-s", type=float, default=60.0,
                        help="seconds after the start that the RSS drift leaves out")
    parser.add_argument("--out", help="run directory (default: a temp dir)")
    args = parser.parse_args(argv)
    if args.minutes * 60 < args.warmup_s + 60:
        parser.error("--minutes: needs at least --warmup-s + 60 seconds")

    import ray

    from services.run import Run
    from tagrl.config import load_config

    out = Path(args.out or tempfile.mkdtemp(prefix="tagrl-soak-")) / "run"
    config, overrides = SMOKE
    cfg = load_config(config, [*overrides, f"run.out_dir={out}",
                               f"train.time_budget_s={args.minutes * 60}",
                               f"ray.max_restarts={10**6 if args.chaos else 3}"])
    ray.init(num_cpus=os.cpu_count(), include_dashboard=args.chaos, logging_level="WARNING")
    ledger = Ledger()
    minute = threading.Event()

    def progress() -> None:
        while not minute.wait(60):
            if ledger.samples:
                t, learner, rollout = ledger.samples[-1]
                print(f"[soak] {t / 60:5.1f} min  updates {len(ledger.samples):5d}  "
                      f"learner RSS {mib(learner):7.1f} MiB  rollout RSS mean "
                      f"{mib(sum(rollout.values()) / len(rollout)):7.1f} MiB  "
                      f"restarts {ledger.restarts}", file=sys.stderr, flush=True)

    try:
        with Run(cfg, "ray", observers=[ledger]) as run:
            collector = run.trainer.collector
            chaos = Chaos(collector, args.kill_every_s) if args.chaos else None
            threading.Thread(target=progress, daemon=True).start()
            if chaos is not None:
                chaos.start()
            summary = run.train()
            minute.set()
            if chaos is not None:
                chaos.stop.set()
    finally:
        ray.shutdown()
    result = {"chaos": args.chaos, **report(ledger, summary, chaos, args.warmup_s,
                                            collector.relaunched_parts)}
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
