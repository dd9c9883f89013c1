"""What each episode of a search world draws at its reset: a loss point (the datum), a spread
and a base, and the initial map of the diffusion world they make.

A reset of env e reads uniforms from its own stream (`SearchVecEnv`): 3 per UAV for a random
start pose, one for the hidden target, then the scenario's -- loss point x, y (in
`env.target_region`), spread (in `env.sigma_range`), base (along the southern edge) -- and
the particle world's drift after them (`tagrl.env.motion.particles.DRIFT_DRAWS`).
"""

from __future__ import annotations

import numpy as np

from tagrl.config import EnvConfig
from tagrl.env.priors import load_map_file

# what each episode's scenario drew: the initial spread sigma (cells), the distance from the
# UAVs' start to the loss point (cells) and the forecast's drift speed (cells/step; 0 in the
# diffusion world)
SCENARIO_FIELDS = ("spread", "distance", "drift")
SCENARIO_DRAWS = 4  # per reset of a randomized scenario: loss point x, y, spread, base
BASE_DRAW = 3  # the scenario draw that places the base (start_mode: base)


def datum(config: EnvConfig, u: np.ndarray) -> np.ndarray:
    """[M, 2] last known positions of M resets from their scenario draws u[M, >= 2]: uniform in
    `target_region`, or `target_position` for all."""
    if config.target_region is None:
        return np.tile(np.asarray(config.target_xy, np.float64), (len(u), 1))
    x0, y0, x1, y1 = config.target_region
    return np.stack([x0 + (x1 - x0) * u[:, 0], y0 + (y1 - y0) * u[:, 1]], -1)


def spread(config: EnvConfig, u: np.ndarray) -> np.ndarray:
    """[M] initial spreads (cells) of M resets from their scenario draws u[M, >= 3]: uniform in
    `sigma_range`, else `initial_sigma` for a Gaussian map and 0 for a point mass."""
    if config.sigma_range is not None:
        lo, hi = config.sigma_range
        return lo + (hi - lo) * u[:, 2]
    return np.full(len(u), config.initial_sigma if config.initial_map == "gaussian" else 0.0)


def initial_map(config: EnvConfig) -> np.ndarray:
    """float32[H, W] initial TPM of the fixed scenario: a point mass in the target's cell, a
    normalised Gaussian around it, or the map of `initial_map_file`."""
    if config.initial_map == "file":
        return load_map_file(config.initial_map_file, config.height, config.width)
    return scenario_maps(config, np.asarray([config.target_xy]),
                         np.asarray([config.initial_sigma]))[0]


def scenario_maps(config: EnvConfig, centres: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """float32[M, H, W] initial TPMs of M scenarios: loss points centres[M, 2] (x, y), spreads
    sigmas[M] (cells; for the Gaussian map)."""
    h, w = config.height, config.width
    m = len(centres)
    if config.initial_map == "point":
        tpm = np.zeros((m, h, w), np.float32)
        rows = np.minimum(centres[:, 1].astype(np.int64), h - 1)
        cols = np.minimum(centres[:, 0].astype(np.int64), w - 1)
        tpm[np.arange(m), rows, cols] = 1.0
        return tpm
    cy, cx = np.mgrid[0:h, 0:w].astype(np.float64) + 0.5
    d2 = (cx - centres[:, 0, None, None]) ** 2 + (cy - centres[:, 1, None, None]) ** 2
    g = np.exp(-d2 / (2.0 * sigmas[:, None, None] ** 2))
    return (g / g.sum(axis=(1, 2), keepdims=True)).astype(np.float32)
