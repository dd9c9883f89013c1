"""Running an experiment's independent runs: one after another here, or as Ray tasks.

    run_all(runs, job, ray_cpus=None)          # sequential: each run in turn, in this process
    run_all(runs, job, ray_cpus=1.0)           # Ray: every run a task with that many CPUs

Either way a run is `runs.execute` (train, score held-out, evaluate) and its result is written
into the one output folder by this process (`runs.finish`), so a task on another node sends its
result back rather than leaving it on that node's disk. Runs with a result.json are not run
again: an interrupted experiment resumes where it stopped. A run that fails ends the
experiment with its error once the runs in flight have finished and been written.
"""

from __future__ import annotations

import os

from tagrl.errors import RunError
from tagrl.log import say
from tagrl.reproduce.runs import (ExperimentRun, Finished, Job, attach, execute, finish,
                                  finished)


def run_all(runs: list[ExperimentRun], job: Job, ray_cpus: float | None = None) -> list[Finished]:
    """The results of `runs`, in their order."""
    results: dict[int, Finished] = {}
    todo = []
    for i, run in enumerate(runs):
        done = finished(run, job)
        if done is not None:
            say(f"{_index(job, i, runs)} {run.name}: done before, reusing its result.json")
            results[i] = attach(run, job, done)
        else:
            todo.append(i)
    if ray_cpus is None:
        for i in todo:
            results[i] = finish(runs[i], job, execute(runs[i], job, _index(job, i, runs)))
    else:
        _on_ray(runs, todo, job, ray_cpus, results)
    return [results[i] for i in range(len(runs))]


def _index(job: Job, i: int, runs: list[ExperimentRun]) -> str:
    return f"[{job.experiment} {i + 1}/{len(runs)}]"


def _on_ray(runs: list[ExperimentRun], todo: list[int], job: Job, cpus: float,
            results: dict[int, Finished]) -> None:
    import ray

    task = ray.remote(execute).options(num_cpus=cpus, max_retries=0)
    pending = {task.remote(runs[i], job, _index(job, i, runs)): i for i in todo}
    if pending:
        say(f"[{job.experiment}] {len(pending)} runs as Ray tasks ({cpus:g} CPUs each, "
            f"{ray.cluster_resources().get('CPU', 0):g} in the cluster)")
    error: BaseException | None = None
    while pending:
        [ref], _ = ray.wait(list(pending), num_returns=1)
        i = pending.pop(ref)
        try:
            results[i] = finish(runs[i], job, ray.get(ref))
        except ray.exceptions.RayTaskError as exc:
            cause = exc.cause if isinstance(exc.cause, RunError) else RunError(
                f"{runs[i].name}: {exc.cause!r}")
            error = error or cause
    if error is not None:
        raise error


def connect(address: str) -> bool:
    """Join Ray for `--ray [ADDRESS]` ("auto": RAY_ADDRESS, a cluster `ray start` runs here,
    else a local instance); True if this started one."""
    from tagrl.cluster import connect_ray

    if address != "auto":
        os.environ["RAY_ADDRESS"] = address
    return connect_ray()
