"""The parts of a run that both the driver (`services.run`) and the learner actor build: the
run's checkpoint server and the learner's side of a Ray run."""

from __future__ import annotations

import contextlib
from typing import Any

from services.metrics import Metrics, MetricsObserver, RaySink
from services.rpc.server import CheckpointServer, run_serve_config
from tagrl.config import Config
from tagrl.log import say
from tagrl.train import Trainer


def checkpoint_server(config: Config) -> CheckpointServer | None:
    """The run's checkpoint server, started, if the run needs one (`run_serve_config`); it
    serves `run.out_dir`, so it runs where the learner writes."""
    serve = run_serve_config(config)
    return None if serve is None else CheckpointServer(config.run.out_dir, serve).start()


class RayLearner:
    """The learner's side of a Ray run, in the driver or in the learner actor (which passes
    its device): the trainer with its rollout actors and Ray's metrics, the run's checkpoint
    server and the evaluation actor the config asks for."""

    def __init__(self, config: Config, resume: bool, device: str = "cpu"):
        from services.eval_actor import Evaluation
        from services.learner_group import LearnerGroup
        from services.ray_collector import RayCollector, sized

        config = sized(config)
        self.config = config
        self.evaluation = Evaluation(config) if config.ray.eval_every_updates else None
        self.sink = RaySink()
        observers: list[Any] = [MetricsObserver(Metrics(self.sink))]
        if self.evaluation is not None:
            observers.append(self.evaluation)
        self.group = LearnerGroup.of(config, device)
        try:
            self.trainer = Trainer(config, RayCollector, resume=resume, device=device,
                                   observers=observers, peers=self.group)
        except BaseException:
            self.close_group()
            raise

    def close_group(self) -> None:
        if self.group is not None:
            self.group.close()
            self.group = None

    def run(self) -> dict[str, Any]:
        """Serve the checkpoints, start the evaluation and train; returns the summary."""
        with contextlib.ExitStack() as cleanup:
            cleanup.callback(self.close_group)
            cleanup.callback(self.sink.close)  # the run's gauges end with it, before Ray
            cleanup.callback(self.trainer.collector.close)  # if serving fails before run()
            server = checkpoint_server(self.config)
            if server is not None:
                cleanup.callback(server.stop)
                say(f"checkpoint service on {server.address}")
            if self.evaluation is not None:
                cleanup.callback(self.evaluation.close)
                self.evaluation.start(server)  # run_serve_config gives one when it evaluates
            return self.trainer.run()
