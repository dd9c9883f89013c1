"""`tagrl serve` from a second process on loopback, beside the same policy called in-process.

    python -m benchmarks.grpc_latency [--seconds 10] [--rounds 1]

A checkpoint of configs/paper.yaml (64x64, 2 UAVs; one update of training) is served by
`tagrl serve` in its own process; a client process measures `Act` latency (p50, p99) and
observations per second, greedy, for batches of 1 and 256 scenes, MissionService.Step per
session step (1 and 256 sessions, against `MissionSession` in-process), and `GetCheckpoint`
MB/s.
The in-process figure is the server's own work for a call (features from poses, the map
layout, the policy) without gRPC; the ratio is the overhead of going over the wire. With
`--rounds R` the client process runs R times in turn against the one server: the tables give
the median of each figure over the rounds, and each ratio is taken within its round (the
in-process figure measured beside the remote one) and given with its 95% t-interval over the
rounds, the MissionService ratios against issue #38's goal of 2x.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tagrl.launch import launch_train
from tagrl.results.stats import fmt_ci, t_ci

GOAL = 2.0  # issue #38: a mission step within 2x of in-process


def batch(config, b: int) -> tuple[np.ndarray, np.ndarray]:
    from tagrl.env import SearchVecEnv

    env = SearchVecEnv(config.env, b, seed=0)
    obs = env.reset()
    for _ in range(10):
        obs, *_ = env.step(np.zeros((b, config.env.num_uavs), np.int64))
    poses = np.concatenate([env.pos, env.heading[..., None], env.speed[..., None]], -1)
    return obs.tpm.copy(), poses.astype(np.float32)


def timed(call, seconds: float) -> list[float]:
    call()  # warm-up
    times, end = [], time.perf_counter() + seconds
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return times


MISSION = Path("configs/missions/north-sea-datum.yaml")  # configs/paper.yaml's 64x64, 2 UAVs


def missions(client, config, model, seconds: float) -> dict:
    """MissionService.Step against `MissionSession.report` in-process (the server's own work
    for a step: the world's step at the reported poses, the policy, the waypoints), for 1
    and 256 sessions stepped in turn; each session reports the waypoints it was given."""
    from services.proto.tagrl.v1 import tagrl_pb2
    from tagrl.mission import load_mission
    from tagrl.mission.session import MissionSession

    text, mission = MISSION.read_text(), load_mission(MISSION)
    start = tagrl_pb2.StartMissionRequest(mission_yaml=text, greedy=True)
    out = {}
    for count in (1, 256):
        remote = [client.missions.StartMission(start) for _ in range(count)]
        local = [MissionSession(mission, config, model, greedy=True) for _ in range(count)]
        local_next = [s.start() for s in local]

        def step_local(local=local, local_next=local_next):
            for i, session in enumerate(local):
                if local_next[i].done:
                    local[i] = session = MissionSession(mission, config, model, greedy=True)
                    local_next[i] = session.start()
                local_next[i] = session.report(local_next[i].waypoints, np.zeros(0, bool))

        r = timed(rounds(client, remote, start, client.missions.Step), seconds)
        inproc = timed(step_local, seconds)
        flown = fly(client, remote, start, seconds)
        for last in remote:
            client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=last.session_id))
        out[count] = {"p50_ms": 1e3 * float(np.percentile(r, 50)) / count,
                      "fly_p50_ms": 1e3 * float(np.percentile(flown, 50)) / count,
                      "inproc_p50_ms": 1e3 * float(np.percentile(inproc, 50)) / count}
    return out


def rounds(client, remote: list, start, send) -> Callable[[], None]:
    """One round of steps of the sessions `remote` (their last MissionSteps, updated), each
    reporting its waypoints through `send(StepRequest) -> MissionStep`; a finished session is
    ended and started again."""
    from services.proto.tagrl.v1 import tagrl_pb2
    from services.rpc.client import follow

    def round_():
        for i, last in enumerate(remote):
            if last.done:
                client.missions.EndMission(
                    tagrl_pb2.EndMissionRequest(session_id=last.session_id))
                last = client.missions.StartMission(start)
            remote[i] = send(follow(last))

    return round_


def fly(client, remote: list, start, seconds: float) -> list[float]:
    """Seconds per round of steps on one Fly stream: a request goes when the answer before
    it is in."""
    import queue

    requests: queue.Queue = queue.Queue()
    answers = client.missions.Fly(iter(requests.get, None))

    def send(request):
        requests.put(request)
        return next(answers)

    try:
        return timed(rounds(client, remote, start, send), seconds)
    finally:
        requests.put(None)


def client_child(address: str, run_dir: str, seconds: float) -> dict:
    import torch

    from services.rpc.client import TagrlClient
    from tagrl.env import pose_features
    from tagrl.rl.checkpoint import load_checkpoint, restore_model

    torch.set_num_threads(1)
    config, state = load_checkpoint(Path(run_dir) / "checkpoint.pt")
    model = restore_model(config, state)
    out: dict = {}
    with TagrlClient(address, timeout_s=60, max_message_mb=256) as client:
        for b in (1, 256):
            tpm, poses = batch(config, b)

            def local(tpm=tpm, poses=poses):
                agent, _ = pose_features(config.env, poses[..., :2], poses[..., 2],
                                         poses[..., 3])
                with torch.no_grad():
                    model.act(model.prepare_maps(torch.from_numpy(tpm)),
                              torch.from_numpy(agent), None)

            remote = timed(lambda tpm=tpm, poses=poses: client.act(tpm, poses, greedy=True),
                           seconds)
            inproc = timed(local, seconds)
            out[b] = {"p50_ms": 1e3 * float(np.percentile(remote, 50)),
                      "p99_ms": 1e3 * float(np.percentile(remote, 99)),
                      "obs_per_s": b * len(remote) / sum(remote),
                      "inproc_p50_ms": 1e3 * float(np.percentile(inproc, 50)),
                      "inproc_obs_per_s": b * len(inproc) / sum(inproc)}
        out["mission"] = missions(client, config, model, seconds)
        size = client.list()[-1].size_bytes
        with tempfile.TemporaryDirectory() as tmp:
            downloads = timed(lambda: client.download("", tmp), seconds)
        out["download"] = {"mb_per_s": size * len(downloads) / sum(downloads) / 1e6,
                           "size_mb": size / 1e6}
    return out


def ratios(runs: list[dict]) -> dict[str, list[float]]:
    """Each gRPC / in-process time ratio, one value per round."""
    out: dict[str, list[float]] = {}
    for r in runs:
        for b in ("1", "256"):
            out.setdefault(f"Act, batch {b}", []).append(r[b]["p50_ms"] / r[b]["inproc_p50_ms"])
        for n, x in r["mission"].items():
            for call, key in (("Step", "p50_ms"), ("Fly", "fly_p50_ms")):
                out.setdefault(f"{call}, {n} session{'s' * (n != '1')}", []).append(
                    x[key] / x["inproc_p50_ms"])
    return out


def median_run(runs: list[dict]) -> dict:
    """Every figure's median over the rounds, in one run's shape."""
    def med(path):
        values = []
        for r in runs:
            for key in path:
                r = r[key]
            values.append(r)
        return float(np.median(values))

    first = runs[0]
    return {**{b: {k: med((b, k)) for k in first[b]} for b in ("1", "256")},
            "mission": {n: {k: med(("mission", n, k)) for k in x}
                        for n, x in first["mission"].items()},
            "download": {k: med(("download", k)) for k in first["download"]}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rounds", type=int, default=1,
                        help="client runs in turn against the one server (default 1)")
    parser.add_argument("--child", nargs=2, metavar=("ADDRESS", "RUN_DIR"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(client_child(*args.child, args.seconds)))
        return
    if args.rounds < 1 or args.seconds <= 0:
        raise SystemExit("grpc_latency: --rounds must be >= 1 and --seconds > 0")
    run_dir = Path(tempfile.mkdtemp(prefix="tagrl-grpc-bench-")) / "run"
    train = launch_train("configs/paper.yaml", ["train.total_env_steps=1",
                                                "train.time_budget_s=0"], run_dir)
    if train.summary is None:
        raise SystemExit(train.stderr)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    server = subprocess.Popen([sys.executable, "-m", "services.cli", "serve", "--checkpoint-dir",
                               str(run_dir), "--address", "127.0.0.1:0",
                               "--max-message-mb", "256", "--max-missions", "512",
                               "--max-missions-per-client", "512"],
                              stderr=subprocess.PIPE, text=True, env=env)
    runs = []
    try:
        address = server.stderr.readline().split(" on ")[1].split()[0]
        for i in range(args.rounds):
            child = subprocess.run([sys.executable, "-m", "benchmarks.grpc_latency",
                                    "--seconds", str(args.seconds), "--child", address,
                                    str(run_dir)], capture_output=True, text=True, env=env)
            if child.returncode != 0:
                raise SystemExit(child.stderr)
            runs.append(json.loads(child.stdout.strip().splitlines()[-1]))
            if args.rounds > 1:
                print(f"grpc_latency: round {i + 1} of {args.rounds} done", file=sys.stderr)
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=30)
    r = median_run(runs)
    rounds_note = f", the median of {args.rounds} rounds" if args.rounds > 1 else ""
    print(f"Act, greedy, configs/paper.yaml (64x64, 2 UAVs), {args.seconds:g} s each"
          f"{rounds_note}, client and server one thread each on loopback:\n")
    print("| batch | p50 ms | p99 ms | obs/s | in-process p50 ms | in-process obs/s "
          "| gRPC / in-process time |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for b in ("1", "256"):
        x = r[b]
        print(f"| {b} | {x['p50_ms']:.2f} | {x['p99_ms']:.2f} | {x['obs_per_s']:,.0f} "
              f"| {x['inproc_p50_ms']:.2f} | {x['inproc_obs_per_s']:,.0f} "
              f"| {x['p50_ms'] / x['inproc_p50_ms']:.1f}x |")
    print("\nMissionService.Step (the belief kept on the server; one session's step, the "
          "sessions stepped in turn):\n")
    print("| sessions | Step p50 ms | Fly (a stream) p50 ms | in-process p50 ms | "
          "Step / in-process | Fly / in-process |")
    print("|---:|---:|---:|---:|---:|---:|")
    for n, x in r["mission"].items():
        print(f"| {n} | {x['p50_ms']:.3f} | {x['fly_p50_ms']:.3f} | {x['inproc_p50_ms']:.3f} "
              f"| {x['p50_ms'] / x['inproc_p50_ms']:.1f}x "
              f"| {x['fly_p50_ms'] / x['inproc_p50_ms']:.1f}x |")
    d = r["download"]
    print(f"\nGetCheckpoint: {d['size_mb']:.1f} MB checkpoint at {d['mb_per_s']:,.0f} MB/s "
          "(1 MiB chunks, sha256 checked by the client)")
    if args.rounds > 1:
        print(f"\ngRPC / in-process, each round's ratio, mean [95% t-interval] (n = "
              f"{args.rounds}); MissionService against issue #38's goal ({GOAL:g}x):\n")
        print("| call | ratio | each round | verdict |")
        print("|---|---:|---|---|")
        for name, values in ratios(runs).items():
            ci = t_ci(values)
            verdict = ("" if name.startswith("Act") else f"within {GOAL:g}x" if ci[2] < GOAL
                       else f"over {GOAL:g}x" if ci[1] > GOAL else "inconclusive")
            print(f"| {name} | {fmt_ci(ci, 2)} | {', '.join(f'{v:.2f}' for v in values)} "
                  f"| {verdict} |")


if __name__ == "__main__":
    main()
