"""`tagrl` command line: `tagrl demo --config PATH [--set section.key=value ...]`.

Errors in the configuration or arguments exit with code 2 and one line naming the key.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from tagrl.config import ConfigError, load_config


def _demo(args: argparse.Namespace) -> int:
    from tagrl.baselines import RandomPolicy, SweepPolicy
    from tagrl.env import SearchVecEnv
    from tagrl.evaluate import evaluate

    cfg = load_config(args.config, args.set)
    if args.episodes < 1 or args.num_envs < 1:
        raise ConfigError("--episodes and --num-envs: must be >= 1")
    env_cfg = cfg.env
    print(f"# scenario {env_cfg.height}x{env_cfg.width}, {env_cfg.num_uavs} UAVs, "
          f"t_max {env_cfg.max_steps}, radius {env_cfg.sensor_radius}, {env_cfg.action_mode}; "
          f"{args.episodes} episodes per policy", file=sys.stderr, flush=True)
    policies = {
        "random": RandomPolicy(env_cfg, args.num_envs, seed=env_cfg.seed),
        "sweep": SweepPolicy(env_cfg, args.num_envs),
    }
    for name, policy in policies.items():
        env = SearchVecEnv(env_cfg, num_envs=args.num_envs)
        t0 = time.perf_counter()
        summary = evaluate(env, policy, args.episodes)
        summary = {"policy": name, **summary, "wall_s": round(time.perf_counter() - t0, 3)}
        print(json.dumps(summary), flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tagrl", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the random and sweep policies on a scenario")
    demo.add_argument("--config", required=True, help="YAML config file")
    demo.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                      help="override a config value (repeatable)")
    demo.add_argument("--episodes", type=int, default=256)
    demo.add_argument("--num-envs", type=int, default=64)
    demo.set_defaults(func=_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"tagrl: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
