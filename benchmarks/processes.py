"""The process tree under a PID and every process's CPU time, from /proc (Linux): what a driver
started (Ray's processes and actors), for the benchmarks' memory and CPU sums and the tests'
clean-up of failed Ray starts."""

from __future__ import annotations

import os
from pathlib import Path

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def process_tree(root: int) -> list[int]:
    """root and all its descendants, root first."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except OSError:  # the process ended
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


def cpu_seconds() -> dict[int, float]:
    """Every process's CPU time so far (user + system, all its threads), by PID."""
    out = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:  # fields after the command's closing parenthesis; utime and stime are 14, 15
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:  # the process ended
                continue
            out[int(entry.name)] = (int(fields[11]) + int(fields[12])) * _TICK_S
    return out
