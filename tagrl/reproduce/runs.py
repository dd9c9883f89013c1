"""One training run or evaluation of an experiment: `tagrl train` in a fresh process (so that
each run's peak RSS is its own), its curve from metrics.jsonl, the held-out evaluation of the
checkpoints it kept along the way, and the final evaluation with intervals."""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tagrl.config import config_from_dict, load_config
from tagrl.errors import RunError
from tagrl.log import say
from tagrl.evaluate import MAX_EVAL_ENVS, evaluate, evaluate_with_intervals
from tagrl.launch import launch_train
from tagrl.reproduce.result import RunResult, read_result, write_result
from tagrl.resources import planned_memory
from tagrl.rl.checkpoint import CheckpointStore, load_verified

Say = Callable[[str], None]


@dataclass(frozen=True)
class ExperimentRun:
    """One training run of an experiment."""

    method: str  # a `methods.Method`'s name
    config: str  # YAML file
    overrides: tuple[str, ...]  # section.key=value, besides seed, budget and out_dir
    seed: int
    budget_s: float
    cell: tuple[tuple[str, Any], ...] = ()  # the experiment's coordinates (E, t_max, N, ...)
    checkpoint_every: int = 1000000  # updates; each checkpoint is scored held-out afterwards
    budget_env_steps: int = 0  # also stop at this many env-steps (warm-up not counted); 0: none

    @property
    def name(self) -> str:
        coords = "-".join(f"{k}{v}" for k, v in self.cell)
        return f"{self.method.lower()}-{coords + '-' if coords else ''}seed{self.seed}"

    def settings(self) -> list[str]:
        """The `--set` overrides of its `tagrl train` (besides its run.out_dir): it stops at
        the time budget, or at the env-step budget if it has one, whichever comes first."""
        return [*self.overrides, f"train.seed={self.seed}",
                f"train.time_budget_s={self.budget_s}",
                f"train.total_env_steps={self.budget_env_steps or 10**12}",
                "train.log_every_s=1000000", f"train.checkpoint_every={self.checkpoint_every}",
                "train.keep_checkpoints=1000000"]


@dataclass(frozen=True)
class Job:
    """What every run of one experiment shares."""

    experiment: str
    root: str  # the output folder: runs go to root/runs/<name>
    memory_limit: int  # bytes a run may plan
    heldout_episodes: int  # per kept checkpoint
    eval_episodes: int  # for the final policy
    threads: int = 0  # torch threads per run (0: the config's); --ray: its CPUs
    memory_cap: int = 0  # bytes of address space (RLIMIT_AS) per run; 0: none


def budget_words(seconds: float, env_steps: int) -> str:
    """A run's budget for its progress line: "60 s", or "60 s or 600 env-steps"."""
    return f"{seconds:g} s" + (f" or {env_steps:,} env-steps" if env_steps else "")


def execute(run: ExperimentRun, job: Job, index: str) -> RunResult:
    """Train `run` (`tagrl.launch`) under root/runs/<name>, then score its kept checkpoints
    held-out and its final policy with intervals (`finish` writes the result to
    result.json). A run whose planned buffer and minibatch bytes exceed the memory limit is
    not started and comes back as out of memory."""
    out = Path(job.root) / "runs" / run.name
    cfg = load_config(run.config, run.settings())
    planned = planned_memory(cfg)["total_bytes"]
    started = time.time()
    base = {"name": run.name, "planned_bytes": planned, "started": started,
            # what the run had: an address-space cap it ran under, else the planning limit
            "memory_bytes": job.memory_cap or job.memory_limit,
            "memory_rule": "cap (RLIMIT_AS)" if job.memory_cap else "plan vs available"}
    if planned > job.memory_limit and not job.memory_cap:
        say(f"{index} {run.name}: out of memory: plans {planned / 2**20:,.0f} MiB, "
            f"{job.memory_limit / 2**20:,.0f} MiB available; not started")
        return RunResult(**base, status="out_of_memory", oom="planned", ended=time.time())
    say(f"{index} {run.name}: training for {budget_words(run.budget_s, run.budget_env_steps)} "
        "...")
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.exists():  # an interrupted earlier attempt
        shutil.rmtree(out)
    sets = run.settings() + [f"train.torch_threads={job.threads}"] * bool(job.threads)
    done = launch_train(run.config, sets, out, memory_cap=job.memory_cap)
    if done.summary is None:
        tail = done.last_line()
        why = _out_of_memory(done.returncode, done.stderr)
        if why is None:
            raise RunError(f"{run.name}: tagrl train exited {done.returncode}: {tail}")
        say(f"{index} {run.name}: out of memory under the {job.memory_cap / 2**30:g} GiB "
            f"cap ({why}): {tail}")
        return RunResult(**base, status="out_of_memory", oom=why, error=tail,
                         ended=time.time())
    summary = done.summary
    trained = time.time()
    best = summary.best_return  # None: no episode ended within the budget
    say(f"{index} {run.name}: {summary.env_steps:,} env-steps, best return "
        f"{'none' if best is None else f'{best:.3f}'}, peak RSS "
        f"{summary.peak_rss_bytes / 2**20:,.0f} MiB, {trained - started:.0f} s; scoring "
        "its checkpoints")
    curve = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    heldout = heldout_rows(run, out, curve, job.experiment, job.heldout_episodes)
    config, state = load_verified(out / "checkpoint.pt")
    final = evaluate_with_intervals(config, "model", job.eval_episodes, state)
    return RunResult(**base, status="ok", summary=summary, curve=curve, trained=trained,
                     heldout=heldout, eval=final, ended=time.time())


def _out_of_memory(code: int, stderr: str) -> str | None:
    """Why a failed `tagrl train` ran out of memory -- its preflight refused the plan, an
    allocation failed, or the kernel killed it -- or None if it failed otherwise."""
    if code == 2 and "MiB are available" in stderr:
        return "preflight"
    if "MemoryError" in stderr or "DefaultCPUAllocator: can't allocate memory" in stderr:
        return "allocation failed"
    if code in (-9, 137):
        return "killed (SIGKILL)"
    return None


@dataclass(frozen=True)
class Finished:
    """A run with its result, as an experiment aggregates it."""

    run: ExperimentRun
    out_dir: Path
    result: RunResult

    @property
    def ok(self) -> bool:
        return self.result.ok

    def score(self, key: str = "return") -> float | None:
        """Its final policy on the held-out episodes (the eval's estimate of `key`)."""
        return self.result.eval[key][0] if self.result.eval else None

    @property
    def best(self) -> float | None:
        """Its best training return (None: out of memory, or no episode ended)."""
        return self.result.summary.best_return if self.result.summary else None


def finished(run: ExperimentRun, job: Job) -> RunResult | None:
    """The result of a run trained before (its result.json), None if it is still to run (a
    run planned out of memory is planned again: the limit may have changed)."""
    done = read_result(Path(job.root) / "runs" / run.name)
    return done if done is not None and done.ok else None


def finish(run: ExperimentRun, job: Job, result: RunResult) -> Finished:
    """Write a run's result into the output folder (also when it ran on another node) and
    return it `attach`ed."""
    write_result(Path(job.root) / "runs" / run.name, result)
    return attach(run, job, result)


def attach(run: ExperimentRun, job: Job, result: RunResult) -> Finished:
    return Finished(run, Path(job.root) / "runs" / run.name, result)


def curve_rows(done: Finished, experiment: str) -> list[dict[str, Any]]:
    """CSV rows: every point of a run's curve, with the run's coordinates."""
    run = done.run
    coords = dict(run.cell)
    return [{"experiment": experiment, "method": run.method, "seed": run.seed, **coords,
             "update": r["update"], "wall_s": r["wall_s"], "env_steps": r["env_steps"],
             "return": r["return"], "found_probability": r["found_probability"]}
            for r in done.result.curve]


def heldout_rows(run: ExperimentRun, out: Path, curve: list[dict[str, Any]], experiment: str,
                 episodes: int) -> list[dict[str, Any]]:
    """Every kept checkpoint of a finished run scored on the held-out hidden-target episodes
    (the same episodes for every method and baseline: `tagrl.evaluate`'s seed rule), with
    the wall time, updates and env-steps (warm-up counted) at which it was taken."""
    wall = {r["update"]: r["wall_s"] for r in curve}
    rows = []
    for info in CheckpointStore(out).list():
        config, state = load_verified(info.path)
        cfg = config_from_dict(config.to_dict(), ["env.true_target=true"])
        score = evaluate(cfg, "model", episodes, min(episodes, MAX_EVAL_ENVS), state)
        c = state["counters"]
        rows.append({"experiment": experiment, "method": run.method, "seed": run.seed,
                     **dict(run.cell), "update": c["updates"], "wall_s": wall.get(c["updates"]),
                     "env_steps": c["env_steps"] + c["warmup_env_steps"],
                     "return": score["mean_return"], "found_rate": score["found_rate"],
                     "expected_detections": score["expected_detections"],
                     "time_to_find": score["mean_time_to_find"], "episodes": episodes})
    return rows
