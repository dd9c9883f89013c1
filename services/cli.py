"""The installed `tagrl` command: the library's command line with the service's backends
(inline with a metrics exporter, and Ray) and the gRPC server.

    tagrl train --config PATH [--set section.key=value ...] [--backend inline|ray] [--resume]
    tagrl eval  (--checkpoint PATH | --config PATH) [...]
    tagrl serve --checkpoint-dir RUN_DIR [--address 127.0.0.1:50051] [--tls-cert F --tls-key F
                --token-file F] [--max-concurrent-rpcs N] [--max-message-mb M]

(`python -m services.cli` is the same command.)
"""

from __future__ import annotations

import argparse
import os
import sys

# gRPC's C core writes log lines of its own to stderr (a failed bind, say); the command
# reports every failure as one line of its own instead. GRPC_VERBOSITY set by you wins.
os.environ.setdefault("GRPC_VERBOSITY", "NONE")

from tagrl import cli
from tagrl.config import Config, ConfigError


def _train(config: Config, backend: str, resume: bool) -> dict:
    from services.run import train  # imported when a run starts: `tagrl eval` stays light

    return train(config, backend, resume)


def _serve(args: argparse.Namespace) -> int:
    from services.rpc.server import run_dir_of, serve_forever
    from tagrl.config import ServeConfig, build_section

    serve = build_section(ServeConfig, {
        "address": args.address, "tls_cert": args.tls_cert, "tls_key": args.tls_key,
        "token_file": args.token_file, "max_concurrent_rpcs": args.max_concurrent_rpcs,
        "max_message_mb": args.max_message_mb,
        "max_act_batch": args.max_act_batch}, "serve")
    run_dir = run_dir_of(args.checkpoint_dir)
    if not run_dir.is_dir():
        raise ConfigError(f"--checkpoint-dir: {args.checkpoint_dir} is not a directory")
    return serve_forever(run_dir, serve)


def add_commands(sub: argparse._SubParsersAction) -> None:
    serve = sub.add_parser("serve", help="serve a run's checkpoints and policy over gRPC",
                           parents=[cli.logging_options()])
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
    serve.set_defaults(func=_serve)


SERVICE = cli.Service(train=_train, backends=("inline", "ray"), commands=add_commands)


def main(argv: list[str] | None = None) -> int:
    return cli.main(argv, SERVICE)


if __name__ == "__main__":
    sys.exit(main())
