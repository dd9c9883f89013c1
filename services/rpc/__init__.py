"""The gRPC checkpoint and policy service: server, client (proto in services/proto)."""
