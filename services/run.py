"""One run, assembled from its config: every entry point trains through `train`.

    train(config, backend, resume) -> the JSON summary

`tagrl train` (both backends), `python -m services.train_job` (what `ray job submit` runs),
the learner actor and each run of `tagrl reproduce` come here, so a run has the same parts
whichever way it was started:

- the trainer (`tagrl.train.Trainer`) with its backend's collector: `InlineCollector` in this
  process, or `RayCollector`'s rollout actors, with the learner's side (`RayLearner`) here
  (the driver) or, with `ray.learner_num_gpus`, in a `LearnerActor` that holds the GPUs;
- the observers the config asks for: the metrics (`run.metrics_port` inline: prometheus_client
  serving them; on Ray always, through Ray's metrics agents), the checkpoint server
  (`serve.address`, or a loopback port for the evaluation actor) beside the run directory,
  and the evaluation actor (`ray.eval_every_updates`);
- Ray itself: the cluster of RAY_ADDRESS or of a submitted job, one that `ray start` runs on
  this machine, or else a local instance started for the run and shut down after it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from services.metrics import Metrics, MetricsObserver, PrometheusSink, exporter_problem
from services.parts import RayLearner, checkpoint_server
from tagrl.cluster import connect_ray
from tagrl.config import Config, ConfigError
from tagrl.errors import RunError
from tagrl.log import say
from tagrl.rl.checkpoint import CheckpointError
from tagrl.rl.collector import InlineCollector
from tagrl.train import StopRequest, Trainer

BACKENDS = ("inline", "ray")


def train(config: Config, backend: str, resume: bool = False) -> dict[str, Any]:
    """Train `config` on `backend` ("inline" or "ray"); returns the JSON summary."""
    if backend == "inline":
        return _train_inline(config, resume)
    if backend == "ray":
        return _train_on_ray(config, resume)
    raise ConfigError(f"--backend: {backend!r} is not one of {', '.join(BACKENDS)}")


def _train_inline(config: Config, resume: bool) -> dict[str, Any]:
    sink = PrometheusSink() if config.run.metrics_port else None
    observers = [MetricsObserver(Metrics(sink))] if sink is not None else []
    trainer = Trainer(config, InlineCollector, resume=resume, observers=observers)
    with contextlib.ExitStack() as cleanup:
        cleanup.callback(trainer.collector.close)  # if serving fails before run()
        if sink is not None:
            where = (config.run.metrics_address, config.run.metrics_port)
            try:
                cleanup.callback(sink.serve(*where))
            except OSError as exc:
                raise ConfigError(f"run.metrics_port: cannot serve metrics on "
                                  f"{where[0]}:{where[1]} ({exc.strerror})") from None
            say(f"metrics: http://{where[0]}:{where[1]}/metrics")
        if config.serve.address:
            server = checkpoint_server(config)
            cleanup.callback(server.stop)
            say(f"checkpoint service on {server.address}")
        return trainer.run()


def _train_on_ray(config: Config, resume: bool) -> dict[str, Any]:
    import ray

    from services.learner_actor import LearnerActor

    problem = exporter_problem()  # Ray's agent would export names the dashboards never query
    if problem and config.run.metrics_port:
        raise ConfigError(f"run.metrics_port: {problem}")
    if problem:
        say(f"warning: metrics: {problem}")
    started = connect_ray(config.run.metrics_port)
    learner = None
    try:
        res = ray.cluster_resources()
        nodes = sum(1 for n in ray.nodes() if n["Alive"])
        say(f"ray: {'started a local instance' if started else 'connected to a cluster'}, "
            f"{nodes} node{'s' * (nodes != 1)}, {res.get('CPU', 0):g} CPUs, "
            f"{res.get('GPU', 0):g} GPUs")
        gpus = config.ray.learner_num_gpus
        learners = config.ray.num_learners
        if gpus * learners > res.get("GPU", 0):
            raise ConfigError(f"ray.learner_num_gpus: {gpus:g} GPUs asked for each of "
                              f"{learners} learner{'s' * (learners != 1)}, the cluster has "
                              f"{res.get('GPU', 0):g}")
        if not gpus:
            return {**RayLearner(config, resume).run(), "learner": "driver"}
        learner = LearnerActor.options(num_gpus=gpus, num_cpus=0).remote()
        return _train_in_learner_actor(learner, config, resume)
    finally:
        if learner is not None:
            ray.kill(learner)
        if started:
            ray.shutdown()


def _unwrap(call: Callable[[], Any]) -> Any:
    """`call()`, with errors that a task raised as themselves (one line, as from the driver)."""
    import ray

    try:
        return call()
    except ray.exceptions.RayTaskError as exc:
        if isinstance(exc.cause, ConfigError | CheckpointError | RunError):
            raise exc.cause from None
        raise


def _train_in_learner_actor(learner: Any, config: Config, resume: bool) -> dict[str, Any]:
    """Run the trainer in `learner` (a LearnerActor); SIGINT / SIGTERM here ask it to finish
    its update and checkpoint (a second SIGINT aborts), as they do inline."""
    import ray

    ref = learner.run.remote(config.to_dict(), resume)
    stop = StopRequest(say, on_request=lambda: learner.stop.remote())
    with stop.installed():
        while not ray.wait([ref], timeout=0.5)[0]:  # short waits: signals are handled between
            pass
    return _unwrap(lambda: ray.get(ref))
