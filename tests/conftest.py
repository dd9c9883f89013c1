"""Fixtures for every tier. The tests come in three tiers, each with a conftest of its own:
`unit/` (the library in this process: kernels against references, contracts, round-trips;
no Ray), `service/` (real Ray instances and clusters, gRPC servers, Prometheus, gloo
learners), `e2e/` (the `tagrl` command and whole trainings as a user runs them, bad input and
faults). What several modules share lives in `tests/support/`.

`slow` marks the tests that start other processes or Ray (clusters, Prometheus, CLI runs,
SIGKILLs): `make test` runs everything, `make test-fast` (pytest -m "not slow") the rest."""

from __future__ import annotations

import threading

import pytest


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
