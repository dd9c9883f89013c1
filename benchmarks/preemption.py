"""Who takes the CPU from the learner's threads while it updates: `perf sched` over a training run.

    python -m benchmarks.preemption [--seconds 40] [--record-s 6] [--scenario smoke]
        [--backends inline,ray]

For each backend, a fresh `tagrl train` child (`benchmarks.ray_throughput`'s, sync mode) runs
for `--seconds`; in its steady state `perf sched record -a` records `--record-s` seconds of
every context switch on the machine. The learner's threads are the child's threads named like
its main thread that ran at least a tenth of the recording: the main thread and torch's
intra-op threads (Ray's Python threads in the driver carry the same name but barely run).
Every interval in which one of them was runnable but not running (preempted, or woken and not
yet on a CPU) is charged to whatever ran on that CPU meanwhile, grouped by role: the learner's
own other threads (Ray's core worker in the driver), the rollout actors, the raylet, the GCS,
Ray's Python daemons (dashboard, agents, log and autoscaler monitors), the kernel, and other
processes on the machine. With two torch threads on two cores a thread kept waiting stalls the
other at the next barrier, so this time is lost to the update about one for one. Beside it,
the CPU each role used over the same seconds (from /proc: user + system time of every process),
which for Ray's own processes is its node's upkeep.

Needs `perf` (Debian's linux-perf) and the right to trace the scheduler (root, or
kernel.perf_event_paranoid at -1).
"""

from __future__ import annotations

import argparse
import bisect
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from benchmarks.ray_throughput import SCENARIOS, finish_run, start_run
from harness.processes import command_lines, cpu_seconds, process_tree

# perf sched timehist --state: time [cpu] comm[tid/pid] wait-ms sch-delay-ms run-ms state
_LINE = re.compile(r"^\s*([\d.]+)\s+\[(\d+)\]\s+(.+?)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+(\S+)\s*$")
_TASK = re.compile(r"^(.*)\[(\d+)(?:/(\d+))?\]$")


@dataclass(frozen=True)
class Slice:
    """One stretch of a task on a CPU, [start, end] in seconds."""

    start: float
    end: float
    cpu: int
    comm: str
    tid: int
    pid: int  # 0: the idle task
    wait: float  # before this slice: since the task last left a CPU (seconds)
    delay: float  # before this slice: from its wake-up to this slice
    state: str  # when it left the CPU: R (preempted, still runnable), S, D, ...


def parse_timehist(lines: Iterable[str]) -> list[Slice]:
    """The slices of `perf sched timehist --state` output (headers and other lines skipped)."""
    out = []
    for line in lines:
        m = _LINE.match(line)
        if m is None:
            continue
        t, cpu, task, wait, delay, run, state = m.groups()
        if task == "<idle>":
            comm, tid, pid = "<idle>", 0, 0
        else:
            tm = _TASK.match(task)
            if tm is None:
                continue
            comm, tid, pid = tm.group(1), int(tm.group(2)), int(tm.group(3) or tm.group(2))
        end, run_s = float(t), float(run) / 1e3
        out.append(Slice(end - run_s, end, int(cpu), comm, tid, pid, float(wait) / 1e3,
                         float(delay) / 1e3, state))
    return out


def learner_threads(slices: list[Slice], pid: int, share: float = 0.1) -> set[int]:
    """The threads of process `pid` named like its main thread that ran at least `share` of
    the recording."""
    span = max(s.end for s in slices) - min(s.start for s in slices)
    main = next((s.comm for s in slices if s.tid == pid), None)
    ran: Counter[int] = Counter()
    for s in slices:
        if s.pid == pid and s.comm == main:
            ran[s.tid] += s.end - s.start
    return {tid for tid, t in ran.items() if t >= share * span}


def charge(slices: list[Slice], learner: set[int]
           ) -> tuple[float, Counter[tuple[int, int, str]]]:
    """Seconds the `learner` threads spent runnable but not running, and that time charged to
    the slices that ran on the waiting thread's CPU meanwhile (keyed by (pid, tid, comm))."""
    waits = []  # (from, to, cpu)
    preempted: dict[int, bool] = {}
    for s in slices:  # in the order perf wrote them: each CPU's slices in time order
        if s.tid not in learner:
            continue
        if preempted.get(s.tid):  # left its CPU runnable: all of `wait` was in the run queue
            waits.append((s.start - s.wait, s.start, s.cpu))
        elif s.delay > 0:  # woke up, then waited for a CPU
            waits.append((s.start - s.delay, s.start, s.cpu))
        preempted[s.tid] = s.state == "R"
    by_cpu: dict[int, list[Slice]] = {}
    for s in sorted(slices, key=lambda s: s.start):
        by_cpu.setdefault(s.cpu, []).append(s)
    starts = {cpu: [s.start for s in ss] for cpu, ss in by_cpu.items()}
    longest = max((s.end - s.start for s in slices), default=0.0)
    charged: Counter[tuple[int, int, str]] = Counter()
    total = 0.0
    for lo, hi, cpu in waits:
        total += hi - lo
        ss = by_cpu.get(cpu, [])
        for j in range(bisect.bisect_left(starts.get(cpu, []), lo - longest), len(ss)):
            s = ss[j]
            if s.start >= hi:
                break
            overlap = min(hi, s.end) - max(lo, s.start)
            if overlap > 0 and s.tid not in learner:
                charged[(s.pid, s.tid, s.comm)] += overlap
    return total, charged


def role(pid: int, learner_pid: int, commands: dict[int, str], tree: set[int]) -> str:
    """What process `pid` is, from its command line as read while the run was alive."""
    if pid == 0:
        return "idle CPU (wake-up latency)"
    if pid == learner_pid:
        return "learner's process, other threads (Ray core worker)"
    cmd = commands.get(pid)
    if cmd is None:
        return "ended before the read (perf's own sleep, short-lived tools)"
    if cmd == "":
        return "kernel"
    if cmd.startswith("ray::RolloutActor"):
        return "rollout actors"
    if "/raylet" in cmd.split()[0]:
        return "raylet"
    if "gcs_server" in cmd.split()[0]:
        return "GCS"
    if pid in tree:
        return "Ray's Python daemons (dashboard, agents, monitors)"
    return "other processes on the machine"


def cpu_by_role(before: dict[int, float], after: dict[int, float], learner_pid: int,
                commands: dict[int, str], tree: set[int]) -> Counter[str]:
    """CPU seconds each role used between two `cpu_seconds()` reads (a process that started
    in between counts from zero); the learner's process whole, torch threads included."""
    used: Counter[str] = Counter()
    for pid, t in after.items():
        name = ("learner (all its threads)" if pid == learner_pid
                else role(pid, learner_pid, commands, tree))
        used[name] += t - before.get(pid, 0.0)
    return used


def _program(cmd: str) -> str:
    """A process's short name: its script for Python, else its program."""
    words = cmd.split()
    if not words:
        return "-"
    if words[0].startswith("ray::"):  # an actor: ray::Class, or ray::Class.method while busy
        return words[0].split(".")[0]
    if Path(words[0]).name.startswith("python"):
        script = next((w for w in words[1:] if w.endswith(".py")), None)
        return Path(script or words[0]).name
    return Path(words[0]).name


def measure(backend: str, scenario: str, seconds: float, record_s: float) -> dict:
    """One training child of `backend`, `record_s` of its steady state under `perf sched`."""
    config, overrides = SCENARIOS[scenario]
    child, out = start_run(backend, config, seconds, overrides)
    with tempfile.TemporaryDirectory(prefix="tagrl-perf-") as tmp:
        data = Path(tmp) / "sched.data"
        time.sleep(seconds - record_s - 5.0)  # start-up and warm-up behind, 5 s to spare
        cpu0, t0 = cpu_seconds(), time.perf_counter()
        rec = subprocess.run(["perf", "sched", "record", "-a", "-o", str(data), "--", "sleep",
                              str(record_s)], capture_output=True, text=True)
        cpu1, cpu_span = cpu_seconds(), time.perf_counter() - t0
        commands, tree = command_lines(), set(process_tree(child.pid))
        summary = finish_run(child, out, seconds)
        if rec.returncode != 0:
            raise SystemExit(f"perf sched record failed: {rec.stderr.strip()[-600:]}")
        hist = subprocess.run(["perf", "sched", "timehist", "--state", "-i", str(data)],
                              capture_output=True, text=True, check=True).stdout
    slices = parse_timehist(hist.splitlines())
    if not slices:
        raise SystemExit("perf sched recorded no context switches")
    learner = learner_threads(slices, child.pid)
    if not learner:
        raise SystemExit(f"no busy thread of the training process {child.pid} in the recording")
    waiting, charged = charge(slices, learner)
    span = max(s.end for s in slices) - min(s.start for s in slices)
    roles: Counter[str] = Counter()
    threads: Counter[str] = Counter()
    for (pid, _tid, comm), t in charged.items():
        r = role(pid, child.pid, commands, tree)
        roles[r] += t
        threads[f"{_program(commands.get(pid, ''))}/{comm}"] += t
    return {"span": span, "learner_threads": len(learner), "waiting": waiting, "roles": roles,
            "threads": threads, "update_s": summary["seconds_per_update"]["update"],
            "cpu": cpu_by_role(cpu0, cpu1, child.pid, commands, tree), "cpu_span": cpu_span,
            "rate": summary["steady_env_steps_per_s"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=40.0)
    parser.add_argument("--record-s", type=float, default=6.0)
    parser.add_argument("--scenario", default="smoke", choices=sorted(SCENARIOS))
    parser.add_argument("--backends", default="inline,ray")
    args = parser.parse_args()
    if shutil.which("perf") is None:
        raise SystemExit("benchmarks.preemption needs perf (apt-get install linux-perf)")
    backends = args.backends.split(",")
    if not set(backends) <= {"inline", "ray"}:
        raise SystemExit(f"--backends: inline and/or ray, comma-separated (got {args.backends})")
    if args.record_s <= 0:
        raise SystemExit("--record-s: a positive number of seconds")
    if args.seconds < args.record_s + 20:
        raise SystemExit("--seconds: at least --record-s + 20 (start-up, warm-up, a margin)")
    cpus = os.cpu_count() or 1
    for backend in backends:
        print(f"[bench] {args.scenario}: {backend}", file=sys.stderr, flush=True)
        r = measure(backend, args.scenario, args.seconds, args.record_s)
        per_s = 1e3 / r["span"]
        print(f"\n{args.scenario}, {backend}: {r['rate']:,.0f} env-steps/s, update "
              f"{r['update_s']:.3f} s; the learner's {r['learner_threads']} busy threads "
              f"waited runnable {r['waiting'] * per_s:.1f} ms per s of the {r['span']:.1f} s "
              "recorded, while on their CPU ran:\n")
        print("| role | ms/s | share of the wait |")
        print("|---|---:|---:|")
        for name, t in r["roles"].most_common():
            print(f"| {name} | {t * per_s:.1f} | {t / max(r['waiting'], 1e-12):.0%} |")
        print("\nThreads, the ten largest: " + "; ".join(
            f"{name} {t * per_s:.1f} ms/s" for name, t in r["threads"].most_common(10)))
        print(f"\nCPU used over the {r['cpu_span']:.1f} s recorded ({cpus} CPUs: "
              f"{cpus * 1000} ms/s in all):\n")
        print("| role | CPU ms/s | share of the machine |")
        print("|---|---:|---:|")
        for name, t in r["cpu"].most_common():
            if t > 0:
                ms = t * 1e3 / r["cpu_span"]
                print(f"| {name} | {ms:.1f} | {ms / (cpus * 1000):.1%} |")


if __name__ == "__main__":
    main()
