"""One run: its plan, its parts and their life cycle, for every entry point.

    with Run(config, backend, resume) as run:   # plans, then builds every part
        summary = run.train()
    train(config, backend, resume)              # the same, in one call

`tagrl train` (both backends), `python -m services.train_job` (what `ray job submit` runs), the
learner actor, the benchmarks and each run of `tagrl reproduce` (through `tagrl train`) come
here, so a run has the same parts whichever way it was started:

- Ray itself, on the Ray backend: the cluster of RAY_ADDRESS or of a submitted job, one that
  `ray start` runs on this machine, or else a local instance started for the run and shut
  down after it (`tagrl.cluster.connect_ray`);
- the plan (`tagrl.plan`): workers and their groups, CPU shares, threads, learners and
  memory, resolved once from the config and the cluster (`services.ray_cluster.probe` on
  Ray), printed as a progress line once every part passed its checks and written to
  run.out_dir/plan.json;
- the trainer (`tagrl.train.Trainer`, given the plan whole) with its backend's collector
  (one worker in this process, or `RayCollector`'s rollout actors) and, with
  `ray.num_learners` > 1, its learner group's other ranks (`RayPeers`);
- the observers: the metrics (inline with `run.metrics_port`: prometheus_client serving them;
  on Ray always, through Ray's metrics agents), the evaluation actor (`ray.eval_every_updates`)
  and the caller's own;
- the checkpoint server beside the run directory (`serve.address`, or a loopback port for the
  evaluation actor).

With `ray.learner_num_gpus` the driver plans and starts a `LearnerActor` holding the GPUs
(its threads sized by the CPUs of a node with a GPU), which builds the same parts from the
driver's plan (`Run(..., plan=...)`) and trains there.
Every part is closed in one place (`close`), by an error too, in the reverse of its start.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

from services.metrics import Metrics, MetricsObserver, PrometheusSink, RaySink, exporter_problem
from tagrl.cluster import connect_ray
from tagrl.config import Config, ConfigError, ServeConfig
from tagrl.errors import RunError
from tagrl.log import say
from tagrl.plan import BACKENDS, Cluster, Plan, plan_run
from tagrl.rl.checkpoint import CheckpointError
from tagrl.rl.models import cpu_multiplies_bf16
from tagrl.train import StopRequest, Trainer, TrainObserver, inline_collector


def train(config: Config, backend: str, resume: bool = False) -> dict[str, Any]:
    """Train `config` on `backend` ("inline" or "ray"); returns the JSON summary."""
    with Run(config, backend, resume) as run:
        return run.train()


class Run:
    """A run's parts, built on `__enter__` and closed on `__exit__`. `observers` see the
    trainer beside the run's own; `plan` and `device` are given to the learner actor by its
    driver (it then builds the learner's parts from that plan, on that device)."""

    def __init__(self, config: Config, backend: str = "inline", resume: bool = False,
                 observers: Sequence[TrainObserver] = (), *, plan: Plan | None = None,
                 device: str = "cpu"):
        if backend not in BACKENDS:
            raise ConfigError(f"--backend: {backend!r} is not one of {', '.join(BACKENDS)}")
        self.config, self.backend, self.resume = config, backend, resume
        self.device = device
        self.plan = plan
        self._observers = tuple(observers)
        self.trainer: Trainer | None = None
        self.learner_actor: Any = None  # the driver's handle of it, with learner_num_gpus
        self._closing = contextlib.ExitStack()

    # ------------------------------------------------------------------- life cycle
    def __enter__(self) -> Run:
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close every part that was started, the last started first."""
        self._closing.close()

    def _open(self) -> None:
        if self.plan is None:  # the driver plans; a learner actor is handed its driver's plan
            cluster = self._connect() if self.backend == "ray" else Cluster.this_machine()
            self.plan = plan_run(self.config, self.backend, cluster)
            if self.plan.learner_in == "actor":  # it builds the learner's parts from this plan
                self._start_learner_actor()
                return
        self._build_learner()
        say(self.plan.line())  # once every part passed its checks: errors stay one line
        if (self.config.ppo.matmul_dtype == "bfloat16" and not self.plan.learner_gpus
                and not cpu_multiplies_bf16()):
            say("warning: ppo.matmul_dtype: bfloat16 on a CPU without bf16 matrix units: torch "
                "emulates the products, slower than float32 (docs/performance.md)")

    def _connect(self) -> Cluster:
        """Join or start Ray (a local instance is shut down with the run)."""
        import ray

        from services import ray_cluster

        problem = exporter_problem()  # Ray's agent would export names the dashboards never query
        if problem and self.config.run.metrics_port:
            raise ConfigError(f"run.metrics_port: {problem}")
        if problem:
            say(f"warning: metrics: {problem}")
        started = connect_ray(self.config.run.metrics_port)
        if started:
            self._closing.callback(ray.shutdown)
        cluster = ray_cluster.probe()
        say(f"ray: {'started a local instance' if started else 'connected to a cluster'}, "
            f"{cluster.nodes} node{'s' * (cluster.nodes != 1)}, {cluster.cpus:g} CPUs, "
            f"{cluster.gpus:g} GPUs")
        return cluster

    def _start_learner_actor(self) -> None:
        """The actor that holds the learner's GPUs (`run` trains on one thread; `stop`
        arrives on the other)."""
        import ray

        actor_class = ray.remote(max_concurrency=2)(LearnerActor)
        self.learner_actor = actor_class.options(num_gpus=self.plan.learner_gpus,
                                                 num_cpus=0).remote()
        self._closing.callback(ray.kill, self.learner_actor)

    def _build_learner(self) -> None:
        """The learner's side: metrics, learner group, trainer and collector, checkpoint
        server and evaluation, each closed with the run."""
        cfg, plan, close = self.config, self.plan, self._closing
        serve = self._serve_config()
        observers: list[TrainObserver] = []
        peers = None
        evaluation = None
        if self.backend == "inline":
            make_collector: Callable[..., Any] = inline_collector
            if cfg.run.metrics_port:
                observers.append(MetricsObserver(Metrics(self._serve_metrics())))
        else:
            from services.eval_actor import Evaluation
            from services.peer_learners import RayPeers
            from services.ray_collector import RayCollector

            sink = RaySink()
            close.callback(sink.close)  # the run's gauges end with it, before Ray
            observers.append(MetricsObserver(Metrics(sink)))
            if plan.evaluation:
                evaluation = Evaluation(cfg, plan)
                observers.append(evaluation)
            if plan.learners > 1:
                peers = RayPeers(cfg, plan, self.device)
                close.callback(peers.close)
            make_collector = RayCollector
        self.trainer = Trainer(cfg, plan, make_collector=make_collector, resume=self.resume,
                               device=self.device, observers=[*observers, *self._observers],
                               peers=peers)
        close.callback(self.trainer.close)
        if serve is not None:
            from services.rpc.server import CheckpointServer

            server = CheckpointServer(cfg.run.out_dir, serve).start()
            close.callback(server.stop)
            say(f"checkpoint service on {server.address}")
            if evaluation is not None:
                close.callback(evaluation.close)
                evaluation.start(server)

    def _serve_metrics(self) -> PrometheusSink:
        """Inline: prometheus_client serving the run's metrics on run.metrics_port."""
        sink = PrometheusSink()
        where = (self.config.run.metrics_address, self.config.run.metrics_port)
        try:
            self._closing.callback(sink.serve(*where))
        except OSError as exc:
            raise ConfigError(f"run.metrics_port: cannot serve metrics on "
                              f"{where[0]}:{where[1]} ({exc.strerror})") from None
        say(f"metrics: http://{where[0]}:{where[1]}/metrics")
        return sink

    def _serve_config(self) -> ServeConfig | None:
        """The run's checkpoint server: `serve.address`, else one on a free loopback port
        when the evaluation actor needs it; None when neither."""
        if self.config.serve.address:
            return self.config.serve
        if self.plan.evaluation:
            return dataclasses.replace(self.config.serve, address="127.0.0.1:0")
        return None

    # ------------------------------------------------------------------- training
    def train(self) -> dict[str, Any]:
        """Train to the end (`Trainer.run`); returns the JSON summary."""
        if self.learner_actor is not None:
            return self._train_in_learner_actor()
        summary = self.trainer.run()
        return summary if self.backend == "inline" else {**summary,
                                                          "learner": self.plan.learner_in}

    def _train_in_learner_actor(self) -> dict[str, Any]:
        """Run the trainer in the learner actor; SIGINT / SIGTERM here ask it to finish its
        update and checkpoint (a second SIGINT aborts), as they do inline."""
        import ray

        actor = self.learner_actor
        ref = actor.run.remote(self.config.to_dict(), self.plan.to_dict(), self.resume)
        stop = StopRequest(say, on_request=lambda: actor.stop.remote())
        with stop.installed():
            while not ray.wait([ref], timeout=0.5)[0]:  # short waits: signals are handled between
                pass
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # one line, as from the driver
            if isinstance(exc.cause, ConfigError | CheckpointError | RunError):
                raise exc.cause from None
            raise


class LearnerActor:
    """The learner's side of a Ray run in an actor that holds the learner's GPUs (made a Ray
    actor by `Run._start_learner_actor`, so that an inline run never imports Ray): the same
    `Run` parts as in the driver, built from the driver's plan -- the trainer with its rollout
    actors, the checkpoint server beside run.out_dir and the evaluation actor -- which update
    on the GPU (CPU if Ray placed it where torch sees no CUDA device, with a line saying so),
    and act and checkpoint with a CPU copy of the weights. Its progress lines reach the driver
    through Ray's log forwarding."""

    def __init__(self) -> None:
        self.current: Run | None = None
        self.stopped = False

    def run(self, config: dict[str, Any], plan: dict[str, Any], resume: bool) -> dict[str, Any]:
        """Build the learner's parts of the driver's plan here (so config and run-directory
        errors come back as they are raised) and train; returns the summary."""
        import torch

        from tagrl.config import config_from_dict
        from tagrl.log import LOG

        device = "cuda" if torch.cuda.is_available() else "cpu"
        if device == "cpu":
            LOG.warning("learner: no CUDA device visible to the learner actor; updating on "
                        "the CPU")
        with Run(config_from_dict(config), "ray", resume, plan=Plan.from_dict(plan),
                 device=device) as run:
            self.current = run
            if self.stopped:
                run.trainer.request_stop()
            return run.train()

    def stop(self) -> None:
        """Finish the current update, checkpoint and return (SIGINT/SIGTERM of the driver)."""
        self.stopped = True
        if self.current is not None and self.current.trainer is not None:
            self.current.trainer.request_stop()
