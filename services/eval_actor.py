"""The run's evaluation: an EvalActor scores new checkpoints in its own process, never blocking
training, and an `Evaluation` observer on the learner's side writes its rows.

The actor follows the run's checkpoint service (`tagrl serve`'s CheckpointService, which the
learner runs for its run): WatchCheckpoints tells it of each new checkpoint, and when one is at
least `ray.eval_every_updates` updates newer than the last it evaluated, it fetches it with
GetCheckpoint (size and sha256 checked), loads it with `weights_only=True`, runs the greedy
policy on a hidden true target for `ray.eval_episodes` episodes on envs of its own and keeps
one row: update, env-steps, eval return, found rate, time-to-find, expected detections.
Stopped, it evaluates the newest checkpoint once more if that one is new.

Checkpoints reach it one way, over gRPC, so the actor needs no disk of the learner's: with the
default loopback server it is placed on the learner's node (the only one that can reach the
server); with `serve.address` on a routable address (TLS and a token, as tagrl asks off
loopback) Ray places it on any node with CPUs to spare. Either way the rows come back to the
`Evaluation` observer, which appends them to the run directory's `eval.jsonl` after each
update: the run directory is written only by the learner's process.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import threading
import time
from typing import Any

import grpc
import ray
import torch

from services.metrics import Metrics, RaySink, record_evaluation
from services.rpc.client import client_for
from services.rpc.server import CheckpointServer
from tagrl.config import Config, ServeConfig, config_from_dict, is_loopback
from tagrl.evaluate import MAX_EVAL_ENVS, evaluate_state
from tagrl.log import LOG
from tagrl.plan import Plan
from tagrl.rl.checkpoint import CheckpointError, load_checkpoint

EVAL_LOG = "eval.jsonl"
EVAL_STOP_TIMEOUT_S = 300.0


# `run` follows the stream on one thread; `stop` and `take` arrive on the others
@ray.remote(max_concurrency=3)
class EvalActor:
    def __init__(self, address: str, serve: dict[str, Any], every_updates: int,
                 episodes: int, threads: int):
        torch.set_num_threads(threads)
        self.client = client_for(address, ServeConfig(**serve))
        self.every, self.episodes = every_updates, episodes
        self.last_update: int | None = None
        self.metrics = Metrics(RaySink())
        self._lock = threading.Lock()
        self._rows: list[dict[str, Any]] = []
        self._stream: Any = None
        self._stopped = False
        self._final = True

    def run(self) -> list[dict[str, Any]]:
        """Evaluate new checkpoints until `stop`; returns the rows not yet taken."""
        while True:  # the server renews connections (grpc.max_connection_age_ms): watch again
            with self._lock:
                if self._stopped:
                    break
                self._stream = self.client.watch()
            try:
                for info in self._stream:
                    self._maybe_evaluate(info, final=False)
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
                self._maybe_evaluate(newest[-1], final=True)
        self.client.close()
        return self.take()

    def take(self) -> list[dict[str, Any]]:
        """The rows evaluated since the last call."""
        with self._lock:
            rows, self._rows = self._rows, []
        return rows

    def stop(self, final: bool = True) -> None:
        """End `run`; with `final`, it first evaluates the newest checkpoint if it is new."""
        with self._lock:
            self._final, self._stopped = final, True
            if self._stream is not None:
                self._stream.cancel()

    def _maybe_evaluate(self, info: Any, final: bool) -> None:
        due = self.last_update is None or info.update - self.last_update >= self.every
        if not (due or (final and info.update != self.last_update)):
            return
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="tagrl-eval-") as tmp:
            try:
                path, info = self.client.download(info.id, tmp)
                cfg, state = load_checkpoint(path)
            except (grpc.RpcError, CheckpointError) as exc:
                LOG.warning(f"eval: skipped {info.id}: {exc}")
                return
        self.last_update = info.update
        cfg = config_from_dict(cfg.to_dict(), ["env.true_target=true"])
        summary = evaluate_state(cfg, state, self.episodes, min(self.episodes, MAX_EVAL_ENVS),
                                 greedy=True)
        row = _row(summary, time.perf_counter() - t0)
        record_evaluation(self.metrics, row)
        with self._lock:
            self._rows.append(row)


def _row(summary: dict[str, Any], seconds: float) -> dict[str, Any]:
    return {
        "update": summary["update"], "env_steps": summary["env_steps"],
        "eval_return": summary["mean_return"], "found_rate": summary["found_rate"],
        "mean_time_to_find": summary["mean_time_to_find"],
        "expected_detections": summary["expected_detections"],
        "found_probability": summary["found_probability"],
        "episodes": summary["episodes"], "eval_s": round(seconds, 3),
    }


def placement(address: str) -> Any:
    """Where the EvalActor of a server at `address` may run: this node for a loopback
    address (no other node can reach it), else wherever Ray finds CPUs."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    if not is_loopback(address):
        return "DEFAULT"
    return NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)


class Evaluation:
    """A `tagrl.train.TrainObserver` that runs the EvalActor of a run (`ray.eval_every_updates`
    > 0) and writes its rows to the run directory's eval.jsonl; the summary gets
    `evaluations`, the number of rows. Built in the learner's process (driver or learner
    actor) with the trainer; `start` it once the run's checkpoint server is up, `close` it
    when the run ends (by an error too)."""

    def __init__(self, config: Config, plan: Plan):
        self.config, self.plan = config, plan
        self.actor: Any = None
        self.count = 0

    def start(self, server: CheckpointServer) -> None:
        """Start the actor, following `server` (the run's, started)."""
        ray_cfg = self.config.ray
        self.actor = EvalActor.options(num_cpus=self.plan.actor_cpus,
                                       scheduling_strategy=placement(server.address)).remote(
            server.address, dataclasses.asdict(server.serve), ray_cfg.eval_every_updates,
            ray_cfg.eval_episodes, threads=self.plan.actor_threads)
        self.loop = self.actor.run.remote()

    def on_start(self, trainer: Any) -> None:
        self.log = trainer.run_dir.path / EVAL_LOG

    def on_update(self, trainer: Any, *_: Any) -> None:
        self._write(ray.get(self.actor.take.remote()))

    def on_end(self, trainer: Any, summary: dict) -> None:
        self.actor.stop.remote(final=True)
        self._write(ray.get(self.loop, timeout=EVAL_STOP_TIMEOUT_S))
        summary["evaluations"] = self.count

    def close(self) -> None:
        if self.actor is not None:
            ray.kill(self.actor)

    def _write(self, rows: list[dict[str, Any]]) -> None:
        if rows:
            with self.log.open("a") as f:
                f.writelines(json.dumps(row) + "\n" for row in rows)
            self.count += len(rows)
