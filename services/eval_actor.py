"""EvalActor: evaluates the run's newest checkpoint in its own process, never blocking training.

It watches `run.out_dir/checkpoint.pt` (written atomically by the trainer, so it always reads a
whole file), and when the checkpoint is at least `ray.eval_every_updates` updates newer than the
last one it evaluated, runs the greedy policy on a hidden true target for `ray.eval_episodes`
episodes on envs of its own and appends one JSON line to `run.out_dir/eval.jsonl`: update,
env-steps, eval return, found rate, time-to-find, expected detections.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

import ray
import torch

from services.metrics import Metrics, RaySink, record_evaluation
from tagrl.config import config_from_dict
from tagrl.evaluate import evaluate_saved
from tagrl.rl.checkpoint import CheckpointError, load_checkpoint
from tagrl.train import CHECKPOINT

EVAL_LOG = "eval.jsonl"
MAX_EVAL_ENVS = 64


@ray.remote(max_concurrency=2)  # `run` loops on one thread; `stop` arrives on the other
class EvalActor:
    def __init__(self, out_dir: str, every_updates: int, episodes: int, threads: int,
                 poll_s: float = 0.5):
        torch.set_num_threads(threads)
        self.out_dir = Path(out_dir)
        self.every, self.episodes, self.poll_s = every_updates, episodes, poll_s
        self.last_update: int | None = None
        self.seen: tuple[int, int] | None = None  # (inode, mtime_ns) of the file last read
        self._stop = threading.Event()
        self._final = True
        self.metrics = Metrics(RaySink())

    def run(self) -> int:
        """Evaluate new checkpoints until `stop`; returns the number of evaluations."""
        count = 0
        while not self._stop.wait(self.poll_s):
            count += self._maybe_evaluate(final=False)
        if self._final:
            count += self._maybe_evaluate(final=True)
        return count

    def stop(self, final: bool = True) -> None:
        """End `run`; with `final`, it first evaluates the last checkpoint if it is new."""
        self._final = final
        self._stop.set()

    def _maybe_evaluate(self, final: bool) -> int:
        path = self.out_dir / CHECKPOINT
        try:
            st = os.stat(path)
        except FileNotFoundError:
            return 0
        stamp = (st.st_ino, st.st_mtime_ns)
        if stamp == self.seen:
            return 0
        self.seen = stamp
        try:
            cfg, state = load_checkpoint(path)
        except CheckpointError as exc:
            print(f"[tagrl] eval: skipped {path}: {exc}", flush=True)
            return 0
        update = state["counters"]["updates"]
        due = self.last_update is None or update - self.last_update >= self.every
        if not (due or (final and update != self.last_update)):
            return 0
        self.last_update = update
        t0 = time.perf_counter()
        cfg = config_from_dict(cfg.to_dict(), ["env.true_target=true"])
        summary = evaluate_saved(cfg, state, self.episodes, min(self.episodes, MAX_EVAL_ENVS),
                                 greedy=True)
        row = self._row(summary, time.perf_counter() - t0)
        with (self.out_dir / EVAL_LOG).open("a") as f:
            f.write(json.dumps(row) + "\n")
        record_evaluation(self.metrics, row)
        return 1

    @staticmethod
    def _row(summary: dict[str, Any], seconds: float) -> dict[str, Any]:
        return {
            "update": summary["update"], "env_steps": summary["env_steps"],
            "eval_return": summary["mean_return"], "found_rate": summary["found_rate"],
            "mean_time_to_find": summary["mean_time_to_find"],
            "expected_detections": summary["expected_detections"],
            "found_probability": summary["found_probability"],
            "episodes": summary["episodes"], "eval_s": round(seconds, 3),
        }
