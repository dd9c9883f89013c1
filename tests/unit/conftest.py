"""The unit tier: the library in this process, against plain-loop references, analytic
oracles and its own contracts. A unit test starts no Ray: that is the service tier's."""

from __future__ import annotations

import sys

import pytest


@pytest.fixture(autouse=True)
def no_ray():
    """Fails a unit test that left a Ray session connected (it belongs in service/)."""
    yield
    ray = sys.modules.get("ray")
    assert ray is None or not ray.is_initialized(), "a unit test started Ray: move it to service/"
