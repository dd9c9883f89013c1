"""Shared fixtures. Helpers that are not fixtures live in tests/helpers.py.

`slow` marks the tests that start other processes or Ray (clusters, Prometheus, CLI runs,
SIGKILLs): `make test` runs everything, `make test-fast` (pytest -m "not slow") the rest."""

from __future__ import annotations

import threading

import pytest
import ray

from tests.helpers import LOCAL_RAY, start_ray


@pytest.fixture(scope="module")
def local_ray(request):
    """A local Ray instance for one module (module-scoped: the CLI tests of other modules start
    their own, which must not find this one and join it), with the module's LOCAL_RAY_EXTRA
    resources (e.g. a logical GPU): one start per module, no restarts in between (a restart
    on a loaded 2-core machine can time out in Ray's node startup)."""
    start_ray(**{**LOCAL_RAY, **getattr(request.module, "LOCAL_RAY_EXTRA", {})})
    yield
    ray.shutdown()


def _tagrl_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.name.startswith("tagrl-")}


@pytest.fixture(scope="module", autouse=True)
def no_threads_left():
    """A module leaves none of tagrl's threads running once its fixtures are torn down (the
    stall watchdog of a checkpoint server, the gauge refresher of a Ray run): a thread that
    outlives its server or its Ray session goes on calling into it (a run's gauges were
    re-set in every later Ray session of the suite, and then into a Ray being torn down at
    the interpreter's exit)."""
    before = _tagrl_threads()
    yield
    left = sorted(t.name for t in _tagrl_threads() - before)
    assert not left, f"threads still running after the module: {left}"
