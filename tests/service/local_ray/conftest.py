"""The modules of this folder share one local Ray instance (two CPUs and a logical GPU, for the
learner actor: no CUDA here), started once for the folder and shut down after its last test;
the CLI tests outside it start their own Ray, which must not find this one running (they run
after it: pytest collects this folder before the service tier's files). The last module,
test_two_nodes.py, puts a two-node cluster in its place."""

from __future__ import annotations

import pytest
import ray

from tests.support.ray_nodes import LOCAL_RAY, start_ray


@pytest.fixture(scope="package")
def local_ray():
    start_ray(**LOCAL_RAY, num_gpus=1)
    yield
    ray.shutdown()
