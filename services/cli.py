"""The installed `tagrl` command: the library's command line with the service's backends
(inline with a metrics exporter, and Ray).

    tagrl train --config PATH [--set section.key=value ...] [--backend inline|ray] [--resume]
    tagrl eval  (--checkpoint PATH | --config PATH) [...]

(`python -m services.cli` is the same command.)
"""

from __future__ import annotations

import sys

from tagrl import cli


def _inline() -> cli.TrainFn:
    from services.train_job import train_inline

    return train_inline


def _ray() -> cli.TrainFn:
    from services.train_job import train_on_ray

    return train_on_ray


BACKENDS: cli.Backends = {"inline": _inline, "ray": _ray}


def main(argv: list[str] | None = None) -> int:
    return cli.main(argv, BACKENDS)


if __name__ == "__main__":
    sys.exit(main())
