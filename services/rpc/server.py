"""The gRPC checkpoint and policy server (`tagrl serve`), over a run's `CheckpointStore`.

CheckpointService streams the checkpoints that the learner writes (a sidecar marks each one
complete, so nothing torn is ever listed); PolicyService answers `Act` with the newest
checkpoint's policy, hot-swapped when a new one appears (a call keeps the model it started
with), building the agents' features from physical poses with the env's own feature code;
MissionService (`services.rpc.missions`) flies missions with the belief kept here.
Standard health checking and server reflection; loopback by default, TLS and a bearer token on
any other address (health stays open). Bad input is answered with INVALID_ARGUMENT naming the
field, never by the server dying; limits with RESOURCE_EXHAUSTED (gRPC's own message-size and
concurrency checks).
"""

from __future__ import annotations

import itertools
import resource
import secrets
import ssl
import threading
from collections import OrderedDict
from collections.abc import Iterator
from concurrent import futures
from pathlib import Path

import grpc
import numpy as np
import torch
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from services.proto.tagrl.v1 import tagrl_pb2, tagrl_pb2_grpc
from services.rpc.addresses import loopback_ipv4
from services.rpc.limits import Caps, Limits, TokenCheck
from services.rpc.missions import MissionServicer
from tagrl.config import Config, ConfigError, ServeConfig
from tagrl.env import pose_features
from tagrl.log import LOG, say
from tagrl.random_streams import EnvStreams
from tagrl.resources import available_memory_bytes
from tagrl.rl.checkpoint import (
    CheckpointError,
    CheckpointInfo,
    CheckpointStore,
    file_digest,
    load_checkpoint,
    restore_model,
    verify,
)
from tagrl.rl.models import ActorCritic

CHUNK_BYTES = 1 << 20
CHUNK_RANGE = (64 << 10, 4 << 20)  # a GetCheckpoint's chunk_bytes is clamped into it
POLL_S = 0.2  # how often watchers look for a new checkpoint
MODEL_CACHE_SHARE = 16  # loaded models may hold this fraction of the memory available at start
SERVICES = ("tagrl.v1.CheckpointService", "tagrl.v1.PolicyService",
            "tagrl.v1.MissionService")
HANDSHAKE_S = 10  # a connection's TLS and HTTP/2 handshake must end within this
FD_RESERVE = 256  # descriptors kept for the server's own files (checkpoints, logs, pipes)


def max_connections(caps: Caps) -> int:
    """Incoming connections at once: what the descriptor limit (RLIMIT_NOFILE) leaves after
    the server's own files and a checkpoint open per stream; more are closed on arrival, so
    a flood of idle connections cannot take the descriptors that calls need."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        soft = 1 << 20
    return max(16, soft - FD_RESERVE - caps.streams)


def info_message(info: CheckpointInfo) -> tagrl_pb2.CheckpointInfo:
    return tagrl_pb2.CheckpointInfo(id=info.id, size_bytes=info.size_bytes, sha256=info.sha256,
                                    update=info.update, env_steps=info.env_steps,
                                    config_json=info.config_json)


class CheckpointServicer(tagrl_pb2_grpc.CheckpointServiceServicer):
    def __init__(self, store: CheckpointStore, stopping: threading.Event):
        self.store, self.stopping = store, stopping

    def ListCheckpoints(self, request, context):
        return tagrl_pb2.ListCheckpointsResponse(
            checkpoints=[info_message(i) for i in self.store.list()])

    def GetCheckpoint(self, request, context) -> Iterator[tagrl_pb2.CheckpointChunk]:
        size = min(max(request.chunk_bytes or CHUNK_BYTES, CHUNK_RANGE[0]), CHUNK_RANGE[1])
        while True:  # without an id: the newest checkpoint that matches its sidecar
            info = self.store.get(request.id) if request.id else self.store.latest()
            if info is None:
                context.abort(grpc.StatusCode.NOT_FOUND,
                              f"id: no checkpoint {request.id!r:.80}" if request.id
                              else "id: the run has no checkpoint yet")
            try:
                f = open(info.path, "rb")  # held open: pruning the file later cannot tear it
            except OSError:
                context.abort(grpc.StatusCode.NOT_FOUND, f"id: checkpoint {info.id} was pruned")
            with f:
                if file_digest(f) == (info.size_bytes, info.sha256):  # before a byte is sent
                    f.seek(0)
                    offset = 0
                    while block := f.read(size):
                        yield tagrl_pb2.CheckpointChunk(
                            data=block, offset=offset,
                            info=info_message(info) if offset == 0 else None)
                        offset += len(block)
                    return
            why = "it does not match its sidecar's size and sha256"
            self.store.refuse(info, why, LOG.warning)
            if request.id:
                context.abort(grpc.StatusCode.DATA_LOSS, f"checkpoint {info.id}: {why}")

    def WatchCheckpoints(self, request, context) -> Iterator[tagrl_pb2.CheckpointInfo]:
        last = None
        while context.is_active() and not self.stopping.is_set():
            info = self.store.latest()
            if info is not None and (info.id, info.sha256) != last:
                last = (info.id, info.sha256)
                yield info_message(info)
            self.stopping.wait(POLL_S)


class _Policy:
    """A checkpoint's networks and scenario, as Act needs them."""

    def __init__(self, info: CheckpointInfo, serve: ServeConfig):
        verify(info)  # the bytes the sidecar describes, before anything unpickles them
        config, state = load_checkpoint(info.path)
        self.id, self.config, self.model = info.id, config, restore_model(config, state)
        self.model.eval()
        self.nbytes = sum(t.numel() * t.element_size() for t in self.model.state_dict().values())
        self.max_batch = serve.max_act_batch or act_batch_cap(config, serve)

    @property
    def env(self):
        return self.config.env


ACT_PEAK_PER_MAP = 5  # an Act call peaks at about this many times its maps' bytes


def act_batch_cap(config: Config, serve: ServeConfig) -> int:
    """serve.max_act_batch = 0: the largest B such that max_concurrent_rpcs calls of B maps
    of this checkpoint's grid fit in an eighth of the available memory (1 to 4096)."""
    per_call = ACT_PEAK_PER_MAP * 4 * config.env.height * config.env.width
    budget = available_memory_bytes() // 8 // serve.max_concurrent_rpcs
    return int(min(4096, max(1, budget // per_call)))


def _tensor(msg: tagrl_pb2.Tensor, field: str, dims: int) -> np.ndarray:
    """The float32 array of a Tensor message, or a ValueError naming the field."""
    shape = tuple(msg.shape)
    if len(shape) != dims or min(shape, default=0) < 1:
        raise ValueError(f"{field}: needs {dims} positive dimensions, got shape {list(shape)}")
    if len(msg.data) != 4 * int(np.prod(shape)):
        raise ValueError(f"{field}: shape {list(shape)} needs {4 * int(np.prod(shape))} bytes of "
                         f"little-endian float32, got {len(msg.data)}")
    array = np.frombuffer(msg.data, dtype="<f4").reshape(shape)
    if not np.isfinite(array).all():
        raise ValueError(f"{field}: holds NaN or infinity")
    return array


class PolicyServicer(tagrl_pb2_grpc.PolicyServiceServicer):
    def __init__(self, store: CheckpointStore, stopping: threading.Event,
                 serve: ServeConfig | None = None):
        self.store, self.stopping, self.serve = store, stopping, serve or ServeConfig()
        self._models: OrderedDict[tuple[str, str], _Policy] = OrderedDict()
        self._cache_bytes = available_memory_bytes() // MODEL_CACHE_SHARE
        self._lock = threading.Lock()
        # Sampled actions draw from the library's random streams: call c's uniforms are draw c
        # of the streams of rows 0..B-1 under this server's seed (fresh at each start).
        self._seed, self._calls = secrets.randbits(63), itertools.count()

    def _uniforms(self, b: int, n: int, width: int) -> np.ndarray:
        """float32[B, N, width] in (0, 1) for one call's action samples."""
        streams = EnvStreams(self._seed, "act", np.arange(b))
        streams.counters[:] = next(self._calls)
        return streams.draw(n * width, dtype=np.float32).reshape(b, n, width)

    def policy(self, ident: str) -> _Policy:
        """Checkpoint `ident`'s policy, or the newest good one's: a newest checkpoint that
        fails to load is refused for the whole server (`CheckpointStore.refuse`), and the one
        before it answers."""
        while True:
            info = self.store.get(ident) if ident else self.store.latest()
            if info is None:
                raise LookupError(f"checkpoint_id: no checkpoint {ident!r:.80}" if ident
                                  else "checkpoint_id: the run has no checkpoint yet")
            key = (info.id, info.sha256)  # a rewritten id is a new model
            with self._lock:
                policy = self._models.get(key)
                if policy is not None:
                    self._models.move_to_end(key)
                    return policy
            why = self.store.refused.get(key)
            if why is None:
                try:
                    policy = _Policy(info, self.serve)  # unlocked: other calls go on
                except CheckpointError as exc:
                    why = str(exc)
                    self.store.refuse(info, why, LOG.warning)
            if why is not None:
                if ident:
                    raise CheckpointError(why)
                continue
            with self._lock:
                self._models[key] = policy
                # bounded by bytes, not by the run's checkpoint count: a client cycling over
                # thousands of checkpoints reloads them, it does not hold them all
                while (len(self._models) > 1 and sum(p.nbytes for p in self._models.values())
                       > self._cache_bytes):
                    self._models.popitem(last=False)
            return policy

    def policy_or_abort(self, ident: str, context: grpc.ServicerContext) -> _Policy:
        """`policy(ident)`, or the call aborted: NOT_FOUND for no such checkpoint, DATA_LOSS
        for one that does not load (Act's and MissionService's answer)."""
        try:
            return self.policy(ident)
        except LookupError as exc:
            context.abort(grpc.StatusCode.NOT_FOUND, str(exc))
        except CheckpointError as exc:
            context.abort(grpc.StatusCode.DATA_LOSS, str(exc))

    def Act(self, request, context):
        policy = self.policy_or_abort(request.checkpoint_id, context)
        try:
            tpm, agent = self._inputs(request, policy)
        except ValueError as exc:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(exc))
        remaining = context.time_remaining()
        if remaining is not None and remaining <= 0:
            context.abort(grpc.StatusCode.DEADLINE_EXCEEDED, "deadline passed before acting")
        model: ActorCritic = policy.model
        with torch.no_grad():
            maps = model.prepare_maps(torch.from_numpy(tpm))
            uniform = None if request.greedy else torch.from_numpy(
                self._uniforms(*agent.shape[:2], model.noise_width))
            actions, _ = model.act(maps, torch.from_numpy(agent), uniform)
        out = actions.numpy()
        if policy.env.action_mode == "continuous":
            return tagrl_pb2.ActResponse(controls=out.reshape(-1).tolist(),
                                         checkpoint_id=policy.id)
        return tagrl_pb2.ActResponse(actions=out.reshape(-1).tolist(), checkpoint_id=policy.id)

    @staticmethod
    def _inputs(request, policy: _Policy) -> tuple[np.ndarray, np.ndarray]:
        """(tpm[B, H, W], agent features[B, N, Da]) of a request, or a ValueError."""
        env = policy.env
        tpm = _tensor(request.tpm, "tpm", 3)
        poses = _tensor(request.poses, "poses", 3)
        b, h, w = tpm.shape
        cap = policy.max_batch
        if b > cap:
            raise ValueError(f"tpm: a batch of {b} maps; this server takes at most {cap} "
                             "(serve.max_act_batch)")
        if (h, w) != (env.height, env.width):
            raise ValueError(f"tpm: the checkpoint's grid is {env.height}x{env.width}, "
                             f"got {h}x{w}")
        if poses.shape != (b, env.num_uavs, 4):
            raise ValueError(f"poses: needs [{b}, {env.num_uavs}, 4] (x, y, heading, speed) "
                             f"for this checkpoint's {env.num_uavs} UAVs, got "
                             f"{list(poses.shape)}")
        if tpm.min(initial=0.0) < 0.0 or tpm.max(initial=0.0) > 1.0:
            raise ValueError("tpm: probabilities must be in [0, 1]")
        x, y = poses[..., 0], poses[..., 1]
        if x.min() < 0 or x.max() > env.width or y.min() < 0 or y.max() > env.height:
            raise ValueError(f"poses: x must be in [0, {env.width}] and y in [0, {env.height}] "
                             "(cells of the checkpoint's grid)")
        if np.abs(poses[..., 2:]).max(initial=0.0) > 1e6:
            raise ValueError("poses: heading (radians) and speed (cells per step) must be "
                             "within +-1e6")
        remaining = (request.remaining_fraction if request.HasField("remaining_fraction")
                     else None)
        if env.observe_time and remaining is None:
            raise ValueError("remaining_fraction: this checkpoint's policy observes the time "
                             "left; send it")
        if remaining is not None and not 0.0 <= remaining <= 1.0:
            raise ValueError(f"remaining_fraction: must be in [0, 1], got {remaining}")
        agent, _ = pose_features(env, poses[..., :2], poses[..., 2], poses[..., 3], remaining)
        return tpm.copy(), agent  # a writable copy of the request's read-only bytes


def _read(path: str, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise ConfigError(f"{what}: cannot read {path} ({exc.strerror})") from None


def _tls_credentials(cert: str, key: str) -> grpc.ServerCredentials:
    """The server's TLS credentials, once the PEM certificate chain and its private key are
    seen to load and match (OpenSSL, through Python's ssl): gRPC would only fail to bind."""
    cert_pem, key_pem = _read(cert, "serve.tls_cert"), _read(key, "serve.tls_key")
    try:
        ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER).load_cert_chain(cert, key)
    except ssl.SSLError as exc:
        raise ConfigError(f"serve.tls_cert, serve.tls_key: {cert} and {key} are not a PEM "
                          f"certificate chain and its private key ({exc.reason or exc})"
                          ) from None
    return grpc.ssl_server_credentials([(key_pem, cert_pem)])


class CheckpointServer:
    """Both services, health and reflection on one grpc server over `run_dir`'s checkpoints.

    `address` port 0 picks a free port; `self.address` says which."""

    def __init__(self, run_dir: str | Path, serve: ServeConfig):
        serve.validate()
        self.serve = serve  # what it was started with (a client of it needs the same TLS)
        address = loopback_ipv4(serve.address or "127.0.0.1:0")
        self.store = CheckpointStore(run_dir)
        self.stopping = threading.Event()
        caps = Caps.of(serve.max_concurrent_rpcs)
        self.limits = Limits(caps)
        interceptors: tuple[grpc.ServerInterceptor, ...] = (self.limits,)
        if serve.token_file:
            try:
                token = _read(serve.token_file, "serve.token_file").decode().strip()
            except UnicodeDecodeError:
                raise ConfigError(f"serve.token_file: {serve.token_file} is not UTF-8 text"
                                  ) from None
            if not token:
                raise ConfigError(f"serve.token_file: {serve.token_file} is empty")
            interceptors = (TokenCheck(token), self.limits)  # refused calls count for nothing
        limit = serve.max_message_mb << 20
        self.server = grpc.server(
            futures.ThreadPoolExecutor(max_workers=caps.threads),  # `Limits` caps the calls
            interceptors=interceptors,
            options=[("grpc.max_receive_message_length", limit),
                     # connections bounded by the file descriptors this process may open, and
                     # one that has not finished its TLS / HTTP/2 handshake in 10 s is closed
                     ("grpc.max_allowed_incoming_connections", max_connections(caps)),
                     ("grpc.server_handshake_timeout_ms", HANDSHAKE_S * 1000),
                     # ... and one that has not acknowledged the server's HTTP/2 settings
                     # (a socket that never sends the preface) is closed as well
                     ("grpc.http2.settings_timeout", HANDSHAKE_S * 1000),
                     ("grpc.max_concurrent_streams", caps.streams_per_connection),
                     ("grpc.max_send_message_length", max(limit, 2 * CHUNK_RANGE[1])),
                     # gRPC's default SO_REUSEPORT would let a second server share the port
                     # and take some of the clients: a port in use is an error instead
                     ("grpc.so_reuseport", 0),
                     # dead peers found by HTTP/2 pings; idle connections closed; every
                     # connection renewed hourly (a call in progress gets 10 minutes more)
                     ("grpc.keepalive_time_ms", 60_000), ("grpc.keepalive_timeout_ms", 20_000),
                     ("grpc.http2.min_ping_interval_without_data_ms", 10_000),
                     ("grpc.max_connection_idle_ms", 15 * 60_000),
                     ("grpc.max_connection_age_ms", 60 * 60_000),
                     ("grpc.max_connection_age_grace_ms", 10 * 60_000)])
        tagrl_pb2_grpc.add_CheckpointServiceServicer_to_server(
            CheckpointServicer(self.store, self.stopping), self.server)
        policies = PolicyServicer(self.store, self.stopping, serve)
        tagrl_pb2_grpc.add_PolicyServiceServicer_to_server(policies, self.server)
        tagrl_pb2_grpc.add_MissionServiceServicer_to_server(MissionServicer(policies, serve),
                                                            self.server)
        self.health = health.HealthServicer()
        health_pb2_grpc.add_HealthServicer_to_server(self.health, self.server)
        reflection.enable_server_reflection(
            (*SERVICES, health.SERVICE_NAME, reflection.SERVICE_NAME), self.server)
        creds = _tls_credentials(serve.tls_cert, serve.tls_key) if serve.tls_cert else None
        try:
            port = (self.server.add_secure_port(address, creds) if creds
                    else self.server.add_insecure_port(address))
        except RuntimeError:  # grpc raises for a port in use or an address not of this host
            raise ConfigError(f"serve.address: cannot listen on {address} (in use, or not an "
                              "address of this machine)") from None
        self.address = f"{address.rsplit(':', 1)[0]}:{port}"

    def start(self) -> CheckpointServer:
        self.limits.start()
        self.server.start()
        for name in ("", *SERVICES):
            self.health.set(name, health_pb2.HealthCheckResponse.SERVING)
        return self

    def stop(self, grace_s: float = 10.0) -> None:
        """Health NOT_SERVING, watchers end, calls in progress finish (within `grace_s`)."""
        self.health.enter_graceful_shutdown()
        self.stopping.set()
        self.server.stop(grace_s).wait()
        self.limits.stop()


def serve_forever(run_dir: str | Path, serve: ServeConfig) -> int:
    """`tagrl serve`: run until SIGTERM or SIGINT, then stop gracefully; exit status 0."""
    import signal

    server = CheckpointServer(run_dir, serve).start()
    say(f"serving the checkpoints of {run_dir} on {server.address}"
        + (" (TLS, token)" if serve.tls_cert else ""))
    done = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, frame: done.set())
    while not done.wait(1.0):
        pass
    say("stopping: finishing calls in progress")
    server.stop()
    return 0


def run_dir_of(path: str | Path) -> Path:
    """A run directory, given it or its checkpoints/ subdirectory."""
    path = Path(path)
    return path.parent if path.name == "checkpoints" else path

