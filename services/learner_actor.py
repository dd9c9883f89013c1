"""LearnerActor: the trainer in a Ray actor that holds the learner's GPUs.

With `ray.learner_num_gpus` > 0 the driver does not train: it starts this actor with those
GPUs and waits for it. Inside, the same `tagrl.train.Trainer` as everywhere -- rollout actors
(`RayCollector`), fragments, checkpoints, summary -- updates on the GPU (CPU if Ray placed it
where torch sees no CUDA device, with a line saying so), and acts and checkpoints with a CPU
copy of the weights. Its progress lines reach the driver through Ray's log forwarding.
"""

from __future__ import annotations

from typing import Any

import ray
import torch

from services.rpc.server import CheckpointServer
from services.parts import checkpoint_server, ray_trainer
from tagrl.config import config_from_dict
from tagrl.log import LOG
from tagrl.train import Trainer


@ray.remote(max_concurrency=2)  # `run` trains on one thread; `stop` arrives on the other
class LearnerActor:
    def __init__(self) -> None:
        self.trainer: Trainer | None = None
        self.server: CheckpointServer | None = None
        self.stopped = False

    def serve(self, config: dict[str, Any]) -> str | None:
        """Start the run's checkpoint server here, where run.out_dir is; returns its address
        (None if the run needs none). It lives as long as the actor."""
        self.server = checkpoint_server(config_from_dict(config))
        return None if self.server is None else self.server.address

    def run(self, config: dict[str, Any], resume: bool) -> dict[str, Any]:
        """Build the trainer here (so config and run-directory errors come back as they are
        raised) and train; returns the summary."""
        device = "cuda" if torch.cuda.is_available() else "cpu"
        if device == "cpu":
            LOG.warning("learner: no CUDA device visible to the learner actor; updating on "
                        "the CPU")
        self.trainer = ray_trainer(config_from_dict(config), resume, device)
        if self.stopped:
            self.trainer.request_stop()
        return {**self.trainer.run(), "learner": "actor"}

    def node_id(self) -> str:
        """The node it runs on (the evaluation actor goes there: run.out_dir is local)."""
        return ray.get_runtime_context().get_node_id()

    def stop(self) -> None:
        """Finish the current update, checkpoint and return (SIGINT/SIGTERM of the driver)."""
        self.stopped = True
        if self.trainer is not None:
            self.trainer.request_stop()
