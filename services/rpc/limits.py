"""What one client, and all clients together, may hold of the server at once.

gRPC's own `maximum_concurrent_rpcs` counts every call, health checks included, and a sync
server holds a thread for each open stream: 32 idle `Health/Watch` streams without a token
were enough to make every call fail, liveness probes too. So the server sets no such global
limit and `Limits` keeps one per kind of call instead:

- `Health/Check` is always answered (it is quick and holds nothing);
- `Health/Watch` streams (needing no token): a few per peer address and in total;
- the other streams (WatchCheckpoints, GetCheckpoint, reflection): a cap per peer address and
  in total;
- unary calls (Act, ListCheckpoints): `serve.max_concurrent_rpcs` at once, a quarter of them
  per connection (so one busy client leaves room for the others);

beyond a cap a call gets RESOURCE_EXHAUSTED at once. A stream whose send has made no
progress for `stall_s` (a client that stopped reading) is cancelled, which frees its thread.
The thread pool has room for all of it, so no cap can starve another kind of call.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import grpc

HEALTH_CHECK = "/grpc.health.v1.Health/Check"
HEALTH_WATCH = "/grpc.health.v1.Health/Watch"


@dataclass(frozen=True)
class Caps:
    unary: int  # unary calls at once (Act, ListCheckpoints)
    streams: int  # open streams other than health watches
    streams_per_peer: int
    health_watches: int = 8
    health_watches_per_peer: int = 2
    stall_s: float = 30.0  # a send pending this long cancels its stream

    @classmethod
    def of(cls, max_concurrent_rpcs: int) -> Caps:
        return cls(unary=max_concurrent_rpcs, streams=max_concurrent_rpcs,
                   streams_per_peer=max(2, max_concurrent_rpcs // 4))

    @property
    def threads(self) -> int:
        """Threads the server needs so that every cap can be full at once, with room for
        health checks."""
        return self.unary + self.streams + self.health_watches + 4


def _peer(context: grpc.ServicerContext) -> str:
    """The peer's address without its port ("ipv4:127.0.0.1:5555" -> "ipv4:127.0.0.1")."""
    return context.peer().rsplit(":", 1)[0]


class Limits(grpc.ServerInterceptor):
    def __init__(self, caps: Caps):
        self.caps = caps
        self._lock = threading.Lock()
        self._open: Counter[tuple[str, str]] = Counter()  # (kind, peer) -> open streams
        self._total: Counter[str] = Counter()  # kind -> open streams
        self._unary = threading.BoundedSemaphore(caps.unary)
        self._pending: dict[int, tuple[float, grpc.ServicerContext]] = {}  # sends under way
        self._ids = itertools.count()
        self._stopped = threading.Event()
        self._watchdog = threading.Thread(target=self._watch_stalls, daemon=True,
                                          name="tagrl-stalls")

    def start(self) -> None:
        """The stall watchdog starts (with the server)."""
        self._watchdog.start()

    def stop(self) -> None:
        """The stall watchdog ends (the server has stopped: nothing is being sent)."""
        self._stopped.set()
        if self._watchdog.is_alive():
            self._watchdog.join()

    def intercept_service(self, continuation: Callable, details: Any):
        handler = continuation(details)
        if handler is None or details.method == HEALTH_CHECK:
            return handler
        if handler.unary_unary:
            return _replace(handler, "unary_unary", self._unary_call(handler.unary_unary))
        kind = "health" if details.method == HEALTH_WATCH else "stream"
        if handler.unary_stream:
            return _replace(handler, "unary_stream", self._stream(handler.unary_stream, kind))
        if handler.stream_stream:
            return _replace(handler, "stream_stream", self._stream(handler.stream_stream, kind))
        return handler

    def _unary_call(self, behaviour: Callable) -> Callable:
        per_connection = max(2, self.caps.unary // 4)

        def call(request: Any, context: grpc.ServicerContext) -> Any:
            connection = context.peer()  # address and port: one connection
            with self._lock:
                full = self._open["unary", connection] >= per_connection
                if not full:
                    self._open["unary", connection] += 1
            if full or not self._unary.acquire(blocking=False):
                if not full:
                    self._leave("unary", connection)
                context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED,
                              f"server busy: {per_connection} calls per connection and "
                              f"{self.caps.unary} in all; retry")
            try:
                return behaviour(request, context)
            finally:
                self._unary.release()
                self._leave("unary", connection)

        return call

    def _leave(self, kind: str, who: str) -> None:
        with self._lock:
            self._open[kind, who] -= 1
            if not self._open[kind, who]:
                del self._open[kind, who]

    def _stream(self, behaviour: Callable, kind: str) -> Callable:
        per_peer, total = ((self.caps.health_watches_per_peer, self.caps.health_watches)
                           if kind == "health" else
                           (self.caps.streams_per_peer, self.caps.streams))

        def stream(request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
            peer = _peer(context)
            with self._lock:
                full = (self._open[kind, peer] >= per_peer or self._total[kind] >= total)
                if not full:
                    self._open[kind, peer] += 1
                    self._total[kind] += 1
            if full:
                context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED,
                              f"too many open streams: {per_peer} per client and {total} in "
                              "all")
            ident = next(self._ids)
            try:
                for message in behaviour(request, context):
                    self._pending[ident] = (time.monotonic(), context)  # the send begins
                    yield message
                    self._pending.pop(ident, None)  # the server came back: it was sent
            finally:
                self._pending.pop(ident, None)
                with self._lock:
                    self._total[kind] -= 1
                self._leave(kind, peer)

        return stream

    def open_streams(self) -> dict[str, int]:
        with self._lock:
            return dict(self._total)

    def _watch_stalls(self) -> None:
        while not self._stopped.wait(min(1.0, self.caps.stall_s / 4)):
            now = time.monotonic()
            for ident, (since, context) in list(self._pending.items()):
                if now - since > self.caps.stall_s:
                    self._pending.pop(ident, None)
                    context.cancel()  # the blocked send fails; the stream's thread is free


def _replace(handler: Any, kind: str, behaviour: Callable) -> Any:
    make = getattr(grpc, f"{kind}_rpc_method_handler")
    return make(behaviour, request_deserializer=handler.request_deserializer,
                response_serializer=handler.response_serializer)
