"""The service tier: real Ray instances and clusters, gRPC servers, Prometheus, gloo learners;
each process a test starts is ended by its PID in the test's own teardown."""

from __future__ import annotations

import pytest
import ray

from tests.support.ray_nodes import LOCAL_RAY, start_ray


@pytest.fixture(scope="module")
def local_ray(request):
    """A local Ray instance for one module (module-scoped: the CLI tests of other modules start
    their own, which must not find this one and join it), with the module's LOCAL_RAY_EXTRA
    resources (e.g. a logical GPU): one start per module, no restarts in between (a restart
    on a loaded 2-core machine can time out in Ray's node startup)."""
    start_ray(**{**LOCAL_RAY, **getattr(request.module, "LOCAL_RAY_EXTRA", {})})
    yield
    ray.shutdown()
