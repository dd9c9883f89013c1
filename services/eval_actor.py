"""EvalActor: evaluates the run's new checkpoints in its own process, never blocking training.

It follows the run's checkpoint service (`tagrl serve`'s CheckpointService, which the learner
runs for its run): WatchCheckpoints tells it of each new checkpoint, and when one is at least
`ray.eval_every_updates` updates newer than the last it evaluated, it fetches it with
GetCheckpoint (size and sha256 checked), loads it with `weights_only=True`, runs the greedy
policy on a hidden true target for `ray.eval_episodes` episodes on envs of its own and appends
one JSON line to `run.out_dir/eval.jsonl`: update, env-steps, eval return, found rate,
time-to-find, expected detections. Stopped, it evaluates the newest checkpoint once more if
that one is new.
"""

from __future__ import annotations

import json
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import grpc
import ray
import torch

from services.metrics import Metrics, RaySink, record_evaluation
from services.rpc.client import client_for
from tagrl.config import ServeConfig, config_from_dict
from tagrl.evaluate import MAX_EVAL_ENVS, evaluate_state
from tagrl.log import LOG
from tagrl.rl.checkpoint import CheckpointError, load_checkpoint

EVAL_LOG = "eval.jsonl"


@ray.remote(max_concurrency=2)  # `run` follows the stream on one thread; `stop` on the other
class EvalActor:
    def __init__(self, address: str, serve: dict[str, Any], out_dir: str, every_updates: int,
                 episodes: int, threads: int):
        torch.set_num_threads(threads)
        self.client = client_for(address, ServeConfig(**serve))
        self.out_dir = Path(out_dir)
        self.every, self.episodes = every_updates, episodes
        self.last_update: int | None = None
        self.metrics = Metrics(RaySink())
        self._lock = threading.Lock()
        self._stream: Any = None
        self._stopped = False
        self._final = True

    def run(self) -> int:
        """Evaluate new checkpoints until `stop`; returns the number of evaluations."""
        count = 0
        while True:  # the server renews connections (grpc.max_connection_age_ms): watch again
            with self._lock:
                if self._stopped:
                    break
                self._stream = self.client.watch()
            try:
                for info in self._stream:
                    count += self._maybe_evaluate(info, final=False)
            except grpc.RpcError as exc:
                if exc.code() == grpc.StatusCode.CANCELLED:
                    break  # `stop`
                if exc.code() != grpc.StatusCode.UNAVAILABLE:
                    LOG.warning(f"eval: checkpoint watch ended: {exc.details()}")
                    break
                time.sleep(1.0)
        if self._final:
            newest = self.client.list()
            if newest:
                count += self._maybe_evaluate(newest[-1], final=True)
        self.client.close()
        return count

    def stop(self, final: bool = True) -> None:
        """End `run`; with `final`, it first evaluates the newest checkpoint if it is new."""
        with self._lock:
            self._final, self._stopped = final, True
            if self._stream is not None:
                self._stream.cancel()

    def _maybe_evaluate(self, info: Any, final: bool) -> int:
        due = self.last_update is None or info.update - self.last_update >= self.every
        if not (due or (final and info.update != self.last_update)):
            return 0
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="tagrl-eval-") as tmp:
            try:
                path, info = self.client.download(info.id, tmp)
                cfg, state = load_checkpoint(path)
            except (grpc.RpcError, CheckpointError) as exc:
                LOG.warning(f"eval: skipped {info.id}: {exc}")
                return 0
        self.last_update = info.update
        cfg = config_from_dict(cfg.to_dict(), ["env.true_target=true"])
        summary = evaluate_state(cfg, state, self.episodes, min(self.episodes, MAX_EVAL_ENVS),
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
