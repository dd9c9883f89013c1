"""A reproduce run's result (runs/<name>/result.json): what `runs.execute` did with one training
run -- its summary, curve and held-out scores, or why it did not train -- typed (`RunResult`)
and checked field by field when read back, so that a resumed experiment never builds tables on
a torn or old file."""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tagrl.errors import RunError
from tagrl.records import read_record
from tagrl.summary import Summary

RESULT = "result.json"
STATUSES = ("ok", "out_of_memory")


class ResultError(RunError):
    """A result.json that is not one `tagrl reproduce` writes (torn, old, foreign)."""


@dataclass(frozen=True)
class RunResult:
    """One run of an experiment, as it ended."""

    name: str  # the run's name (`ExperimentRun.name`)
    status: str  # ok | out_of_memory
    planned_bytes: int  # the learner memory its config plans
    started: float  # Unix time
    ended: float
    memory_bytes: int  # what it had: the address-space cap it ran under, else the limit
    memory_rule: str  # "cap (RLIMIT_AS)" | "plan vs available"
    oom: str | None = None  # out of memory: planned | preflight | allocation failed | killed
    error: str | None = None  # out of memory while running: tagrl train's last line
    trained: float | None = None  # Unix time its training ended (ok)
    summary: Summary | None = None  # its `tagrl train` summary (ok)
    curve: list[dict[str, Any]] = field(default_factory=list)  # metrics.jsonl's records
    heldout: list[dict[str, Any]] = field(default_factory=list)  # `runs.heldout_rows`
    eval: dict[str, Any] | None = None  # the final policy, `evaluate_with_intervals` (ok)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ResultError(f"{self.name}: status {self.status!r} is not one of {STATUSES}")
        if self.status == "ok" and (self.summary is None or self.eval is None):
            raise ResultError(f"{self.name}: an ok result without its summary or eval")

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["summary"] = None if self.summary is None else self.summary.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Any, source: str = RESULT) -> RunResult:
        return read_record(cls, d, source, ResultError)


def write_result(folder: Path, result: RunResult) -> None:
    """folder/result.json, whole or not at all (a resume trusts any result.json it finds)."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / f"{RESULT}.tmp"
    tmp.write_text(json.dumps(result.to_dict()))
    os.replace(tmp, folder / RESULT)


def read_result(folder: Path) -> RunResult | None:
    """folder/result.json (None if there is none), or a ResultError naming what is wrong."""
    path = folder / RESULT
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
    except ValueError:
        raise ResultError(f"{path}: not JSON (a torn write? delete it to rerun the run)"
                          ) from None
    return RunResult.from_dict(d, str(path))
