"""Shared fixtures. Helpers that are not fixtures live in tests/helpers.py.

`slow` marks the tests that start other processes or Ray (clusters, Prometheus, CLI runs,
SIGKILLs): `make test` runs everything, `make test-fast` (pytest -m "not slow") the rest."""

from __future__ import annotations

import pytest
import ray

from tests.helpers import LOCAL_RAY


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance for one module (module-scoped: the CLI tests of other modules start
    their own, which must not find this one and join it)."""
    ray.init(**LOCAL_RAY)
    yield
    ray.shutdown()
