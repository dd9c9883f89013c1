"""A training run's directory (`run.out_dir`): what a run may find there, and how it writes.

    config.json            the run's config, written at each start
    plan.json              where its work went (workers, threads, learners, memory), if given
    metrics.jsonl          one record per update; on resume, cut back to the checkpoint's update
    checkpoint.pt          the newest checkpoint (a hard link into checkpoints/)
    checkpoints/<id>.pt    the last `train.keep_checkpoints`, each with a sha256 sidecar
    eval.jsonl             the evaluation actor's records (Ray backend)

A new run needs a directory that holds no run; `--resume` needs one with a checkpoint, and a
config that differs from the checkpoint's only in `resumable` fields. A write that fails (a
full or read-only disk) is a `RunError` naming the last good checkpoint.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from tagrl.config import Config, ConfigError, config_difference, resumable_keys
from tagrl.errors import RunError
from tagrl.resources import check_run_dir
from tagrl.rl.checkpoint import LATEST, CheckpointStore

CHECKPOINT = LATEST  # run.out_dir/checkpoint.pt: the newest of the run's checkpoints
METRICS = "metrics.jsonl"


class RunDir:
    def __init__(self, config: Config):
        self.path = Path(config.run.out_dir)
        self.store = CheckpointStore(self.path, keep=config.train.keep_checkpoints)

    def claim(self, resume: bool) -> None:
        """Refuse a directory that holds another run (or, to resume, none)."""
        if resume and not self.store.exists():
            started = (self.path / METRICS).exists()
            raise ConfigError(f"run.out_dir: {self.path} holds no checkpoint to resume"
                              + ("; the run stopped before its first was complete: remove "
                                 "the directory to start again" if started else ""))
        if not resume and (self.store.exists() or (self.path / METRICS).exists()):
            raise ConfigError(f"run.out_dir: {self.path} already holds a run; pass --resume "
                              "to continue it or choose another run.out_dir")

    def open(self, config: Config, resume: bool, say: Callable[[str], None],
             checkpoint_bytes: int) -> tuple[Config, dict[str, Any]] | None:
        """`claim` the directory and `check_space` for checkpoints of about
        `checkpoint_bytes`; to resume, the checkpoint to continue (`load_for_resume`)."""
        self.claim(resume)
        self.check_space(checkpoint_bytes)
        return self.load_for_resume(config, say) if resume else None

    def load_for_resume(self, config: Config, say: Callable[[str], None]
                        ) -> tuple[Config, dict[str, Any]]:
        """The newest good checkpoint (torn files left by a crash removed), if `config` may
        continue it."""
        saved = self.store.load_newest(say)
        self.store.discard_partial()
        key = config_difference(saved[0].to_dict(), config.to_dict())
        if key is not None:
            allowed = ", ".join(sorted(resumable_keys()))
            raise ConfigError(f"{key}: differs from the run being resumed in {self.path}; "
                              f"only {allowed} may change")
        return saved

    def check_space(self, checkpoint_bytes: int) -> None:
        """Room for the newest checkpoint and the next one being written (the old goes once
        the new one is durable)."""
        check_run_dir(self.path, 2 * checkpoint_bytes)

    def start(self, config: Config, updates: int, plan: dict[str, Any] | None = None) -> None:
        """Create the directory, write config.json (and plan.json) and drop metrics records of
        updates after `updates` (a crash can leave some), so that the log of a resumed run is
        the log of an uninterrupted one."""
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
        if plan is not None:
            (self.path / "plan.json").write_text(json.dumps(plan, indent=2) + "\n")
        path = self.path / METRICS
        if not path.exists():
            return
        lines = path.read_text().splitlines(keepends=True)
        kept = []
        for line in lines:
            try:
                if json.loads(line)["update"] > updates:
                    break
            except (ValueError, KeyError, TypeError):  # torn by a crash or a full disk
                break
            kept.append(line if line.endswith("\n") else line + "\n")
        if kept != lines:
            path.write_text("".join(kept))

    @contextlib.contextmanager
    def metrics_log(self) -> Iterator[Callable[[dict[str, Any]], None]]:
        """A function that appends one update's record to metrics.jsonl."""
        # unbuffered: a failed write (disk full) raises here, not again when the file closes
        with (self.path / METRICS).open("ab", buffering=0) as f:
            def write(record: dict[str, Any]) -> None:
                try:
                    f.write((json.dumps(record) + "\n").encode())
                except OSError as exc:
                    raise self.disk_error(f"{METRICS} of update {record['update']}",
                                          exc) from None

            yield write

    def save(self, config: Config, state: dict[str, Any], update: int, env_steps: int) -> None:
        """Atomically write this update's checkpoint (`CheckpointStore`)."""
        try:
            self.store.save(config, state, update, env_steps)
        except OSError as exc:
            raise self.disk_error(f"the checkpoint of update {update}", exc) from None

    def disk_error(self, what: str, exc: OSError) -> RunError:
        last = self.store.latest()
        kept = (f"{last.id} (update {last.update}) is the last good checkpoint" if last
                else "no checkpoint was written yet")
        return RunError(f"run.out_dir: writing {what} failed ({exc.strerror}); {kept}; free "
                        "space and continue with --resume")
