"""The backends as the service runs them; `python -m services.train_job` is the Ray job.

    python -m services.train_job --config PATH [--set section.key=value ...] [--resume]

is what `ray job submit ... --` runs and the same as `tagrl train --backend ray`. Every
component is built and connected here: Ray (the cluster of RAY_ADDRESS or of the submitted
job, else a local instance started for this run and shut down after it), the rollout actors
(`RayCollector`), the learner (`tagrl.train.Trainer`, the loop the inline backend runs: same
progress lines, checkpoints, resume and summary), the metrics (`services.metrics`) and, with
`ray.eval_every_updates`, the evaluation actor. `train_inline` is the inline backend with the
metrics exporter of `run.metrics_port`. The JSON summary is the last stdout line, so it ends
up last in the job's logs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import sys
from collections.abc import Callable
from typing import Any

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from services.eval_actor import EvalActor
from services.learner_actor import LearnerActor
from services.metrics import (
    Metrics,
    MetricsObserver,
    PrometheusSink,
    RaySink,
    exporter_problem,
)
from services.ray_collector import RayCollector, cpu_share
from services.rpc.server import CheckpointServer, run_serve_config
from tagrl import cli
from tagrl.config import Config, ConfigError
from tagrl.rl.checkpoint import CheckpointError
from tagrl.errors import RunError
from tagrl.train import Trainer

EVAL_STOP_TIMEOUT_S = 300.0


def connect_ray(metrics_port: int = 0) -> bool:
    """Join the cluster of RAY_ADDRESS (set for a submitted job), or one that `ray start` runs
    on this machine, or else start a local instance (its metrics agent on `metrics_port` if
    given); True if this call started one (and so the run shuts it down). Token
    authentication stays as Ray sets it (on for instances that `ray.init()` starts; on for
    `ray start` with RAY_AUTH_MODE=token or a token in ~/.ray/auth_token)."""
    if ray.is_initialized():
        return False
    if not os.environ.get("RAY_ADDRESS"):
        try:
            ray.init(address="auto", logging_level="WARNING")
            return False
        except ConnectionError:  # no cluster here: start one
            ray.init(logging_level="WARNING", _metrics_export_port=metrics_port or None)
            return True
    ray.init(logging_level="WARNING")
    return False


def _say(text: str) -> None:
    print(f"[tagrl] {text}", file=sys.stderr, flush=True)


def train_inline(config: Config, resume: bool = False) -> dict[str, Any]:
    """The inline backend, serving the metrics on run.metrics_address:run.metrics_port when
    the port is set, and the run's checkpoints on serve.address when that is set."""
    sink = PrometheusSink() if config.run.metrics_port else None
    observer = MetricsObserver(Metrics(sink)) if sink is not None else None
    trainer = Trainer(config, resume=resume, observer=observer)
    with contextlib.ExitStack() as cleanup:
        cleanup.callback(trainer.collector.close)  # if serving fails before run()
        if sink is not None:
            where = (config.run.metrics_address, config.run.metrics_port)
            try:
                cleanup.callback(sink.serve(*where))
            except OSError as exc:
                raise ConfigError(f"run.metrics_port: cannot serve metrics on "
                                  f"{where[0]}:{where[1]} ({exc.strerror})") from None
            _say(f"metrics: http://{where[0]}:{where[1]}/metrics")
        if config.serve.address:
            server = CheckpointServer(config.run.out_dir, config.serve).start()
            cleanup.callback(server.stop)
            _say(f"checkpoint service on {server.address}")
        return trainer.run()


def train_on_ray(config: Config, resume: bool = False) -> dict[str, Any]:
    """Train with the Ray backend; returns the JSON summary."""
    problem = exporter_problem()  # Ray's agent would export names the dashboards never query
    if problem and config.run.metrics_port:
        raise ConfigError(f"run.metrics_port: {problem}")
    if problem:
        _say(f"warning: metrics: {problem}")
    started = connect_ray(config.run.metrics_port)
    evaluator = learner = server = None
    serve = run_serve_config(config)
    try:
        res = ray.cluster_resources()
        nodes = sum(1 for n in ray.nodes() if n["Alive"])
        _say(f"ray: {'started a local instance' if started else 'connected to a cluster'}, "
             f"{nodes} node{'s' * (nodes != 1)}, {res.get('CPU', 0):g} CPUs, "
             f"{res.get('GPU', 0):g} GPUs")
        gpus = config.ray.learner_num_gpus
        if gpus > res.get("GPU", 0):
            raise ConfigError(f"ray.learner_num_gpus: {gpus:g} GPUs asked, the cluster has "
                              f"{res.get('GPU', 0):g}")
        if gpus:
            learner = LearnerActor.options(num_gpus=gpus, num_cpus=0).remote()
            learner_node = ray.get(learner.node_id.remote())
            address = _unwrap(lambda: ray.get(learner.serve.remote(config.to_dict())))
        else:
            trainer = Trainer(config, RayCollector, resume=resume,
                              observer=MetricsObserver(Metrics(RaySink())))
            learner_node = ray.get_runtime_context().get_node_id()
            if serve is not None:
                server = CheckpointServer(config.run.out_dir, serve).start()
            address = server.address if server else None
        if address:
            _say(f"checkpoint service on {address}")
        if config.ray.eval_every_updates:  # beside the learner: eval.jsonl goes to its disk
            cpus = cpu_share(config)
            evaluator = EvalActor.options(
                num_cpus=cpus,
                scheduling_strategy=NodeAffinitySchedulingStrategy(learner_node, soft=False),
            ).remote(address, dataclasses.asdict(serve), config.run.out_dir,
                     config.ray.eval_every_updates, config.ray.eval_episodes,
                     threads=max(1, math.floor(cpus)))
            loop = evaluator.run.remote()
        if learner is None:
            summary = {**trainer.run(), "learner": "driver"}
        else:
            summary = _train_in_learner_actor(learner, config, resume)
        if evaluator is not None:
            evaluator.stop.remote(final=True)
            summary["evaluations"] = ray.get(loop, timeout=EVAL_STOP_TIMEOUT_S)
        return summary
    finally:
        for actor in (evaluator, learner):
            if actor is not None:
                ray.kill(actor)
        if server is not None:
            server.stop()
        if started:
            ray.shutdown()


def _unwrap(call: Callable[[], Any]) -> Any:
    """`call()`, with errors that a task raised as themselves (one line, as from the driver)."""
    try:
        return call()
    except ray.exceptions.RayTaskError as exc:
        if isinstance(exc.cause, ConfigError | CheckpointError | RunError):
            raise exc.cause from None
        raise


def _train_in_learner_actor(learner: Any, config: Config, resume: bool) -> dict[str, Any]:
    """Run the trainer in `learner` (a LearnerActor); SIGINT / SIGTERM here ask it to finish
    its update and checkpoint (a second SIGINT aborts), as they do inline."""
    ref = learner.run.remote(config.to_dict(), resume)
    asked: list[int] = []

    def forward(signum: int, frame: Any) -> None:
        if asked and signum == signal.SIGINT:
            raise KeyboardInterrupt
        asked.append(signum)
        learner.stop.remote()

    old = {sig: signal.signal(sig, forward) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not ray.wait([ref], timeout=0.5)[0]:  # short waits: signals are handled between
            pass
        return _unwrap(lambda: ray.get(ref))
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    """`tagrl train --backend ray` with the arguments of this command."""
    args = sys.argv[1:] if argv is None else argv
    return cli.main(["train", "--backend", "ray", *args], {"ray": lambda: train_on_ray})


if __name__ == "__main__":
    sys.exit(main())
