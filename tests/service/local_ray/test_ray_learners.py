"""Data-parallel learners on a real local Ray (`ray.num_learners`): two learners make one
learner's updates (on two simulated nodes: test_ray_cluster.py); a learner that dies ends the run
with its last checkpoint intact, and the run resumes with either number of learners; the
group's metrics; bad settings refused."""

from __future__ import annotations

import threading
import time

import pytest
import ray
import torch

from services.metrics import Metrics, MetricsObserver, PrometheusSink
from services.run import Run, train
from tagrl.config import ConfigError, load_config
from tagrl.errors import RunError
from tagrl.rl.checkpoint import load_checkpoint
from tests.support.configs import tiny
from tests.support.runs import assert_same_run, checkpoint_weights, WEIGHT_ATOL

# 10 envs in 5 groups on 2 rollout actors (envs 0-5 and 6-9): learner 1 trains on actor 1's.
TINY = tiny("tagrl.num_envs=10", "tagrl.num_groups=5", "ppo.num_minibatches=3",
            "train.checkpoint_every=1", "train.total_env_steps=120",
            "ray.num_rollout_workers=2", "ray.cpus_per_worker=0.5")
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("local_ray")]


def config(tmp_path, *extra):
    return load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path}", *extra])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One learner's run of TINY: its run directory and summary."""
    run = tmp_path_factory.mktemp("reference")
    summary = train(config(run), "ray")
    assert summary["learners"] == 1 and summary["updates"] == 6
    return run, summary


def test_two_learners_make_one_learners_updates(tmp_path, reference):
    """... and export each learner's busy and all-reduce seconds and RSS."""
    sink = PrometheusSink()
    with Run(config(tmp_path, "ray.num_learners=2"), "ray",
             observers=[MetricsObserver(Metrics(sink))]) as run:
        summary = run.train()
    assert summary["learners"] == 2 and summary["updates"] == 6
    assert summary["seconds_per_update"]["allreduce"] > 0
    assert summary["buffer_bytes"] == reference[1]["buffer_bytes"] * 6 // 10  # envs 0-5
    assert_same_run(reference[0], tmp_path)
    value = sink.registry.get_sample_value
    for rank in (0, 1):
        assert value("tagrl_allreduce_seconds_total", {"rank": str(rank)}) > 0
        assert value("tagrl_busy_seconds_total", {"role": "learner", "worker": str(rank)}) > 0
        assert value("tagrl_rss_bytes", {"role": "learner", "worker": str(rank)}) > 0


class KillPeer(threading.Thread):
    def __init__(self, run: Run, after_updates: int):
        super().__init__(daemon=True)
        self.trainer, self.after = run.trainer, after_updates

    def run(self):
        while self.trainer.counters.updates < self.after:
            time.sleep(0.01)
        ray.kill(self.trainer.learners.peers.peers[0])


def test_a_dead_learner_ends_the_run_and_it_resumes_with_any_number(tmp_path, reference):
    """Learner 1 killed after update 2: a RunError, the checkpoint of the last complete
    update; resumed with one learner (a group's checkpoint is one learner's): the
    uninterrupted run's weights. (A group resumes through `LearnerGroup.load`, which every
    group's start goes through.)"""
    with pytest.raises(RunError, match=r"learner 1 died|all-reduce failed") as err, Run(
            config(tmp_path, "ray.num_learners=2"), "ray") as run:
        KillPeer(run, after_updates=2).start()
        run.train()
    assert "--auto-resume" in str(err.value)
    saved = load_checkpoint(tmp_path / "checkpoint.pt")[1]["counters"]["updates"]
    assert 2 <= saved < 6  # the last complete update's checkpoint
    assert train(config(tmp_path), "ray", resume=True)["updates"] == 6
    wa, wb = checkpoint_weights(reference[0]), checkpoint_weights(tmp_path)
    for k, v in wa.items():
        torch.testing.assert_close(wb[k], v, rtol=0, atol=WEIGHT_ATOL)


def test_bad_settings_are_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"ray\.num_learners: must be at most"):
        config(tmp_path, "ray.num_learners=3")
    with pytest.raises(ConfigError, match="use --backend ray"):
        train(config(tmp_path, "ray.num_learners=2"), "inline")
    with pytest.raises(ConfigError, match=r"ray\.num_learners: must be >= 1"):
        config(tmp_path, "ray.num_learners=0")
