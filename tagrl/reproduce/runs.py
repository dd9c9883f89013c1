"""One training run or evaluation of an experiment: `tagrl train` in a fresh process (so that
each run's peak RSS is its own), its curve from metrics.jsonl, and evaluations with the hidden
true target and confidence intervals."""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tagrl.config import load_config
from tagrl.evaluate import evaluate_with_intervals
from tagrl.resources import planned_memory
from tagrl.rl.checkpoint import load_verified

Say = Callable[[str], None]


@dataclass(frozen=True)
class Run:
    """One training run of an experiment."""

    method: str  # "TAGRL" | "OC-MAPPO"
    config: str  # YAML file
    overrides: tuple[str, ...]  # section.key=value, besides seed, budget and out_dir
    seed: int
    budget_s: float
    cell: tuple[tuple[str, Any], ...] = ()  # the experiment's coordinates (E, t_max, N, ...)

    @property
    def name(self) -> str:
        coords = "-".join(f"{k}{v}" for k, v in self.cell)
        return f"{self.method.lower()}-{coords + '-' if coords else ''}seed{self.seed}"

    def settings(self, out_dir: Path) -> list[str]:
        """The `--set` overrides of its `tagrl train`: it stops at the budget only."""
        return [*self.overrides, f"train.seed={self.seed}",
                f"train.time_budget_s={self.budget_s}", "train.total_env_steps=1000000000000",
                "train.log_every_s=1000000", f"run.out_dir={out_dir}"]


def train(run: Run, root: Path, memory_limit: int, say: Say, index: str,
          command: tuple[str, ...]) -> dict[str, Any]:
    """`command` (`tagrl train` as a command line) for `run` under root/runs/<name>; a run whose
    planned buffer and minibatch bytes exceed `memory_limit` is not started and comes back as
    out of memory."""
    out = root / "runs" / run.name
    cfg = load_config(run.config, run.settings(out))
    planned = planned_memory(cfg)["total_bytes"]
    base = {"run": run, "planned_bytes": planned, "out_dir": out}
    if planned > memory_limit:
        say(f"{index} {run.name}: out of memory: plans {planned / 2**20:,.0f} MiB, "
            f"{memory_limit / 2**20:,.0f} MiB available; not started")
        return {**base, "status": "out_of_memory"}
    if (out / "checkpoint.pt").is_file() and (out / "summary.json").is_file():
        say(f"{index} {run.name}: done before, reusing {out}")
        summary = json.loads((out / "summary.json").read_text())
    else:
        say(f"{index} {run.name}: training for {run.budget_s:g} s ...")
        out.parent.mkdir(parents=True, exist_ok=True)
        if out.exists():  # an interrupted earlier attempt
            shutil.rmtree(out)
        argv = [*command, "--config", run.config]
        for kv in run.settings(out):
            argv += ["--set", kv]
        t0 = time.perf_counter()
        proc = subprocess.run(argv, capture_output=True, text=True)
        if proc.returncode != 0:
            tail = proc.stderr.strip().splitlines()[-1:] or ["(no output)"]
            raise RuntimeError(f"{run.name}: tagrl train exited {proc.returncode}: {tail[0]}")
        summary = json.loads(proc.stdout.strip().splitlines()[-1])
        (out / "summary.json").write_text(json.dumps(summary, indent=1))
        say(f"{index} {run.name}: {summary['env_steps']:,} env-steps, best return "
            f"{summary['best_return']:.3f}, peak RSS {summary['peak_rss_bytes'] / 2**20:,.0f} "
            f"MiB, {time.perf_counter() - t0:.0f} s")
    curve = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    return {**base, "status": "ok", "summary": summary, "curve": curve}


def curve_rows(result: dict[str, Any], experiment: str) -> list[dict[str, Any]]:
    """CSV rows: every point of a run's curve, with the run's coordinates."""
    run: Run = result["run"]
    coords = dict(run.cell)
    return [{"experiment": experiment, "method": run.method, "seed": run.seed, **coords,
             "update": r["update"], "wall_s": r["wall_s"], "env_steps": r["env_steps"],
             "return": r["return"], "found_probability": r["found_probability"]}
            for r in result.get("curve", [])]


def evaluate_run(result: dict[str, Any], episodes: int) -> dict[str, Any] | None:
    """`evaluate_with_intervals` of a finished run's final checkpoint."""
    if result["status"] != "ok":
        return None
    config, state = load_verified(result["out_dir"] / "checkpoint.pt")
    return {**evaluate_with_intervals(config, "model", episodes, state),
            "policy": result["run"].method}


def fmt_ci(ci: tuple[float, float, float] | None, digits: int = 3) -> str:
    if ci is None:
        return "-"
    est, lo, hi = ci
    return f"{est:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"
