"""Peak memory of one update against its buffer and the preflight's plan.

    python -m benchmarks.memory [--envs 256] [--max-steps 200] [--grid 64]
    python -m benchmarks.memory --plan

Each case runs `tagrl train` for one update (warm-up, one fragment of E * ceil(t_max / G)
env-steps, 4 epochs) in a fresh process and reads its summary. Reported: the buffer's bytes,
the paper's layout for the same steps, `tagrl.resources.planned_memory` (what the preflight
checks), the measured peak RSS, the plan's error against it and the peak over the buffer.
The default compares TAGRL (G = 5) with OC-MAPPO (G = 1) at one size, in float32 and float16;
`--plan` runs a spread of configs, small to the paper's long horizon (t_max 4096).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from tagrl.config import load_config
from tagrl.launch import launch_train
from tagrl.resources import planned_memory
from tagrl.rl.schedule import Schedule

MiB = 2**20
# (name, config, --set overrides): small to the paper's long horizon
PLAN_CASES = [
    ("smoke (32x32, E 64)", "configs/smoke.yaml", []),
    ("paper, E 64", "configs/paper.yaml", ["tagrl.num_envs=64"]),
    ("paper", "configs/paper.yaml", []),
    ("paper, E 1024", "configs/paper.yaml", ["tagrl.num_envs=1024"]),
    ("OC-MAPPO", "configs/oc_mappo.yaml", []),
    ("paper, t_max 500, E 512", "configs/paper.yaml",
     ["env.max_steps=500", "tagrl.num_envs=512"]),
    ("paper, t_max 500, E 512, float16", "configs/paper.yaml",
     ["env.max_steps=500", "tagrl.num_envs=512", "train.tpm_dtype=float16"]),
    ("paper, t_max 4096", "configs/paper.yaml", ["env.max_steps=4096"]),
]


def measure(config: str, sets: list[str]) -> dict:
    """One update of `tagrl train` in a fresh process: its summary, plus the plan."""
    with tempfile.TemporaryDirectory(prefix="tagrl-mem-") as out:
        sets = [*sets, "train.total_env_steps=1", "train.time_budget_s=0"]
        run = launch_train(config, sets, Path(out) / "run")
        if run.summary is None:
            raise SystemExit(f"{config} {sets}: tagrl train failed: {run.stderr.strip()}")
        cfg = load_config(config, sets)
    return {**run.summary.to_dict(), "plan": planned_memory(cfg),
            "steps": Schedule.of(cfg).steps}


def row(name: str, r: dict) -> str:
    plan, peak, buffer = r["plan"]["total_bytes"], r["peak_rss_bytes"], r["buffer_bytes"]
    return (f"| {name} | {r['steps']} | {buffer / MiB:,.0f} | {r['paper_layout_bytes'] / MiB:,.0f} "
            f"| {plan / MiB:,.0f} | {peak / MiB:,.0f} | {(plan - peak) / peak:+.0%} "
            f"| {peak / buffer:.2f} | {r['wall_s']:.1f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--max-steps", type=int, default=200)
    parser.add_argument("--grid", type=int, default=64)
    parser.add_argument("--plan", action="store_true", help="the plan against a spread of "
                        "configs instead of TAGRL vs OC-MAPPO at one size")
    args = parser.parse_args()
    if args.plan:
        cases = PLAN_CASES
        print("one update per config, 2 UAVs, 4 epochs")
    else:
        size = [f"tagrl.num_envs={args.envs}", f"env.max_steps={args.max_steps}",
                f"env.height={args.grid}", f"env.width={args.grid}"]
        cases = [(f"{name}, {dtype}", "configs/paper.yaml",
                  [*size, f"tagrl.num_groups={groups}", f"train.tpm_dtype={dtype}"])
                 for dtype in ("float32", "float16")
                 for name, groups in (("TAGRL G=5", 5), ("OC-MAPPO G=1", 1))]
        print(f"one update, E = {args.envs}, t_max = {args.max_steps}, "
              f"{args.grid}x{args.grid}, 2 UAVs, 4 epochs")
    print("| case | steps/env | buffer MiB | paper layout MiB | plan MiB | peak RSS MiB "
          "| plan error | peak / buffer | wall s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for name, config, sets in cases:
        print(row(name, measure(config, sets)), flush=True)


if __name__ == "__main__":
    main()
