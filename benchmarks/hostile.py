"""Hostile clients against a live `tagrl serve` (token on, loopback only): each attack is
bounded in count and time; per attack it prints the status codes its calls got, whether an
authenticated probe (health Check, ListCheckpoints and Act, every 0.1 s) kept working all
through it, and the server's resident memory after it (VmRSS) and at its peak (VmHWM).

    python -m benchmarks.hostile [--streams 40] [--connections 5000]

The table in docs/operations.md comes from this command.
"""

from __future__ import annotations

import argparse
import collections
import json
import shutil
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc

from harness.probes import (Probe, ServeProcess, StalledCalls, close_sockets, close_streams,
                            closed_by_server, idle_sockets, open_streams)
from services.proto.tagrl.v1 import tagrl_pb2, tagrl_pb2_grpc
from services.rpc.client import tensor
from tagrl.config import load_config
from tagrl.log import set_level
from tagrl.plan import inline_plan
from tagrl.rl.checkpoint import CheckpointStore
from tagrl.train import Trainer

TOKEN = "hostile-bench-token"
NOFILE = 4096
AUTH = [("authorization", f"Bearer {TOKEN}")]


def train_run(root: Path) -> Path:
    run = root / "run"
    cfg = load_config("configs/smoke.yaml", [
        "env.height=32", "env.width=32", "tagrl.num_envs=16", "train.total_env_steps=3200",
        "train.checkpoint_every=1", "train.time_budget_s=0", f"run.out_dir={run}"])
    Trainer(cfg, inline_plan(cfg)).run()
    return run


def codes_of(calls: list[Callable[[], object]]) -> collections.Counter:
    out: collections.Counter = collections.Counter()
    for call in calls:
        try:
            call()
            out["OK"] += 1
        except grpc.RpcError as err:
            out[err.code().name] += 1
    return out


def stream_flood(address: str, n: int, open_stream: Callable) -> collections.Counter:
    """`open_streams`, held open for a second, then cancelled."""
    held, codes = open_streams(address, n, open_stream)
    time.sleep(1.0)
    close_streams(held)
    return codes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--streams", type=int, default=40, help="streams per flood")
    parser.add_argument("--connections", type=int, default=5000,
                        help="idle TCP connections in the connection flood")
    args = parser.parse_args()
    set_level("WARNING")
    root = Path(tempfile.mkdtemp(prefix="tagrl-hostile-"))
    run = train_run(root)
    token = root / "token"
    token.write_text(TOKEN + "\n")
    # 4,096 descriptors: a connection cap of 3,808 (`server.max_connections`) that the
    # connection flood passes
    server = ServeProcess(run, "--token-file", str(token), nofile=NOFILE)
    try:  # the server is ended by its PID whatever happens
        tpm = np.full((1, 32, 32), 1 / 1024, np.float32)
        poses = np.tile(np.array([[16, 16, 0, 1]], np.float32), (1, 2, 1))
        n = args.streams
        act = tagrl_pb2.ActRequest

        def stub(channel):
            return tagrl_pb2_grpc.PolicyServiceStub(channel)

        def act_call(channel, tpm_=tpm, poses_=poses, metadata=AUTH, **kw):
            return lambda: stub(channel).Act(act(tpm=tensor(tpm_), poses=tensor(poses_),
                                                 remaining_fraction=0.5, **kw),
                                             metadata=metadata, timeout=30)

        rows = []

        def attack(name: str, do: Callable[[], object]) -> None:
            probe = Probe(server.address, TOKEN, (tpm, poses))
            t0 = time.perf_counter()
            result = do()
            seconds = time.perf_counter() - t0
            time.sleep(0.3)
            probe.stop()
            rss, peak = server.memory_mib()
            ok = probe.ok
            rows.append((name, result, ok, probe.rounds, rss, peak, seconds))
            print(f"{name}: {dict(result) if isinstance(result, collections.Counter) else result}"
                  f"  probe {'ok' if ok else probe.failures[:3]} ({probe.rounds} rounds)",
                  file=sys.stderr, flush=True)

        channel = grpc.insecure_channel(server.address)
        attack("Health/Watch flood, no token", lambda: stream_flood(server.address, n, lambda ch: (
            health_pb2_grpc.HealthStub(ch).Watch(health_pb2.HealthCheckRequest(), timeout=60))))
        attack("WatchCheckpoints flood", lambda: stream_flood(server.address, n, lambda ch: (
            tagrl_pb2_grpc.CheckpointServiceStub(ch).WatchCheckpoints(
                tagrl_pb2.WatchCheckpointsRequest(), metadata=AUTH, timeout=60))))
        attack("Act without a token", lambda: codes_of([act_call(channel, metadata=None)] * n))
        big = np.repeat(tpm, 8192, axis=0)
        attack("Act with B = 8192", lambda: codes_of([act_call(
            channel, big, np.repeat(poses, 8192, axis=0))] * 4))
        bad = {"NaN map": (np.full_like(tpm, np.nan), poses),
               "map of -1e30": (np.full_like(tpm, -1e30), poses),
               "pose at 3e38": (tpm, np.full_like(poses, 3e38))}
        attack("Act with bad tensors", lambda: codes_of(
            [act_call(channel, t, p) for t, p in bad.values()]))

        def concurrent_acts() -> collections.Counter:
            codes: collections.Counter = collections.Counter()
            lock = threading.Lock()

            def one() -> None:
                got = codes_of([act_call(channel)] * 5)
                with lock:
                    codes.update(got)

            threads = [threading.Thread(target=one) for _ in range(64)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            return codes

        attack("64 threads x 5 Act at once", concurrent_acts)

        def one_byte_chunks() -> str:
            chunks = list(tagrl_pb2_grpc.CheckpointServiceStub(channel).GetCheckpoint(
                tagrl_pb2.GetCheckpointRequest(chunk_bytes=1), metadata=AUTH, timeout=30))
            return f"OK: {len(chunks)} chunks of up to {max(len(c.data) for c in chunks)} B"

        attack("GetCheckpoint(chunk_bytes=1)", one_byte_chunks)

        def second_server() -> str:
            other = ServeProcess(run, "--token-file", str(token), address=server.address)
            try:
                code = other.proc.wait(timeout=60)
            finally:
                if other.proc.poll() is None:  # it should not have started; end it if it did
                    other.stop()
            return f"exit {code}: {other.first_line}"

        attack("second server on the port", second_server)

        def corrupt_newest() -> str:
            """A new newest checkpoint whose bytes do not match its sidecar (never loaded)."""
            good = CheckpointStore(run).latest()
            bad = good.path.with_name("update-00000099.pt")
            data = bytearray(good.path.read_bytes())
            data[len(data) // 2] ^= 0xFF
            bad.write_bytes(data)
            sidecar = json.loads(good.path.with_suffix(".json").read_text())
            bad.with_suffix(".json").write_text(json.dumps({**sidecar, "id": bad.stem,
                                                            "update": 99}))
            served = stub(channel).Act(act(tpm=tensor(tpm), poses=tensor(poses),
                                           remaining_fraction=0.5), metadata=AUTH, timeout=30)
            named = codes_of([act_call(channel, checkpoint_id=bad.stem)])
            return f"default Act served {served.checkpoint_id}; by name {dict(named)}"

        attack("corrupt newest checkpoint", corrupt_newest)

        # ---- the second round (issue #37)
        def stalled(method: str, metadata=()) -> collections.Counter:
            """80 calls on one connection whose bodies never come."""
            with grpc.insecure_channel(server.address) as ch:
                calls = StalledCalls(ch, method, 80, metadata)
                try:
                    return calls.codes(timeout_s=30)
                finally:
                    calls.cancel()

        attack("80 Health/Check, bodies never sent", lambda: stalled(
            "/grpc.health.v1.Health/Check"))
        attack("80 Act with the token, bodies never sent", lambda: stalled(
            "/tagrl.v1.PolicyService/Act", AUTH))

        def big_unauthenticated() -> collections.Counter:
            body = act(tpm=tensor(np.zeros((1, 3968, 3968), np.float32)),
                       poses=tensor(poses)).SerializeToString()  # 60 MiB
            codes: collections.Counter = collections.Counter()
            with grpc.insecure_channel(server.address, options=[
                    ("grpc.max_send_message_length", 100 << 20)]) as ch:
                raw = ch.unary_unary("/tagrl.v1.PolicyService/Act")
                for _ in range(8):
                    futures = [raw.future(body, timeout=60) for _ in range(4)]
                    codes.update(f.exception().code().name for f in futures)
            return codes

        attack("32 Act of 60 MiB without a token", big_unauthenticated)

        def probe_methods() -> str:
            secret = channel.unary_unary("/tagrl.v1.Secret/Method")
            return (f"no token {dict(codes_of([lambda: secret(b'', timeout=5)]))}; "
                    f"token {dict(codes_of([lambda: secret(b'', metadata=AUTH, timeout=5)]))}")

        attack("unknown method", probe_methods)

        def idle_connections() -> str:
            sockets = idle_sockets(server.address, args.connections)
            try:
                closed = closed_by_server(sockets, wait_s=15)
            finally:
                close_sockets(sockets)
            return f"{closed} of {len(sockets)} closed by the server within 15 s"

        attack(f"{args.connections:,} idle TCP connections", idle_connections)

        def bad_sidecar() -> str:
            good = CheckpointStore(run).latest()
            bad = good.path.with_name("update-00000098.pt")
            bad.write_bytes(good.path.read_bytes())
            bad.with_suffix(".json").write_text("[" * 200_000 + "]" * 200_000)
            ids = [c.id for c in tagrl_pb2_grpc.CheckpointServiceStub(channel).ListCheckpoints(
                tagrl_pb2.ListCheckpointsRequest(), metadata=AUTH, timeout=30).checkpoints]
            served = stub(channel).Act(act(tpm=tensor(tpm), poses=tensor(poses),
                                           remaining_fraction=0.5), metadata=AUTH, timeout=30)
            return (f"List {len(ids)} ids without it; Act served {served.checkpoint_id}")

        attack("200k-deep JSON sidecar", bad_sidecar)

        def localhost_twin() -> str:
            port = server.address.rsplit(":", 1)[1]
            other = ServeProcess(run, "--token-file", str(token), address=f"localhost:{port}")
            try:
                code = other.proc.wait(timeout=60)
            finally:
                if other.proc.poll() is None:
                    other.stop()
            return f"exit {code}: {other.first_line}"

        attack("second server on localhost:PORT", localhost_twin)

        def many_checkpoints() -> str:
            store = CheckpointStore(run)
            sidecar = json.loads(store.latest().path.with_suffix(".json").read_text())
            for u in range(1000, 4000):  # sidecars only need a file beside them to list
                ident = f"update-{u:08d}"
                (store.dir / f"{ident}.pt").write_bytes(b"x")
                (store.dir / f"{ident}.json").write_text(json.dumps(
                    {**sidecar, "id": ident, "update": u}))
            time.sleep(0.2)
            calls = [act_call(channel, checkpoint_id=store.list()[0].id)] * 20
            t0 = time.perf_counter()
            codes = codes_of(calls)
            per_call = (time.perf_counter() - t0) / len(calls) * 1e3
            def busy() -> float:  # the server's CPU share over 5 s (the probe runs too)
                cpu0 = server.cpu_s()
                time.sleep(5)
                return (server.cpu_s() - cpu0) / 5

            before = busy()
            watchers, _ = open_streams(server.address, 4, lambda ch: (
                tagrl_pb2_grpc.CheckpointServiceStub(ch).WatchCheckpoints(
                    tagrl_pb2.WatchCheckpointsRequest(), metadata=AUTH, timeout=60)))
            during = busy()
            close_streams(watchers)
            return (f"Act by id {per_call:.1f} ms ({dict(codes)}); 4 idle watchers add "
                    f"{during - before:+.0%} of a core (server {before:.0%} -> {during:.0%})")

        attack("3,000 checkpoints", many_checkpoints)
        channel.close()
    finally:
        server.stop()
        shutil.rmtree(root, ignore_errors=True)
    print("| attack | calls answered | authenticated probe | server RSS / peak MiB |")
    print("|---|---|---|---:|")
    for name, result, ok, calls, rss, peak, _ in rows:
        shown = (", ".join(f"{k} {v}" for k, v in result.items())
                 if isinstance(result, collections.Counter) else result)
        print(f"| {name} | {shown} | {'kept working' if ok else 'FAILED'} ({calls} rounds) "
              f"| {rss:,.0f} / {peak:,.0f} |")
    print(json.dumps({"all_probes_ok": all(r[2] for r in rows)}))


if __name__ == "__main__":
    main()
