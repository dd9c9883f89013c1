"""One drift scenario of the held-out envs flown by a trained policy, the planner, the IAMSAR
patterns and the heuristics (not random): a PNG of the particles at the start and at the end, the
forecast's datum track and every policy's UAV paths (docs/algorithm.md, "The particle world").

    python -m benchmarks.drift_figure --checkpoint runs/drift/checkpoint.pt
        [--env 0] [--out docs/results/drift]

The scenario is held-out env `--env`'s first episode (env.seed + HELD_OUT_SEED, the suite's
envs); every policy flies the same one. Writes OUT/drift.png and OUT/drift.csv (each
policy's paths, step by step).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from tagrl.config import ConfigError
from tagrl.evaluate import HELD_OUT_SEED, fly, make_policy, suite_policies
from tagrl.reproduce import plots
from tagrl.env import SearchVecEnv
from tagrl.rl.checkpoint import load_verified

SHOWN = 600  # particles drawn in each panel


def fly_held_out(config, name: str, state, env_index: int) -> tuple[np.ndarray, float]:
    """pos[T + 1, N, 2] of policy `name` over the first episode of held-out env `env_index`
    (envs 0..env_index stepped together, so the scenario is the suite's) and its found
    probability."""
    e = env_index + 1
    env = SearchVecEnv(config.env, num_envs=e, seed=config.env.seed + HELD_OUT_SEED)
    flight = fly(env, make_policy(config, name, e, state, greedy=True), env_index)
    return flight.pos, flight.found_probability


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--env", type=int, default=0, help="which held-out env's scenario")
    ap.add_argument("--out", default="docs/results/drift")
    args = ap.parse_args()
    try:
        config, state = load_verified(args.checkpoint)
        policies = ("model", "planner", *suite_policies(config, "drift-held-out")[1:])
    except (ConfigError, OSError, ValueError) as err:
        sys.exit(f"drift_figure: {err}")
    if args.env < 0:
        sys.exit(f"--env: must be >= 0, got {args.env}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    flights, rows = {}, []
    for name in dict.fromkeys(policies):
        print(f"[drift_figure] {name}", file=sys.stderr, flush=True)
        pos, found = fly_held_out(config, name, state, args.env)
        flights[name] = (pos, found)
        rows += [{"policy": name, "t": t, "uav": u, "x": float(pos[t, u, 0]),
                  "y": float(pos[t, u, 1])} for t in range(len(pos)) for u in range(pos.shape[1])]
    env = SearchVecEnv(config.env, num_envs=args.env + 1, seed=config.env.seed + HELD_OUT_SEED)
    env.reset()
    b = env.motion
    pick = np.random.default_rng(0).choice(b.num_particles, min(SHOWN, b.num_particles),
                                           replace=False)
    steps = config.env.max_steps
    plots.drift_scenario(out / "drift.png", env.tpm[args.env], b.positions(args.env, 0)[pick],
                         b.positions(args.env, steps)[pick], b.tracks[args.env], flights,
                         f"held-out drift scenario {args.env}: the particles at t = 0 (blue) "
                         f"and t = {steps} (orange), the datum's track (dashed)")
    with (out / "drift.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["policy", "t", "uav", "x", "y"])
        writer.writeheader()
        writer.writerows(rows)
    print(f"[drift_figure] {out / 'drift.png'}", file=sys.stderr)


if __name__ == "__main__":
    main()
