"""`python -m services.train_job`: the Ray job, what `ray job submit ... --` runs.

    python -m services.train_job --config PATH [--set section.key=value ...] [--resume]

is `tagrl train --backend ray`: inside a submitted job it joins the job's cluster, elsewhere
RAY_ADDRESS's, one that `ray start` runs here, or a local instance (`services.run`, where the
run is assembled). The JSON summary is the last stdout line, so it ends up last in the job's
logs.
"""

from __future__ import annotations

import sys

from services.cli import main as tagrl_main


def main(argv: list[str] | None = None) -> int:
    """`tagrl train --backend ray` with the arguments of this command."""
    args = sys.argv[1:] if argv is None else argv
    return tagrl_main(["train", "--backend", "ray", *args])


if __name__ == "__main__":
    sys.exit(main())
