"""Starting Ray for the tests: a local instance or a simulated cluster, each start tried
twice on a loaded machine, and a run's plan on the connected Ray."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from harness.processes import process_tree
from tagrl.cluster import GCS_PORT_WAIT
from tagrl.config import Config

T = TypeVar("T")


# The local Ray instance of the Ray test modules: two CPUs, the dashboard (Ray's state API).
LOCAL_RAY = {"num_cpus": 2, "include_dashboard": True, "logging_level": "WARNING"}


def _descendants() -> set[int]:
    """PIDs this process started, directly or not (what a failed Ray node start leaves)."""
    return set(process_tree(os.getpid())[1:])


def _twice(start: Callable[[], T], what: str) -> T:
    """`start()` of a Ray node, tried once more if one of Ray's fixed startup waits ran out (on
    a loaded CI machine a new head's GCS once wrote no log within its 30 s, failing a whole
    module, and a raylet missed its 30 s to register) or its dashboard died while starting
    (once, in a fresh clone's CI, with SIGABRT before writing any log; the module passed when
    rerun): the failure is reported with the load and the session's logs, and the failed try's
    processes are ended by PID."""
    import signal
    import warnings

    import ray

    os.environ.setdefault(*GCS_PORT_WAIT)
    before = _descendants()
    try:
        return start()
    except Exception as error:
        message = str(error).lower()
        if "timed out" not in message and "dashboard" not in message:
            raise
        session = Path("/tmp/ray/session_latest/logs")
        logs = sorted(p.name for p in session.iterdir()) if session.is_dir() else []
        warnings.warn(f"{what} failed ({error}); load {os.getloadavg()}, {session}: {logs}; "
                      "trying once more", stacklevel=3)
        for pid in _descendants() - before:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        ray.shutdown()
        return start()


def start_cluster(head: dict, workers: int = 0, **worker_args) -> tuple[Any, list[Any]]:
    """A `ray.cluster_utils.Cluster` with a head (`head`: its node arguments) and `workers`
    worker nodes of `worker_args`, each node start tried twice (`_twice`)."""
    from ray.cluster_utils import Cluster

    cluster = _twice(lambda: Cluster(initialize_head=True, head_node_args=head), "head node")
    nodes = [_twice(lambda: cluster.add_node(**worker_args), "worker node")
             for _ in range(workers)]
    return cluster, nodes


def start_ray(**options) -> None:
    """ray.init(**options) for a new local instance, tried twice (`_twice`)."""
    import ray

    _twice(lambda: ray.init(**options), "ray.init")


def ray_plan(config: Config) -> Any:
    """The run's plan of `config` on the connected Ray (`tagrl.plan`)."""
    from services import ray_cluster
    from tagrl.plan import plan_run

    return plan_run(config, "ray", ray_cluster.probe())
