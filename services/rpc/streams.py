"""Many server streams held open at once, each on a channel of its own: how the server's caps
on streams are probed (`benchmarks.hostile` and the server's tests); loopback only."""

from __future__ import annotations

import collections
from collections.abc import Callable

import grpc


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
