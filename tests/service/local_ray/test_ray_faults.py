"""Faults of the Ray service, injected for real: a rollout actor SIGKILLed (its PID from Ray's
state API), one SIGSTOPped (hung), one that keeps dying, a malicious checkpoint offered to the
evaluation actor (a node removed from a cluster: test_two_nodes.py)."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest
import ray
from ray.util import state as ray_state

from services.metrics import Metrics, MetricsObserver, PrometheusSink
from services.run import Run, train
from tagrl.config import load_config
from tagrl.rl.checkpoint import load_checkpoint
from tagrl.rl.collector import CollectorError
from tagrl.train import Trainer
from tests.support.files import plant_malicious
from tests.support.runs import inline_trainer

# Fragments of 10 steps on 32 x 32 maps: long enough that a kill lands inside one. Two actors
# over the five groups (the default on 2 CPUs; fewer process starts than one per group).
SMALL = [
    "env.height=32", "env.width=32", "env.max_steps=50", "env.sensor_radius=2",
    "tagrl.num_envs=20", "tagrl.num_groups=5", "ppo.hidden=16", "ppo.conv_channels=[4]",
    "ppo.num_minibatches=2", "train.checkpoint_every=1", "train.torch_threads=1",
    "train.time_budget_s=0", "train.total_env_steps=2000", "ray.cpus_per_worker=0.25",
    "ray.num_rollout_workers=2",
]
PER_UPDATE = 20 * 10


pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("local_ray")]


def config(tmp_path, *extra):
    return load_config("configs/smoke.yaml", [*SMALL, f"run.out_dir={tmp_path}", *extra])


def pid_of(actor) -> int:
    """The actor's process id, from Ray's state API, once it is alive (never 0: a kill of
    pid 0 would hit this test's own process group)."""
    for _ in range(600):
        info = ray_state.get_actor(actor._actor_id.hex())
        if info is not None and info.state == "ALIVE" and info.pid:
            return info.pid
        time.sleep(0.1)
    raise AssertionError(f"actor {actor} never came alive")


class Injector(threading.Thread):
    """After `after_updates` updates, `inject(trainer)` (at most `times` times, waiting for a
    replacement between), from a thread beside the training loop."""

    def __init__(self, trainer: Trainer, inject, after_updates: int = 2, times: int = 1):
        super().__init__(daemon=True)
        self.trainer, self.inject = trainer, inject
        self.after, self.times, self.done = after_updates, times, 0

    def run(self):
        actors = self.trainer.collector.actors
        seen = None
        while self.done < self.times:
            if self.trainer.counters.updates >= self.after and actors[0] is not seen:
                seen = actors[0]
                self.inject(seen)
                self.done += 1
            time.sleep(0.02)


def run_with(run: Run, inject, **kw) -> tuple[dict, Injector]:
    """Train `run` (entered) with `inject` beside it."""
    injector = Injector(run.trainer, inject, **kw)
    injector.start()
    summary = run.train()
    injector.join(timeout=5)
    return summary, injector


def test_a_killed_rollout_actor_is_restarted_and_training_goes_on(tmp_path, capfd):
    cfg = config(tmp_path)
    sink = PrometheusSink()
    with Run(cfg, "ray", observers=[MetricsObserver(Metrics(sink))]) as run:
        summary, injector = run_with(run, lambda a: os.kill(pid_of(a), signal.SIGKILL))
    assert injector.done == 1
    assert summary["actor_restarts"] == 1 and summary["stopped"] == "total_env_steps"
    # every update trained on one whole fragment: none dropped, none counted twice
    assert summary["env_steps"] == summary["updates"] * PER_UPDATE == 2000
    records = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in records] == list(range(1, 11))
    assert all(r["skipped"] is None for r in records)
    restarts = [sink.registry.get_sample_value("tagrl_actor_restarts_total", {"group": str(g)})
                for g in range(5)]
    assert restarts == [1, 1, 1, 0, 0]  # actor 0 holds groups 0-2
    # the replacement was warmed up to group 0's offset again (0 steps) and counted
    _, state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["counters"]["actor_restarts"] == 1
    err = capfd.readouterr().err
    assert "rollout actor 0 (envs 0..11) died during" in err
    assert "restarting it (1 of ray.max_restarts = 3)" in err


def test_a_hung_rollout_actor_is_replaced_after_the_timeout(tmp_path, capfd):
    # no checkpoints during the run: the stopped actor is found by a collection (3 s), not by
    # a checkpoint's state call (which gets G x the timeout + the start allowance)
    cfg = config(tmp_path, "ray.fragment_timeout_s=3", "train.total_env_steps=800",
                 "train.checkpoint_every=1000")
    with Run(cfg, "ray") as run:
        summary, injector = run_with(run, lambda a: os.kill(pid_of(a), signal.SIGSTOP))
    assert injector.done == 1 and summary["actor_restarts"] == 1
    assert summary["env_steps"] == 800
    assert "returned no fragment for 3 s (ray.fragment_timeout_s)" in capfd.readouterr().err


def test_deaths_beyond_max_restarts_stop_the_run_with_a_checkpoint(tmp_path):
    cfg = config(tmp_path, "ray.max_restarts=1")
    with pytest.raises(CollectorError, match=r"rollout actor 0 .*failure 2 > ray\.max_restarts "
                                             r"= 1.*--resume continues"), Run(cfg, "ray") as run:
        run_with(run, lambda a: os.kill(pid_of(a), signal.SIGKILL), times=2)
    _, state = load_checkpoint(tmp_path / "checkpoint.pt")  # the last complete one
    done = state["counters"]["updates"]
    assert done >= 2
    more = f"train.total_env_steps={(done + 1) * PER_UPDATE}"
    resumed = train(config(tmp_path, "ray.max_restarts=1", more), "ray", resume=True)
    assert resumed["updates"] == done + 1  # --resume goes on from it


def test_the_evaluation_actor_refuses_a_malicious_checkpoint(tmp_path):
    from services.eval_actor import EvalActor
    from services.rpc.server import CheckpointServer
    from tagrl.config import ServeConfig

    run = tmp_path / "run"
    inline_trainer(config(run, "train.total_env_steps=400")).run()
    marker = tmp_path / "pwned"
    plant_malicious(run, marker)
    server = CheckpointServer(run, ServeConfig()).start()
    try:
        actor = EvalActor.remote(server.address, {}, 1, 4, 1)
        loop = actor.run.remote()
        time.sleep(3)  # the watch offers the newest (malicious) checkpoint at once
        actor.stop.remote(final=True)
        assert ray.get(loop, timeout=60) == []  # no rows
        lines = []
        for _ in range(50):  # the actor's stderr reaches Ray's log files a moment later
            text = ray_state.get_log(actor_id=actor._actor_id.hex(), suffix="err", tail=100)
            lines = [x for x in "".join(text).splitlines() if "update-00000009" in x]
            if lines:
                break
            time.sleep(0.2)
        ray.kill(actor)
    finally:
        server.stop()
    assert lines and all("skipped" in x and "refused" in x for x in lines)
    assert "weights_only=False" not in "".join(lines)
    assert not marker.exists()
