"""Running the `tagrl` command (a child process, or in this process) and reading its output."""

from __future__ import annotations

import json
import subprocess
import sys
from typing import Any

from tests.support.configs import REPO




def tagrl_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """The installed `tagrl` command (`python -m services.cli`), run from the repository."""
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=timeout)


def tagrl_main(capsys: Any, *args: str) -> subprocess.CompletedProcess:
    """`tagrl` in this process (`services.cli.main`, the command's own entry point) with
    `tagrl_cli`'s result: its exit status and what it printed (`capsys` captures it). For
    exit statuses and messages: no new interpreter, whose imports cost seconds a call."""
    from services import cli

    capsys.readouterr()  # what the test printed before
    try:
        code = cli.main(list(args))
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code
    out = capsys.readouterr()
    return subprocess.CompletedProcess(["tagrl", *args], code, out.out, out.err)


def last_json(text: str) -> dict:
    """The last JSON line of a command's stdout (its result)."""
    return json.loads([x for x in text.splitlines() if x.startswith("{")][-1])


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


def strip_timing(lines: list[str]) -> list[dict]:
    """metrics.jsonl records without their wall-clock fields (equal runs differ only there)."""
    return [{k: v for k, v in json.loads(x).items() if "wall" not in k and "per_s" not in k}
            for x in lines]
