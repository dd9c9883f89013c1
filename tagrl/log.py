"""The `tagrl` logger: progress and notices on stderr as `[tagrl] text`; stdout is only for
results (one JSON line per command).

Every module says things through `say` (info) or `LOG` directly; the command line sets the
level once (`--quiet` = warnings only, `--log-level`). Ray actors log through the same logger
in their own processes, and Ray forwards their stderr to the driver.
"""

from __future__ import annotations

import logging
import os
import sys

LOG = logging.getLogger("tagrl")
LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


class _Stderr(logging.StreamHandler):
    """stderr as it is at each record (pytest and callers may swap sys.stderr)."""

    def __init__(self) -> None:
        super().__init__()
        self.setFormatter(logging.Formatter("[tagrl] %(message)s"))

    @property
    def stream(self):  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:  # StreamHandler.__init__ sets it
        pass


ENV = "TAGRL_LOG_LEVEL"  # the level of processes this one starts (local Ray's actors too)
if not any(isinstance(h, _Stderr) for h in LOG.handlers):
    LOG.addHandler(_Stderr())
    LOG.setLevel(os.environ.get(ENV, "INFO") if os.environ.get(ENV) in LEVELS else "INFO")


def stderr_handler() -> logging.Handler:
    """A new handler writing to stderr as it is at each record: for a library's own logger
    (OpenDrift's), which would otherwise install one on the root logger."""
    return _Stderr()


def set_level(level: str) -> None:
    """One of LEVELS, for this process and those it starts."""
    LOG.setLevel(level)
    os.environ[ENV] = level


def say(text: str) -> None:
    """A progress line (level INFO)."""
    LOG.info(text)
