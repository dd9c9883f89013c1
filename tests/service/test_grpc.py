"""`tagrl serve` for real: a server process on an ephemeral 127.0.0.1 port over a checkpoint
written by `tagrl train`; health, reflection, byte-identical downloads, watching, greedy Act
against the in-process policy, bad inputs (hypothesis), concurrent load from a second process,
deadlines, TLS with a bearer token, graceful SIGTERM. Every server is stopped by its PID."""

from __future__ import annotations

import collections
import hashlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harness.probes import ServeProcess
from services.proto.tagrl.v1 import tagrl_pb2
from services.rpc.client import TagrlClient, tensor
from tagrl.env import SearchVecEnv
from tagrl.rl.checkpoint import CheckpointStore, load_checkpoint, restore_model
from tagrl.rl.rollout import ModelPolicy
from tests.support.configs import REPO, cli_sets, tiny

pytestmark = pytest.mark.slow  # a training process and gRPC servers

TINY = tiny("env.height=12", "env.width=10", "train.total_env_steps=160",
            "train.checkpoint_every=2")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("grpc") / "run"
    train = subprocess.run([sys.executable, "-m", "services.cli", "train", "--config",
                            "configs/smoke.yaml", *cli_sets(*TINY, f"run.out_dir={out}")],
                           cwd=REPO, capture_output=True, text=True)
    assert train.returncode == 0, train.stderr
    return out


def Server(run: Path, *args: str) -> ServeProcess:
    """`tagrl serve` in a subprocess (`ServeProcess`), started or the test fails."""
    srv = ServeProcess(run, *args, cwd=REPO)
    assert srv.address, srv.first_line + srv.proc.stderr.read()
    return srv


@pytest.fixture(scope="module")
def server(run_dir):
    srv = Server(run_dir, "--max-message-mb", "1")
    yield srv
    assert srv.stop() == 0


def health_status(address: str, service: str = "") -> int:
    with grpc.insecure_channel(address) as channel:
        stub = health_pb2_grpc.HealthStub(channel)
        return stub.Check(health_pb2.HealthCheckRequest(service=service), timeout=5).status


def scene(config, b: int = 3, seed: int = 0):
    env = SearchVecEnv(config.env, b, seed=seed)
    obs = env.reset()
    for _ in range(4):
        obs, *_ = env.step(np.random.default_rng(seed).integers(0, 3, (b, config.env.num_uavs)))
    poses = np.concatenate([env.pos, env.heading[..., None], env.speed[..., None]], -1)
    return obs, poses, 1.0 - env.step_count[0] / config.env.max_steps


def test_health_and_reflection(server):
    assert health_status(server.address) == health_pb2.HealthCheckResponse.SERVING
    for name in ("tagrl.v1.CheckpointService", "tagrl.v1.PolicyService"):
        assert health_status(server.address, name) == health_pb2.HealthCheckResponse.SERVING
    with grpc.insecure_channel(server.address) as channel:
        stub = reflection_pb2_grpc.ServerReflectionStub(channel)
        reply = next(stub.ServerReflectionInfo(
            iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=5))
    names = {s.name for s in reply.list_services_response.service}
    assert {"tagrl.v1.CheckpointService", "tagrl.v1.PolicyService",
            "grpc.health.v1.Health"} <= names


def test_checkpoints_stream_back_byte_identical(server, run_dir, tmp_path):
    store = CheckpointStore(run_dir)
    with TagrlClient(server.address) as client:
        listed = client.list()
        assert [i.id for i in listed] == [i.id for i in store.list()]
        assert listed[-1].update == store.latest().update == 4
        for ident in ["", listed[0].id]:
            path, info = client.download(ident, tmp_path)
            original = (store.get(ident) or store.latest()).path.read_bytes()
            assert path.read_bytes() == original
            assert info.sha256 == hashlib.sha256(original).hexdigest()
            assert json.loads(info.config_json)["env"]["height"] == 12
            load_checkpoint(path)  # loads with weights_only=True
        with pytest.raises(grpc.RpcError) as err:
            client.download("update-12345678", tmp_path)
        assert err.value.code() == grpc.StatusCode.NOT_FOUND


def test_a_watcher_sees_a_new_checkpoint_within_a_second(server, run_dir):
    store = CheckpointStore(run_dir)
    seen: list[tuple[str, float]] = []
    client = TagrlClient(server.address)
    stream = client.watch()

    def follow():
        try:
            for info in stream:
                seen.append((info.id, time.monotonic()))
        except grpc.RpcError:  # cancelled below
            pass

    reader = threading.Thread(target=follow, daemon=True)
    reader.start()
    deadline = time.monotonic() + 10
    while not seen and time.monotonic() < deadline:
        time.sleep(0.05)
    assert seen and seen[0][0] == store.latest().id  # the newest at once
    config, state = load_checkpoint(store.latest().path)
    state["counters"]["updates"] = 999
    written = store.save(config, state, 999, 123456)
    t_written = time.monotonic()
    while len(seen) < 2 and time.monotonic() < t_written + 5:
        time.sleep(0.02)
    stream.cancel()
    client.close()
    assert seen[1][0] == written.id and seen[1][1] - t_written < 1.0
    written.path.unlink()  # leave the run as the other tests expect it
    (written.path.with_suffix(".json")).unlink()
    os.link(store.latest().path, run_dir / "checkpoint.pt.new")
    os.replace(run_dir / "checkpoint.pt.new", run_dir / "checkpoint.pt")


def test_greedy_act_equals_the_in_process_policy(server, run_dir):
    config, state = load_checkpoint(run_dir / "checkpoint.pt")
    model = restore_model(config, state)
    obs, poses, remaining = scene(config)
    local = ModelPolicy(model, greedy=True).act(obs)
    with TagrlClient(server.address) as client:
        actions, ident = client.act(obs.tpm, poses, greedy=True, remaining_fraction=remaining)
        sampled, _ = client.act(obs.tpm, poses, greedy=False, remaining_fraction=remaining)
    np.testing.assert_array_equal(actions, local)
    assert ident == CheckpointStore(run_dir).latest().id
    assert sampled.shape == local.shape and set(np.unique(sampled)) <= {0, 1, 2}


def act_status(address: str, request: tagrl_pb2.ActRequest) -> grpc.StatusCode:
    with grpc.insecure_channel(address) as channel:
        stub = tagrl_pb2_grpc_stub(channel)
        try:
            stub.Act(request, timeout=10)
            return grpc.StatusCode.OK
        except grpc.RpcError as err:
            return err.code()


def tagrl_pb2_grpc_checkpoints(channel):
    from services.proto.tagrl.v1 import tagrl_pb2_grpc

    return tagrl_pb2_grpc.CheckpointServiceStub(channel)


def tagrl_pb2_grpc_stub(channel):
    from services.proto.tagrl.v1 import tagrl_pb2_grpc

    return tagrl_pb2_grpc.PolicyServiceStub(channel)


def test_named_errors(server, run_dir):
    config, _ = load_checkpoint(run_dir / "checkpoint.pt")
    obs, poses, remaining = scene(config)
    with TagrlClient(server.address, timeout_s=10) as client:
        cases = {
            "tpm": lambda: client.act(obs.tpm[:, :5], poses, remaining_fraction=remaining),
            "poses": lambda: client.act(obs.tpm, poses[:, :1], remaining_fraction=remaining),
            "remaining_fraction": lambda: client.act(obs.tpm, poses),
            "checkpoint_id": lambda: client.act(obs.tpm, poses, checkpoint_id="update-7",
                                                remaining_fraction=remaining),
        }
        for field, call in cases.items():
            with pytest.raises(grpc.RpcError) as err:
                call()
            assert err.value.details().startswith(field + ":"), err.value.details()
        bad = obs.tpm.copy()
        bad[0, 0, 0] = np.nan
        with pytest.raises(grpc.RpcError) as err:
            client.act(bad, poses, remaining_fraction=remaining)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "NaN" in err.value.details()
        out_of_range = {  # finite, but off the grid or not probabilities
            "tpm: probabilities": (np.full_like(obs.tpm, -1e30), poses),
            "poses: x must be in": (obs.tpm, np.where(np.arange(4) == 0, 3e38, poses)),
            "poses: heading": (obs.tpm, np.where(np.arange(4) == 2, 3e38, poses)),
        }
        for says, (tpm, pose) in out_of_range.items():
            with pytest.raises(grpc.RpcError) as err:
                client.act(tpm, pose.astype(np.float32), remaining_fraction=remaining)
            assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert err.value.details().startswith(says), err.value.details()
        big = np.zeros((4, 256, 256), np.float32)  # 1 MiB > --max-message-mb 1
        with pytest.raises(grpc.RpcError) as err:
            client.act(big, poses, remaining_fraction=remaining)
        assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        with pytest.raises(grpc.RpcError) as err:
            client.policy.Act(tagrl_pb2.ActRequest(tpm=tensor(obs.tpm), poses=tensor(poses),
                                                   remaining_fraction=remaining), timeout=1e-6)
        assert err.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED


shapes = st.lists(st.integers(min_value=-2, max_value=13), min_size=0, max_size=4)
floats = st.sampled_from([0.0, 0.5, float("nan"), float("inf"), -1e30])


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tpm_shape=shapes, pose_shape=shapes, fill=floats, extra_bytes=st.integers(-3, 3),
       remaining=st.one_of(st.none(), st.floats(-1, 2), st.just(float("nan"))))
def test_bad_inputs_get_a_status_and_the_server_stays_up(server, tpm_shape, pose_shape, fill,
                                                         extra_bytes, remaining):
    count = int(np.prod([max(d, 0) for d in tpm_shape])) if tpm_shape else 0
    data = np.full(min(count, 10_000), fill, "<f4").tobytes()
    data = data[:max(len(data) + extra_bytes, 0)] if extra_bytes < 0 else data + b"\0" * extra_bytes
    pcount = int(np.prod([max(d, 0) for d in pose_shape])) if pose_shape else 0
    request = tagrl_pb2.ActRequest(
        tpm=tagrl_pb2.Tensor(shape=tpm_shape, data=data),
        poses=tagrl_pb2.Tensor(shape=pose_shape, data=np.full(min(pcount, 1000), 1.0,
                                                              "<f4").tobytes()))
    if remaining is not None:
        request.remaining_fraction = remaining
    status = act_status(server.address, request)
    assert status in {grpc.StatusCode.OK, grpc.StatusCode.INVALID_ARGUMENT}
    assert health_status(server.address) == health_pb2.HealthCheckResponse.SERVING


LOAD_CLIENT = """
import collections, sys, threading
import grpc, numpy as np
from services.rpc.client import TagrlClient
address, n = sys.argv[1], int(sys.argv[2])
tpm = np.zeros((64, 12, 10), np.float32); tpm[:, 6, 5] = 1.0
poses = np.tile(np.array([[3.0, 1.0, 1.5, 1.0], [7.0, 1.0, 1.5, 1.0]], np.float32), (64, 1, 1))
counts = collections.Counter()
lock = threading.Lock()
def work():
    with TagrlClient(address, timeout_s=60) as client:
        for _ in range(10):
            try:
                client.act(tpm, poses, remaining_fraction=0.5)
                code = "OK"
            except grpc.RpcError as err:
                code = err.code().name
            with lock:
                counts[code] += 1
threads = [threading.Thread(target=work) for _ in range(n)]
[t.start() for t in threads]
[t.join() for t in threads]
print(dict(counts))
"""


def test_concurrent_load_from_a_second_process(run_dir):
    srv = Server(run_dir, "--max-concurrent-rpcs", "2")
    try:
        load = subprocess.run([sys.executable, "-c", LOAD_CLIENT, srv.address, "16"],
                              cwd=REPO, capture_output=True, text=True, timeout=300)
        assert load.returncode == 0, load.stderr
        counts = eval(load.stdout.strip().splitlines()[-1])  # a dict literal it printed
        assert set(counts) == {"OK", "RESOURCE_EXHAUSTED"} and sum(counts.values()) == 160
        assert health_status(srv.address) == health_pb2.HealthCheckResponse.SERVING
    finally:
        assert srv.stop() == 0


def test_sigterm_lets_a_download_in_progress_finish(run_dir, tmp_path):
    srv = Server(run_dir)
    client = TagrlClient(srv.address)
    chunks = client.checkpoints.GetCheckpoint(tagrl_pb2.GetCheckpointRequest(chunk_bytes=4096))
    first = next(chunks)
    srv.proc.send_signal(signal.SIGTERM)
    data = first.data + b"".join(c.data for c in chunks)  # the server is shutting down
    assert hashlib.sha256(data).hexdigest() == first.info.sha256
    assert srv.stop() == 0
    client.close()


def test_non_loopback_needs_tls_and_a_token(run_dir):
    refused = subprocess.run([sys.executable, "-m", "services.cli", "serve", "--checkpoint-dir",
                              str(run_dir), "--address", "0.0.0.0:0"],
                             cwd=REPO, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2
    assert "serve.address: is not loopback" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1


def test_chunks_are_clamped_and_the_model_cache_is_bounded_by_bytes(server, run_dir):
    from services.rpc.server import CHUNK_RANGE, PolicyServicer

    with grpc.insecure_channel(server.address) as channel:
        stub = tagrl_pb2_grpc_checkpoints(channel)
        for asked, lo, hi in [(1, CHUNK_RANGE[0], CHUNK_RANGE[0]), (1 << 30, 1, CHUNK_RANGE[1])]:
            chunks = list(stub.GetCheckpoint(tagrl_pb2.GetCheckpointRequest(chunk_bytes=asked)))
            sizes = [len(c.data) for c in chunks[:-1]]  # the last one is the rest
            assert all(lo <= n <= hi for n in sizes) and len(chunks) < 1000
    store = CheckpointStore(run_dir)
    policies = PolicyServicer(store, threading.Event())
    ids = [i.id for i in store.list()]
    assert len(ids) >= 2
    for _ in range(2):
        for ident in ids:
            policies.policy(ident)
    assert len(policies._models) == len(ids)  # small models: every kept one stays loaded
    one = next(iter(policies._models.values())).nbytes
    policies._cache_bytes = 2 * one  # a byte bound, whatever the run keeps
    for ident in ids:
        policies.policy(ident)
    assert len(policies._models) == 2


def test_a_second_server_on_a_port_in_use_exits_2(server, run_dir):
    """gRPC's SO_REUSEPORT would let it start and take a share of the clients."""
    second = subprocess.run([sys.executable, "-m", "services.cli", "serve", "--checkpoint-dir",
                             str(run_dir), "--address", server.address],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert second.returncode == 2, second.stderr
    (line,) = second.stderr.strip().splitlines()
    assert f"serve.address: cannot listen on {server.address} (in use" in line
    assert health_status(server.address) == health_pb2.HealthCheckResponse.SERVING


def test_tls_and_bearer_token(run_dir, tmp_path):
    key, cert = tmp_path / "key.pem", tmp_path / "cert.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                    "-keyout", str(key), "-out", str(cert), "-subj", "/CN=localhost",
                    "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
                   check=True, capture_output=True)
    token = tmp_path / "token"
    token.write_text("s3cret-token\n")
    srv = Server(run_dir, "--tls-cert", str(cert), "--tls-key", str(key),
                 "--token-file", str(token))
    roots = cert.read_bytes()
    try:
        with TagrlClient(srv.address, token="s3cret-token", root_certificates=roots) as ok:
            assert ok.list()
        for bad in [None, "wrong"]:
            with TagrlClient(srv.address, token=bad, root_certificates=roots) as client:
                with pytest.raises(grpc.RpcError) as err:
                    client.list()
                assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED
        with grpc.secure_channel(srv.address, grpc.ssl_channel_credentials(roots)) as channel:
            reply = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(),
                                                              timeout=5)
            assert reply.status == health_pb2.HealthCheckResponse.SERVING  # no token needed
        with TagrlClient(srv.address, token="s3cret-token") as plaintext:  # no TLS
            with pytest.raises(grpc.RpcError):
                plaintext.list()
    finally:
        assert srv.stop() == 0


def test_generated_code_is_up_to_date():
    check = subprocess.run([sys.executable, "-m", "services.proto.generate", "--check"],
                           cwd=REPO, capture_output=True, text=True)
    assert check.returncode == 0, check.stderr


def test_a_training_run_serves_its_checkpoints(tmp_path):
    """serve.address: the run itself serves its checkpoints and policy while it trains."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "run"
    run = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "train", "--config", "configs/smoke.yaml",
         *cli_sets(*TINY, f"run.out_dir={out}", "train.total_env_steps=100000000",
               "train.checkpoint_every=1", f"serve.address=127.0.0.1:{port}")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in run.stderr:
            if "checkpoint service on" in line:
                break
        assert f"127.0.0.1:{port}" in line
        with TagrlClient(f"127.0.0.1:{port}", timeout_s=30) as client:
            ids = []
            for info in client.watch():
                ids.append(info.id)
                if len(set(ids)) == 3:
                    break
            config, _ = load_checkpoint(client.download(ids[-1], tmp_path)[0])
            obs, poses, remaining = scene(config)
            actions, ident = client.act(obs.tpm, poses, remaining_fraction=remaining)
            assert actions.shape == (3, 2) and ident >= ids[-1]
    finally:
        run.send_signal(signal.SIGINT)
        stdout, _ = run.communicate(timeout=120)
    assert run.returncode == 0 and json.loads(stdout.strip().splitlines()[-1])["updates"] >= 3


def test_bad_tls_files_and_token_files_are_one_line(run_dir, tmp_path):
    from services.rpc.server import CheckpointServer
    from tagrl.config import ConfigError, ServeConfig

    garbage, latin = tmp_path / "garbage.pem", tmp_path / "token"
    garbage.write_text("not a certificate\n")
    latin.write_bytes(b"\xff\xfe token")
    cases = {"not a PEM certificate chain": ServeConfig(tls_cert=str(garbage),
                                                        tls_key=str(garbage)),
             "is not UTF-8 text": ServeConfig(token_file=str(latin)),
             "cannot read": ServeConfig(tls_cert=str(tmp_path / "none"), tls_key=str(garbage))}
    for says, serve in cases.items():
        with pytest.raises(ConfigError) as err:
            CheckpointServer(run_dir, serve)
        assert says in str(err.value) and "\n" not in str(err.value)


def test_stream_floods_are_capped_and_the_service_stays_usable(run_dir, tmp_path):
    """40 Health/Watch streams without a token against a token server, then 40
    WatchCheckpoints with one: each beyond the caps is refused at once, and meanwhile health
    stays SERVING and an authenticated client lists and acts."""
    from harness.probes import close_streams, open_streams
    from services.rpc.server import CheckpointServer
    from tagrl.config import ServeConfig

    token = tmp_path / "token"
    token.write_text("t0ken\n")
    srv = CheckpointServer(run_dir, ServeConfig(token_file=str(token))).start()
    config, _ = load_checkpoint(run_dir / "checkpoint.pt")
    obs, poses, remaining = scene(config)
    floods = {
        "health": lambda ch: health_pb2_grpc.HealthStub(ch).Watch(
            health_pb2.HealthCheckRequest(), timeout=60),
        "watch": lambda ch: tagrl_pb2_grpc_checkpoints(ch).WatchCheckpoints(
            tagrl_pb2.WatchCheckpointsRequest(), timeout=60,
            metadata=[("authorization", "Bearer t0ken")]),
    }
    held = []
    try:
        for name, open_one in floods.items():
            streams, codes = open_streams(srv.address, 40, open_one)
            held += streams
            caps = srv.limits.caps
            cap = caps.health_watches_per_peer if name == "health" else caps.streams_per_peer
            assert codes == {"OK (held open)": cap, "RESOURCE_EXHAUSTED": 40 - cap}, name
            assert health_status(srv.address) == health_pb2.HealthCheckResponse.SERVING
            with TagrlClient(srv.address, token="t0ken", timeout_s=10) as client:
                assert client.list()
                client.act(obs.tpm, poses, remaining_fraction=remaining)
    finally:
        close_streams(held)
        srv.stop()


def test_a_stalled_send_is_cancelled():
    from services.rpc.limits import Caps, Limits

    class Context:
        cancelled = threading.Event()

        def cancel(self):
            self.cancelled.set()

    limits = Limits(Caps(unary=1, streams=1, streams_per_peer=1, stall_s=0.2))
    limits._pending[0] = (time.monotonic(), Context())
    limits.start()
    try:
        assert Context.cancelled.wait(5)
    finally:
        limits.stop()
    assert not limits._watchdog.is_alive()


def test_act_batches_are_capped(server, run_dir):
    from services.rpc.server import act_batch_cap
    from tagrl.config import ServeConfig

    config, _ = load_checkpoint(run_dir / "checkpoint.pt")
    cap = act_batch_cap(config, ServeConfig())
    assert 1 <= cap <= 4096
    obs, poses, remaining = scene(config, b=1)
    tpm = np.repeat(obs.tpm, cap + 1, axis=0)
    with TagrlClient(server.address, timeout_s=30) as client:
        with pytest.raises(grpc.RpcError) as err:
            client.act(tpm, np.repeat(poses, cap + 1, axis=0), remaining_fraction=remaining)
    assert err.value.code() in (grpc.StatusCode.INVALID_ARGUMENT,
                                grpc.StatusCode.RESOURCE_EXHAUSTED)  # over the message size


def test_unary_calls_are_capped_per_connection_and_in_all():
    from services.rpc.limits import Caps, Limits

    class Aborted(Exception):
        pass

    class Context:
        def __init__(self, port: int):
            self.port = port

        def peer(self):
            return f"ipv4:127.0.0.1:{self.port}"

        def abort(self, code, details):
            raise Aborted(code)

    release = threading.Event()
    limits = Limits(Caps(unary=4, streams=1, streams_per_peer=1))  # 2 per connection
    call = limits._unary(lambda request, context: release.wait(10), "unary",
                         lambda context: context.peer())
    results = collections.Counter()

    def one(port: int) -> None:
        try:
            call(iter(["request"]), Context(port))
            results[port, "ok"] += 1
        except Aborted:
            results[port, "busy"] += 1

    threads = [threading.Thread(target=one, args=(port,)) for port in (1, 1, 1, 2, 2, 3, 3)]
    for t in threads:
        t.start()
        time.sleep(0.05)  # in this order: 1, 1, 1 (busy), 2, 2, 3 and 3 (busy: 4 in all,
        # and the calls in progress, past their bodies, are not given up to 3's fair share)
    release.set()
    for t in threads:
        t.join()
    assert results == {(1, "ok"): 2, (1, "busy"): 1, (2, "ok"): 2, (3, "busy"): 2}


def test_a_peer_that_stops_reading_is_cut_off_after_the_stall_limit(tmp_path):
    """A real client that takes one chunk of a 16 MiB download and then stops reading (its
    HTTP/2 window runs out: no BDP probing, so it never grows): the server's send blocks, the
    stall watchdog cancels the stream after `stall_s` and its slot is free again; a client
    that keeps reading gets the whole file under the same limit."""
    import dataclasses

    import torch

    from services.proto.tagrl.v1 import tagrl_pb2, tagrl_pb2_grpc
    from services.rpc.server import CheckpointServer
    from tagrl.config import ServeConfig, load_config
    from tagrl.rl.checkpoint import CheckpointStore

    cfg = load_config("configs/smoke.yaml", [f"run.out_dir={tmp_path}"])
    info = CheckpointStore(tmp_path).save(
        cfg, {"model": {"w": torch.randn(4 << 20)}, "counters": {"updates": 1}}, 1, 1)
    srv = CheckpointServer(tmp_path, ServeConfig())
    srv.limits.caps = dataclasses.replace(srv.limits.caps, stall_s=1.0)
    srv.start()
    try:
        with grpc.insecure_channel(srv.address, options=[("grpc.http2.bdp_probe", 0)]) as ch:
            stub = tagrl_pb2_grpc.CheckpointServiceStub(ch)
            request = tagrl_pb2.GetCheckpointRequest(id=info.id, chunk_bytes=64 << 10)
            chunks = stub.GetCheckpoint(request, timeout=60)
            assert len(next(chunks).data) == 64 << 10  # then nothing is read
            deadline = time.monotonic() + 20
            while srv.limits.open_streams().get("stream", 0):
                assert time.monotonic() < deadline, "the stalled stream was never cut off"
                time.sleep(0.1)
            with pytest.raises(grpc.RpcError) as err:
                list(chunks)
            assert err.value.code() == grpc.StatusCode.CANCELLED
            whole = sum(len(c.data) for c in stub.GetCheckpoint(request, timeout=60))
            assert whole == info.size_bytes
    finally:
        srv.stop()
