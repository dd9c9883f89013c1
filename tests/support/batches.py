"""A tiny model's spec and config, and random minibatches for it: what the loss and the
data-parallel learners are tested on."""

from __future__ import annotations

import torch

from tagrl.config import PPOConfig
from tagrl.rl.mappo import Batch
from tagrl.rl.models import ModelSpec, map_layout

SPEC = ModelSpec(map_shape=(8, 8), agent_dim=11, state_dim=9, continuous=False)
CFG = PPOConfig(hidden=16, conv_channels=(4,), num_minibatches=2)


def random_batch(b=10, n=2, seed=0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        maps=torch.rand(b, *map_layout((8, 8), 1), generator=g),
        agent=torch.rand(b, n, 11, generator=g),
        state=torch.rand(b, 9, generator=g), actions=torch.randint(0, 3, (b, n), generator=g),
        old_log_prob=torch.log(torch.rand(b, n, generator=g) * 0.5 + 0.2),
        old_values=torch.randn(b, generator=g), advantages=torch.randn(b, generator=g),
        returns=torch.randn(b, generator=g),
    )
