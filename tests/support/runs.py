"""Training runs in a test: a trainer of this process alone, and comparing two runs' checkpointed
weights and metrics logs."""

from __future__ import annotations

from pathlib import Path

import torch

from tagrl.config import Config
from tagrl.plan import inline_plan
from tagrl.rl.checkpoint import load_checkpoint
from tagrl.train import Trainer

from tests.support.commands import strip_timing


# Data-parallel learners against one (float32 sums in another order): 4e-8 measured after
# six updates of the tiny model.
WEIGHT_ATOL = 1e-6


def inline_trainer(config: Config, **kwargs) -> Trainer:
    """A `Trainer` of `config` in this process alone (`tagrl.plan.inline_plan`)."""
    return Trainer(config, inline_plan(config), **kwargs)


def checkpoint_weights(run: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(run / "checkpoint.pt")[1]["model"]


def assert_same_run(a: Path, b: Path) -> None:
    """Two runs' checkpointed weights within WEIGHT_ATOL, their metrics.jsonl equal but for
    wall-clock fields and float rounding."""
    import pytest

    wa, wb = checkpoint_weights(a), checkpoint_weights(b)
    for k, v in wa.items():
        torch.testing.assert_close(wb[k], v, rtol=0, atol=WEIGHT_ATOL)
    la = strip_timing((a / "metrics.jsonl").read_text().splitlines())
    lb = strip_timing((b / "metrics.jsonl").read_text().splitlines())
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        assert x.keys() == y.keys()
        for k, v in x.items():
            assert y[k] == (pytest.approx(v, rel=1e-4, abs=1e-6) if isinstance(v, float)
                            else v), k
