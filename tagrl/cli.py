"""`tagrl` command line.

    tagrl train --config PATH [--set section.key=value ...] [--backend inline] [--resume]
    tagrl eval  (--checkpoint PATH | --config PATH) [--policy model|random|sweep]
                [--episodes N] [--num-envs E] [--greedy] [--set section.key=value ...]

Errors in the configuration or arguments exit with code 2 and one line naming the key, before
anything is written. Results are one JSON line on stdout; progress goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from tagrl.config import ConfigError, config_from_dict, load_config
from tagrl.rl.checkpoint import CheckpointError

BACKENDS = ("inline",)


def _train(args: argparse.Namespace) -> int:
    from tagrl.train import LocalTrainer

    cfg = load_config(args.config, args.set)
    if args.backend not in BACKENDS:
        raise ConfigError(f"--backend: must be one of {', '.join(BACKENDS)}, got {args.backend!r}")
    summary = LocalTrainer(cfg, resume=args.resume).run()
    print(json.dumps(summary), flush=True)
    return 0


def _eval(args: argparse.Namespace) -> int:
    from tagrl.baselines import RandomPolicy, SweepPolicy
    from tagrl.env import SearchVecEnv
    from tagrl.evaluate import evaluate
    from tagrl.rl.checkpoint import load_checkpoint, restore_model
    from tagrl.rl.rollout import ModelPolicy

    if (args.checkpoint is None) == (args.config is None):
        raise ConfigError("eval: give exactly one of --checkpoint and --config")
    if args.episodes < 1 or args.num_envs < 1:
        raise ConfigError("--episodes and --num-envs: must be >= 1")
    policy_name = args.policy or ("model" if args.checkpoint else "sweep")
    if policy_name == "model" and args.checkpoint is None:
        raise ConfigError("--policy model: needs --checkpoint")
    if args.checkpoint is not None:
        cfg, state = load_checkpoint(args.checkpoint)
        cfg = config_from_dict(cfg.to_dict(), args.set)
    else:
        cfg, state = load_config(args.config, args.set), None
    env_cfg = cfg.env
    if policy_name == "model":
        policy = ModelPolicy(restore_model(cfg, state), seed=env_cfg.seed, greedy=args.greedy)
    elif policy_name == "random":
        policy = RandomPolicy(env_cfg, args.num_envs, seed=env_cfg.seed)
    else:
        policy = SweepPolicy(env_cfg, args.num_envs)
    env = SearchVecEnv(env_cfg, num_envs=args.num_envs)
    t0 = time.perf_counter()
    summary = evaluate(env, policy, args.episodes)
    print(json.dumps({"policy": policy_name, **summary,
                      "wall_s": round(time.perf_counter() - t0, 3)}), flush=True)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tagrl", description="MAPPO + TAGRL multi-UAV search")
    sub = parser.add_subparsers(dest="command", required=True)

    def overrides(p: argparse.ArgumentParser) -> None:
        p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                       help="override a config value (repeatable)")

    train = sub.add_parser("train", help="train MAPPO with the TAGRL schedule")
    train.add_argument("--config", required=True, help="YAML config file")
    overrides(train)
    train.add_argument("--backend", default="inline", help="inline: one process, no Ray")
    train.add_argument("--resume", action="store_true",
                       help="continue the run in run.out_dir from its checkpoint")
    train.set_defaults(func=_train)

    ev = sub.add_parser("eval", help="evaluate a checkpoint or a baseline policy")
    ev.add_argument("--checkpoint", help="checkpoint.pt of a run (its config is used)")
    ev.add_argument("--config", help="YAML config, for baseline policies without a checkpoint")
    ev.add_argument("--policy", choices=["model", "random", "sweep"],
                    help="default: model with --checkpoint, sweep with --config")
    ev.add_argument("--episodes", type=int, default=256)
    ev.add_argument("--num-envs", type=int, default=64)
    ev.add_argument("--greedy", action="store_true", help="argmax / mean actions")
    overrides(ev)
    ev.set_defaults(func=_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, CheckpointError) as exc:
        print(f"tagrl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tagrl: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
