"""What several test modules share: tiny configs, `--set` argument lists, output parsers, maps
with mass on edges and corners, and a checkpoint that would run code (fixtures: conftest.py)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from services.processes import process_tree
from tagrl.cluster import GCS_PORT_WAIT
from tagrl.config import Config, load_config
from tagrl.rl.checkpoint import CheckpointStore, load_checkpoint

T = TypeVar("T")
REPO = Path(__file__).resolve().parents[1]
# The local Ray instance of the Ray test modules: two CPUs, the dashboard (Ray's state API).
LOCAL_RAY = {"num_cpus": 2, "include_dashboard": True, "logging_level": "WARNING"}


def _descendants() -> set[int]:
    """PIDs this process started, directly or not (what a failed Ray node start leaves)."""
    return set(process_tree(os.getpid())[1:])


def _twice(start: Callable[[], T], what: str) -> T:
    """`start()` of a Ray node, tried once more if one of Ray's fixed startup waits ran out (on
    a loaded CI machine a new head's GCS once wrote no log within its 30 s, failing a whole
    module, and a raylet missed its 30 s to register): the failure is reported with the load
    and the session's logs, and the failed try's processes are ended by PID."""
    import signal
    import warnings

    import ray

    os.environ.setdefault(*GCS_PORT_WAIT)
    before = _descendants()
    try:
        return start()
    except Exception as error:
        if "timed out" not in str(error).lower():
            raise
        session = Path("/tmp/ray/session_latest/logs")
        logs = sorted(p.name for p in session.iterdir()) if session.is_dir() else []
        warnings.warn(f"{what} failed ({error}); load {os.getloadavg()}, {session}: {logs}; "
                      "trying once more", stacklevel=3)
        for pid in _descendants() - before:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        ray.shutdown()
        return start()


def start_cluster(head: dict, workers: int = 0, **worker_args) -> tuple[Any, list[Any]]:
    """A `ray.cluster_utils.Cluster` with a head (`head`: its node arguments) and `workers`
    worker nodes of `worker_args`, each node start tried twice (`_twice`)."""
    from ray.cluster_utils import Cluster

    cluster = _twice(lambda: Cluster(initialize_head=True, head_node_args=head), "head node")
    nodes = [_twice(lambda: cluster.add_node(**worker_args), "worker node")
             for _ in range(workers)]
    return cluster, nodes


def start_ray(**options) -> None:
    """ray.init(**options) for a new local instance, tried twice (`_twice`)."""
    import ray

    _twice(lambda: ray.init(**options), "ray.init")


# An 8 x 8 world, a 10-step episode, 8 envs in 2 groups and tiny networks: a run of a few
# updates takes a second. Files add their own keys after these (a later key wins).
TINY = ["env.height=8", "env.width=8", "env.max_steps=10", "env.sensor_radius=2",
        "tagrl.num_envs=8", "tagrl.num_groups=2", "ppo.hidden=16", "ppo.conv_channels=[4]",
        "train.torch_threads=1", "train.time_budget_s=0"]


def ray_plan(config: Config) -> Any:
    """The run's plan of `config` on the connected Ray (`services.plan`)."""
    from services.plan import Cluster, plan_run

    return plan_run(config, "ray", Cluster.of_ray())


def tiny(*extra: str) -> list[str]:
    """TINY with `extra` overrides after it."""
    return [*TINY, *extra]


def tiny_config(out_dir: Path, *overrides: str) -> Config:
    """configs/smoke.yaml with `overrides` (a file's tiny() list first) and run.out_dir."""
    return load_config(REPO / "configs" / "smoke.yaml", [*overrides, f"run.out_dir={out_dir}"])


def cli_sets(*pairs: str) -> list[str]:
    """`--set K=V` for each pair."""
    return [a for kv in pairs for a in ("--set", kv)]


def tagrl_cli(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """The installed `tagrl` command (`python -m services.cli`), run from the repository."""
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=timeout)


def tagrl_main(capsys: Any, *args: str) -> subprocess.CompletedProcess:
    """`tagrl` in this process (`services.cli.main`, the command's own entry point) with
    `tagrl_cli`'s result: its exit status and what it printed (`capsys` captures it). For
    exit statuses and messages: no new interpreter, whose imports cost seconds a call."""
    from services import cli

    capsys.readouterr()  # what the test printed before
    try:
        code = cli.main(list(args))
    except SystemExit as exc:  # argparse's usage errors
        code = exc.code
    out = capsys.readouterr()
    return subprocess.CompletedProcess(["tagrl", *args], code, out.out, out.err)


def last_json(text: str) -> dict:
    """The last JSON line of a command's stdout (its result)."""
    return json.loads([x for x in text.splitlines() if x.startswith("{")][-1])


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


def strip_timing(lines: list[str]) -> list[dict]:
    """metrics.jsonl records without their wall-clock fields (equal runs differ only there)."""
    return [{k: v for k, v in json.loads(x).items() if "wall" not in k and "per_s" not in k}
            for x in lines]


# Data-parallel learners against one (float32 sums in another order): 4e-8 measured after
# six updates of the tiny model.
WEIGHT_ATOL = 1e-6


def checkpoint_weights(run: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(run / "checkpoint.pt")[1]["model"]


def assert_same_run(a: Path, b: Path) -> None:
    """Two runs' checkpointed weights within WEIGHT_ATOL, their metrics.jsonl equal but for
    wall-clock fields and float rounding."""
    import pytest

    wa, wb = checkpoint_weights(a), checkpoint_weights(b)
    for k, v in wa.items():
        torch.testing.assert_close(wb[k], v, rtol=0, atol=WEIGHT_ATOL)
    la = strip_timing((a / "metrics.jsonl").read_text().splitlines())
    lb = strip_timing((b / "metrics.jsonl").read_text().splitlines())
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        assert x.keys() == y.keys()
        for k, v in x.items():
            assert y[k] == (pytest.approx(v, rel=1e-4, abs=1e-6) if isinstance(v, float)
                            else v), k


def free_ports(n: int) -> list[int]:
    """n distinct TCP ports on 127.0.0.1 that were free a moment ago (held open together:
    one at a time, the kernel may hand out a port it just gave, and two of a process's
    components on one port is Ray's "used by other components")."""
    with contextlib.ExitStack() as held:
        socks = [held.enter_context(socket.socket()) for _ in range(n)]
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    return free_ports(1)[0]


def quiet():
    return open(os.devnull, "w")


def random_maps(h: int, w: int, e: int = 3, seed: int = 0) -> np.ndarray:
    """E maps: random values plus extra mass in the four corners and on every edge."""
    rng = np.random.default_rng(seed)
    tpm = rng.random((e, h, w)).astype(np.float32) * 0.1
    tpm[:, 0, 0] = tpm[:, -1, -1] = tpm[:, 0, -1] = tpm[:, -1, 0] = 0.9
    tpm[:, 0, :] += 0.05
    tpm[:, :, -1] += 0.05
    return np.clip(tpm, 0.0, 1.0)


def rewrite_sidecar(path: Path) -> None:
    """Make `path`'s sidecar describe the file as it is now (an attacker who can write the
    directory can do this too)."""
    sidecar = path.with_suffix(".json")
    meta = json.loads(sidecar.read_text())
    data = path.read_bytes()
    meta.update(size_bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    sidecar.write_text(json.dumps(meta))


class RunsCode:
    """Unpickling this runs a shell command (what an attacker's checkpoint would do)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def plant_malicious(run: Path, marker: Path, update: int = 9) -> Path:
    """A torch.save file that would run code, as the run's newest checkpoint with a sidecar
    whose size and hash match it, and as checkpoint.pt."""
    good = CheckpointStore(run).latest()
    evil = run / "checkpoints" / f"update-{update:08d}.pt"
    torch.save({"format_version": 2, "config": good.config_json, "model": RunsCode(marker)},
               evil)
    sidecar = json.loads(good.path.with_suffix(".json").read_text())
    evil.with_suffix(".json").write_text(json.dumps({**sidecar, "id": evil.stem,
                                                     "update": update}))
    rewrite_sidecar(evil)
    (run / "checkpoint.pt").unlink()
    os.link(evil, run / "checkpoint.pt")
    return evil
