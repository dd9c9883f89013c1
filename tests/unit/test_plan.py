"""The run's plan (`tagrl.plan`): a pure function of the config and the cluster's size, so
every rule is checked here without Ray: workers and their groups, CPU shares, threads,
learners, where the first learner runs, memory, and the settings a cluster cannot meet."""

from __future__ import annotations

import json

import pytest

from tagrl.plan import Cluster, Plan, plan_run
from tagrl.config import ConfigError, load_config
from tagrl.resources import planned_memory

PAPER = "configs/paper.yaml"  # E = 256 in G = 5 groups


def cluster(cpus: float, gpus: float = 0.0, nodes: int = 1, cores: int = 2) -> Cluster:
    return Cluster(cpus=cpus, gpus=gpus, nodes=nodes, learner_cores=cores)


def plan(*sets: str, backend: str = "ray", where: Cluster | None = None) -> Plan:
    return plan_run(load_config(PAPER, list(sets)), backend, where or cluster(2))


def test_actors_default_to_one_per_group_but_no_more_than_cpus():
    two = plan()
    assert (two.workers, two.worker_groups, two.actor_cpus) == (2, ((0, 1, 2), (3, 4)), 1.0)
    assert two.worker_envs == ((0, 154), (154, 256))
    many = plan(where=cluster(16))
    assert many.workers == 5 and many.worker_groups == tuple((g,) for g in range(5))
    assert plan("ray.num_rollout_workers=10").workers == 10  # a count that is set stays
    assert plan("ray.num_rollout_workers=10", where=cluster(16)).worker_groups[1] == (0,)


def test_cpu_shares_count_every_actor():
    """Rollout actors, the evaluation actor and learners after the first share the CPUs (at
    most 1 each, rounded down to Ray's 1e-4); `ray.cpus_per_worker` wins."""
    assert plan("ray.eval_every_updates=5").actor_cpus == 0.6666
    assert plan("ray.num_learners=2").actor_cpus == 0.6666
    assert plan("ray.num_learners=2", "ray.learner_num_cpus=0.5").actor_cpus == 1.0
    assert plan("ray.cpus_per_worker=0.25").actor_cpus == 0.25
    assert plan("ray.cpus_per_worker=0.25").actor_threads == 1
    assert plan(where=cluster(64)).actor_threads == 1  # one CPU each at most


def test_threads_of_the_learners():
    """One learner: every core of its node; N on a node: its cores shared out, unless
    `train.torch_threads` says; peers with `ray.learner_num_cpus` pin their threads to it."""
    assert plan(where=cluster(4, cores=4)).learner_threads == 4
    two = plan("ray.num_learners=2", where=cluster(4, cores=4))
    assert (two.learner_threads, two.peer_threads, two.peer_cpus) == (2, 2, 0.8)  # 4 actors + 1
    assert plan("ray.num_learners=2", "train.torch_threads=3",
                where=cluster(4, cores=4)).learner_threads == 3
    pinned = plan("ray.num_learners=2", "ray.learner_num_cpus=2.5", where=cluster(8, cores=8))
    assert (pinned.peer_cpus, pinned.peer_threads) == (2.5, 2)
    assert pinned.learner_envs == ((0, 154), (154, 256))  # actors 0-2 and 3-4 of 5


def test_where_the_first_learner_runs():
    assert plan(backend="inline").learner_in == "process"
    assert plan().learner_in == "driver"
    actor = plan("ray.learner_num_gpus=1",
                 where=Cluster(cpus=10, gpus=1, nodes=2, learner_cores=2, gpu_node_cpus=8))
    assert (actor.learner_in, actor.learner_threads, actor.learner_gpus) == ("actor", 8, 1.0)
    inline = plan(backend="inline", where=cluster(2))
    assert (inline.workers, inline.actor_cpus, inline.evaluation) == (1, 0.0, False)
    assert not plan("ray.eval_every_updates=5", backend="inline").evaluation
    assert plan("ray.eval_every_updates=5").evaluation


def test_the_plan_holds_the_memory_and_round_trips():
    p = plan()
    assert p.memory == planned_memory(load_config(PAPER), p.schedule)
    assert Plan.from_dict(json.loads(json.dumps(p.to_dict()))) == p
    assert p.schedule.num_workers == 2 and p.schedule.steps == 40
    line = p.line()
    assert line.startswith("plan: ray sync, 256 envs in 5 groups; 2 rollout actors x 1 CPUs")
    assert "(groups 0-2, 3-4)" in line and "MiB" in line
    assert "1 worker in this process" in plan(backend="inline").line()


@pytest.mark.parametrize("sets, backend, where, message", [
    (("ray.mode=overlap",), "inline", None, r"ray\.mode: overlap pipelines Ray actors"),
    (("ray.num_learners=2",), "inline", None, r"ray\.num_learners: .*use --backend ray"),
    (("ray.num_learners=3",), "ray", None, r"ray\.num_learners: 3 learners need as many"),
    (("ray.cpus_per_worker=1", "ray.num_rollout_workers=5"), "ray", None,
     r"ray\.cpus_per_worker: 5 actors x 1 CPUs do not fit the cluster's 2 CPUs"),
    (("ray.placement_strategy=STRICT_SPREAD",), "ray", None,
     r"STRICT_SPREAD needs a node per rollout actor \(2\); the cluster has 1 node$"),
    (("ray.learner_num_gpus=1",), "ray", None, r"ray\.learner_num_gpus: 1 GPUs asked"),
    ((), "local", None, r"--backend: 'local' is not one of inline, ray"),
])
def test_settings_the_cluster_cannot_meet_are_config_errors(sets, backend, where, message):
    with pytest.raises(ConfigError, match=message):
        plan(*sets, backend=backend, where=where)
