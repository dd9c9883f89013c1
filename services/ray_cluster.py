"""The connected Ray cluster as the run's plan needs to know it (`tagrl.plan.Cluster`)."""

from __future__ import annotations

import os

import ray

from tagrl.plan import Cluster


def probe() -> Cluster:
    """The connected cluster's CPUs, GPUs and live nodes, this machine's cores (the driver's
    learner) and the CPUs of the largest node with a GPU (a learner actor's; 0: none)."""
    res = ray.cluster_resources()
    alive = [n["Resources"] for n in ray.nodes() if n["Alive"]]
    return Cluster(cpus=float(res.get("CPU", 0.0)), gpus=float(res.get("GPU", 0.0)),
                   nodes=len(alive), learner_cores=os.cpu_count() or 1,
                   gpu_node_cpus=int(max((r.get("CPU", 0) for r in alive if r.get("GPU")),
                                         default=0)))
