"""Hand-written policies to compare learned ones against: random, a lawnmower sweep and a
greedy one-step look-ahead.

A policy maps observations `SearchObs` of E envs to actions for `SearchVecEnv.step`, and is told
which envs ended an episode (`episode_end`) so that it can reset per-env memory.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from tagrl.config import EnvConfig
from tagrl.env import DISCRETE_CONTROLS, SearchObs, kernels, pose_width, speed_limits


class Policy(Protocol):
    def act(self, obs: SearchObs) -> np.ndarray: ...

    def episode_end(self, done: np.ndarray) -> None: ...


def decode_poses(obs: SearchObs, config: EnvConfig
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pos[E, N, 2], heading[E, N], speed[E, N]) back from the state features."""
    continuous = config.action_mode == "continuous"
    per = pose_width(config)
    n = config.num_uavs
    f = obs.state[:, : n * per].reshape(-1, n, per)
    pos = np.stack([(f[..., 0] + 1) * config.width / 2, (f[..., 1] + 1) * config.height / 2], -1)
    lo, hi = speed_limits(config)
    speed = (lo + (f[..., 4] + 1) / 2 * (hi - lo) if continuous
             else np.full(f.shape[:2], config.speed))
    return pos, np.arctan2(f[..., 3], f[..., 2]), speed


class RandomPolicy:
    """Uniformly random actions."""

    def __init__(self, config: EnvConfig, num_envs: int, seed: int = 0):
        self.config, self.num_envs = config, num_envs
        self._rng = np.random.default_rng(seed)

    def act(self, obs: SearchObs) -> np.ndarray:
        n = self.config.num_uavs
        if self.config.action_mode == "continuous":
            return self._rng.uniform(-1, 1, (self.num_envs, n, 2)).astype(np.float32)
        return self._rng.integers(0, 3, (self.num_envs, n))

    def episode_end(self, done: np.ndarray) -> None:
        pass


def sweep_waypoints(config: EnvConfig) -> list[np.ndarray]:
    """Per UAV, the closed lawnmower tour float[K, 2] over its strip of the search box.

    The box is centred on the target's last-known position with half-size one sigma of the
    target's spread after t_max steps (the 3x3 random walk has variance 2/3 per step and axis;
    on the default scenario 1 sigma beat 0.75, 1.5, 2 and 3), clipped to the area; each UAV
    sweeps one horizontal strip in lanes 2r apart.
    """
    tx, ty = config.target_xy
    r = float(config.sensor_radius)
    half = max(math.sqrt(2.0 * config.max_steps / 3.0), r)
    x_lo, x_hi = max(tx - half, 0.0), min(tx + half, float(config.width))
    y_lo, y_hi = max(ty - half, 0.0), min(ty + half, float(config.height))
    strip = (y_hi - y_lo) / config.num_uavs
    tours = []
    for u in range(config.num_uavs):
        lo, hi = y_lo + u * strip, y_lo + (u + 1) * strip
        lanes = np.arange(lo + min(r, strip / 2), hi, 2 * r) if strip > 0 else np.array([lo])
        pts = []
        for k, y in enumerate(lanes):
            xs = (x_lo, x_hi) if k % 2 == 0 else (x_hi, x_lo)
            pts += [(xs[0], y), (xs[1], y)]
        tour = pts + pts[::-1][1:-1]  # ping-pong back along the same lanes
        tours.append(np.asarray(tour, np.float64))
    return tours


class SweepPolicy:
    """Each UAV flies a lawnmower tour of its strip around the target's last-known position."""

    def __init__(self, config: EnvConfig, num_envs: int):
        self.config, self.num_envs = config, num_envs
        self.tours = sweep_waypoints(config)
        self.index = np.zeros((num_envs, config.num_uavs), np.int64)
        self._max_turn = math.radians(config.max_turn_deg)

    def act(self, obs: SearchObs) -> np.ndarray:
        pos, heading, _ = decode_poses(obs, self.config)
        n = self.config.num_uavs
        err = np.zeros((self.num_envs, n))
        reach = max(self.config.speed, 1.0)
        for u, tour in enumerate(self.tours):
            wp = tour[self.index[:, u] % len(tour)]
            d = wp - pos[:, u]
            arrived = np.hypot(d[:, 0], d[:, 1]) < reach
            self.index[arrived, u] += 1
            wp = tour[self.index[:, u] % len(tour)]
            d = wp - pos[:, u]
            err[:, u] = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - heading[:, u])))
        if self.config.action_mode == "continuous":
            turn = np.clip(err / max(self._max_turn, 1e-9), -1, 1)
            return np.stack([np.zeros_like(turn), turn], -1).astype(np.float32)
        half = self._max_turn / 2
        return np.where(err > half, 1, np.where(err < -half, 2, 0))

    def episode_end(self, done: np.ndarray) -> None:
        self.index[done] = 0


# Continuous mode's candidate controls (turn, accel): five turn rates at three accelerations.
_CONTINUOUS_CANDIDATES = np.array([(turn, accel) for accel in (0.0, 1.0, -1.0)
                                   for turn in (0.0, 0.5, -0.5, 1.0, -1.0)], np.float32)


class GreedyPolicy:
    """Each step, each UAV takes the action whose next footprint covers the most target
    probability on the next step's map (`kernels.greedy_choices`): no learning, no memory,
    strong over short horizons and myopic over long ones."""

    def __init__(self, config: EnvConfig, num_envs: int):
        self.config, self.num_envs = config, num_envs
        self.continuous = config.action_mode == "continuous"
        self.candidates = _CONTINUOUS_CANDIDATES if self.continuous else DISCRETE_CONTROLS
        self._max_turn = math.radians(config.max_turn_deg)
        self._max_accel = config.max_accel if self.continuous else 0.0
        self._speeds = speed_limits(config)

    def act(self, obs: SearchObs) -> np.ndarray:
        pos, heading, speed = decode_poses(obs, self.config)
        cfg = self.config
        choice = kernels.greedy_choices(
            obs.tpm, pos.astype(np.float32), heading.astype(np.float32),
            speed.astype(np.float32), self.candidates, self._max_turn, self._max_accel,
            *self._speeds, cfg.sensor_radius, cfg.p_miss)
        if self.continuous:
            return self.candidates[choice][..., ::-1].copy()  # (turn, accel) -> (accel, turn)
        return choice

    def episode_end(self, done: np.ndarray) -> None:
        pass


# `tagrl eval --policy NAME`: a baseline for E envs of a scenario (random: seeded by env.seed).
BASELINES = {
    "random": lambda config, num_envs: RandomPolicy(config, num_envs, seed=config.seed),
    "sweep": SweepPolicy,
    "greedy": GreedyPolicy,
}
