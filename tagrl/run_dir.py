"""A training run's directory (`run.out_dir`): what a run may find there, and how it writes.

    config.json            the run's config, written at each start
    plan.json              where its work went (workers, threads, learners, memory), if given
    metrics.jsonl          one record per update; on resume, cut back to the checkpoint's update
    checkpoint.pt          the newest checkpoint (a hard link into checkpoints/)
    checkpoints/<id>.pt    the last `train.keep_checkpoints`, each with a sha256 sidecar
    eval.jsonl             the evaluation actor's records (Ray backend)
    .lock                  held (flock) by the training writing here, for its whole life

A new run needs a directory that holds no run (nor another run's config.json); `--resume`
needs one with a checkpoint, and a config that differs from the checkpoint's only in
`resumable` fields. One training at a time: a second one on the same folder is refused while
the first holds its lock, which the kernel releases however the first ends. A write that
fails (a full or read-only disk) is a `RunError` naming the last good checkpoint.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch

from tagrl.config import Config, ConfigError, config_difference, config_from_dict, resumable_keys
from tagrl.errors import RunError
from tagrl.resources import check_run_dir
from tagrl.rl.checkpoint import LATEST, CheckpointStore, Fits

LOCK = ".lock"
CHECKPOINT = LATEST  # run.out_dir/checkpoint.pt: the newest of the run's checkpoints
METRICS = "metrics.jsonl"


class FolderLock:
    """An exclusive lock on a run folder (flock on `<folder>/.lock`), held until `release` or
    the process's end, whichever comes first: a crash leaves the file, never the lock."""

    def __init__(self, folder: Path):
        self.path = folder / LOCK
        self._fd: int | None = None

    def acquire(self, say: Callable[[str], None]) -> None:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(fd)
                os.close(fd)
                raise ConfigError(f"run.out_dir: {self.path.parent} is in use by another "
                                  f"training ({holder or 'its process'}); wait for it to end "
                                  "or choose another run.out_dir") from None
            try:  # the file we locked is still the folder's (a releaser may have removed it)
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        left = _holder(fd)
        if left:
            say(f"run.out_dir: {self.path.parent}: the training before ({left}) ended without "
                "releasing the folder (a crash?); continuing with it")
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()} since "
                     f"{time.strftime('%Y-%m-%d %H:%M:%S')}".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is None:
            return
        fd, self._fd = self._fd, None
        with contextlib.suppress(OSError):
            self.path.unlink()  # before the unlock: whoever locks next makes a fresh file
        os.close(fd)


def _holder(fd: int) -> str:
    """Who holds (or held) the lock, as its file says: "pid N on HOST since T"."""
    with contextlib.suppress(OSError):
        return os.pread(fd, 200, 0).decode(errors="replace").strip()
    return ""


def checkpoint_bytes(config: Config, model: torch.nn.Module) -> int:
    """About what one checkpoint of `model` takes on disk: its weights and two Adam moments,
    plus each env's map (state and prior)."""
    env = config.env
    params = sum(p.numel() * p.element_size() for p in model.parameters())
    return 3 * params + 2 * 4 * config.tagrl.num_envs * env.height * env.width


class RunDir:
    def __init__(self, config: Config):
        self.path = Path(config.run.out_dir)
        self.store = CheckpointStore(self.path, keep=config.train.keep_checkpoints)
        self.lock = FolderLock(self.path)

    def claim(self, resume: bool, config: Config | None = None) -> None:
        """Refuse a directory that holds another run (or, to resume, none)."""
        if resume and not self.store.exists():
            started = (self.path / METRICS).exists()
            raise ConfigError(f"run.out_dir: {self.path} holds no checkpoint to resume"
                              + ("; the run stopped before its first was complete: remove "
                                 "the directory to start again" if started else ""))
        if not resume and (self.store.exists() or (self.path / METRICS).exists()):
            raise ConfigError(f"run.out_dir: {self.path} already holds a run; pass --resume "
                              "to continue it or choose another run.out_dir")
        written = self.path / "config.json"
        if not resume and config is not None and written.is_file():
            try:
                theirs = config_from_dict(json.loads(written.read_text()))
                key = config_difference(theirs.to_dict(), config.to_dict())
            except (OSError, ValueError, TypeError, AttributeError):  # not a config of ours
                key = "config.json"
            if key is not None:
                raise ConfigError(f"run.out_dir: {self.path} holds another run's config.json "
                                  f"(it differs in {key}); choose another run.out_dir or "
                                  "remove it")

    def open(self, config: Config, resume: bool, say: Callable[[str], None],
             checkpoint_bytes: int, fits: Fits | None = None
             ) -> tuple[Config, dict[str, Any]] | None:
        """`check_space` for checkpoints of about `checkpoint_bytes`, lock the directory
        (`FolderLock`: created if need be, removed again if this fails) and `claim` it; to
        resume, the checkpoint to continue (`load_for_resume`). `close` releases it."""
        self.check_space(checkpoint_bytes)  # writable, with room: before creating anything
        created = not self.path.exists()
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"run.out_dir: cannot create {self.path} ({exc.strerror})"
                              ) from None
        try:
            self.lock.acquire(say)
            self.claim(resume, config)
            return self.load_for_resume(config, say, fits) if resume else None
        except BaseException:
            self.close()
            if created:
                with contextlib.suppress(OSError):
                    self.path.rmdir()  # nothing was written: leave nothing behind
            raise

    def close(self) -> None:
        """Release the directory (the run has stopped writing)."""
        self.lock.release()

    def load_for_resume(self, config: Config, say: Callable[[str], None],
                        fits: Fits | None = None) -> tuple[Config, dict[str, Any]]:
        """The newest good checkpoint that `fits` the run (torn files left by a crash
        removed), if `config` may continue it."""
        saved = self.store.load_newest(say, fits)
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
