"""The world that flies a mission: a checkpoint's (or a config's) env with the mission's area,
team, length and belief, and the belief itself, loaded once or received in memory.

    mission_world(mission, world, belief=None) -> MissionWorld(env, prior)

The belief is the mission's: a Gaussian datum (the env draws its map), or a map or a particle
ensemble handed to the env as arrays (`SearchVecEnv(prior=...)`, `env.initial_map: given`):
read from the mission's file here, once, or given by the caller (MissionService's request).
The sensor's radius becomes whole cells; the UAVs start at the file's poses or side by side
at the base, heading for the datum.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from tagrl.config import ConfigError, EnvConfig, fail
from tagrl.env import SearchVecEnv
from tagrl.env.priors import Ensemble, checked_map, load_ensemble, load_map_file
from tagrl.mission.schema import Mission


@dataclass(frozen=True)
class MissionWorld:
    """A mission's world: the env config (fixed scenario, no hidden target) and the belief it
    starts from (None: the config's Gaussian; a map float32[rows, cols]; an `Ensemble`)."""

    env: EnvConfig
    prior: np.ndarray | Ensemble | None

    def vec_env(self) -> SearchVecEnv:
        """One env of this world, at its start."""
        return SearchVecEnv(self.env, num_envs=1, seed=self.env.seed, prior=self.prior)


def mission_world(mission: Mission, world: EnvConfig,
                  belief: np.ndarray | Ensemble | None = None) -> MissionWorld:
    """The world that flies `mission` in `world` (a checkpoint's or a config's env: its
    kinematics, sensor model and observation). `belief` is the mission's map (kind tpm: an
    array of [rows, cols], checked and normalised here) or ensemble received in memory; None
    reads the mission's file."""
    area, uavs, kind = mission.area, mission.uavs, mission.belief.kind
    steps = mission.steps(world.speed)
    radius = max(1, round(uavs.sensor_radius_m / area.cell_m))
    prior: np.ndarray | Ensemble | None = None
    if kind == "gaussian":
        x, y = (float(v) for v in area.to_cells(*mission.belief.datum))
        if not area.inside(x, y):
            fail("belief.datum", "must lie in the area", mission.belief.datum)
        scene = {"motion": "diffusion", "initial_map": "gaussian", "target_position": (x, y),
                 "initial_sigma": mission.belief.sigma_m / area.cell_m}
    elif kind == "tpm":
        prior = (load_map_file(str(mission.file()), area.rows, area.cols) if belief is None
                 else checked_map(belief, "belief_tpm", area.rows, area.cols))
        cy, cx = np.mgrid[0:area.rows, 0:area.cols] + 0.5
        tpm = prior.astype(np.float64)
        scene = {"motion": "diffusion", "initial_map": "given",
                 "target_position": (float((tpm * cx).sum()), float((tpm * cy).sum()))}
    else:
        prior = load_ensemble(str(mission.file())) if belief is None else belief
        if not isinstance(prior, Ensemble):
            raise ConfigError("belief: an ensemble mission flies a particle Ensemble")
        x, y = prior.datum
        scene = {"motion": "particles", "initial_map": "given",
                 "particles": len(prior.positions),
                 "target_position": (min(max(x, 0.0), area.cols), min(max(y, 0.0), area.rows))}
    cfg = dataclasses.replace(
        world, height=area.rows, width=area.cols, **scene, initial_map_file=None,
        ensemble_file=None, num_uavs=uavs.count, max_steps=steps, sensor_radius=radius,
        start_mode="fixed", start_poses=start_poses(mission, scene["target_position"]),
        start_region=None, target_region=None, sigma_range=None, true_target=False)
    try:
        cfg.validate()
    except ConfigError as err:  # a mission the world cannot fly (e.g. a sensor wider than it)
        raise ConfigError(f"mission: the world cannot fly it: {err}") from None
    return MissionWorld(cfg, prior)


def start_poses(mission: Mission, datum_xy: tuple[float, float]
                ) -> tuple[tuple[float, float, float], ...]:
    """Each UAV's (x, y, heading in the env's degrees): the file's start poses, or side by side
    at the base heading for the datum."""
    area, uavs = mission.area, mission.uavs
    if uavs.start is not None:
        poses = []
        for i, (lat, lon, bearing) in enumerate(uavs.start):
            x, y = (float(v) for v in area.to_cells(lat, lon))
            if not area.inside(x, y):
                fail(f"uavs.start[{i}]", "must lie in the area", (lat, lon))
            poses.append((x, y, (90.0 - bearing) % 360.0))
        return tuple(poses)
    bx, by = (float(v) for v in area.to_cells(*uavs.base))
    if not area.inside(bx, by):
        fail("uavs.base", "must lie in the area", uavs.base)
    heading = math.degrees(math.atan2(datum_xy[1] - by, datum_xy[0] - bx))
    offsets = np.arange(uavs.count) - (uavs.count - 1) / 2.0
    return tuple((float(np.clip(bx + d, 0.0, area.cols)), by, heading) for d in offsets)
