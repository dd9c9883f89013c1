"""Hostile clients of `tagrl serve`, as `benchmarks.hostile` and the server's tests run them:
streams held open, calls whose bodies never come, idle TCP connections, and a server process
to aim them at. Loopback only; every one is bounded in count, and what it opens is closed by
the caller (`close_streams`, `cancel_calls`, `close_sockets`, `ServeProcess.stop`)."""

from __future__ import annotations

import collections
import os
import resource
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc

from services.rpc.client import TagrlClient


def open_streams(address: str, n: int, open_stream: Callable) -> tuple[list, collections.Counter]:
    """`n` streams, each on a channel of its own, and the status each got: "OK (held open)"
    for one whose first message came (it stays open: the caller cancels it), else its error."""
    held, codes = [], collections.Counter()
    for _ in range(n):
        channel = grpc.insecure_channel(address)
        call = open_stream(channel)
        try:
            next(call)
            codes["OK (held open)"] += 1
            held.append((channel, call))
        except grpc.RpcError as err:
            codes[err.code().name] += 1
            channel.close()
    return held, codes


def close_streams(held: list) -> None:
    for channel, call in held:
        call.cancel()
        channel.close()


class StalledCalls:
    """`n` calls of a unary `method` on one channel whose request bodies never arrive: each
    sends its headers (and token, if given) and then waits, as a client that stalls after
    the headers does. `codes()` waits for their outcome; `cancel()` ends them."""

    def __init__(self, channel: grpc.Channel, method: str, n: int,
                 metadata: Sequence[tuple[str, str]] = (), timeout_s: float = 60.0):
        self._never = threading.Event()
        call = channel.stream_unary(method)
        self.futures = [call.future(self._body(), metadata=tuple(metadata), timeout=timeout_s)
                        for _ in range(n)]

    def _body(self) -> Iterator[bytes]:
        self._never.wait()  # no message before `cancel`
        return
        yield b""

    def codes(self, timeout_s: float) -> collections.Counter:
        """The status of each call (those still open after `timeout_s`: "still open")."""
        codes: collections.Counter = collections.Counter()
        for f in self.futures:
            try:
                f.result(timeout=timeout_s)
                codes["OK"] += 1
            except grpc.FutureTimeoutError:
                codes["still open"] += 1
            except grpc.RpcError as err:
                codes[err.code().name] += 1
        return codes

    def cancel(self) -> None:
        for f in self.futures:
            f.cancel()
        self._never.set()


def idle_sockets(address: str, n: int) -> list[socket.socket]:
    """`n` TCP connections that never send the HTTP/2 preface (or anything else)."""
    host, _, port = address.rpartition(":")
    out = []
    for _ in range(n):
        s = socket.create_connection((host, int(port)), timeout=5)
        out.append(s)
    return out


def closed_by_server(sockets: list[socket.socket], wait_s: float) -> int:
    """How many of `sockets` the server has closed within `wait_s` from now: each is read
    (the server's HTTP/2 settings, a GOAWAY) until its end or a reset."""
    deadline = time.monotonic() + wait_s
    closed = 0
    for s in sockets:
        while (left := deadline - time.monotonic()) > 0:
            s.settimeout(left)
            try:
                if s.recv(1 << 16) == b"":
                    closed += 1
                    break
            except TimeoutError:
                break
            except OSError:  # reset
                closed += 1
                break
    return closed


def close_sockets(sockets: list[socket.socket]) -> None:
    for s in sockets:
        s.close()


class ServeProcess:
    """`tagrl serve` in a process of its own over `run`, on an ephemeral loopback port unless
    `address` names one, with `nofile` descriptors at most if given; `address` is read from
    its first line (None if it did not start: `first_line` says why). Ended by its PID
    (`stop`)."""

    def __init__(self, run: Path, *args: str, address: str = "127.0.0.1:0",
                 cwd: Path | None = None, nofile: int | None = None):
        def limit() -> None:  # in the child: its descriptor limit, hence its connection cap
            resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))

        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "serve", "--checkpoint-dir", str(run),
             "--address", address, *args],
            cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            preexec_fn=limit if nofile else None)
        self.first_line = self.proc.stderr.readline().strip()
        line = self.first_line
        self.address = line.split(" on ")[1].split()[0] if "serving the checkpoints" in line \
            else None
        self.log: collections.deque[str] = collections.deque(maxlen=1000)  # its last lines
        if self.address:  # drained, so that a server that logs much never blocks on the pipe
            threading.Thread(target=self._drain, daemon=True, name="tagrl-serve-log").start()

    def _drain(self) -> None:
        for line in self.proc.stderr:
            self.log.append(line.rstrip("\n"))

    def memory_mib(self) -> tuple[float, float]:
        """(VmRSS, VmHWM) of the server process in MiB: now, and its peak."""
        status = Path(f"/proc/{self.proc.pid}/status").read_text()
        kib = {k: int(v.split()[0]) for k, v in
               (x.split(":", 1) for x in status.splitlines() if x.startswith(("VmRSS", "VmHWM")))}
        return kib["VmRSS"] / 1024, kib["VmHWM"] / 1024

    def cpu_s(self) -> float:
        """CPU seconds (user + system) the server process has used."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def stop(self) -> int:
        """SIGTERM (a graceful stop), SIGKILL after 30 s; its exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


class Probe:
    """An authenticated client doing health Check, ListCheckpoints and Act every `period_s`,
    each within `timeout_s`, on a channel of its own and a thread; `failures` holds what went
    wrong (a status other than SERVING, or an error code), `rounds` the rounds that passed."""

    def __init__(self, address: str, token: str | None,
                 scene: tuple[np.ndarray, np.ndarray], period_s: float = 0.1,
                 timeout_s: float = 5.0):
        self.address, self.token, self.scene = address, token, scene
        self.period_s, self.timeout_s = period_s, timeout_s
        self.failures: list[str] = []
        self.rounds = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="tagrl-probe")
        self._thread.start()

    def _run(self) -> None:
        with TagrlClient(self.address, token=self.token, timeout_s=self.timeout_s) as client:
            health = health_pb2_grpc.HealthStub(client.channel)
            while not self._stop.wait(self.period_s):
                try:
                    status = health.Check(health_pb2.HealthCheckRequest(),
                                          timeout=self.timeout_s).status
                    if status != health_pb2.HealthCheckResponse.SERVING:
                        self.failures.append(f"health {status}")
                    client.list()
                    client.act(*self.scene, remaining_fraction=0.5)
                    self.rounds += 1
                except grpc.RpcError as err:
                    self.failures.append(err.code().name)

    def stop(self) -> Probe:
        self._stop.set()
        self._thread.join(timeout=30)
        return self

    @property
    def ok(self) -> bool:
        return not self.failures and self.rounds > 0
