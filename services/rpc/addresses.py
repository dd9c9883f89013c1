"""One address-family policy for loopback names, shared by the server and its clients."""

from __future__ import annotations


def loopback_ipv4(address: str) -> str:
    """"localhost:P" as "127.0.0.1:P": one address family, so a server on localhost and its
    clients meet on the same socket (grpc resolves localhost to both 127.0.0.1 and [::1],
    and binding succeeds if either is free: a second server could take [::1] alone)."""
    host, sep, port = address.rpartition(":")
    return f"127.0.0.1:{port}" if sep and host.lower() == "localhost" else address
