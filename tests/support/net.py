"""Loopback ports that were free a moment ago, and a sink for output nobody reads."""

from __future__ import annotations

import contextlib
import os
import socket




def free_ports(n: int) -> list[int]:
    """n distinct TCP ports on 127.0.0.1 that were free a moment ago (held open together:
    one at a time, the kernel may hand out a port it just gave, and two of a process's
    components on one port is Ray's "used by other components")."""
    with contextlib.ExitStack() as held:
        socks = [held.enter_context(socket.socket()) for _ in range(n)]
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return free_ports(1)[0]


def quiet():
    return open(os.devnull, "w")
