"""The worlds a search belief lives in, one module each behind one interface (`Motion`):
`diffusion` (the paper's: the map diffuses, Eq. 1) and `particles` (drifting particles whose
histogram is the map). `make_motion` builds the one `env.motion` names."""

from __future__ import annotations

import numpy as np

from tagrl.config import EnvConfig
from tagrl.env.motion.base import Kinematics, Motion, World
from tagrl.env.motion.diffusion import DiffusionModel, DiffusionMotion
from tagrl.env.motion.particles import ParticleModel, ParticleMotion, belief_bytes
from tagrl.env.priors import Ensemble

Prior = np.ndarray | Ensemble  # a given initial map [H, W], or a given particle ensemble


def make_motion(config: EnvConfig, world: World, seed: int, env_ids: np.ndarray,
                prior: Prior | None = None) -> Motion:
    """The motion of `config.env.motion` over `world`; `prior` replaces the belief the config
    would read from its file (a map for the diffusion world, an ensemble for the particles')."""
    if config.motion == "particles":
        if prior is not None and not isinstance(prior, Ensemble):
            raise ValueError("prior: the particle world starts from an Ensemble")
        return ParticleMotion(config, world, seed, env_ids, prior)
    if prior is not None and not isinstance(prior, np.ndarray):
        raise ValueError("prior: the diffusion world starts from a map float32[H, W]")
    return DiffusionMotion(config, world, prior)


__all__ = ["DiffusionModel", "DiffusionMotion", "Kinematics", "Motion", "ParticleModel",
           "ParticleMotion", "Prior", "World", "belief_bytes", "make_motion"]
