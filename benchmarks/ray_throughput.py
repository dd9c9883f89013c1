"""Training throughput of the Ray backend beside the inline backend and RLlib PPO, same machine.

    python -m benchmarks.ray_throughput [--seconds 60]
        [--parts backends,actors,learners,cluster2048,rllib,memory]
        [--scenarios smoke,paper] [--workers 1,2,5] [--repeats 1] [--backends sync,overlap]

Every figure comes from a fresh process (`tagrl train` through `tagrl.launch`, as a user
starts it; RLlib and the simulated cluster in children of this script), all in one run:
1. env-steps/s, steady state (from the metrics log after the first fifth of the updates, so
   start-up, actor creation and warm-up are left out) of `tagrl train` with the inline backend
   and the Ray backend (sync and overlap, one actor per group) on the smoke scenario at E = 256
   (32x32, t_max 50, G = 5) and on configs/paper.yaml (64x64, t_max 200, E = 256, G = 5),
   with the seconds per update spent updating, waiting for fragments, copying them in and
   putting weights; `--repeats N` runs N rounds of the backends in turn (`--backends` picks
   the Ray modes; inline always runs, as each round's reference), and each Ray ratio's
   95% t-interval over the rounds gives the verdict on issue #20's target;
2. the Ray backend (sync) with 1, 2 and 5 actors on the smoke scenario (the scaling model);
   `learners`: with 1 and 2 data-parallel learners (ray.num_learners) on both scenarios, the
   all-reduce seconds per update beside the update's; `cluster2048`: the paper scenario at
   E = 2048 on a simulated two-node cluster (ray.cluster_utils, one CPU per node) with two
   learners for a few updates, and each process's peak RSS;
3. RLlib 2.60 PPO on the smoke scenario: the project's one RLlib peer
   (`tagrl.reproduce.rllib_peer.build_algo`, Fig. 4's, every setting from the smoke config,
   printed), sampling as fast as found here (1 env runner x 8 envs, batch 4000, 8
   minibatches) and with tagrl's batch (2560 in 2 minibatches, the sampling in the driver);
4. peak memory of the whole service over two updates of configs/paper.yaml with G = 5 and
   G = 1 (configs/oc_mappo.yaml): the sum of the proportional set sizes (PSS, shared pages
   split between the processes that map them) of the driver (learner), the rollout actors and
   Ray's own processes, sampled every 0.2 s, and each role's share at the peak.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from harness.processes import process_tree
from tagrl.launch import start_train, wait_trained
from tagrl.log import set_level
from tagrl.results.stats import fmt_ci, t_ci

# Issue #20's targets for Ray local mode against inline, steady state, on a 2-core machine.
RAY_TARGETS = {"smoke": 0.90, "paper": 0.95}
RAY_MODES = ("sync", "overlap")
SCENARIOS = {
    "smoke": ("configs/smoke.yaml", ["tagrl.num_envs=256"]),
    "paper": ("configs/paper.yaml", []),
}
RLLIB_SAMPLINGS = ("fastest", "tagrl-batch")  # of tagrl.reproduce.rllib_peer.SAMPLINGS


# ----------------------------------------------------------------------------- children
def start_run(backend: str, config: str, seconds: float, overrides: Sequence[str]
              ) -> tuple[subprocess.Popen, Path]:
    """A `tagrl train` child (`tagrl.launch`) on `backend` for `seconds`, and its run dir."""
    out = Path(tempfile.mkdtemp(prefix="tagrl-bench-")) / "run"
    sets = [f"train.time_budget_s={seconds}", "train.total_env_steps=1000000000",
            "train.log_every_s=1e9", "train.checkpoint_every=100000", *overrides]
    return start_train(config, sets, out, backend=backend), out


def finish_run(child: subprocess.Popen, out: Path, seconds: float) -> dict:
    """Its summary and its steady env-steps/s (from the metrics log after the first fifth of
    the updates: start-up, actor creation and warm-up left out)."""
    done = wait_trained(child, out)
    if done.summary is None:
        raise SystemExit(f"tagrl train failed:\n{done.stderr[-4000:]}")
    records = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    if len(records) < 3:
        raise SystemExit(f"only {len(records)} updates in {seconds:g} s: "
                         "give the runs more seconds")
    first, last = records[len(records) // 5], records[-1]
    steady = (last["env_steps"] - first["env_steps"]) / (last["wall_s"] - first["wall_s"])
    return {"steady_env_steps_per_s": steady, **done.summary.to_dict()}


def train_run(backend: str, config: str, seconds: float, *overrides: str) -> dict:
    return finish_run(*start_run(backend, config, seconds, overrides), seconds)


def rllib_child(sampling: str, seconds: float) -> dict:
    """The project's RLlib peer (`tagrl.reproduce.rllib_peer.build_algo`) on the smoke
    scenario, its settings from the same config as tagrl's runs."""
    from tagrl.config import load_config
    from tagrl.reproduce.rllib_peer import SAMPLINGS, build_algo, init_ray

    init_ray()
    algo = build_algo(load_config(*SCENARIOS["smoke"]), SAMPLINGS[sampling])

    def sampled(result: dict) -> int:
        return int(result["env_runners"]["num_env_steps_sampled_lifetime"])

    start = sampled(algo.train())  # one warm-up iteration, not timed
    t0 = time.perf_counter()
    result = algo.train()
    while time.perf_counter() - t0 < seconds:
        result = algo.train()
    rate = (sampled(result) - start) / (time.perf_counter() - t0)
    algo.stop()
    return {"steady_env_steps_per_s": rate}


def _pss_bytes(pid: int) -> int:
    try:
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) * 1024
    except OSError:  # the process ended
        pass
    return 0


def _role(pid: int, learner: int) -> str:
    if pid == learner:
        return "learner"
    try:
        name = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode()
    except OSError:
        return "ray"
    return "actors" if name.startswith("ray::RolloutActor") else "ray"


def memory_run(config: str) -> dict:
    """Two updates of `config` in a `tagrl train --backend ray` child, the PSS of its process
    tree sampled every 0.2 s by role."""
    from tagrl.config import load_config
    from tagrl.rl.schedule import Schedule

    per_update = Schedule.of(load_config(config)).env_steps_per_update
    out = Path(tempfile.mkdtemp(prefix="tagrl-bench-")) / "run"
    child = start_train(config, ["train.time_budget_s=0", "train.log_every_s=1e9",
                                 f"train.total_env_steps={2 * per_update}"], out, backend="ray")
    peak: dict[str, int] = {"total": 0}
    done = threading.Event()

    def sample() -> None:
        while not done.wait(0.2):
            roles = {"learner": 0, "actors": 0, "ray": 0}
            for pid in process_tree(child.pid):
                roles[_role(pid, child.pid)] += _pss_bytes(pid)
            if sum(roles.values()) > peak["total"]:
                peak.update(roles, total=sum(roles.values()))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    trained = wait_trained(child, out)  # drains the child's pipes while the sampler runs
    done.set()
    sampler.join()
    if trained.summary is None:
        raise SystemExit(f"tagrl train failed:\n{trained.stderr[-4000:]}")
    return {"peak_pss": peak, **trained.summary.to_dict()}


# ----------------------------------------------------------------------------- parent
def child(*args: str) -> dict:
    run = subprocess.run([sys.executable, "-m", "benchmarks.ray_throughput", "--child", *args],
                         capture_output=True, text=True)
    if run.returncode != 0:
        raise SystemExit(f"benchmark child {args} failed:\n{run.stderr[-4000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def _progress(text: str) -> None:
    print(f"[bench] {text}", file=sys.stderr, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--scenarios", default="smoke,paper")
    parser.add_argument("--workers", default="1,2,5")
    parser.add_argument("--repeats", type=int, default=1,
                        help="rounds of the backends part (inline and --backends in turn)")
    parser.add_argument("--backends", default="sync,overlap",
                        help="the Ray modes of the backends part, beside inline")
    parser.add_argument("--parts", default="backends,actors,learners,cluster2048,rllib,memory")
    parser.add_argument("--child", nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats: at least 1")
    modes = args.backends.split(",")
    if not set(modes) <= set(RAY_MODES):  # "" splits to [""]: refused too
        parser.error(f"--backends: {' and/or '.join(RAY_MODES)}, comma-separated "
                     f"(got {args.backends})")
    set_level("WARNING")  # no trainer progress lines between the tables (children too)
    if args.child:
        kind, *rest = args.child
        if kind == "rllib":
            result = rllib_child(rest[0], float(rest[1]))
        else:
            result = cluster_child(int(rest[0]))
        print(json.dumps(result))
        return

    secs, parts = str(args.seconds), args.parts.split(",")
    print(f"{os.cpu_count()} CPUs, {args.seconds:g} s per run (steady state)\n")
    smoke_rates: dict[str, float] = {}
    if "backends" in parts:
        backends(args.scenarios.split(","), secs, smoke_rates, args.repeats, modes)
    if "actors" in parts:
        actors(args.workers.split(","), secs)
    if "learners" in parts:
        learners(args.scenarios.split(","), secs)
    if "cluster2048" in parts:
        cluster2048()
    if "rllib" in parts:
        rllib(secs, smoke_rates)
    if "memory" in parts:
        memory()


def backends(scenarios: list[str], secs: str, smoke_rates: dict[str, float],
             repeats: int, modes: list[str]) -> None:
    """Inline and the Ray `modes` (sync, overlap), `repeats` rounds of them in turn (a slow
    spell of this shared machine then slows every backend of a round, not one); each Ray run's
    ratio is to the inline run of its round, and the verdict on issue #20's target compares
    the ratios' 95% t-interval with it."""
    print(f"| scenario | backend | env-steps/s | vs inline, mean [95% CI] (n = {repeats}) "
          "| each round | target | verdict | s/update: update | wait | transfer | broadcast |")
    print("|---|---|---:|---:|---:|---:|---|---:|---:|---:|---:|")
    rows = [("inline", "inline", []),
            *(("ray", f"ray {mode}", [f"ray.mode={mode}"]) for mode in RAY_MODES if mode in modes)]
    for name in scenarios:
        config, overrides = SCENARIOS[name]
        runs: dict[str, list[dict]] = {label: [] for _, label, _ in rows}
        for round_ in range(repeats):
            for backend, label, extra in rows:
                _progress(f"{name}: {label}, round {round_ + 1} of {repeats}")
                runs[label].append(train_run(backend, config, float(secs), *overrides, *extra))
        inline = [r["steady_env_steps_per_s"] for r in runs["inline"]]
        for backend, label, _ in rows:
            rates = [r["steady_env_steps_per_s"] for r in runs[label]]
            if name == "smoke":
                smoke_rates[label] = float(np.mean(rates))
            ratios = [a / b for a, b in zip(rates, inline, strict=True)]
            ratio = t_ci(ratios)
            target = RAY_TARGETS[name] if backend == "ray" else None
            s = {k: np.mean([r["seconds_per_update"][k] for r in runs[label]])
                 for k in ("update", "wait", "transfer", "broadcast")}
            where = f" ({runs[label][0]['workers']} actors)" if backend == "ray" else ""
            print(f"| {name} | {label}{where} | {np.mean(rates):,.0f} | {fmt_ci(ratio, 2)} "
                  f"| {', '.join(f'{x:.2f}' for x in ratios)} "
                  f"| {'' if target is None else f'{target:.2f}x'} "
                  f"| {'' if target is None else verdict(ratio, target, repeats)} "
                  f"| {s['update']:.3f} | {s['wait']:.3f} | {s['transfer']:.4f} "
                  f"| {s['broadcast']:.4f} |", flush=True)


def verdict(ratio: tuple[float, float, float], target: float, n: int) -> str:
    """met: the 95% interval of the mean ratio above the target; not met: below; else (or
    one run, no interval) inconclusive."""
    _, lo, hi = ratio
    if n < 2:
        return "inconclusive (n = 1)"
    return "met" if lo >= target else "not met" if hi < target else "inconclusive"


def actors(workers: list[str], secs: str) -> None:
    print("\nRay sync on the smoke scenario (E = 256, G = 5) by number of actors:\n")
    print("| actors | env-steps/s | s/update: update | wait | transfer | broadcast "
          "| actor busy (env+inference+data) |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    config, overrides = SCENARIOS["smoke"]
    for w in workers:
        _progress(f"smoke: ray sync, {w} actors")
        r = train_run("ray", config, float(secs), *overrides, f"ray.num_rollout_workers={w}")
        s = r["seconds_per_update"]
        busy = s["env"] + s["inference"] + s["data"]
        print(f"| {w} | {r['steady_env_steps_per_s']:,.0f} | {s['update']:.3f} "
              f"| {s['wait']:.3f} | {s['transfer']:.4f} | {s['broadcast']:.4f} "
              f"| {busy:.3f} |", flush=True)



def learners(scenarios: list[str], secs: str) -> None:
    print("\nRay sync with 1 and 2 data-parallel learners (ray.num_learners), 2 actors:\n")
    print("| scenario | learners | env-steps/s | vs 1 | s/update: update | of it all-reduce "
          "| wait |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in scenarios:
        config, overrides = SCENARIOS[name]
        base = None
        for n in (1, 2):
            _progress(f"{name}: ray sync, {n} learners")
            r = train_run("ray", config, float(secs), *overrides, f"ray.num_learners={n}")
            rate, s = r["steady_env_steps_per_s"], r["seconds_per_update"]
            base = base or rate
            print(f"| {name} | {n} | {rate:,.0f} | {rate / base:.2f}x | {s['update']:.3f} "
                  f"| {s['allreduce']:.3f} | {s['wait']:.3f} |", flush=True)


def cluster_child(updates: int) -> dict:
    """configs/paper.yaml at E = 2048 with 2 learners and 2 actors (SPREAD) on a simulated
    two-node cluster: the peak RSS of each process (learner 0 = this one)."""
    import ray
    from ray.cluster_utils import Cluster

    from services.run import Run
    from tagrl.config import load_config
    from tagrl.summary import peak_rss_bytes

    class Peaks:
        def __init__(self) -> None:
            self.rss: dict[str, int] = {}

        def on_start(self, trainer) -> None: ...

        def on_update(self, trainer, record, fragment, collect_s, learn_s) -> None:
            for w in fragment.workers:
                key = f"rollout actor {w.worker}"
                self.rss[key] = max(self.rss.get(key, 0), w.rss_bytes)
            for p in trainer.last_update.reports:
                key = f"learner {p['rank']}"
                self.rss[key] = max(self.rss.get(key, 0), p["rss_bytes"])

        def on_end(self, trainer, summary) -> None: ...

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1,
                                                             "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    try:
        ray.init(address=cluster.address, logging_level="ERROR")
        out = Path(tempfile.mkdtemp(prefix="tagrl-bench-")) / "run"
        cfg = load_config("configs/paper.yaml", [
            f"run.out_dir={out}", "tagrl.num_envs=2048", "ray.num_learners=2",
            "ray.num_rollout_workers=2", "ray.placement_strategy=SPREAD", "ray.cpus_per_worker=0.5",
            "train.time_budget_s=0", f"train.total_env_steps={updates * 2048 * 40}",
            "train.log_every_s=1e9"])
        peaks = Peaks()
        with Run(cfg, "ray", observers=[peaks]) as run:
            summary = run.train()
        return {"learner 0": peak_rss_bytes(), **peaks.rss, "summary": summary}
    finally:
        ray.shutdown()
        cluster.shutdown()


def cluster2048() -> None:
    _progress("paper, E = 2048, 2 learners on a simulated two-node cluster")
    r = child("cluster2048", "3")
    s = r.pop("summary")
    print(f"\nconfigs/paper.yaml at E = 2048 (T = 40, {s['buffer_bytes'] / 2**20:,.0f} MiB of "
          f"rollout on learner 0), 2 learners, 2 actors SPREAD over two simulated nodes, "
          f"{s['updates']} updates, {s['seconds_per_update']['update']:.1f} s per update "
          f"(all-reduce {s['seconds_per_update']['allreduce']:.2f} s):\n")
    print("| process | peak RSS MiB |")
    print("|---|---:|")
    for name, rss in sorted(r.items()):
        print(f"| {name} | {rss / 2**20:,.0f} |", flush=True)


def rllib(secs: str, smoke_rates: dict[str, float]) -> None:
    print("\n| trainer (smoke scenario) | env-steps/s | tagrl ray sync / this "
          "| tagrl inline / this |")
    print("|---|---:|---:|---:|")
    from tagrl.reproduce.rllib_peer import SAMPLINGS

    for name in RLLIB_SAMPLINGS:
        label = f"RLlib PPO ({SAMPLINGS[name].describe()})"
        _progress(label)
        rate = child("rllib", name, secs)["steady_env_steps_per_s"]
        ray_ratio = smoke_rates.get("ray sync", float("nan")) / rate
        inline_ratio = smoke_rates.get("inline", float("nan")) / rate
        print(f"| {label} | {rate:,.0f} | {ray_ratio:.1f}x | {inline_ratio:.1f}x |",
              flush=True)


def memory() -> None:
    print("\nTwo updates of the paper scenario on the Ray backend (E = 256, t_max 200, "
          "64x64), whole service, PSS MiB at the peak:\n")
    print("| method | steps/env | buffer MiB | all processes | learner | rollout actors "
          "| Ray's own |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    mib = 2**20
    for label, config in [("TAGRL G=5", "configs/paper.yaml"),
                          ("OC-MAPPO G=1", "configs/oc_mappo.yaml")]:
        _progress(f"memory: {label}")
        r = memory_run(config)
        pss, steps = r["peak_pss"], r["env_steps"] // (2 * 256)
        print(f"| {label} | {steps} | {r['buffer_bytes'] / mib:,.0f} "
              f"| {pss['total'] / mib:,.0f} | {pss['learner'] / mib:,.0f} "
              f"| {pss['actors'] / mib:,.0f} | {pss['ray'] / mib:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
