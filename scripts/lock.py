"""requirements.lock's two checks and the runtime env derived from it (scripts/lock.sh).

  python scripts/lock.py check                  the running venv holds exactly the locked set
  python scripts/lock.py runtime-env            deploy/ lists the lock's pins of tagrl's runtime
  python scripts/lock.py runtime-env --write    ... and rewrite them where they are not

The runtime set is the closure of `tagrl`'s own requirements (no extras) over the installed
distributions' metadata: what a cluster node needs to run the job, without the test tools.
"""

from __future__ import annotations

import argparse
import re
import sys
import sysconfig
from importlib import metadata
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

REPO = Path(__file__).resolve().parents[1]
LOCK = REPO / "requirements.lock"
RUNTIME_ENV = REPO / "deploy" / "runtime-env.yaml"
RAYJOB = REPO / "deploy" / "kuberay" / "rayjob.yaml"
BEGIN, END = "# begin: the lock's runtime pins (make lock)", "# end: the lock's runtime pins"
TORCH_INDEX = "https://download.pytorch.org/whl/cpu"  # torch==X+cpu's home off these machines


def locked(path: Path = LOCK) -> dict[str, str]:
    """{canonical name: version} of every `name==version` line of a pip-compile output."""
    pins = {}
    for line in path.read_text().splitlines():
        m = re.match(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==(\S+)", line)
        if m:
            pins[canonicalize_name(m.group(1))] = m.group(2)
    return pins


def installed() -> dict[str, str]:
    """The distributions of this interpreter's site-packages (not those on sys.path beside
    them, such as the ones `import ray` puts there from ray/thirdparty_files)."""
    site = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
    return {canonicalize_name(d.metadata["Name"]): d.version
            for d in metadata.distributions(path=sorted(site))}


def lock_drift(lock: dict[str, str], have: dict[str, str]) -> list[str]:
    """One line per difference between the locked and the installed set (tagrl excluded)."""
    have = {k: v for k, v in have.items() if k != "tagrl"}
    out = [f"missing {n}=={v}" for n, v in sorted(lock.items()) if n not in have]
    # versions compare as versions: pip-compile writes unidecode's 0.04.21 as 0.4.21
    out += [f"{n}: installed {have[n]}, locked {v}" for n, v in sorted(lock.items())
            if n in have and Version(have[n]) != Version(v)]
    out += [f"not in the lock: {n}=={v}" for n, v in sorted(have.items()) if n not in lock]
    return out


def runtime_closure(root: str = "tagrl") -> set[str]:
    """Canonical names of `root` and everything its requirements (with their extras) pull in,
    markers evaluated for this interpreter, read from the installed metadata."""
    seen: set[str] = set()
    todo: list[tuple[str, frozenset[str]]] = [(root, frozenset())]
    done: set[tuple[str, frozenset[str]]] = set()
    while todo:
        name, extras = todo.pop()
        if (name, extras) in done:
            continue
        done.add((name, extras))
        seen.add(name)
        for text in metadata.requires(name) or []:
            req = Requirement(text)
            wanted = any(req.marker is None or req.marker.evaluate(
                {**default_environment(), "extra": e}) for e in (extras or {""}))
            if wanted:
                todo.append((canonicalize_name(req.name), frozenset(req.extras)))
    return seen - {canonicalize_name(root)}


def runtime_pins(lock: dict[str, str]) -> list[str]:
    names = runtime_closure()
    missing = sorted(names - set(lock))
    if missing:
        raise SystemExit(f"lock: the runtime needs {missing}, which requirements.lock lacks")
    return [f"{n}=={lock[n]}" for n in sorted(names)]


def runtime_env_yaml(pins: list[str], indent: str = "") -> str:
    lines = ["pip:", "  packages:", f"    {BEGIN}", *(f"    - {p}" for p in pins),
             f"    {END}", "  pip_install_options: [--extra-index-url, " + TORCH_INDEX + "]"]
    return "".join(f"{indent}{x}\n" for x in lines)


def rendered(pins: list[str]) -> dict[Path, str]:
    """What deploy/runtime-env.yaml and rayjob.yaml should hold for these pins."""
    head = ("# The runtime env of a tagrl job (`ray job submit --runtime-env "
            "deploy/runtime-env.yaml`):\n# the pins of requirements.lock that tagrl needs at "
            "run time. Generated: `make lock`.\n")
    job = RAYJOB.read_text()
    start, stop = job.index(BEGIN), job.index(END)
    line0 = job.rindex("\n", 0, job.rindex("pip:", 0, start)) + 1
    indent = job[line0:job.index("pip:", line0)]
    block_end = job.index("\n", job.index("pip_install_options", stop)) + 1
    job = job[:line0] + runtime_env_yaml(pins, indent) + job[block_end:]
    return {RUNTIME_ENV: head + runtime_env_yaml(pins), RAYJOB: job}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("check", help="the running venv holds exactly the locked set")
    rt = sub.add_parser("runtime-env", help="deploy/'s pins of the runtime set")
    rt.add_argument("--write", action="store_true", help="rewrite the files that differ")
    args = p.parse_args(argv)
    lock = locked()
    if args.cmd == "check":
        drift = lock_drift(lock, installed())
        for line in drift:
            print(f"lock: {line}", file=sys.stderr)
        return 1 if drift else 0
    wanted = rendered(runtime_pins(lock))
    stale = [path for path, text in wanted.items()
             if not path.exists() or path.read_text() != text]
    if args.write:
        for path in stale:
            path.write_text(wanted[path])
        return 0
    for path in stale:
        print(f"lock: {path.relative_to(REPO)} is not the lock's runtime set: run `make lock`",
              file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
