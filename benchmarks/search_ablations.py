"""Issue #16's ablations: variants of configs/search.yaml, each trained from several seeds for
the same env-steps, scored on the held-out suite beside the heuristics and the planner.

    python -m benchmarks.search_ablations [--seeds 3] [--steps 4608000 | --budget-s 600]
        [--out runs/ablations]
        [--variants base,raw] [--baselines random,sweep,greedy,planner] [--jobs 2]
        [--suite held-out | held-out-2048 | drift-held-out | drift-held-out-2048]

Each (variant, seed) is `tagrl train --config configs/search.yaml --set ... --auto-resume`
into OUT/<variant>/seed<k>/ (its JSON summary in summary.json; a run that has one is not
rerun, an interrupted one resumes from its checkpoint), seeds in the outer loop so that an
interrupted grid has the same seeds for every variant. Runs stop at --steps env-steps, not at a
time budget, so the variants are matched on samples and a busy machine changes their wall
time, not what they learn (4,608,000 = 450 updates: ~590 s on a quiet 2-core machine);
--budget-s S stops them at S seconds instead, the config's own time budget (the issue's goal:
what one policy learns in 600 s; matched on wall time, so keep --jobs 1). Then
OUT/ablations.csv and .md: one row per variant (mode actions; the mean over seeds with its 95%
t-interval) and per baseline (95% bootstrap over the episodes); for each variant its paired
comparison with every baseline on the same episodes (`tagrl.results.suite.paired_against`: a
two-way bootstrap over the seeds and the episodes), and the heuristics it is better than on
both found rate and time to find by those paired verdicts (`beats`). --curve adds
OUT/curve.csv and .md: the held-out found rate and expected detections of every checkpoint
the runs kept, for how the score grows with env-steps.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from tagrl.config import load_config
from tagrl.evaluate import SUITES, evaluate_suite, held_out_episodes, suite_policies
from tagrl.patterns import PATTERNS
from tagrl.launch import launch_train, read_summary
from tagrl.rl.checkpoint import CheckpointStore, load_verified
from tagrl.results.stats import fmt_ci, t_ci
from tagrl.results.suite import write_episodes, write_suite

CONFIG = "configs/search.yaml"
# name -> --set overrides of CONFIG (base: CONFIG itself, whose map enters the encoder divided
# by its max, pooled 2x2, and whose actor reads a 15-cell crop), each one change: the raw map,
# log1p(H*W*p), a longer and a shorter discount, twice and a fifth of the entropy bonus, no
# egocentric crop, a 21-cell crop, the critic reading the crops too, twice the encoder's
# channels, twice the MLPs' width, the encoder reading every cell of the map (CONFIG before
# 2026-12-24: four times its encoder's FLOPs, issue #39), the networks' matrix products in bf16
# (issue #39's autocast; it changes the floats), and no warm start (CONFIG clones 256 of the
# planner's episodes for 30 epochs before PPO: about 110 s here, counted in a --budget-s run;
# their 51,200 env-steps are not in --steps). The rows in docs/results.md measured before
# CONFIG held the warm start ran these variants without it (the config of commit 349dc99).
VARIANTS: dict[str, tuple[str, ...]] = {
    "base": (),
    "raw": ("ppo.map_scale=raw",),
    "log": ("ppo.map_scale=log",),
    "gamma": ("ppo.gamma=0.999",),
    "gamma-0.98": ("ppo.gamma=0.98",),
    "entropy": ("ppo.entropy_coef=0.01",),
    "entropy-0.001": ("ppo.entropy_coef=0.001",),
    "no-local": ("ppo.local_view=0",),
    "crop-21": ("ppo.local_view=21",),
    "critic-local": ("ppo.critic_local_view=true",),
    "wide-encoder": ("ppo.conv_channels=[16,32]",),
    "hidden-256": ("ppo.hidden=256",),
    "pool-1": ("ppo.map_pool=1",),
    "bf16": ("ppo.matmul_dtype=bfloat16",),
    "no-warm-start": ("warm_start.planner_episodes=0",),
}


def train(config: str, out: Path, overrides: tuple[str, ...], seed: int, steps: int,
          budget_s: float, threads: int) -> Path:
    """OUT's checkpoint after a finished run (trained now unless summary.json says it is) of
    `steps` env-steps or, if `budget_s`, of the config's time budget set to it; `threads`
    torch threads (0: one per core)."""
    out.mkdir(parents=True, exist_ok=True)
    if read_summary(out) is None:
        stop = ([f"train.time_budget_s={budget_s}"] if budget_s
                else [f"train.total_env_steps={steps}", "train.time_budget_s=0"])
        sets = [*overrides, f"train.seed={seed}", *stop, "train.log_every_s=60",
                f"train.torch_threads={threads}"]
        print(f"[ablations] train {out}", file=sys.stderr, flush=True)
        done = launch_train(config, sets, out, auto_resume=True, progress=True)
        if done.summary is None:
            raise RuntimeError(f"{out}: tagrl train exited {done.returncode}")
    return out / "checkpoint.pt"


def beats(row: dict, baselines: dict[str, dict]) -> str:
    """The baselines the row is better than on both measures by its paired verdicts (an
    interval over the seeds and the episodes together on one side of 0), not by comparing
    its seed interval with their episode intervals (two kinds of interval)."""
    won = [name for name in baselines
           if row["paired"][name]["found_rate_verdict"] == "better"
           and row["paired"][name]["time_verdict"] == "better"]
    return ",".join(won) or "-"


def curve(out: Path, checkpoints: dict[str, list[Path]], episodes: int) -> Path:
    """Held-out scores of the checkpoints every run kept (its `CheckpointStore`), mode
    actions: per variant and update kept by all its seeds, the found rate and expected
    detections as means over the seeds with 95% t-intervals, in OUT/curve.csv and .md."""
    rows = []
    for name, finals in checkpoints.items():
        kept = [{i.update: i for i in CheckpointStore(f.parent).list()} for f in finals]
        for update in sorted(set.intersection(*(set(k) for k in kept))):
            print(f"[ablations] curve: {name} update {update}", file=sys.stderr, flush=True)
            found, detections = [], []
            for by_update in kept:
                config, state = load_verified(by_update[update].path)
                ep = held_out_episodes(config, "model", episodes, state, greedy=True)
                found.append(float(ep["found"].mean()))
                detections.append(float(ep["expected_detections"].mean()))
            rows.append({"variant": name, "update": update,
                         "env_steps": kept[0][update].env_steps, "seeds": len(kept),
                         "found_rate": t_ci(found), "expected_detections": t_ci(detections)})
    with (out / "curve.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["variant", "update", "env_steps", "seeds",
                                               "found_rate", "expected_detections"])
        writer.writeheader()
        writer.writerows({k: json.dumps(v) if isinstance(v, tuple) else v
                          for k, v in r.items()} for r in rows)
    lines = ["| variant | update | env-steps | seeds | found rate | expected detections |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['variant']} | {r['update']} | {r['env_steps']:,} | {r['seeds']} | "
              f"{fmt_ci(r['found_rate'])} | {fmt_ci(r['expected_detections'])} |" for r in rows]
    (out / "curve.md").write_text("\n".join(lines) + "\n")
    return out / "curve.md"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=CONFIG,
                    help="the config the variants change (configs/drift.yaml: the particle "
                         "world, with --suite drift-held-out)")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=4_608_000)
    ap.add_argument("--budget-s", type=float, default=0.0,
                    help="stop each run at this many seconds (the config's train.time_budget_s"
                         ", as the issue's goal), not at --steps; run them one at a time")
    ap.add_argument("--out", default="runs/ablations")
    ap.add_argument("--variants", default="base,raw")
    ap.add_argument("--baselines", default=None,
                    help="comma-separated (default: the suite's, the IAMSAR patterns too in "
                         "the particle world)")
    ap.add_argument("--jobs", type=int, default=1, help="runs trained at once")
    ap.add_argument("--suite", default="held-out", choices=list(SUITES),
                    help="the named held-out set every policy is scored on")
    ap.add_argument("--curve", action="store_true",
                    help="also score every checkpoint the runs kept (OUT/curve.md)")
    args = ap.parse_args(argv)
    names = args.variants.split(",")
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        sys.exit(f"--variants: unknown {unknown}; choose from {', '.join(VARIANTS)}")
    if args.jobs < 1:
        sys.exit(f"--jobs: must be >= 1, got {args.jobs}")
    if args.budget_s < 0:
        sys.exit(f"--budget-s: must be >= 0, got {args.budget_s:g}")
    out = Path(args.out)
    threads = 0 if args.jobs == 1 else max(1, (os.cpu_count() or 1) // args.jobs)
    with ThreadPoolExecutor(args.jobs) as pool:
        runs = {(name, seed): pool.submit(train, args.config, out / name / f"seed{seed}",
                                          VARIANTS[name], seed, args.steps, args.budget_s,
                                          threads)
                for seed in range(args.seeds) for name in names}
        try:
            checkpoints = {name: [runs[name, seed].result() for seed in range(args.seeds)]
                           for name in names}
        except RuntimeError as err:
            pool.shutdown(cancel_futures=True)
            sys.exit(f"[ablations] {err}")

    episodes = SUITES[args.suite]
    config = load_config(args.config, [])
    policies = (suite_policies(config, args.suite) if args.baselines is None
                else [b for b in args.baselines.split(",") if b])
    cache: dict = {}  # the baselines' episodes, run once for every variant
    runs: dict = {}  # every run's episodes, for OUT/episodes.csv
    base_rows = evaluate_suite(config, [], episodes, policies, baselines=cache,
                               episodes_out=runs)
    heuristics = {r["policy"]: r for r in base_rows
                  if r["policy"] in ("sweep", "greedy", *PATTERNS)}
    rows = []
    for name in names:
        states = [load_verified(p)[1] for p in checkpoints[name]]
        mine: dict = {}
        scored = evaluate_suite(load_verified(checkpoints[name][0])[0], states, episodes,
                                policies, baselines=cache, episodes_out=mine,
                                by=("spread", "distance", "drift"))
        runs.update({(f"model: {name}", a, k): ep for (p, a, k), ep in mine.items()
                     if p == "model"})
        row = next(r for r in scored if r["actions"] == "mode")
        row["policy"] = f"model: {name}"
        row["beats"] = beats(row, heuristics)
        rows.append(row)
    rows += [{**r, "beats": "-"} for r in base_rows]
    table = write_suite(rows, out, "ablations")
    write_episodes(runs, out / "episodes.csv")
    for row in rows:
        print(json.dumps(row), flush=True)
    print(f"[ablations] the table is in {table}", file=sys.stderr)
    if args.curve:
        print(f"[ablations] the curve is in {curve(out, checkpoints, episodes)}",
              file=sys.stderr)


if __name__ == "__main__":
    main()
