"""One way to run a training in a fresh process: `tagrl train` as a child, its summary typed.

    launch_train(config, sets, out_dir) -> Trained   (returncode, stderr, Summary or None)
    start_train(config, sets, out_dir)  -> the running child (`wait_trained` ends it)

Every experiment and benchmark that needs a training of its own process (its own peak RSS,
a memory cap, a clean Ray) goes through here: `tagrl reproduce`'s runs, the ablations, the
memory, gRPC-latency, throughput and preemption benchmarks. The child is the installed
`tagrl` command's `train` (the module its console-script entry point names, run by this
interpreter: the library does not know which package assembles a run); its summary, the last
stdout line, is checked field by field (`tagrl.summary.Summary`) and written to
out_dir/summary.json, the one result file of a training run (`read_summary`).
"""

from __future__ import annotations

import functools
import os
import resource
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

from tagrl.errors import RunError
from tagrl.summary import Summary

SUMMARY = "summary.json"


@functools.cache
def tagrl_command() -> tuple[str, ...]:
    """The installed `tagrl` command as this interpreter runs it (`python -m MODULE`), from
    the console-script entry point of the package's metadata."""
    found = list(entry_points(group="console_scripts", name="tagrl"))
    if not found:
        raise RunError("the `tagrl` command is not installed in this environment (make setup, "
                       "or pip install -e .)")
    return (sys.executable, "-m", found[0].module)


@dataclass(frozen=True)
class Trained:
    """How a training child ended: its exit status, its stderr and, if it succeeded, its
    summary."""

    returncode: int
    stderr: str
    summary: Summary | None

    def last_line(self) -> str:
        """The child's last stderr line (its one-line error, when it failed)."""
        return (self.stderr.strip().splitlines() or ["(no output)"])[-1]


def train_argv(config: str | Path, sets: Sequence[str], out_dir: Path,
               auto_resume: bool = False, backend: str = "inline") -> list[str]:
    """The child's command line: `tagrl train --config CONFIG --backend B --set ... --set
    run.out_dir=` (and `--auto-resume`)."""
    argv = [*tagrl_command(), "train", "--config", str(config), "--backend", backend]
    for kv in (*sets, f"run.out_dir={out_dir}"):
        argv += ["--set", kv]
    return argv + ["--auto-resume"] * auto_resume


def start_train(config: str | Path, sets: Sequence[str], out_dir: Path, *,
                memory_cap: int = 0, auto_resume: bool = False, progress: bool = False,
                backend: str = "inline") -> subprocess.Popen:
    """Start the child, its stdout piped, its stderr too unless `progress` (then its progress
    lines go to this process's stderr); `memory_cap` bytes of address space (RLIMIT_AS,
    which its memory preflight reads too), 0 for none."""
    return subprocess.Popen(train_argv(config, sets, out_dir, auto_resume, backend),
                            stdout=subprocess.PIPE, stderr=None if progress else subprocess.PIPE,
                            text=True, preexec_fn=_capped(memory_cap) if memory_cap else None)


def wait_trained(child: subprocess.Popen, out_dir: Path) -> Trained:
    """Wait for a child of `start_train`; on success its summary is checked and written to
    out_dir/summary.json."""
    out, err = child.communicate()
    err = err or ""  # None: shown as it came (`progress`)
    if child.returncode != 0:
        return Trained(child.returncode, err, None)
    line = (out.strip().splitlines() or [""])[-1]
    summary = Summary.from_json(line, f"tagrl train's summary ({out_dir})")
    tmp = out_dir / f"{SUMMARY}.tmp"
    tmp.write_text(line + "\n")
    os.replace(tmp, out_dir / SUMMARY)  # a summary.json is whole: a rerun may trust it
    return Trained(0, err, summary)


def launch_train(config: str | Path, sets: Sequence[str], out_dir: Path, *,
                 memory_cap: int = 0, auto_resume: bool = False, progress: bool = False,
                 backend: str = "inline") -> Trained:
    """Train `config` with `sets` into `out_dir` in a child process and wait for it
    (`start_train` and `wait_trained`)."""
    child = start_train(config, sets, out_dir, memory_cap=memory_cap,
                        auto_resume=auto_resume, progress=progress, backend=backend)
    return wait_trained(child, out_dir)


def read_summary(out_dir: Path) -> Summary | None:
    """The summary of a training run finished before in `out_dir`, None if there is none; a
    bad one is a SummaryError naming the field."""
    path = out_dir / SUMMARY
    if not path.is_file():
        return None
    return Summary.from_json(path.read_text(), str(path))


def _capped(cap: int) -> Callable[[], None]:
    """A child's pre-exec step: its address space limited to `cap` bytes."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    return limit

