"""A Python client of `tagrl serve`: list, download (size and sha256 checked), watch, act.

    with TagrlClient("127.0.0.1:50051") as client:
        path, info = client.download(dest_dir="ckpts")     # the newest checkpoint, verified
        actions, ident = client.act(tpm, poses, greedy=True)  # tpm[B, H, W], poses[B, N, 4]
        step = client.missions.StartMission(tagrl_pb2.StartMissionRequest(mission_yaml=...),
                                            metadata=client.metadata)  # then Step, EndMission
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import grpc
import numpy as np

from services.proto.tagrl.v1 import tagrl_pb2, tagrl_pb2_grpc
from services.rpc.addresses import loopback_ipv4
from tagrl.config import ServeConfig
from tagrl.rl.checkpoint import CheckpointError


def follow(step: tagrl_pb2.MissionStep) -> tagrl_pb2.StepRequest:
    """The report of UAVs that flew a MissionStep's waypoints and saw nothing."""
    return tagrl_pb2.StepRequest(session_id=step.session_id, uavs=step.waypoints)


def tensor(array: np.ndarray) -> tagrl_pb2.Tensor:
    array = np.ascontiguousarray(array, dtype="<f4")
    return tagrl_pb2.Tensor(shape=list(array.shape), data=array.tobytes())


class TagrlClient:
    """One channel to a server; `token` (bearer) and `root_certificates` (PEM, for TLS) when
    the server asks for them. Channels to one address share a connection unless
    `own_connection`."""

    def __init__(self, address: str, token: str | None = None,
                 root_certificates: bytes | None = None, timeout_s: float = 30.0,
                 max_message_mb: int = 64, target_name: str | None = None,
                 own_connection: bool = False):
        options = [("grpc.max_receive_message_length", max_message_mb << 20),
                   ("grpc.max_send_message_length", max_message_mb << 20)]
        if own_connection:  # not the connection other channels to the address share
            options.append(("grpc.use_local_subchannel_pool", 1))
        dial = loopback_ipv4(address)  # where `tagrl serve --address localhost:P` listens
        if dial != address and root_certificates:
            target_name = target_name or "localhost"  # the name its certificate is for
        address = dial
        if target_name is not None:  # the name the server's certificate is checked for
            options.append(("grpc.ssl_target_name_override", target_name))
        if root_certificates is not None:
            creds = grpc.ssl_channel_credentials(root_certificates)
            self.channel = grpc.secure_channel(address, creds, options=options)
        else:
            self.channel = grpc.insecure_channel(address, options=options)
        self.metadata = (("authorization", f"Bearer {token}"),) if token else ()
        self.timeout_s = timeout_s
        self.checkpoints = tagrl_pb2_grpc.CheckpointServiceStub(self.channel)
        self.policy = tagrl_pb2_grpc.PolicyServiceStub(self.channel)
        self.missions = tagrl_pb2_grpc.MissionServiceStub(self.channel)

    def list(self) -> list[tagrl_pb2.CheckpointInfo]:
        return list(self.checkpoints.ListCheckpoints(
            tagrl_pb2.ListCheckpointsRequest(), metadata=self.metadata,
            timeout=self.timeout_s).checkpoints)

    def download(self, ident: str = "", dest_dir: str | Path = ".",
                 ) -> tuple[Path, tagrl_pb2.CheckpointInfo]:
        """Stream checkpoint `ident` (empty: the newest) to dest_dir/<id>.pt, written
        atomically after its size and sha256 match the server's sidecar."""
        dest_dir = Path(dest_dir)
        dest_dir.mkdir(parents=True, exist_ok=True)
        info, digest, size = None, hashlib.sha256(), 0
        fd, tmp = tempfile.mkstemp(suffix=".part", dir=dest_dir)
        try:
            with os.fdopen(fd, "wb") as f:
                for chunk in self.checkpoints.GetCheckpoint(
                        tagrl_pb2.GetCheckpointRequest(id=ident), metadata=self.metadata,
                        timeout=self.timeout_s):
                    if chunk.HasField("info"):
                        info = chunk.info
                    if chunk.offset != size:
                        raise CheckpointError(f"download: chunk at {chunk.offset}, "
                                              f"expected {size}")
                    f.write(chunk.data)
                    digest.update(chunk.data)
                    size += len(chunk.data)
            if info is None or size != info.size_bytes or digest.hexdigest() != info.sha256:
                raise CheckpointError(f"download: {ident or 'the newest checkpoint'} arrived "
                                      "with the wrong size or sha256")
            path = dest_dir / f"{info.id}.pt"
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path, info

    def watch(self) -> Iterator[tagrl_pb2.CheckpointInfo]:
        """The newest checkpoint, then each new one, until the channel is closed."""
        return self.checkpoints.WatchCheckpoints(tagrl_pb2.WatchCheckpointsRequest(),
                                                 metadata=self.metadata)

    def act(self, tpm: np.ndarray, poses: np.ndarray, greedy: bool = True,
            checkpoint_id: str = "", remaining_fraction: float | None = None,
            ) -> tuple[np.ndarray, str]:
        """Actions int[B, N] (discrete) or float[B, N, 2] (continuous), and the checkpoint's
        id. tpm[B, H, W]; poses[B, N, 4] = x, y (cells), heading (rad), speed."""
        request = tagrl_pb2.ActRequest(tpm=tensor(tpm), poses=tensor(poses), greedy=greedy,
                                       checkpoint_id=checkpoint_id)
        if remaining_fraction is not None:
            request.remaining_fraction = remaining_fraction
        reply = self.policy.Act(request, metadata=self.metadata, timeout=self.timeout_s)
        b, n = np.shape(poses)[:2]
        if reply.controls:
            return np.asarray(reply.controls, np.float32).reshape(b, n, 2), reply.checkpoint_id
        return np.asarray(reply.actions, np.int64).reshape(b, n), reply.checkpoint_id

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> TagrlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def client_for(address: str, serve: ServeConfig) -> TagrlClient:
    """A client of the server that `serve` configures, from a process on the same machine: a
    wildcard address is dialled on loopback, with the server's own certificate (then checked
    for the name localhost) and token file when it has them."""
    host, _, port = address.rpartition(":")
    dial = f"127.0.0.1:{port}" if host in ("0.0.0.0", "::", "[::]") else address
    token = Path(serve.token_file).read_text().strip() if serve.token_file else None
    roots = Path(serve.tls_cert).read_bytes() if serve.tls_cert else None
    return TagrlClient(dial, token=token, root_certificates=roots,
                       target_name="localhost" if roots and dial != address else None)
