"""Issue #16's ablations: variants of configs/search.yaml, each trained from several seeds for
the same env-steps, scored on the held-out suite beside the heuristics and the planner.

    python -m benchmarks.search_ablations [--seeds 3] [--steps 4608000] [--out runs/ablations]
        [--variants base,log,log_gamma] [--baselines random,sweep,greedy,planner]

Each (variant, seed) is `tagrl train --config configs/search.yaml --set ... --auto-resume`
into OUT/<variant>/seed<k>/ (its JSON summary in summary.json; a run that has one is not
rerun, an interrupted one resumes from its checkpoint), seeds in the outer loop so that an
interrupted grid has the same seeds for every variant. Runs stop at --steps env-steps, not at a
time budget, so the variants are matched on samples and a busy machine changes their wall
time, not what they learn (4,608,000 = 450 updates: ~590 s on a quiet 2-core machine). Then
OUT/ablations.csv and .md: one row per variant (mode actions; the mean over seeds with its 95%
t-interval) and per baseline (95% bootstrap over the episodes); for each variant whether
its interval lies wholly above the sweep's and the greedy's on found rate and wholly below on
mean time to find (`beats`: the issue's rule), and its paired comparison with both on the same
episodes (`tagrl.evaluate.paired_against`).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from tagrl.config import load_config
from tagrl.evaluate import SUITE_POLICIES, SUITES, evaluate_suite, write_suite
from tagrl.rl.checkpoint import load_verified

CONFIG = "configs/search.yaml"
# name -> --set overrides of CONFIG; a ladder (each adds to the one before) plus single changes.
VARIANTS: dict[str, tuple[str, ...]] = {
    "base": (),
    "log": ("ppo.map_scale=log",),
    "log_gamma": ("ppo.map_scale=log", "ppo.gamma=0.999"),
    "max": ("ppo.map_scale=max",),
    "gamma": ("ppo.gamma=0.999",),
}


def train(out: Path, overrides: tuple[str, ...], seed: int, steps: int) -> Path:
    """OUT's checkpoint after a finished run (trained now unless summary.json says it is)."""
    out.mkdir(parents=True, exist_ok=True)
    if not (out / "summary.json").exists():
        sets = [*overrides, f"train.seed={seed}", f"train.total_env_steps={steps}",
                "train.time_budget_s=0", f"run.out_dir={out}", "train.log_every_s=60"]
        cmd = [sys.executable, "-m", "services.cli", "train", "--config", CONFIG,
               "--auto-resume", *(a for s in sets for a in ("--set", s))]
        print(f"[ablations] train {out}", file=sys.stderr, flush=True)
        done = subprocess.run(cmd, stdout=subprocess.PIPE, text=True, check=False)
        if done.returncode != 0:
            sys.exit(f"[ablations] {out}: tagrl train exited {done.returncode}")
        (out / "summary.json").write_text(done.stdout.strip().splitlines()[-1] + "\n")
    return out / "checkpoint.pt"


def beats(row: dict, baselines: dict[str, dict]) -> str:
    """Baselines whose found-rate interval lies wholly below the row's and whose time-to-find
    interval lies wholly above it."""
    won = [name for name, b in baselines.items()
           if row["found_rate"][1] > b["found_rate"][2]
           and row["mean_time_to_find"][2] < b["mean_time_to_find"][1]]
    return ",".join(won) or "-"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=4_608_000)
    ap.add_argument("--out", default="runs/ablations")
    ap.add_argument("--variants", default="base,log,log_gamma")
    ap.add_argument("--baselines", default=",".join(SUITE_POLICIES))
    args = ap.parse_args()
    names = args.variants.split(",")
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        sys.exit(f"--variants: unknown {unknown}; choose from {', '.join(VARIANTS)}")
    out = Path(args.out)
    checkpoints: dict[str, list[Path]] = {n: [] for n in names}
    for seed in range(args.seeds):
        for name in names:
            checkpoints[name].append(
                train(out / name / f"seed{seed}", VARIANTS[name], seed, args.steps))

    episodes = SUITES["held-out"]
    policies = [b for b in args.baselines.split(",") if b]
    cache: dict = {}  # the baselines' episodes, run once for every variant
    base_rows = evaluate_suite(load_config(CONFIG, []), [], episodes, policies,
                               baselines=cache)
    heuristics = {r["policy"]: r for r in base_rows if r["policy"] in ("sweep", "greedy")}
    rows = []
    for name in names:
        states = [load_verified(p)[1] for p in checkpoints[name]]
        scored = evaluate_suite(load_verified(checkpoints[name][0])[0], states, episodes,
                                policies, baselines=cache)
        row = next(r for r in scored if r["actions"] == "mode")
        row["policy"] = f"model: {name}"
        row["beats"] = beats(row, heuristics)
        rows.append(row)
    rows += [{**r, "beats": "-"} for r in base_rows]
    table = write_suite(rows, out, "ablations")
    for row in rows:
        print(json.dumps(row), flush=True)
    print(f"[ablations] the table is in {table}", file=sys.stderr)


if __name__ == "__main__":
    main()
