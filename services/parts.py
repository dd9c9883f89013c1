"""The parts of a run that both the driver (`services.run`) and the learner actor build: the
Ray backend's trainer and the run's checkpoint server."""

from __future__ import annotations

from services.metrics import Metrics, MetricsObserver, RaySink
from services.rpc.server import CheckpointServer, run_serve_config
from tagrl.config import Config
from tagrl.train import Trainer


def checkpoint_server(config: Config) -> CheckpointServer | None:
    """The run's checkpoint server, started, if the run needs one (`run_serve_config`); it
    serves `run.out_dir`, so it runs where the learner writes."""
    serve = run_serve_config(config)
    return None if serve is None else CheckpointServer(config.run.out_dir, serve).start()


def ray_trainer(config: Config, resume: bool, device: str = "cpu") -> Trainer:
    """The trainer of the Ray backend: rollout actors, Ray's metrics. (Here or in the
    learner actor, which passes its device.)"""
    from services.ray_collector import RayCollector

    return Trainer(config, RayCollector, resume=resume, device=device,
                   observer=MetricsObserver(Metrics(RaySink())))
