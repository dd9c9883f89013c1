"""The installed `tagrl` command (`python -m services.cli` is the same command): the library's
commands (`tagrl.cli`: eval, reproduce, plan, mission) and the service's own.

    tagrl train --config PATH [--set section.key=value ...] [--backend inline|ray]
                [--resume | --auto-resume]
    tagrl serve --checkpoint-dir RUN_DIR [--address 127.0.0.1:50051] [--tls-cert F --tls-key F
                --token-file F] [--max-concurrent-rpcs N] [--max-message-mb M]

`train` goes through `services.run` (the one run assembly, for every backend); `serve` runs the
gRPC server. Errors and outputs as in `tagrl.cli`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

# gRPC's C core writes log lines of its own to stderr (a failed bind, say); the command
# reports every failure as one line of its own instead. GRPC_VERBOSITY set by you wins.
os.environ.setdefault("GRPC_VERBOSITY", "NONE")

from tagrl import cli
from tagrl.config import ConfigError, load_config
from tagrl.plan import BACKENDS


def _train(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, args.set)
    # imported when a run starts (torch, Ray): a bad config and the other commands stay light
    from services.run import train
    from tagrl.rl.checkpoint import CheckpointStore

    resume = args.resume or (args.auto_resume and CheckpointStore(cfg.run.out_dir).exists())

    summary = train(cfg, args.backend, resume)
    print(json.dumps(summary), flush=True)
    return 0


def add_train(sub: argparse._SubParsersAction, common: list[argparse.ArgumentParser]) -> None:
    train = sub.add_parser("train", help="train MAPPO with the TAGRL schedule", parents=common)
    train.add_argument("--config", required=True, help="YAML config file")
    cli.overrides(train)
    train.add_argument("--backend", default="inline", choices=BACKENDS,
                       help="inline: one process, no Ray; ray: rollout actors on a Ray "
                       "cluster (RAY_ADDRESS, the job's cluster, or one started here)")
    again = train.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue the run in run.out_dir from its newest good checkpoint")
    again.add_argument("--auto-resume", action="store_true",
                       help="resume if run.out_dir holds a checkpoint, else start (for jobs "
                       "that are retried or submitted again after a failure)")
    train.set_defaults(func=_train)


def _serve(args: argparse.Namespace) -> int:
    from services.rpc.server import run_dir_of, serve_forever
    from tagrl.config import ServeConfig, build_section

    serve = build_section(ServeConfig, {
        "address": args.address, "tls_cert": args.tls_cert, "tls_key": args.tls_key,
        "token_file": args.token_file, "max_concurrent_rpcs": args.max_concurrent_rpcs,
        "max_message_mb": args.max_message_mb,
        "max_act_batch": args.max_act_batch, "max_missions": args.max_missions,
        "max_missions_per_client": args.max_missions_per_client,
        "mission_idle_s": args.mission_idle_s}, "serve")
    run_dir = run_dir_of(args.checkpoint_dir)
    if not run_dir.is_dir():
        raise ConfigError(f"--checkpoint-dir: {args.checkpoint_dir} is not a directory")
    return serve_forever(run_dir, serve)


def add_serve(sub: argparse._SubParsersAction, common: list[argparse.ArgumentParser]) -> None:
    serve = sub.add_parser("serve", help="serve a run's checkpoints and policy over gRPC",
                           parents=common)
    serve.add_argument("--checkpoint-dir", required=True, metavar="RUN_DIR",
                       help="a training run's run.out_dir (or its checkpoints/)")
    serve.add_argument("--address", default="127.0.0.1:50051",
                       help="host:port (port 0: a free one); not loopback needs TLS and a token")
    serve.add_argument("--tls-cert", default="", help="PEM certificate chain")
    serve.add_argument("--tls-key", default="", help="PEM private key")
    serve.add_argument("--token-file", default="", help="file with the bearer token")
    serve.add_argument("--max-concurrent-rpcs", type=int, default=32)
    serve.add_argument("--max-message-mb", type=int, default=64)
    serve.add_argument("--max-act-batch", type=int, default=0,
                       help="largest Act batch (0: sized to this machine's memory)")
    serve.add_argument("--max-missions", type=int, default=64,
                       help="MissionService sessions open at once")
    serve.add_argument("--max-missions-per-client", type=int, default=8,
                       help="... of them per client address")
    serve.add_argument("--mission-idle-s", type=float, default=600.0,
                       help="a session with no call for this long is dropped")
    serve.set_defaults(func=_serve)


def main(argv: list[str] | None = None) -> int:
    """The installed command: the library's commands and train, serve."""
    return cli.main(argv, commands=(add_train, add_serve))


if __name__ == "__main__":
    sys.exit(main())
