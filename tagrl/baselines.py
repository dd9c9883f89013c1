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
from tagrl.env.planner import beam_choices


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


def sweep_waypoints(config: EnvConfig, centre: tuple[float, float] | None = None,
                    spread: float = 0.0) -> list[np.ndarray]:
    """Per UAV, the closed lawnmower tour float[K, 2] over its strip of the search box.

    The box is centred on the target's last-known position (`centre`, default the config's)
    with half-size one sigma of the target's spread after t_max steps -- the 3x3 random walk
    has variance 2/3 per step and axis, plus the initial map's own variance `spread`**2 (on
    the default scenario 1 sigma beat 0.75, 1.5, 2 and 3) -- clipped to the area; each UAV
    sweeps one horizontal strip in lanes 2r apart.
    """
    tx, ty = config.target_xy if centre is None else centre
    r = float(config.sensor_radius)
    half = max(math.sqrt(2.0 * config.max_steps / 3.0 + spread**2), r)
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


def map_centre(tpm: np.ndarray) -> tuple[tuple[float, float], float]:
    """((x, y), sigma): the mean and the per-axis standard deviation of a TPM[H, W]'s mass."""
    h, w = tpm.shape
    m = tpm.astype(np.float64) / max(float(tpm.sum()), 1e-300)
    ys, xs = np.arange(h) + 0.5, np.arange(w) + 0.5
    py, px = m.sum(axis=1), m.sum(axis=0)
    cx, cy = float(px @ xs), float(py @ ys)
    var = (float(px @ (xs - cx) ** 2) + float(py @ (ys - cy) ** 2)) / 2.0
    return (cx, cy), math.sqrt(var)


def steer(err: np.ndarray, config: EnvConfig, max_turn: float) -> np.ndarray:
    """Actions that turn each UAV towards its target bearing, `err`[E, N] radians off its
    heading: a proportional turn rate (continuous) or left / right / forward (discrete)."""
    if config.action_mode == "continuous":
        turn = np.clip(err / max(max_turn, 1e-9), -1, 1)
        return np.stack([np.zeros_like(turn), turn], -1).astype(np.float32)
    half = max_turn / 2
    return np.where(err > half, 1, np.where(err < -half, 2, 0))


class TourPolicy:
    """Each UAV of E envs flies a tour of waypoints: `tours` [E, N, K, 2] (padded, `lengths`
    [E, N]), the one it flies to next `index` [E, N]; what the lawnmower sweep and the IAMSAR
    patterns share. `_steer` turns each UAV towards its waypoint (plus `origin` [E, 2], the
    point the tour is relative to, if any) and moves on to the next within a step's reach."""

    def __init__(self, config: EnvConfig, num_envs: int):
        self.config, self.num_envs = config, num_envs
        n = config.num_uavs
        self.tours = np.zeros((num_envs, n, 1, 2))
        self.lengths = np.ones((num_envs, n), np.int64)
        self.index = np.zeros((num_envs, n), np.int64)
        self._max_turn = math.radians(config.max_turn_deg)

    def _store(self, envs: np.ndarray, tours: list[np.ndarray]) -> None:
        k = max(len(t) for t in tours)
        if k > self.tours.shape[2]:
            pad = np.zeros((*self.tours.shape[:2], k - self.tours.shape[2], 2))
            self.tours = np.concatenate([self.tours, pad], axis=2)
        for u, tour in enumerate(tours):
            self.tours[envs, u, :len(tour)] = tour
            self.lengths[envs, u] = len(tour)

    def _steer(self, obs: SearchObs, origin: np.ndarray | None = None) -> np.ndarray:
        pos, heading, _ = decode_poses(obs, self.config)
        if origin is not None:
            pos = pos - origin[:, None, :]  # in the tours' frame
        n = self.config.num_uavs
        envs = np.arange(self.num_envs)
        err = np.zeros((self.num_envs, n))
        reach = max(self.config.speed, 1.0)
        for u in range(n):
            wp = self.tours[envs, u, self.index[:, u] % self.lengths[:, u]]
            d = wp - pos[:, u]
            arrived = np.hypot(d[:, 0], d[:, 1]) < reach
            self.index[arrived, u] += 1
            wp = self.tours[envs, u, self.index[:, u] % self.lengths[:, u]]
            d = wp - pos[:, u]
            err[:, u] = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - heading[:, u])))
        return steer(err, self.config, self._max_turn)


class SweepPolicy(TourPolicy):
    """Each UAV flies a lawnmower tour of its strip around the target's last-known position:
    the config's, or with a scenario distribution each env's, read from its map (mean and
    spread of its mass) when its episode starts."""

    def __init__(self, config: EnvConfig, num_envs: int):
        super().__init__(config, num_envs)
        self.fresh = np.ones(num_envs, bool)  # a new episode: plan its tours first
        if not config.randomized:  # one scenario: every env flies the same tours
            self._store(np.arange(num_envs), sweep_waypoints(config))

    def _plan(self, tpm: np.ndarray) -> None:
        if self.config.randomized:
            for e in np.flatnonzero(self.fresh):
                self._store(np.asarray([e]), sweep_waypoints(self.config, *map_centre(tpm[e])))
        self.index[self.fresh] = 0
        self.fresh[:] = False

    def act(self, obs: SearchObs) -> np.ndarray:
        if self.fresh.any():
            self._plan(obs.tpm)
        return self._steer(obs)

    def episode_end(self, done: np.ndarray) -> None:
        self.fresh |= done


# Continuous mode's candidate controls (turn, accel): five turn rates at three accelerations.
_CONTINUOUS_CANDIDATES = np.array([(turn, accel) for accel in (0.0, 1.0, -1.0)
                                   for turn in (0.0, 0.5, -0.5, 1.0, -1.0)], np.float32)


class _LookAhead:
    """What the look-ahead policies share: candidate controls (turn, accel) -- the three
    discrete actions, or `_CONTINUOUS_CANDIDATES` -- and the kinematic limits to model them."""

    def __init__(self, config: EnvConfig, num_envs: int):
        self.config, self.num_envs = config, num_envs
        self.continuous = config.action_mode == "continuous"
        self.candidates = _CONTINUOUS_CANDIDATES if self.continuous else DISCRETE_CONTROLS
        self._max_turn = math.radians(config.max_turn_deg)
        self._max_accel = config.max_accel if self.continuous else 0.0
        self._speeds = speed_limits(config)

    def _poses(self, obs: SearchObs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        pos, heading, speed = decode_poses(obs, self.config)
        return pos.astype(np.float32), heading.astype(np.float32), speed.astype(np.float32)

    def _actions(self, choice: np.ndarray) -> np.ndarray:
        """Candidate indices int[E, N] -> the env's actions."""
        if self.continuous:
            return self.candidates[choice][..., ::-1].copy()  # (turn, accel) -> (accel, turn)
        return choice


class GreedyPolicy(_LookAhead):
    """Each step, each UAV takes the action whose next footprint covers the most target
    probability on the next step's map (`kernels.greedy_choices`): no learning, no memory,
    strong over short horizons and myopic over long ones."""

    def act(self, obs: SearchObs) -> np.ndarray:
        cfg = self.config
        return self._actions(kernels.greedy_choices(
            obs.tpm, *self._poses(obs), self.candidates, self._max_turn, self._max_accel,
            *self._speeds, cfg.sensor_radius, cfg.p_miss))

    def episode_end(self, done: np.ndarray) -> None:
        pass


class PlannerPolicy(_LookAhead):
    """The receding-horizon planner (`tagrl.env.planner.beam_choices`): each step, a beam search
    over the team's joint actions on the world's exact model of the belief (`SearchObs.belief`:
    the map that diffuses, or the particles that drift), `depth` steps ahead (never past the
    episode's end), keeping the `beam` best plans per level; the first action of the best is
    taken. The reference a learned policy is measured against; it costs about depth x beam x
    3^N team steps of the model per decision."""

    DEPTH, BEAM = 4, 16

    def __init__(self, config: EnvConfig, num_envs: int, depth: int = DEPTH, beam: int = BEAM):
        if depth < 1 or beam < 1:
            raise ValueError(f"planner: depth and beam must be >= 1, got {depth}, {beam}")
        super().__init__(config, num_envs)
        self.depth, self.beam = depth, beam
        self.t = np.zeros(num_envs, np.int64)  # steps taken in each env's episode

    def act(self, obs: SearchObs) -> np.ndarray:
        cfg = self.config
        horizon = np.clip(cfg.max_steps - self.t, 1, self.depth)
        choice = beam_choices(obs.belief, *self._poses(obs), horizon, self.candidates,
                              self.beam, self._max_turn, self._max_accel, *self._speeds,
                              cfg.height, cfg.width)
        self.t += 1
        return self._actions(choice)

    def episode_end(self, done: np.ndarray) -> None:
        self.t[done] = 0


# `tagrl eval --policy NAME`: a baseline for E envs of a scenario (random: seeded by env.seed).
BASELINES = {
    "random": lambda config, num_envs: RandomPolicy(config, num_envs, seed=config.seed),
    "sweep": SweepPolicy,
    "greedy": GreedyPolicy,
    "planner": PlannerPolicy,
}
