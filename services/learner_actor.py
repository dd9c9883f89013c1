"""LearnerActor: the learner's side of a Ray run in an actor that holds the learner's GPUs.

With `ray.learner_num_gpus` > 0 the driver does not train: it starts this actor with those
GPUs and waits for it. Inside, the same `services.parts.RayLearner` as in the driver -- the
trainer with its rollout actors (`RayCollector`), the checkpoint server beside run.out_dir
and the evaluation actor -- updates on the GPU (CPU if Ray placed it where torch sees no CUDA
device, with a line saying so), and acts and checkpoints with a CPU copy of the weights. Its
progress lines reach the driver through Ray's log forwarding.
"""

from __future__ import annotations

from typing import Any

import ray
import torch

from services.parts import RayLearner
from tagrl.config import config_from_dict
from tagrl.log import LOG


@ray.remote(max_concurrency=2)  # `run` trains on one thread; `stop` arrives on the other
class LearnerActor:
    def __init__(self) -> None:
        self.learner: RayLearner | None = None
        self.stopped = False

    def run(self, config: dict[str, Any], resume: bool) -> dict[str, Any]:
        """Build the learner here (so config and run-directory errors come back as they are
        raised) and train; returns the summary."""
        device = "cuda" if torch.cuda.is_available() else "cpu"
        if device == "cpu":
            LOG.warning("learner: no CUDA device visible to the learner actor; updating on "
                        "the CPU")
        self.learner = RayLearner(config_from_dict(config), resume, device)
        if self.stopped:
            self.learner.trainer.request_stop()
        return {**self.learner.run(), "learner": "actor"}

    def stop(self) -> None:
        """Finish the current update, checkpoint and return (SIGINT/SIGTERM of the driver)."""
        self.stopped = True
        if self.learner is not None:
            self.learner.trainer.request_stop()
