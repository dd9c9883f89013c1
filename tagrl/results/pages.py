"""The results pages' figures come from files, not from typing (issue #34).

Two things are checked in README.md and docs/results.md (docs/performance.md: its copied tables
only; the rest of it is the measurements' diary, each with its date and command):

- **Copied tables.** A block `<!-- NAME:begin (copied: PATH, table K) -->` ... `<!-- NAME:end
  -->` holds the K-th table (1-based) of PATH, a generated page (e.g. a figure's
  `results/fig6/fig6.md`, written by `tagrl reproduce`); PATH is relative to the page's folder.
  This command rewrites each block from its source; `--check` writes nothing and exits 1 if one
  differs.
- **Typed figures.** Outside every block (generated or copied) and every code fence, down to
  the page's last checked section, a measured figure (a decimal such as 0.873, or a
  percentage) is an error unless it is one of the settings the page states (`SETTINGS`: Table
  3's values, versions, the verdict rule's constants). A measured number belongs in a
  generated block, a copied table, or the file a sentence links to.

    python -m tagrl.results.pages [--check] [PAGE ...]
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass
from pathlib import Path

from tagrl.results.blocks import BLOCK, updated

REPO = Path(__file__).resolve().parents[2]
# The pages checked for typed figures, each down to its last checked heading (what follows it
# is how long runs take and the history of superseded measurements, each with its date and
# command); None: the whole page.
STOP_AT = {"README.md": None, "docs/results.md": "## Running it"}
PAGES = (*STOP_AT, "docs/performance.md")  # and the pages whose copied tables are refreshed

# Numbers the pages state as settings, not as measurements.
SETTINGS = {
    "0.99": "gamma (Table 3)", "0.95": "GAE lambda (Table 3)",
    "0.05": "value coef (Table 3), alpha", "0.005": "entropy coef (Table 3)",
    "0.2": "clip (Table 3)", "0.1": "p_miss",
    "0.02": "the equivalence margin in found rate", "95%": "the intervals' level",
    "3.10": "the Python version setup needs", "2.60": "Ray's version",
    "3.11": "the lock's Python", "0.46": "the excluded metrics exporter's version",
}

COPIED = re.compile(r"\(copied: ([^,]+), table (\d+)\)")
# a decimal or a percentage, not part of a version (2.13.0), a commit or a word
FIGURE = re.compile(r"(?<![\w.])(\d+\.\d+%?|\d+%)(?![\w.]*\d)")


@dataclass(frozen=True)
class Typed:
    """The measured figures typed into one line of a page."""

    page: str
    line: int  # 1-based
    figures: tuple[str, ...]
    text: str


def tables(text: str) -> list[list[str]]:
    """The page's markdown tables, each as its lines (a table: consecutive lines opening
    with '|')."""
    out: list[list[str]] = []
    current: list[str] = []
    for line in text.splitlines():
        if line.startswith("|"):
            current.append(line)
        elif current:
            out.append(current)
            current = []
    if current:
        out.append(current)
    return out


def refreshed(page: Path) -> str:
    """The page's text with every copied block rewritten from its source table."""
    text = page.read_text()
    for name, rest in BLOCK.findall(text):
        copied = COPIED.search(rest)
        if copied is None:
            continue
        source, k = page.parent / copied.group(1).strip(), int(copied.group(2))
        if not source.is_file():
            raise ValueError(f"{page.name}: block {name} copies {source}, which does not exist")
        found = tables(source.read_text())
        if not 1 <= k <= len(found):
            raise ValueError(f"{page.name}: block {name} copies table {k} of {source.name}, "
                             f"which has {len(found)}")
        text = updated(text, name, found[k - 1])
    return text


def typed_figures(page: str, text: str) -> list[Typed]:
    """Measured figures typed outside blocks and code fences, down to `STOP_AT[page]` (the
    whole page for one it does not name)."""
    out, in_block, in_fence = [], False, False
    stop = STOP_AT.get(page)
    for number, line in enumerate(text.splitlines(), 1):
        if stop is not None and line.strip() == stop:
            break
        if line.lstrip().startswith("```"):
            in_fence = not in_fence
            continue
        if BLOCK.search(line):
            in_block = True
        if not (in_block or in_fence):
            figures = tuple(f for f in FIGURE.findall(line.replace("`", " "))
                            if f not in SETTINGS)
            if figures:
                out.append(Typed(page, number, figures, line.strip()))
        if in_block and re.search(r"<!-- [\w.-]+:end -->", line):
            in_block = False
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pages", nargs="*", default=list(PAGES),
                        help="pages relative to the repository (default: %(default)s)")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if a copied table is stale or a figure "
                             "is typed")
    args = parser.parse_args(argv)
    failed = False
    for name in args.pages:
        path = REPO / name
        if not path.is_file():
            print(f"pages: no such page: {name}", file=sys.stderr)
            return 2
        try:
            text = refreshed(path)
        except ValueError as e:
            print(f"pages: {e}", file=sys.stderr)
            return 2
        if text != path.read_text():
            if args.check:
                print(f"stale: {name}'s copied tables (regenerate: python -m "
                      f"tagrl.results.pages {name})", file=sys.stderr)
                failed = True
            else:
                path.write_text(text)
                print(f"pages: {name}'s copied tables written", file=sys.stderr)
        for t in typed_figures(name, text) if name in STOP_AT else ():
            print(f"{t.page}:{t.line}: typed {', '.join(t.figures)}: {t.text[:80]}",
                  file=sys.stderr)
            failed = True
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
