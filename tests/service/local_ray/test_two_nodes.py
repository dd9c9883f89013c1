"""Two raylets (one CPU each) in place of the folder's local Ray, one cluster for the
module: SPREAD places the rollout actors over both, data-parallel learners there make one
learner's updates, and removing the worker node moves its actor (the last test: it leaves one
node)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
import ray

from services.run import Run, train
from tagrl.config import load_config
from tests.service.local_ray.test_ray_faults import config, run_with
from tests.support.configs import tiny
from tests.support.ray_nodes import start_cluster
from tests.support.runs import assert_same_run

pytestmark = pytest.mark.slow
TINY = tiny("tagrl.num_envs=10", "ppo.num_minibatches=2", "train.total_env_steps=100")


@pytest.fixture(scope="module")
def two_nodes():
    """A head and a worker raylet (one CPU each) in place of the folder's local Ray."""
    ray.shutdown()
    cluster, (worker,) = start_cluster({"num_cpus": 1, "include_dashboard": False},
                                       workers=1, num_cpus=1)
    try:
        ray.init(address=cluster.address, logging_level="WARNING")
        yield cluster, worker
    finally:
        ray.shutdown()
        cluster.shutdown()


def test_two_nodes_spread_actors_over_both(tmp_path, two_nodes):
    """SPREAD puts the two actors on the two raylets; two data-parallel learners there make
    the one learner's updates (ray.num_learners; more in test_ray_learners.py)."""
    def spread(out, *extra):
        return load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={out}",
                                                  "ray.placement_strategy=SPREAD",
                                                  "ray.cpus_per_worker=0.5", *extra])

    with Run(spread(tmp_path / "one"), "ray") as run:
        actors = run.trainer.collector.actors
        nodes = {w["node_id"] for w in ray.get([a.where.remote() for a in actors])}
        assert len(nodes) == 2 == len({n["NodeID"] for n in ray.nodes() if n["Alive"]})
        summary = run.train()
    assert summary["updates"] == 2 and summary["workers"] == 2
    assert train(spread(tmp_path / "two", "ray.num_learners=2"), "ray")["learners"] == 2
    assert_same_run(tmp_path / "one", tmp_path / "two")


def test_a_lost_worker_node_moves_its_actors_and_training_completes(tmp_path, two_nodes):
    """Two raylets; SPREAD puts group 1's actor on the worker node; removing that node kills
    the actor, Ray moves its placement-group bundle to the head and the run completes."""
    cluster, worker = two_nodes
    cfg = config(tmp_path, "tagrl.num_groups=2", "tagrl.num_envs=8",
                 "ray.placement_strategy=SPREAD", "ray.cpus_per_worker=0.5",
                 "train.total_env_steps=3000")
    with Run(cfg, "ray") as run:
        nodes = ray.get([a.where.remote() for a in run.trainer.collector.actors])
        assert len({n["node_id"] for n in nodes}) == 2
        lost = worker.node_id
        removed = threading.Event()

        def remove_node(_actor):
            cluster.remove_node(worker)
            removed.set()

        summary, _ = run_with(run, remove_node)
    assert removed.is_set() and summary["actor_restarts"] >= 1
    assert summary["env_steps"] == 3000 and summary["stopped"] == "total_env_steps"
    alive = [n for n in ray.nodes() if n["Alive"]]
    assert len(alive) == 1 and alive[0]["NodeID"] != lost
    counts = np.bincount([json.loads(x)["update"] for x in
                          (tmp_path / "metrics.jsonl").read_text().splitlines()])
    assert (counts[1:] == 1).all()  # every update once
