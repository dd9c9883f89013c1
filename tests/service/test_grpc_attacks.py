"""The second round of attacks on `tagrl serve` (issue #37), each performed for real on
loopback, bounded in count and time: calls whose bodies never come, refused calls with big
bodies, idle connections, probing method names, malformed sidecars, a handful of clients
filling a cap, `localhost`, thousands of checkpoints. An authenticated probe must be served
within its deadline throughout. Servers are stopped by their handle or PID."""

from __future__ import annotations

import dataclasses
import json
import shutil
import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from harness.probes import (Probe, ServeProcess, StalledCalls, close_sockets, closed_by_server,
                            idle_sockets)
from services.proto.tagrl.v1 import tagrl_pb2, tagrl_pb2_grpc
from services.rpc import server as server_module
from services.rpc.client import TagrlClient, tensor
from services.rpc.limits import Caps, Limits, Share
from services.rpc.server import CheckpointServer
from tagrl.config import ServeConfig, load_config
from tagrl.rl.checkpoint import CheckpointStore
from tests.support.configs import REPO, tiny
from tests.support.runs import inline_trainer

pytestmark = pytest.mark.slow  # gRPC servers and a training

TOKEN = "attack-token"
AUTH = (("authorization", f"Bearer {TOKEN}"),)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("attacks") / "run"
    cfg = load_config("configs/smoke.yaml", [*tiny("env.height=12", "env.width=10"),
                                             "train.total_env_steps=160",
                                             "train.checkpoint_every=2", f"run.out_dir={out}"])
    inline_trainer(cfg).run()
    return out


@pytest.fixture
def token(tmp_path) -> Path:
    path = tmp_path / "token"
    path.write_text(TOKEN + "\n")
    return path


@pytest.fixture
def served(run, token):
    """An in-process server with a token (its limits reachable), stopped at the end."""
    srv = CheckpointServer(run, ServeConfig(token_file=str(token))).start()
    yield srv
    srv.stop(grace_s=1)


def probe(address: str, run: Path) -> Probe:
    """The authenticated probe (`probes.Probe`) with a scene of the run's grid."""
    env = json.loads(CheckpointStore(run).latest().config_json)["env"]
    h, w, n = env["height"], env["width"], env["num_uavs"]
    scene = (np.full((1, h, w), 1 / (h * w), np.float32),
             np.tile(np.array([[w / 2, h / 2, 0, 1]], np.float32), (1, n, 1)))
    return Probe(address, TOKEN, scene)


def test_calls_whose_bodies_never_come_do_not_take_the_server_down(served, run):
    """80 Health/Check and 80 Act calls on one connection whose bodies never arrive (an
    ordinary grpcio client that stalls after the headers): the probe is served throughout,
    the connection's calls beyond its share are refused at once, and the admitted ones are
    cancelled once the body limit passes."""
    served.limits.caps = dataclasses.replace(served.limits.caps, body_s=2.0)
    watcher = probe(served.address, run)
    with grpc.insecure_channel(served.address) as channel:
        checks = StalledCalls(channel, "/grpc.health.v1.Health/Check", 80)
        acts = StalledCalls(channel, "/tagrl.v1.PolicyService/Act", 80, AUTH)
        try:
            got = checks.codes(timeout_s=15) + acts.codes(timeout_s=15)
        finally:
            checks.cancel()
            acts.cancel()
    watcher.stop()
    assert watcher.ok and watcher.rounds >= 5, watcher.failures[:5]
    assert got["still open"] == 0, got
    assert got["RESOURCE_EXHAUSTED"] > 100 and got["CANCELLED"] >= 1, got


def test_refused_calls_read_no_body_and_probing_needs_the_token(served, run):
    """Without the token: Act with a 60 MiB body and an unknown method both answer
    UNAUTHENTICATED (names cannot be probed); with it, the unknown method is UNIMPLEMENTED."""
    big = np.zeros((1, 3968, 3968), np.float32)  # 60 MiB
    poses = np.zeros((1, 2, 4), np.float32)
    with grpc.insecure_channel(served.address, options=[
            ("grpc.max_send_message_length", 100 << 20)]) as channel:
        act = tagrl_pb2_grpc.PolicyServiceStub(channel).Act
        for _ in range(4):
            with pytest.raises(grpc.RpcError) as err:
                act(tagrl_pb2.ActRequest(tpm=tensor(big), poses=tensor(poses)), timeout=30)
            assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED
        secret = channel.unary_unary("/tagrl.v1.Secret/Method")
        with pytest.raises(grpc.RpcError) as err:
            secret(b"", timeout=5)
        assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED
        with pytest.raises(grpc.RpcError) as err:
            secret(b"", metadata=AUTH, timeout=5)
        assert err.value.code() == grpc.StatusCode.UNIMPLEMENTED


def test_refused_big_bodies_do_not_grow_the_server(run, token):
    """32 unauthenticated 60 MiB Act requests against a `tagrl serve` process: every one
    UNAUTHENTICATED, and the server's peak RSS grows by well under one request's bytes per
    call (the bodies are never read into the application)."""
    srv = ServeProcess(run, "--token-file", str(token), cwd=REPO)
    try:
        assert srv.address, srv.first_line
        _, peak0 = srv.memory_mib()
        body = tagrl_pb2.ActRequest(tpm=tensor(np.zeros((1, 3968, 3968), np.float32)),
                                    poses=tensor(np.zeros((1, 2, 4), np.float32))
                                    ).SerializeToString()  # once: 60 MiB
        codes = set()
        with grpc.insecure_channel(srv.address, options=[
                ("grpc.max_send_message_length", 100 << 20)]) as channel:
            act = channel.unary_unary("/tagrl.v1.PolicyService/Act")
            for _ in range(8):  # 4 at a time: the client's copies stay small
                futures = [act.future(body, timeout=60) for _ in range(4)]
                codes |= {f.exception().code() for f in futures}
        _, peak = srv.memory_mib()
        assert codes == {grpc.StatusCode.UNAUTHENTICATED}
        assert peak - peak0 < 200, (peak0, peak)  # 32 bodies are 1,920 MiB
    finally:
        srv.stop()


def test_idle_connections_are_closed_and_bounded(run, monkeypatch):
    """Connections that never send the HTTP/2 preface are closed after the handshake limit,
    and beyond the connection cap new ones are closed at once; a client connected before is
    served throughout."""
    monkeypatch.setattr(server_module, "HANDSHAKE_S", 1)
    monkeypatch.setattr(server_module, "max_connections", lambda caps: 40)
    srv = CheckpointServer(run, ServeConfig()).start()
    try:
        with TagrlClient(srv.address, timeout_s=5) as client:
            assert client.list()  # connected before the flood
            sockets = idle_sockets(srv.address, 60)
            try:
                assert client.list()
                assert closed_by_server(sockets, wait_s=5) == 60  # handshake limit
            finally:
                close_sockets(sockets)
            assert client.list()
    finally:
        srv.stop(grace_s=1)


def _newer(run: Path, tmp_path: Path, sidecar: str) -> Path:
    """A copy of `run` with a newest checkpoint (a copy of the last) whose sidecar is
    `sidecar`."""
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    store = CheckpointStore(copy)
    last = store.latest()
    (store.dir / "update-00000099.pt").write_bytes(last.path.read_bytes())
    (store.dir / "update-00000099.json").write_text(sidecar)
    return copy


@pytest.mark.parametrize("sidecar", [
    "UPDATE_STRING", "UPDATE_FLOAT", "[" * 200_000 + "]" * 200_000, "{torn",
])
def test_one_malformed_sidecar_is_skipped_by_every_call_and_by_resume(run, tmp_path, sidecar):
    good = json.loads((CheckpointStore(run).latest().path.with_suffix(".json")).read_text())
    sidecar = {"UPDATE_STRING": json.dumps({**good, "id": "update-00000099", "update": "x"}),
               "UPDATE_FLOAT": json.dumps({**good, "id": "update-00000099", "update": 9.5}),
               }.get(sidecar, sidecar)
    copy = _newer(run, tmp_path, sidecar)
    srv = CheckpointServer(copy, ServeConfig()).start()
    try:
        with TagrlClient(srv.address, timeout_s=10) as client:
            ids = [c.id for c in client.list()]
            assert ids and "update-00000099" not in ids
            watcher = probe(srv.address, run)
            time.sleep(0.5)
            assert watcher.stop().ok, watcher.failures
            stub = tagrl_pb2_grpc.CheckpointServiceStub(client.channel)
            chunks = list(stub.GetCheckpoint(tagrl_pb2.GetCheckpointRequest(), timeout=10))
            assert chunks[0].info.id == ids[-1]
            watch = stub.WatchCheckpoints(tagrl_pb2.WatchCheckpointsRequest(), timeout=10)
            assert next(watch).id == ids[-1]
            watch.cancel()
            with pytest.raises(grpc.RpcError) as err:
                list(stub.GetCheckpoint(tagrl_pb2.GetCheckpointRequest(id="update-00000099"),
                                        timeout=10))
            assert err.value.code() == grpc.StatusCode.NOT_FOUND
    finally:
        srv.stop(grace_s=1)
    said = []
    cfg = load_config(str(copy / "config.json"), [f"run.out_dir={copy}"])
    _, state = CheckpointStore(copy).load_newest(said.append)
    assert said and "update-00000099" in said[0] and "skipped" in said[0]
    assert state["counters"]["updates"] == int(ids[-1].split("-")[1])
    assert cfg.run.out_dir == str(copy)


def test_bad_ids_are_not_found_and_messages_stay_short(served):
    with grpc.insecure_channel(served.address) as channel:
        stub = tagrl_pb2_grpc.CheckpointServiceStub(channel)
        for ident in ("update-\x00", "update-" + "9" * 100_000, "../update-1"):
            with pytest.raises(grpc.RpcError) as err:
                list(stub.GetCheckpoint(tagrl_pb2.GetCheckpointRequest(id=ident),
                                        metadata=AUTH, timeout=10))
            assert err.value.code() == grpc.StatusCode.NOT_FOUND
            assert len(err.value.details()) < 200


def test_a_handful_of_keys_cannot_fill_a_share_for_everyone():
    """Four keys fill a total of 8; a fifth gets in at once, taking the oldest call of the
    largest holder (which is cancelled), and no key holds more than its fair share."""
    share = Share("health watches", total=8, per_key=4)

    class Call:
        cancelled = False

        def cancel(self):
            self.cancelled = True

    calls = {}
    for i in range(8):
        calls[i] = Call()
        assert share.enter(i, f"peer{i % 4}", calls[i]) == (True, None)
    assert share.enter(8, "peer0", Call()) == (False, None)  # full, and at its share
    admitted, evicted = share.enter(9, "newcomer", Call())
    assert admitted and evicted is calls[0]  # peer0's oldest
    counts = {}
    for held in share.held.values():
        counts[held.key] = counts.get(held.key, 0) + 1
    assert len(share.held) == 8 and max(counts.values()) <= 2 and counts["newcomer"] == 1


def test_one_connection_cannot_hold_all_health_checks():
    limits = Limits(Caps.of(32))
    assert limits.caps.health_checks_per_connection < limits.caps.health_checks
    assert limits.caps.streams_per_connection >= 100  # a bound, above every share


def test_localhost_means_one_address_family(run):
    """A server on localhost:P listens on 127.0.0.1:P only; a second one on the same name
    is refused (it cannot take [::1]:P alone) and a client naming localhost reaches the
    first."""
    first = CheckpointServer(run, ServeConfig(address="localhost:0")).start()
    try:
        assert first.address.startswith("127.0.0.1:")
        port = first.address.rsplit(":", 1)[1]
        second = ServeProcess(run, address=f"localhost:{port}", cwd=REPO)
        code = second.proc.wait(timeout=60)
        assert code == 2 and "cannot listen" in second.proc.stderr.read() + second.first_line
        with TagrlClient(f"localhost:{port}", timeout_s=10) as client:
            assert client.list()
    finally:
        first.stop(grace_s=1)


def test_thousands_of_checkpoints_are_listed_once_per_change(run, tmp_path, monkeypatch):
    copy = tmp_path / "run"
    shutil.copytree(run, copy)
    store = CheckpointStore(copy)
    last = store.latest()
    sidecar = json.loads(last.path.with_suffix(".json").read_text())
    for u in range(1000, 4000):
        ident = f"update-{u:08d}"
        (store.dir / f"{ident}.pt").write_bytes(b"x")
        (store.dir / f"{ident}.json").write_text(json.dumps({**sidecar, "id": ident,
                                                             "update": u}))
    time.sleep(0.1)  # past the folder's clock tick
    reads = []
    real = CheckpointStore._read
    monkeypatch.setattr(CheckpointStore, "_read",
                        lambda self, path: reads.append(path) or real(self, path))
    fresh = CheckpointStore(copy)
    assert len(fresh.list()) > 3000 and len(reads) > 3000
    reads.clear()
    for _ in range(10):
        assert fresh.latest().update == 3999
    assert reads == []  # nothing changed: the listing is reused
    (store.dir / "update-00001000.json").unlink()
    time.sleep(0.1)
    fresh.list()
    assert len(reads) > 3000  # the folder changed: read again


def test_a_handful_of_clients_cannot_fill_the_health_watches_for_everyone(run, monkeypatch):
    """Four clients each holding their two Health/Watch streams fill the total of eight; a
    fifth client's watch is served at once (one of the largest holder's is given up). One
    connection stands for one client address here: loopback clients cannot pick theirs."""
    from services.rpc import limits as limits_module

    monkeypatch.setattr(limits_module, "peer_address", lambda context: context.peer())
    srv = CheckpointServer(run, ServeConfig()).start()
    channels, calls = [], []
    try:
        own = [("grpc.use_local_subchannel_pool", 1)]  # a connection of its own
        for _ in range(4):
            channel = grpc.insecure_channel(srv.address, options=own)
            channels.append(channel)
            for _ in range(2):
                call = health_pb2_grpc.HealthStub(channel).Watch(
                    health_pb2.HealthCheckRequest(), timeout=30)
                next(call)
                calls.append(call)
        assert srv.limits.open_streams()["health"] == 8
        with grpc.insecure_channel(srv.address, options=own) as mine:
            watch = health_pb2_grpc.HealthStub(mine).Watch(health_pb2.HealthCheckRequest(),
                                                           timeout=10)
            assert next(watch).status == health_pb2.HealthCheckResponse.SERVING
            watch.cancel()
        given_up = 0
        for call in calls:
            try:
                next(call)
            except grpc.RpcError as err:
                given_up += err.code() == grpc.StatusCode.CANCELLED
            except StopIteration:
                pass
            if given_up:
                break
        assert given_up == 1
    finally:
        for call in calls:
            call.cancel()
        for channel in channels:
            channel.close()
        srv.stop(grace_s=1)


def test_busy_clients_cannot_starve_a_newcomer_of_unary_calls(run, monkeypatch):
    """Five connections keep eight slow Act calls each in flight (more than the 32 slots);
    a sixth client, retrying on RESOURCE_EXHAUSTED, gets each of its calls served within its
    deadline: no connection holds more than its fair share once calls end."""
    srv = CheckpointServer(run, ServeConfig()).start()
    env = json.loads(CheckpointStore(run).latest().config_json)["env"]
    h, w, n = env["height"], env["width"], env["num_uavs"]
    b = 512
    tpm = np.full((b, h, w), 1 / (h * w), np.float32)
    poses = np.tile(np.array([[w / 2, h / 2, 0, 1]], np.float32), (b, n, 1))
    stop = threading.Event()

    clients = [TagrlClient(srv.address, timeout_s=30, own_connection=True) for _ in range(5)]

    def hog(client: TagrlClient) -> None:
        while not stop.is_set():
            try:
                client.act(tpm, poses, remaining_fraction=0.5)
            except grpc.RpcError:
                pass

    hogs = [threading.Thread(target=hog, args=(c,), daemon=True) for c in clients
            for _ in range(8)]
    for t in hogs:
        t.start()
    served = []
    try:
        time.sleep(1.0)
        with TagrlClient(srv.address, timeout_s=5, own_connection=True) as client:
            for _ in range(10):
                deadline = time.monotonic() + 5
                while time.monotonic() < deadline:
                    try:
                        client.act(tpm[:1], poses[:1], remaining_fraction=0.5)
                        served.append(True)
                        break
                    except grpc.RpcError as err:
                        assert err.code() == grpc.StatusCode.RESOURCE_EXHAUSTED, err
                        time.sleep(0.02)
    finally:
        stop.set()
        for t in hogs:
            t.join(timeout=30)
        for c in clients:
            c.close()
        srv.stop(grace_s=1)
    assert len(served) == 10
