"""`tagrl` command line (the library's part: train and eval).

    tagrl train --config PATH [--set section.key=value ...] [--backend inline|ray]
                [--resume | --auto-resume]
    tagrl eval  (--checkpoint PATH | --config PATH) [--policy model|random|sweep|greedy]
                [--episodes N] [--num-envs E] [--greedy] [--set section.key=value ...]

Errors in the configuration or arguments exit with code 2 and one line naming the key, before
anything is written. Results are one JSON line on stdout; progress goes to stderr.

Backends are injected by the caller (`main(argv, backends)`): this module knows only the
inline one; `services.cli` (the installed `tagrl` command) adds Ray, so the library never
imports the service layer. A backend is a function (config, resume) -> JSON summary that runs
`tagrl.train.Trainer` with its collector.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any

from tagrl.config import Config, ConfigError, config_from_dict, load_config
from tagrl.errors import RunError
from tagrl.rl.checkpoint import CheckpointError, CheckpointStore

TrainFn = Callable[[Config, bool], dict[str, Any]]
# Backend name -> a function that imports and returns its TrainFn (imports deferred to use).
Backends = Mapping[str, Callable[[], TrainFn]]


def _inline() -> TrainFn:
    from tagrl.train import Trainer

    return lambda config, resume: Trainer(config, resume=resume).run()


INLINE_ONLY: Backends = {"inline": _inline}


def _train(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, args.set)
    resume = args.resume or (args.auto_resume and CheckpointStore(cfg.run.out_dir).exists())
    summary = args.backends[args.backend]()(cfg, resume)
    print(json.dumps(summary), flush=True)
    return 0


def _eval(args: argparse.Namespace) -> int:
    from tagrl.baselines import BASELINES
    from tagrl.env import SearchVecEnv
    from tagrl.evaluate import evaluate, evaluate_checkpoint
    from tagrl.rl.checkpoint import load_checkpoint

    if (args.checkpoint is None) == (args.config is None):
        raise ConfigError("eval: give exactly one of --checkpoint and --config")
    if args.episodes < 1 or args.num_envs < 1:
        raise ConfigError("--episodes and --num-envs: must be >= 1")
    policy_name = args.policy or ("model" if args.checkpoint else "sweep")
    if policy_name == "model" and args.checkpoint is None:
        raise ConfigError("--policy model: needs --checkpoint")
    t0 = time.perf_counter()
    if policy_name == "model":
        summary = evaluate_checkpoint(args.checkpoint, args.episodes, args.num_envs,
                                      greedy=args.greedy, overrides=args.set)
    else:  # a baseline on the scenario of a checkpoint or a config
        cfg = (config_from_dict(load_checkpoint(args.checkpoint)[0].to_dict(), args.set)
               if args.checkpoint is not None else load_config(args.config, args.set))
        policy = BASELINES[policy_name](cfg.env, args.num_envs)
        summary = evaluate(SearchVecEnv(cfg.env, num_envs=args.num_envs), policy, args.episodes)
    print(json.dumps({"policy": policy_name, **summary,
                      "wall_s": round(time.perf_counter() - t0, 3)}), flush=True)
    return 0


# Adds a caller's subcommands (the service's `serve`) to the parser's subparsers.
Commands = Callable[[Any], None]


def build_parser(backends: Backends = INLINE_ONLY,
                 commands: Commands | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tagrl", description="MAPPO + TAGRL multi-UAV search")
    sub = parser.add_subparsers(dest="command", required=True)

    def overrides(p: argparse.ArgumentParser) -> None:
        p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                       help="override a config value (repeatable)")

    train = sub.add_parser("train", help="train MAPPO with the TAGRL schedule")
    train.add_argument("--config", required=True, help="YAML config file")
    overrides(train)
    train.add_argument("--backend", default="inline", choices=sorted(backends),
                       help="inline: one process, no Ray; ray: rollout actors on a Ray "
                       "cluster (RAY_ADDRESS, the job's cluster, or one started here)")
    again = train.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run in run.out_dir from its newest good checkpoint")
    again.add_argument("--auto-resume", action="store_true",
                       help="resume if run.out_dir holds a checkpoint, else start (for jobs "
                       "that are retried or submitted again after a failure)")
    train.set_defaults(func=_train, backends=backends)

    ev = sub.add_parser("eval", help="evaluate a checkpoint or a baseline policy")
    ev.add_argument("--checkpoint", help="checkpoint.pt of a run (its config is used)")
    ev.add_argument("--config", help="YAML config, for baseline policies without a checkpoint")
    ev.add_argument("--policy", choices=["model", "random", "sweep", "greedy"],
                    help="default: model with --checkpoint, sweep with --config")
    ev.add_argument("--episodes", type=int, default=256)
    ev.add_argument("--num-envs", type=int, default=64)
    ev.add_argument("--greedy", action="store_true", help="argmax / mean actions")
    overrides(ev)
    ev.set_defaults(func=_eval)
    if commands is not None:
        commands(sub)
    return parser


def main(argv: list[str] | None = None, backends: Backends = INLINE_ONLY,
         commands: Commands | None = None) -> int:
    args = build_parser(backends, commands).parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, CheckpointError) as exc:
        print(f"tagrl: error: {exc}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"tagrl: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("tagrl: interrupted", file=sys.stderr)
        return 130
