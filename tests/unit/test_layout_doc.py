"""docs/layout.md names every module of the library, the service and the benchmarks (their
checks as a folder), and every path it names exists: the layout page cannot fall behind the
code."""

from __future__ import annotations

import re

from tests.support.configs import REPO

PAGE = REPO / "docs" / "layout.md"
GENERATED = ("_pb2.py", "_pb2_grpc.py")


def test_every_module_is_named_and_every_named_path_exists():
    text = PAGE.read_text()
    named = set(re.findall(r"`((?:tagrl|services|benchmarks|harness|deploy|configs|scripts"
                           r"|tests)/[\w./]*)`", text))
    modules = {str(p.relative_to(REPO)) for root in ("tagrl", "services", "benchmarks", "harness")
               for p in (REPO / root).rglob("*.py")
               if p.name != "__init__.py" and not p.name.endswith(GENERATED)
               and "tests" not in p.relative_to(REPO).parts}  # benchmarks/tests/: a folder
    assert modules - named == set(), "modules docs/layout.md does not name"
    assert [p for p in named if not (REPO / p).exists()] == []


def test_the_library_never_names_the_service():
    """tagrl/ is the library: it imports nothing of services/ (nor of harness/), and names no
    module of it even in a string (a `python -m services...` child is a dependency too)."""
    offenders = [f"{p.relative_to(REPO)}:{n}" for p in (REPO / "tagrl").rglob("*.py")
                 for n, line in enumerate(p.read_text().splitlines(), 1)
                 if re.search(r"\b(services|harness)\.|import (services|harness)\b", line)]
    assert offenders == []
