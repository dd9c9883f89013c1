"""Generate the Python code of services/proto/tagrl/v1/tagrl.proto (grpcio-tools).

    python -m services.proto.generate           # (re)write the checked-in modules
    python -m services.proto.generate --check   # exit 1 if they differ from a fresh run

The generated modules are checked in (`import` needs no build step) and a test runs
`--check`, so they cannot drift from the .proto.
"""

from __future__ import annotations

import argparse
import filecmp
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PROTO = Path("services/proto/tagrl/v1/tagrl.proto")  # relative to REPO: the import path
OUTPUTS = ("tagrl_pb2.py", "tagrl_pb2.pyi", "tagrl_pb2_grpc.py")


def generate(out: Path) -> None:
    from grpc_tools import protoc

    args = ["protoc", f"-I{REPO}", f"--python_out={out}", f"--pyi_out={out}",
            f"--grpc_python_out={out}", str(REPO / PROTO)]
    if protoc.main(args) != 0:
        raise SystemExit("generate: protoc failed")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="compare, do not write")
    args = parser.parse_args()
    target = REPO / PROTO.parent
    with tempfile.TemporaryDirectory() as tmp:
        generate(Path(tmp))
        fresh = Path(tmp) / PROTO.parent
        if args.check:
            stale = [n for n in OUTPUTS if not (target / n).is_file()
                     or not filecmp.cmp(fresh / n, target / n, shallow=False)]
            if stale:
                print(f"generate: out of date: {', '.join(stale)}; run "
                      "python -m services.proto.generate", file=sys.stderr)
                return 1
            return 0
        for name in OUTPUTS:
            shutil.copyfile(fresh / name, target / name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
