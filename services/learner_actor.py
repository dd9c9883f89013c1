"""LearnerActor: the learner's side of a Ray run in an actor that holds the learner's GPUs.

With `ray.learner_num_gpus` > 0 the driver does not train: it starts this actor with those
GPUs, plans the run (asking the actor for its node's cores) and waits for it. Inside, the
driver's plan builds the same `services.run.Run` parts as in the driver -- the trainer with its
rollout actors (`RayCollector`), the checkpoint server beside run.out_dir and the evaluation
actor -- which update on the GPU (CPU if Ray placed it where torch sees no CUDA device, with a
line saying so), and act and checkpoint with a CPU copy of the weights. Its progress lines
reach the driver through Ray's log forwarding.
"""

from __future__ import annotations

import os
from typing import Any

import ray
import torch

from services.plan import Plan
from services.run import Run
from tagrl.config import config_from_dict
from tagrl.log import LOG


@ray.remote(max_concurrency=2)  # `run` trains on one thread; `stop` arrives on the other
class LearnerActor:
    def __init__(self) -> None:
        self.current: Run | None = None
        self.stopped = False

    def cores(self) -> int:
        """This node's cores (the plan sizes the learner's torch threads by them)."""
        return os.cpu_count() or 1

    def run(self, config: dict[str, Any], plan: dict[str, Any], resume: bool) -> dict[str, Any]:
        """Build the learner's parts of the driver's plan here (so config and run-directory
        errors come back as they are raised) and train; returns the summary."""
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
