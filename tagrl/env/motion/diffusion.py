"""The diffusion world (`env.motion: diffusion`): the belief is the map itself, diffused every
step (Eq. 1); the hidden target is a random walk whose mean that diffusion is.

Its kernels: the fused step (`step_kernel`: Eq. 1, then each UAV's Eq. 3, 5 and 2), the
hidden target's walk and detection (`true_target_step`), and the planner's model of it
(`DiffusionModel`: a plan's belief is a map, diffused once per level, its children scored on
it in place and put back).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from tagrl.config import EnvConfig
from tagrl.env import planner
from tagrl.env.kernels import (_axis_inverse_counts, _bayes, _begin_step, _diffuse_one,
                               _footprint_box, _footprint_miss, _footprint_sum, _in_footprint,
                               _move_in_place, _reward_term, target_detected)
from tagrl.env.motion.base import Kinematics, World
from tagrl.env.scenarios import SCENARIO_DRAWS, datum, initial_map, scenario_maps, spread


class DiffusionModel(NamedTuple):
    """The diffusion world as the planner's model: E envs' maps and the sensor."""

    tpm: np.ndarray  # [E, H, W] float32, live
    radius: int  # the footprint's radius, cells
    p_miss: float  # tp of Eq. 2
    precision: float  # Precise(.) of Eq. 5


class DiffusionMotion:
    """The diffusion world's belief over the env's `world`: the map, from the scenario (or the
    given `prior` map, float32[H, W] summing to 1, instead of `env.initial_map`'s)."""

    def __init__(self, config: EnvConfig, world: World, prior: np.ndarray | None = None):
        self.config, self.world = config, world
        self.initial = initial_map(config) if prior is None else prior
        # a loss point or spread drawn per reset: each env its own initial map (a base only
        # moves the start, and every env keeps the one map)
        self.per_env = config.target_region is not None or config.sigma_range is not None
        self.scenario_draws = SCENARIO_DRAWS * config.randomized
        self.target = np.zeros((len(world.tpm), 2), np.int32)  # true_target: (row, col)
        self._target_cdf = np.cumsum(self.initial.ravel().astype(np.float64))
        self._model = DiffusionModel(world.tpm, config.sensor_radius, config.p_miss,
                                     config.detection_precision)

    def reset(self, mask: np.ndarray, u_scenario: np.ndarray, u_target: np.ndarray) -> None:
        cfg = self.config
        centre = datum(cfg, u_scenario)
        maps = (scenario_maps(cfg, centre, spread(cfg, u_scenario)) if self.per_env
                else self.initial)
        self.world.tpm[mask] = maps
        self.world.datum[mask] = centre
        if not cfg.true_target:
            return
        if self.per_env:  # a cell drawn from each env's initial map (inverse CDF)
            cdf = np.cumsum(maps.reshape(len(maps), -1).astype(np.float64), axis=1)
            cells = np.array([np.searchsorted(c, x * c[-1], side="right")
                              for c, x in zip(cdf, u_target, strict=True)], np.int64)
            cells = np.minimum(cells, cdf.shape[1] - 1)
        else:
            cdf = self._target_cdf
            cells = np.minimum(np.searchsorted(cdf, u_target * cdf[-1], side="right"),
                               cdf.size - 1)
        self.target[mask, 0] = cells // cfg.width
        self.target[mask, 1] = cells % cfg.width

    def step(self, controls: np.ndarray, active: np.ndarray, kin: Kinematics) -> None:
        cfg, w = self.config, self.world
        step_kernel(w.tpm, w.pos, w.heading, w.speed, w.t, controls, active, kin.max_turn,
                    kin.max_accel, kin.min_speed, kin.max_speed, cfg.sensor_radius, cfg.p_miss,
                    cfg.detection_precision, cfg.max_steps, w.reward, w.detect_p, w.terminated)

    def target_found(self, active: np.ndarray, u_walk: np.ndarray, u_detect: np.ndarray
                     ) -> np.ndarray:
        cfg = self.config
        return true_target_step(self.target, self.world.pos, active, u_walk, u_detect,
                                cfg.sensor_radius, cfg.detection_precision, cfg.height,
                                cfg.width)

    def drift_speed(self, mask: np.ndarray) -> np.ndarray:
        return np.zeros(int(mask.sum()))

    def plan_model(self) -> DiffusionModel:
        return self._model

    def state_arrays(self) -> dict[str, np.ndarray]:
        return {"target": self.target}


# ------------------------------------------------------------------------------- kernels
@njit(cache=True, nogil=True)
def step_kernel(tpm, pos, heading, speed, t, controls, active, max_turn, max_accel, min_speed,
                max_speed, radius, p_miss, precision, max_steps, reward, detect_p, terminated):
    """One step of every active env, in place, in the order of the paper's Algorithm 2.

    Per env: diffuse the map (Eq. 1); then for each UAV in turn: move (Eq. 3), detection
    probability over its footprint (Eq. 5), reward += -ln(1 - p), Bayes update of that footprint
    (Eq. 2). Writes reward[E], detect_p[E, N] and terminated[E] (t reached max_steps); inactive
    envs are left untouched with reward 0 (the TAGRL warm-up steps groups selectively).
    Agrees with the public kernels composed in the same order (see tests).
    """
    e_count, h, w = tpm.shape
    n_uav = heading.shape[1]
    rows = np.empty((h, w), tpm.dtype)
    inv_r = _axis_inverse_counts(h)
    inv_c = _axis_inverse_counts(w)
    r2 = float(radius) * float(radius)
    for e in range(e_count):
        if not _begin_step(e, active, reward, terminated, detect_p):
            continue
        m = tpm[e]
        _diffuse_one(m, m, rows, inv_r, inv_c)
        r = 0.0
        for u in range(n_uav):
            xs, ys = _move_in_place(pos, heading, speed, controls, e, u, max_turn, max_accel,
                                    min_speed, max_speed, w, h)
            p = precision * _footprint_sum(m, xs, ys, radius, r2)
            detect_p[e, u] = p
            r += _reward_term(p)
            _footprint_miss(m, xs, ys, radius, r2, p_miss)
        reward[e] = r
        t[e] += 1
        terminated[e] = t[e] >= max_steps


@njit(cache=True, nogil=True)
def true_target_step(target, pos, active, u_move, u_detect, radius, precision, height, width):
    """Move each hidden target and test detection; returns bool[E] detected this step.

    target int32[E, 2] (row, col), moved in place to a uniformly random in-bounds cell of its
    3x3 neighbourhood (itself included): the random walk whose mean the diffusion of Eq. 1 is
    inside the area (at the border Eq. 1's in-bounds mean is the paper's approximation). Each UAV
    whose footprint holds the target's cell detects it with probability `precision`.
    u_move float64[E], u_detect float64[E, N]: uniforms in [0, 1).
    """
    cells = np.empty(target.shape[0], np.int64)
    for e in range(target.shape[0]):
        i, j = target[e, 0], target[e, 1]
        if active[e]:
            i_lo, i_hi = max(i - 1, 0), min(i + 1, height - 1)
            j_lo, j_hi = max(j - 1, 0), min(j + 1, width - 1)
            n_cols = j_hi - j_lo + 1
            k = min(int(u_move[e] * (i_hi - i_lo + 1) * n_cols),
                    (i_hi - i_lo + 1) * n_cols - 1)
            i = i_lo + k // n_cols
            j = j_lo + k % n_cols
            target[e, 0] = i
            target[e, 1] = j
        cells[e] = i * width + j
    return target_detected(cells, pos, active, u_detect, radius, precision, width)


# ------------------------------------------------------------- the planner's model of it
@planner.implements(planner.plan_work, DiffusionModel)
def _plan_work(model, beam, joints, depth, n_uav):
    """(maps[2, beam, H, W]: this level's plans and the next's, diffused[beam, H, W]: each
    kept plan's map one step on, the diffusion's scratch, saved[S, 3]: the cells a scored
    child's misses change, as they were)."""
    _, h, w = model.tpm.shape
    box = 2 * math.ceil(model.radius) + 3  # a footprint box's side, at most
    return (np.empty((2, beam, h, w), model.tpm.dtype),
            np.empty((beam, h, w), model.tpm.dtype), np.empty((h, w), model.tpm.dtype),
            _axis_inverse_counts(h), _axis_inverse_counts(w),
            np.empty((n_uav * box * box, 3)))


@planner.implements(planner.plan_root, DiffusionModel)
def _plan_root(model, work, e, depth):
    work[0][0, 0] = model.tpm[e]


@planner.implements(planner.plan_prepare, DiffusionModel)
def _plan_prepare(model, work, cur, b, d):
    """Plan b's map diffused once, for all its children (Eq. 1)."""
    _diffuse_one(work[0][cur, b], work[1][b], work[2], work[3], work[4])
    return 0.0


@planner.implements(planner.plan_score, DiffusionModel)
def _plan_score(model, work, b, d, mass, pose):
    """Each UAV's -ln(1 - p) on the diffused map with the earlier UAVs' misses applied in
    place, their cells saved and put back in reverse order after: a child costs its
    footprints, not a copy of the map (and the last UAV's misses, never read, are skipped)."""
    m, saved = work[1][b], work[5]
    radius = model.radius
    r2 = float(radius) * float(radius)
    h, w = m.shape
    n_uav = pose.shape[0]
    r = 0.0
    n_saved = 0
    for u in range(n_uav):
        x, y = pose[u, 0], pose[u, 1]
        r += _reward_term(model.precision * _footprint_sum(m, x, y, radius, r2))
        if u == n_uav - 1:
            break
        i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                if _in_footprint(i, j, x, y, r2):
                    saved[n_saved, 0], saved[n_saved, 1], saved[n_saved, 2] = i, j, m[i, j]
                    n_saved += 1
                    m[i, j] = _bayes(m[i, j], model.p_miss)
    for s in range(n_saved - 1, -1, -1):
        m[int(saved[s, 0]), int(saved[s, 1])] = saved[s, 2]
    return r, 0.0


@planner.implements(planner.plan_keep, DiffusionModel)
def _plan_keep(model, work, cur, b, nxt, c, d, pose, mass):
    """The kept child's map: its parent's diffused map after every UAV's miss (Eq. 2)."""
    m = work[0][nxt, c]
    m[:, :] = work[1][b]
    r2 = float(model.radius) * float(model.radius)
    for u in range(pose.shape[0]):
        _footprint_miss(m, pose[u, 0], pose[u, 1], model.radius, r2, model.p_miss)
