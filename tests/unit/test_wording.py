"""'The paper's' only where the paper's text states it: every "the paper's X" in the README and
the docs names something the paper gives (its equations, figures, tables, claims, stated
settings, hardware), never a setting we chose ('paper-scale', 'the paper's grid')."""

from __future__ import annotations

import re

from tests.support.configs import REPO

# what follows "the paper's" where the paper's text does say it
ALLOWED = {"algorithm", "axis", "baseline", "claims", "comparison", "eq", "experiments", "fig",
           "formula", "gpu", "long", "measure", "oc-mappo", "observations", "own", "reading",
           "rtx", "semantics", "stated", "t_max", "table", "text", "trend", "undirected"}
FORBIDDEN = re.compile(r"paper[- ]scale|paper's (grid|scale|scenario|sensor|layout|world|"
                       r"trajectory setting|comparison setting|networks)", re.IGNORECASE)


def pages():
    yield REPO / "README.md"
    yield from sorted((REPO / "docs").rglob("*.md"))


def test_the_paper_is_named_only_for_what_it_states():
    unknown, forbidden = [], []
    for page in pages():
        text = page.read_text()
        for m in re.finditer(r"paper's ([A-Za-z_-]+)", text):
            if m.group(1).lower() not in ALLOWED:
                unknown.append(f"{page.relative_to(REPO)}: {m.group(0)}")
        forbidden += [f"{page.relative_to(REPO)}: {m.group(0)}" for m in FORBIDDEN.finditer(text)]
    assert not forbidden, forbidden
    assert not unknown, f"new 'the paper's ...' phrases: check the paper states them, then " \
                        f"allow them here: {unknown}"
