"""Learning on the smoke scenario: trained policy vs random and sweep, and TAGRL vs OC-MAPPO.

    python -m benchmarks.learning [--steps 200000] [--seconds 60] [--episodes 512]

1. Trains configs/smoke.yaml from seed 0 for --steps env-steps, then evaluates the trained
   policy (sampled actions), the random policy and the hand-written sweep on the same scenario
   with a hidden true target: mean return, 1 - exp(-R), found rate, time to find.
2. Trains TAGRL (G = 5) and OC-MAPPO (G = 1) on the same scenario with E = 256 for the same
   wall-clock budget (--seconds each, the paper's Fig. 4 / Fig. 6 comparison) and prints the
   return reached and the best return, from the metrics log.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from tagrl.baselines import RandomPolicy, SweepPolicy
from tagrl.config import load_config
from tagrl.env import SearchVecEnv
from tagrl.evaluate import evaluate_on
from tagrl.rl.rollout import ModelPolicy
from tagrl.plan import inline_plan
from tagrl.train import Trainer

from tagrl.log import set_level

set_level("WARNING")  # no trainer progress lines between the tables


def train(overrides: list[str]) -> tuple[Trainer, dict]:
    out = tempfile.mkdtemp(prefix="tagrl-learning-")
    cfg = load_config("configs/smoke.yaml", [f"run.out_dir={out}", "train.log_every_s=1e9",
                                             *overrides])
    trainer = Trainer(cfg, inline_plan(cfg))
    return trainer, trainer.run()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--episodes", type=int, default=512)
    args = parser.parse_args()

    trainer, summary = train([f"train.total_env_steps={args.steps}", "train.time_budget_s=0"])
    print(f"trained {summary['env_steps']:,} env-steps in {summary['wall_s']:.1f} s "
          f"({summary['env_steps_per_s']:,.0f}/s), time fractions {summary['time_fraction']}")
    env_cfg = load_config("configs/smoke.yaml", ["env.true_target=true"]).env
    policies = {
        "trained (sampled)": ModelPolicy(trainer.model, seed=1),
        "trained (greedy)": ModelPolicy(trainer.model, seed=1, greedy=True),
        "random": RandomPolicy(env_cfg, 64, seed=1),
        "sweep": SweepPolicy(env_cfg, 64),
    }
    print("| policy | mean return | 1 - exp(-R) | expected detections | found rate "
          "| mean time to find |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, policy in policies.items():
        r = evaluate_on(SearchVecEnv(env_cfg, num_envs=64, seed=123), policy, args.episodes)
        print(f"| {name} | {r['mean_return']:.3f} | {r['found_probability']:.3f} "
              f"| {r['expected_detections']:.3f} | {r['found_rate']:.3f} "
              f"| {r['mean_time_to_find']:.1f} |", flush=True)

    marks = [args.seconds * f for f in (0.125, 0.25, 0.5, 1.0)]
    print(f"\nTAGRL vs OC-MAPPO, E = 256, {args.seconds:g} s each: mean return of the last "
          "256 finished training episodes at each time")
    print("| method | updates | env-steps | buffer bytes | "
          + " | ".join(f"return @ {m:g} s" for m in marks) + " | best return |")
    print("|---|---:|---:|---:|" + "---:|" * len(marks) + "---:|")
    for name, groups in [("TAGRL G=5", 5), ("OC-MAPPO G=1", 1)]:
        _, s = train([f"tagrl.num_groups={groups}", "tagrl.num_envs=256",
                      f"train.time_budget_s={args.seconds}", "train.total_env_steps=1000000000000"])
        curve = [json.loads(x) for x in
                 (Path(s["checkpoint"]).parent / "metrics.jsonl").read_text().splitlines()]
        at = [next((r["return"] for r in reversed(curve) if r["wall_s"] <= m), None)
              for m in marks]
        cells = " | ".join("-" if a is None else f"{a:.3f}" for a in at)
        print(f"| {name} | {s['updates']} | {s['env_steps']:,} | {s['buffer_bytes']:,} "
              f"| {cells} | {s['best_return']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
