"""The motion interface: how a search world's belief moves and what a look sees in it.

`SearchVecEnv` owns the arrays (`World`) and the UAVs' poses; a motion owns the belief behind
the map -- the map itself in the diffusion world, drifting particles in the particle world --
and its kernels: the reset of the belief, the fused step (the belief moves, then each UAV
in turn moves, looks and misses), the hidden target, and the model the planner searches
(`tagrl.env.planner`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np


@dataclass(frozen=True)
class World:
    """The env's live arrays that a motion reads and writes (E envs, N UAVs, H x W cells)."""

    tpm: np.ndarray  # [E, H, W] float32: the belief as a map (what the networks read)
    datum: np.ndarray  # [E, 2] float64: the forecast's mean target position (x, y)
    pos: np.ndarray  # [E, N, 2] float32
    heading: np.ndarray  # [E, N] float32
    speed: np.ndarray  # [E, N] float32
    t: np.ndarray  # [E] int32: each env's step
    reward: np.ndarray  # [E] float32, written by a step
    detect_p: np.ndarray  # [E, N] float32, written by a step
    terminated: np.ndarray  # [E] bool, written by a step


@dataclass(frozen=True)
class Kinematics:
    """The UAVs' limits as the step kernels take them."""

    max_turn: float  # radians per step of a full turn
    max_accel: float  # cells/step^2 of a full acceleration (0 in discrete mode)
    min_speed: float  # cells/step
    max_speed: float


class Motion(Protocol):
    """One world's belief over E envs (`tagrl.env.motion.diffusion`, `.particles`)."""

    scenario_draws: int
    """Uniforms a reset of one env reads for the scenario (after the poses' and the
    target's): `tagrl.env.scenarios`' and the world's own."""

    def reset(self, mask: np.ndarray, u_scenario: np.ndarray, u_target: np.ndarray) -> None:
        """New beliefs for the envs in mask[E]: the map and the datum written to the world,
        the hidden target drawn by u_target[M] (u_scenario[M, scenario_draws])."""
        ...

    def step(self, controls: np.ndarray, active: np.ndarray, kin: Kinematics) -> None:
        """One step of the active envs (controls[E, N, 2]: turn, accel in [-1, 1]): writes the
        world's map, poses, step counters, reward, detection probabilities and terminations."""
        ...

    def target_found(self, active: np.ndarray, u_walk: np.ndarray, u_detect: np.ndarray
                     ) -> np.ndarray:
        """bool[E]: the hidden target, moved as the world assumes (u_walk[E]), seen after the
        step by a UAV whose footprint holds it (u_detect[E, N] against the precision)."""
        ...

    def drift_speed(self, mask: np.ndarray) -> np.ndarray:
        """[M] the forecast's drift speed (cells/step) of the envs in mask (0: none)."""
        ...

    def plan_model(self) -> NamedTuple:
        """The belief as the planner's model (`tagrl.env.planner.beam_choices`): live arrays,
        read only."""
        ...

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The belief's running state by name: live arrays, per env [E, ...] first (the env's
        state_dict copies them, load_state_dict fills them)."""
        ...
