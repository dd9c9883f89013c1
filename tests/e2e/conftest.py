"""The end-to-end tier: the `tagrl` command and whole trainings as a user runs them (a child
process, or `services.cli.main` in this one), bad input and injected faults, the install
itself (`test_lock`)."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def in_the_repository(monkeypatch):
    """Every command runs from the repository root, as the README's do (configs/ relative)."""
    from tests.support.configs import REPO

    monkeypatch.chdir(REPO)
