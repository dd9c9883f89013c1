"""Hostile clients against a live `tagrl serve` (token on, loopback only): each attack is
bounded in count and time; per attack it prints the status codes its calls got, whether an
authenticated probe (health Check, ListCheckpoints and Act, every 0.1 s) kept working all
through it, and the server's resident memory after it (VmRSS) and at its peak (VmHWM).

    python -m benchmarks.hostile [--streams 40]

The table in docs/operations.md comes from this command.
"""

from __future__ import annotations

import argparse
import collections
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc

from services.proto.tagrl.v1 import tagrl_pb2, tagrl_pb2_grpc
from services.rpc.client import TagrlClient, tensor
from services.rpc.streams import close_streams, open_streams
from tagrl.config import load_config
from tagrl.log import set_level
from tagrl.rl.checkpoint import CheckpointStore
from tagrl.train import Trainer

TOKEN = "hostile-bench-token"
AUTH = [("authorization", f"Bearer {TOKEN}")]


def train_run(root: Path) -> Path:
    run = root / "run"
    cfg = load_config("configs/smoke.yaml", [
        "env.height=32", "env.width=32", "tagrl.num_envs=16", "train.total_env_steps=3200",
        "train.checkpoint_every=1", "train.time_budget_s=0", f"run.out_dir={run}"])
    Trainer(cfg).run()
    return run


class Serve:
    def __init__(self, run: Path, token: Path, address: str = "127.0.0.1:0"):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "serve", "--checkpoint-dir", str(run),
             "--address", address, "--token-file", str(token)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.first_line = self.proc.stderr.readline().strip()
        line = self.first_line
        self.address = line.split(" on ")[1].split()[0] if " on " in line else None

    def memory_mib(self) -> tuple[float, float]:
        status = Path(f"/proc/{self.proc.pid}/status").read_text()
        kib = {k: int(v.split()[0]) for k, v in
               (x.split(":", 1) for x in status.splitlines() if x.startswith(("VmRSS", "VmHWM")))}
        return kib["VmRSS"] / 1024, kib["VmHWM"] / 1024

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class Probe:
    """An authenticated client checking health, List and Act every 0.1 s on a thread."""

    def __init__(self, address: str, scene: tuple[np.ndarray, np.ndarray]):
        self.address, self.scene = address, scene
        self.failures: list[str] = []
        self.calls = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        with TagrlClient(self.address, token=TOKEN, timeout_s=10) as client:
            health = health_pb2_grpc.HealthStub(client.channel)
            while not self._stop.wait(0.1):
                try:
                    status = health.Check(health_pb2.HealthCheckRequest(), timeout=5).status
                    if status != health_pb2.HealthCheckResponse.SERVING:
                        self.failures.append(f"health {status}")
                    client.list()
                    client.act(*self.scene, remaining_fraction=0.5)
                    self.calls += 1
                except grpc.RpcError as err:
                    self.failures.append(err.code().name)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=30)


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
    args = parser.parse_args()
    set_level("WARNING")
    root = Path(tempfile.mkdtemp(prefix="tagrl-hostile-"))
    run = train_run(root)
    token = root / "token"
    token.write_text(TOKEN + "\n")
    server = Serve(run, token)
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
            probe = Probe(server.address, (tpm, poses))
            t0 = time.perf_counter()
            result = do()
            seconds = time.perf_counter() - t0
            time.sleep(0.3)
            probe.stop()
            rss, peak = server.memory_mib()
            ok = not probe.failures and probe.calls > 0
            rows.append((name, result, ok, probe.calls, rss, peak, seconds))
            print(f"{name}: {dict(result) if isinstance(result, collections.Counter) else result}"
                  f"  probe {'ok' if ok else probe.failures[:3]} ({probe.calls} rounds)",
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
            other = Serve(run, token, server.address)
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
