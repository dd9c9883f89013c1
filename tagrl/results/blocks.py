"""Generated blocks in hand-written pages: the lines between `<!-- NAME:begin ... -->` and
`<!-- NAME:end -->`, rewritten from their source (a suite's CSV, a report's table, the
claims); the text around them is the page's own."""

from __future__ import annotations

import re

BLOCK = re.compile(r"<!-- ([\w.-]+):begin(.*?)-->")  # a block's name and its marker's note


def updated(page: str, block: str, lines: list[str]) -> str:
    """`page` with its `block` markers' contents replaced by `lines` (the begin marker, with
    its note, kept)."""
    begin, end = f"<!-- {block}:begin", f"<!-- {block}:end -->"
    if begin not in page or end not in page:
        raise ValueError(f"no {block} markers ({begin} ... --> and {end})")
    head, rest = page.split(begin, 1)
    marker, _ = rest.split("-->", 1)
    return (head + begin + marker + "-->\n" + "\n".join(lines) + "\n" + end
            + rest.split(end, 1)[1])
