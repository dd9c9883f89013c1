"""Processes from /proc (Linux): the tree under a PID, every process's CPU time and command
line. What a run's driver started (Ray's processes and actors): the benchmarks' memory and CPU
sums by role, and the tests' clean-up of failed Ray starts."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _each(name: str) -> Iterator[tuple[int, str]]:
    """(pid, /proc/<pid>/<name>) of every process still alive when its file is read."""
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                yield int(entry.name), (entry / name).read_bytes().decode(errors="replace")
            except OSError:  # the process ended
                continue


def _stat_fields(stat: str) -> list[str]:
    """/proc/<pid>/stat's fields after the command's closing parenthesis (the command may
    hold spaces and parentheses): state is 0, ppid 1, utime 11, stime 12."""
    return stat.rsplit(")", 1)[1].split()


def process_tree(root: int) -> list[int]:
    """root and all its descendants, root first."""
    children: dict[int, list[int]] = {}
    for pid, stat in _each("stat"):
        children.setdefault(int(_stat_fields(stat)[1]), []).append(pid)
    out, todo = [], [root]
    while todo:
        pid = todo.pop()
        out.append(pid)
        todo += children.get(pid, [])
    return out


def cpu_seconds() -> dict[int, float]:
    """Every process's CPU time so far (user + system, all its threads), by PID."""
    out = {}
    for pid, stat in _each("stat"):
        fields = _stat_fields(stat)
        out[pid] = (int(fields[11]) + int(fields[12])) * _TICK_S
    return out


def command_lines() -> dict[int, str]:
    """Every process's command line, its arguments joined by spaces ("" for kernel threads)."""
    return {pid: cmd.replace("\0", " ").strip() for pid, cmd in _each("cmdline")}
