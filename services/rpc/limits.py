"""What one client, and all clients together, may hold of the server at once -- decided before a
request's body is read.

A sync grpc server runs each call in a pool thread, and for a unary method that thread first
waits for the request body: a client that opens calls and never sends their bodies holds a
thread per call, before any check has run (80 such calls on one connection once put every
method, health included, past its deadline). So `Limits` turns every unary-request handler into
a stream-request one. Its pool thread starts at once, takes a slot (or is refused), and only
then reads the one request, for at most `body_s`; a call whose body has not arrived by then is
cancelled. Token checks (`TokenCheck`) run before that, on the call's metadata alone, and a
refused call never reads its body (so a refused 60 MiB request costs nothing but its bytes on
the wire).

Slots, per kind of call (`Share`): a total, a cap per key, and no key past its fair share --
`total // keys holding slots`, so a handful of clients cannot fill a kind for everyone. When
the total is full, a key under its share takes the slot of the largest holder's oldest call
that can be given up (a stream, or a unary call still waiting for its body), which is
cancelled. The kinds:

- `Health/Check` (no token needed): a few per connection and in total;
- `Health/Watch` streams (no token needed): a few per peer address and in total;
- the other streams (WatchCheckpoints, GetCheckpoint, reflection): per peer address and total;
- unary calls (Act, ListCheckpoints): `serve.max_concurrent_rpcs`, per connection and total.

Beyond them a call gets RESOURCE_EXHAUSTED at once. A stream whose send has made no progress
for `stall_s` (a client that stopped reading) is cancelled, which frees its thread. The thread
pool has room for every kind full at once, plus the calls given up and still ending.
"""

from __future__ import annotations

import hmac
import itertools
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import grpc

HEALTH_CHECK = "/grpc.health.v1.Health/Check"
HEALTH_WATCH = "/grpc.health.v1.Health/Watch"
HEALTH = "/grpc.health.v1.Health/"


@dataclass(frozen=True)
class Caps:
    unary: int  # unary calls at once (Act, ListCheckpoints)
    streams: int  # open streams other than health watches
    streams_per_peer: int
    health_watches: int = 8
    health_watches_per_peer: int = 2
    health_checks: int = 16
    health_checks_per_connection: int = 4
    stall_s: float = 30.0  # a send pending this long cancels its stream
    body_s: float = 10.0  # a unary request's body must arrive within this after its headers

    @classmethod
    def of(cls, max_concurrent_rpcs: int) -> Caps:
        return cls(unary=max_concurrent_rpcs, streams=max_concurrent_rpcs,
                   streams_per_peer=max(2, max_concurrent_rpcs // 4))

    @property
    def unary_per_connection(self) -> int:
        return max(2, self.unary // 4)

    @property
    def threads(self) -> int:
        """Threads the server needs so that every cap can be full at once, with room for
        calls given up to a fair share that are still ending."""
        held = self.unary + self.streams + self.health_watches + self.health_checks
        return held + held // 4 + 4

    @property
    def streams_per_connection(self) -> int:
        """HTTP/2 streams one connection may have open (its SETTINGS_MAX_CONCURRENT_STREAMS):
        a bound on what one connection can make the server track, well above its shares of
        every kind (a stream the server has answered can stay open until the client's
        half-close arrives, and a stream past this bound is reset with REFUSED_STREAM)."""
        shares = (self.unary_per_connection + self.streams_per_peer
                  + self.health_watches_per_peer + self.health_checks_per_connection)
        return max(100, 4 * shares)


def peer_address(context: grpc.ServicerContext) -> str:
    """The peer's address without its port ("ipv4:127.0.0.1:5555" -> "ipv4:127.0.0.1")."""
    return context.peer().rsplit(":", 1)[0]


@dataclass
class _Held:
    key: str
    context: grpc.ServicerContext
    since: float
    yields: bool  # may be cancelled for a newcomer under its share


@dataclass
class Share:
    """One kind of call's slots: `total` at once, `per_key` per key, a fair share each."""

    name: str
    total: int
    per_key: int
    held: dict[int, _Held] = field(default_factory=dict)

    def _counts(self) -> dict[str, int]:
        counts: dict[str, int] = {}
        for h in self.held.values():
            counts[h.key] = counts.get(h.key, 0) + 1
        return counts

    def enter(self, ident: int, key: str, context: grpc.ServicerContext
              ) -> tuple[bool, grpc.ServicerContext | None]:
        """(admitted, a call to cancel for it); under the caller's lock. A new call may be
        given up until it computes (`_Held.yields`)."""
        counts = self._counts()
        mine = counts.get(key, 0)
        fair = max(1, self.total // (len(counts) + (key not in counts)))
        if mine >= min(self.per_key, fair):
            return False, None
        evicted = None
        if len(self.held) >= self.total:
            largest = max(counts, key=counts.get)
            if counts[largest] <= max(1, fair):
                return False, None
            victims = [(h.since, i) for i, h in self.held.items()
                       if h.key == largest and h.yields]
            if not victims:
                return False, None
            _, victim = min(victims)
            evicted = self.held.pop(victim).context
        self.held[ident] = _Held(key, context, time.monotonic(), yields=True)
        return True, evicted

    def leave(self, ident: int) -> None:
        self.held.pop(ident, None)  # gone already if it was given up


class Limits(grpc.ServerInterceptor):
    def __init__(self, caps: Caps):
        self.caps = caps
        self._lock = threading.Lock()
        self._shares = {
            "unary": Share("unary calls", caps.unary, caps.unary_per_connection),
            "stream": Share("streams", caps.streams, caps.streams_per_peer),
            "health": Share("health watches", caps.health_watches,
                            caps.health_watches_per_peer),
            "check": Share("health checks", caps.health_checks,
                           caps.health_checks_per_connection),
        }
        self._pending: dict[int, tuple[float, grpc.ServicerContext]] = {}  # sends under way
        self._receiving: dict[int, tuple[float, grpc.ServicerContext]] = {}  # bodies awaited
        self._ids = itertools.count()
        self._stopped = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, daemon=True, name="tagrl-stalls")

    def start(self) -> None:
        """The watchdog (stalled sends, late bodies) starts with the server."""
        self._watchdog.start()

    def stop(self) -> None:
        """The watchdog ends (the server has stopped: nothing is being sent)."""
        self._stopped.set()
        if self._watchdog.is_alive():
            self._watchdog.join()

    def intercept_service(self, continuation: Callable, details: Any):
        handler = continuation(details)
        if handler is None:
            return None
        if details.method == HEALTH_CHECK:
            kind = "check"
        elif details.method == HEALTH_WATCH:
            kind = "health"
        else:
            kind = "unary" if handler.unary_unary else "stream"
        # per connection (address and port) for calls, per peer address for streams
        key = peer_address if kind in ("health", "stream") else _connection
        if handler.unary_unary:
            return grpc.stream_unary_rpc_method_handler(
                self._unary(handler.unary_unary, kind, key),
                request_deserializer=handler.request_deserializer,
                response_serializer=handler.response_serializer)
        if handler.unary_stream:
            return grpc.stream_stream_rpc_method_handler(
                self._stream(handler.unary_stream, kind, key),
                request_deserializer=handler.request_deserializer,
                response_serializer=handler.response_serializer)
        if handler.stream_stream:  # reflection: its requests are its own to read
            return grpc.stream_stream_rpc_method_handler(
                self._stream(handler.stream_stream, kind, key, read_body=False),
                request_deserializer=handler.request_deserializer,
                response_serializer=handler.response_serializer)
        return handler  # no method of ours streams requests into one response

    def _enter(self, kind: str, key: str, context: grpc.ServicerContext) -> int:
        """A slot of `kind` for this call (its id), or the call is aborted."""
        share = self._shares[kind]
        ident = next(self._ids)
        with self._lock:
            admitted, evicted = share.enter(ident, key, context)
        if evicted is not None:
            evicted.cancel()  # a stream, or a call still waiting for its body: quick to end
        if not admitted:
            context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED,
                          f"server busy: {share.per_key} {share.name} per client (fewer when "
                          f"many share them) and {share.total} in all; retry")
        return ident

    def _leave(self, kind: str, ident: int) -> None:
        with self._lock:
            self._shares[kind].leave(ident)

    def _body(self, requests: Iterator[Any], kind: str, ident: int,
              context: grpc.ServicerContext) -> Any:
        """The call's one request, waited for at most `body_s` (the watchdog cancels the
        call then: the iterator's RpcError, re-raised, ends it quietly). While the body is
        awaited, the slot may go to a newcomer under its share; a unary call's slot, once it
        computes, may not."""
        self._receiving[ident] = (time.monotonic(), context)
        try:
            request = next(requests, None)
        finally:
            self._receiving.pop(ident, None)
            if kind in ("unary", "check"):
                with self._lock:
                    held = self._shares[kind].held.get(ident)
                    if held is not None:
                        held.yields = False
        if request is None:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "the call carried no request")
        return request

    def _unary(self, behaviour: Callable, kind: str, key: Callable) -> Callable:
        def call(requests: Iterator[Any], context: grpc.ServicerContext) -> Any:
            ident = self._enter(kind, key(context), context)
            try:
                return behaviour(self._body(requests, kind, ident, context), context)
            finally:
                self._leave(kind, ident)

        return call

    def _stream(self, behaviour: Callable, kind: str, key: Callable,
                read_body: bool = True) -> Callable:
        def stream(requests: Iterator[Any], context: grpc.ServicerContext) -> Iterator[Any]:
            ident = self._enter(kind, key(context), context)
            try:
                request = self._body(requests, kind, ident, context) if read_body else requests
                for message in behaviour(request, context):
                    self._pending[ident] = (time.monotonic(), context)  # the send begins
                    yield message
                    self._pending.pop(ident, None)  # the server came back: it was sent
            finally:
                self._pending.pop(ident, None)
                self._leave(kind, ident)

        return stream

    def open_streams(self) -> dict[str, int]:
        with self._lock:
            return {k: len(self._shares[k].held) for k in ("stream", "health")
                    if self._shares[k].held}

    def _watch(self) -> None:
        step = min(1.0, self.caps.stall_s / 4, self.caps.body_s / 4)
        while not self._stopped.wait(step):
            now = time.monotonic()
            for waiting, limit in ((self._pending, self.caps.stall_s),
                                   (self._receiving, self.caps.body_s)):
                for ident, (since, context) in list(waiting.items()):
                    if now - since > limit:
                        waiting.pop(ident, None)
                        context.cancel()  # the blocked send or receive fails; thread freed


def _connection(context: grpc.ServicerContext) -> str:
    return context.peer()  # address and port: one connection


class TokenCheck(grpc.ServerInterceptor):
    """Every call but health's must carry "authorization: Bearer <token>": decided from the
    metadata before any pool thread reads a body, and answered UNAUTHENTICATED whether the
    method exists or not (method names cannot be probed without the token)."""

    def __init__(self, token: str):
        self._expected = f"Bearer {token}".encode()

    def intercept_service(self, continuation: Callable, details: Any):
        if details.method.startswith(HEALTH):
            return continuation(details)
        given = dict(details.invocation_metadata).get("authorization", "")
        if isinstance(given, str) and hmac.compare_digest(given.encode(), self._expected):
            return continuation(details)
        return _DENY  # its request is never read


def _deny(requests: Iterator[Any], context: grpc.ServicerContext) -> None:
    context.abort(grpc.StatusCode.UNAUTHENTICATED, "a valid bearer token is required")


_DENY = grpc.stream_stream_rpc_method_handler(_deny)
