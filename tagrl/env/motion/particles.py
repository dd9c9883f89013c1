"""The particle world (`env.motion: particles`): the belief about the target is an ensemble of
drifting particles with weights, and the map the networks see is its histogram.

A drift scenario (drawn per env at each reset, from the env's own stream) is a leeway model,
the one search planning uses for a drifting object (SAROPS, OpenDrift's Leeway): a current and
a wind (speed and direction), and per particle a start around the last known position and a
drift velocity current + wind * (downwind coefficient along it + crosswind coefficient across
it), both coefficients with noise, the crosswind side flipping once at an exponential time (a
jibe). What is assumed rather than modelled: the wind and current are constant over an episode
and the drift between jibes is straight, so a particle's position is a closed-form function of
time (K x 7 numbers per env, no trajectory stored). A fixed ensemble (`env.ensemble_file`, or
one given in memory) replaces the scenarios with K given trajectories shared by every env.

The kernels' layouts: `weights[E, K]` float64 (summing to 1 per env), and positions that are
a function of time, either parametric per env -- `params[E, PARAMS, K]` float32, one row per
parameter (so that the pass computing the cells streams each row and vectorises; half the
bytes of float64 is nearly half the time): start (x0, y0), drift velocity before the jibe
(vx1, vy1), after it (vx2, vy2) and the jibe's time, in cells and steps -- or, for a fixed
ensemble, its cells precomputed once, `table_cells[T, K]` int32 (time clamped to T - 1). A
particle's cell is i * W + j, or H * W when it is outside the area: it has left it, is in no
footprint and lands in the histogram's extra slot, which no footprint touches (so no pass
branches on it).

Per step and env, in the diffusion world's order: the particles move to t + 1 (one pass over
K writes their cells); one pass builds the weighted histogram; then each UAV in turn moves,
detects with p = precision * sum of the weights of the particles in its footprint (a particle
is in it when its cell is: the sensor model of `kernels._in_footprint`), earns -ln(1 - p),
and the weights of those particles are multiplied by the missed-detection probability tp
(Bayes' rule on particles), worked on the histogram's cells; one pass carries the per-cell
factors back to the weights, renormalised. The forecast's mean position (the datum) is not a
pass: it is the prior's, untouched by the search, so it is a closed-form track per env
computed at reset (`datum_tracks`). The planner predicts this belief exactly
(`ParticleModel`: a plan's belief is its weights, scattered once per level).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from tagrl.config import EnvConfig
from tagrl.env import planner
from tagrl.env.kernels import (_begin_step, _footprint_box, _in_footprint, _move_in_place,
                               _reward_term, target_detected)
from tagrl.env.motion.base import Kinematics, World
from tagrl.env.priors import Ensemble, ensemble_header, load_ensemble
from tagrl.env.scenarios import datum, spread
from tagrl.random_streams import EnvStreams

PARAMS = 7  # x0, y0, vx1, vy1, vx2, vy2, t_jibe
DRIFT_DRAWS = 4  # per reset, after the scenario's datum, spread and base: current and wind,
# each a speed and a direction
PARTICLE_UNIFORMS = 6  # per particle: start (2), coefficient noise (2), crosswind side, jibe


def belief_bytes(config: EnvConfig) -> tuple[int, int]:
    """(per env, shared) bytes of the beliefs (0, 0 in the diffusion world): per particle its
    weight and cell and its drift parameters, or for a fixed ensemble the table (while its
    cells are computed) and its cells, shared; the forecast's track."""
    if config.motion != "particles":
        return 0, 0
    track = 16 * (config.max_steps + 1)
    if config.ensemble_file:
        shape, _ = ensemble_header(config.ensemble_file)
        return shape[0] * 12, 4 * math.prod(shape) + 4 * math.prod(shape[:2]) + track
    return config.particles * (12 + 4 * PARAMS) + track, 0


class ParticleModel(NamedTuple):
    """The particle world as the planner's model: E envs' beliefs and the sensor."""

    weights: np.ndarray  # [E, K] float64, after the envs' last step (live)
    params: np.ndarray  # [E, PARAMS, K] float32 drift scenarios, or [0, PARAMS, 0]
    table_cells: np.ndarray  # [T, K] int32 a fixed ensemble's cells, or [0, 0]
    t: np.ndarray  # [E] int32: each env's step (live)
    radius: int
    p_miss: float
    precision: float
    h: int
    w: int


class ParticleMotion:
    """The particle belief over the env's `world` (E envs): drift scenarios drawn per env from
    streams keyed by `seed` and `env_ids`, or a fixed ensemble (`env.ensemble_file`, or the
    given `prior`)."""

    def __init__(self, config: EnvConfig, world: World, seed: int, env_ids: np.ndarray,
                 prior: Ensemble | None = None):
        self.config, self.world = config, world
        e, h, w = world.tpm.shape
        steps = config.max_steps + 1
        if prior is None and config.ensemble_file:
            prior = load_ensemble(config.ensemble_file)
        self._fixed = prior is not None
        if prior is not None:
            k = prior.positions.shape[0]
            self.params = np.zeros((0, PARAMS, 0), np.float32)
            self.prior = prior.weights  # every reset's weights, before any search
            # computed once, shared by every env: the cells, and one forecast (the mean track)
            table = prior.positions
            self.table_cells = np.empty(table.shape[1::-1], np.int32)
            track = np.empty((table.shape[1], 2), np.float64)
            ensemble_cells(table, self.prior, h, w, self.table_cells, track)
            self._table_speed = np.hypot(*(track[-1] - track[0])) / max(len(track) - 1, 1)
            self.tracks = track[np.minimum(np.arange(steps), len(track) - 1)][None]
        else:
            k = config.particles
            self.table_cells = np.zeros((0, 0), np.int32)
            self.params = np.zeros((e, PARAMS, k), np.float32)
            self.prior = np.full(k, 1.0 / k)
            self.tracks = np.zeros((e, steps, 2), np.float64)
        self.num_particles = k
        self.scenario_draws = 4 + DRIFT_DRAWS  # tagrl.env.scenarios' four, then the drift's
        self.weights = np.zeros((e, k), np.float64)
        self.cells = np.zeros((e, k), np.int32)
        self.target = np.zeros(e, np.int64)  # the hidden target's particle (true_target)
        self.hist = np.zeros((2, h * w + 1), np.float64)  # scratch of the kernels
        self.factor = np.ones(h * w + 1, np.float64)
        self._streams = EnvStreams(seed, "particles", env_ids)
        self._model = ParticleModel(self.weights, self.params, self.table_cells, world.t,
                                    config.sensor_radius, config.p_miss,
                                    config.detection_precision, h, w)

    def reset(self, mask: np.ndarray, u_scenario: np.ndarray, u_target: np.ndarray) -> None:
        """New beliefs for the envs in `mask`: u_scenario float64[M, 4 + DRIFT_DRAWS] (datum
        x, y, spread, the base's (unused here), current speed and direction, wind speed and
        direction), the hidden target's particle drawn by u_target float64[M]; their
        histograms and forecasts at step 0 written to the world."""
        if not self._fixed:
            self._draw_scenarios(mask, u_scenario)
        self.weights[mask] = self.prior
        cdf = np.cumsum(self.prior)
        self.target[mask] = np.minimum(np.searchsorted(cdf, u_target * cdf[-1], side="right"),
                                       self.num_particles - 1)
        w = self.world
        particle_histogram(self.weights, self.params, self.table_cells, self.tracks,
                           np.zeros_like(w.t), mask, self.cells, self.hist, w.tpm, w.datum)

    def _draw_scenarios(self, mask: np.ndarray, u: np.ndarray) -> None:
        cfg = self.config
        centre, sigma = datum(cfg, u), spread(cfg, u)
        current = _vectors(cfg.current_range, u[:, 4], u[:, 5])
        wind = _vectors(cfg.wind_range, u[:, 6], u[:, 7])
        draws = self._streams.draw_for(mask, PARTICLE_UNIFORMS * self.num_particles)
        out = np.empty((len(u), PARAMS, self.num_particles), np.float32)
        drift_params(draws.reshape(len(u), self.num_particles, PARTICLE_UNIFORMS), centre,
                     sigma, current, wind, np.asarray(cfg.leeway, np.float64), out)
        self.params[mask] = out
        datum_tracks(self.params, self.prior, mask, self.tracks)

    def step(self, controls: np.ndarray, active: np.ndarray, kin: Kinematics) -> None:
        cfg, w = self.config, self.world
        particle_step(self.weights, self.params, self.table_cells, self.tracks, self.cells,
                      w.tpm, w.datum, self.hist, self.factor, w.pos, w.heading, w.speed, w.t,
                      controls, active, kin.max_turn, kin.max_accel, kin.min_speed,
                      kin.max_speed, cfg.sensor_radius, cfg.p_miss, cfg.detection_precision,
                      cfg.max_steps, w.reward, w.detect_p, w.terminated)

    def target_found(self, active: np.ndarray, u_walk: np.ndarray, u_detect: np.ndarray
                     ) -> np.ndarray:
        """The target is particle target[e], in its cell after the step: it drifts as its
        particle does (u_walk unused); one that left the area is seen by nobody."""
        cfg = self.config
        cells = self.cells[np.arange(len(self.target)), self.target].astype(np.int64)
        cells[cells >= cfg.height * cfg.width] = -1
        return target_detected(cells, self.world.pos, active, u_detect, cfg.sensor_radius,
                               cfg.detection_precision, cfg.width)

    def drift_speed(self, mask: np.ndarray) -> np.ndarray:
        """The speed of the prior's mean velocity before the jibes (a fixed ensemble: its mean
        track's, end to end)."""
        if self._fixed:
            return np.full(int(mask.sum()), self._table_speed)
        v = np.einsum("k,mxk->mx", self.prior, self.params[mask, 2:4].astype(np.float64))
        return np.hypot(v[:, 0], v[:, 1])

    def positions(self, e: int, t: int) -> np.ndarray:
        """float64[K, 2]: where env e's particles are at step t (drift scenarios; a fixed
        ensemble keeps only its cells)."""
        if self._fixed:
            raise ValueError("positions: a fixed ensemble keeps its cells, not its positions")
        p = self.params[e].astype(np.float64)
        before, after = np.minimum(t, p[6]), np.maximum(0.0, t - p[6])
        return np.stack([p[0] + p[2] * before + p[4] * after,
                         p[1] + p[3] * before + p[5] * after], -1)

    def plan_model(self) -> ParticleModel:
        return self._model

    def state_arrays(self) -> dict[str, np.ndarray]:
        """Its histogram is the env's TPM, kept by the env."""
        return {"belief_weights": self.weights, "belief_params": self.params,
                "belief_tracks": self.tracks, "belief_target": self.target,
                "belief_draws": self._streams.counters}


def _vectors(speeds: tuple[float, float], u_speed: np.ndarray, u_dir: np.ndarray) -> np.ndarray:
    """[M, 2] velocities of speeds uniform in `speeds` and directions uniform in [0, 2 pi)."""
    lo, hi = speeds
    speed = lo + (hi - lo) * u_speed
    angle = 2.0 * math.pi * u_dir
    return np.stack([speed * np.cos(angle), speed * np.sin(angle)], -1)


# ------------------------------------------------------------------------------- kernels
@njit(cache=True, inline="always")
def _write_cells(params, table_cells, e, t, cells, h, w):
    """cells[K] = each particle of env e's cell at step t (H * W outside the area)."""
    out = h * w
    k_count = cells.shape[0]
    if table_cells.shape[0] > 0:
        row = table_cells[min(t, table_cells.shape[0] - 1)]
        for k in range(k_count):
            cells[k] = row[k]
        return
    tt = float(t)
    wf, hf = float(w), float(h)
    for k in range(k_count):
        tj = np.float64(params[e, 6, k])
        before = min(tt, tj)
        after = max(0.0, tt - tj)
        x = (np.float64(params[e, 0, k]) + np.float64(params[e, 2, k]) * before
             + np.float64(params[e, 4, k]) * after)
        y = (np.float64(params[e, 1, k]) + np.float64(params[e, 3, k]) * before
             + np.float64(params[e, 5, k]) * after)
        inside = (x >= 0.0) & (x < wf) & (y >= 0.0) & (y < hf)
        c = np.int32(y) * np.int32(w) + np.int32(x)
        cells[k] = c if inside else out


@njit(cache=True, inline="always")
def _scatter(row_w, row_c, hist):
    """hist[0] = the weights row_w[K] summed by their cells row_c[K] (hist float64[2, H * W +
    1]; the last slot: outside the area); returns their total. Even and odd particles go to
    two histograms, then merged: two chains of adds through memory instead of one (1.3x
    here)."""
    hist[:, :] = 0.0
    even, odd = hist[0], hist[1]
    k_count = row_w.shape[0]
    for k in range(0, k_count - 1, 2):  # unsigned: no negative-index wraparound
        even[np.uint32(row_c[k])] += row_w[k]
        odd[np.uint32(row_c[k + 1])] += row_w[k + 1]
    if k_count % 2:
        even[np.uint32(row_c[k_count - 1])] += row_w[k_count - 1]
    a0 = a1 = 0.0  # two sums: not one chain of dependent adds
    n = even.shape[0]
    for c in range(0, n - 1, 2):
        even[c] += odd[c]
        even[c + 1] += odd[c + 1]
        a0 += even[c]
        a1 += even[c + 1]
    if n % 2:
        even[n - 1] += odd[n - 1]
        a0 += even[n - 1]
    return a0 + a1


@njit(cache=True, nogil=True)
def particle_histogram(weights, params, table_cells, tracks, t, mask, cells, hist, tpm, datum):
    """tpm[e] (and cells[e], datum[e]) of the envs in `mask` at their step t[e], normalised
    by the total weight: the belief a reset shows. hist float64[2, H * W + 1] scratch."""
    e_count, h, w = tpm.shape
    for e in range(e_count):
        if not mask[e]:
            continue
        _write_cells(params, table_cells, e, t[e], cells[e], h, w)
        total = _scatter(weights[e], cells[e], hist)
        scale = 1.0 / total if total > 0.0 else 0.0
        _write_tpm(hist[0], scale, tpm, e)
        _write_datum(tracks, e, t[e], datum)


@njit(cache=True, inline="always")
def _write_tpm(hist, scale, tpm, e):
    flat = tpm[e].reshape(-1)
    for c in range(flat.shape[0]):
        flat[c] = hist[c] * scale


@njit(cache=True, inline="always")
def _write_datum(tracks, e, t, datum):
    """datum[e] = the forecast's mean position at step t: tracks[E or 1, T + 1, 2]."""
    row = tracks[e if tracks.shape[0] > 1 else 0]
    s = min(t, row.shape[0] - 1)
    datum[e, 0] = row[s, 0]
    datum[e, 1] = row[s, 1]


@njit(cache=True, nogil=True)
def particle_step(weights, params, table_cells, tracks, cells, tpm, datum, hist2, factor, pos,
                  heading, speed, t, controls, active, max_turn, max_accel, min_speed,
                  max_speed, radius, p_miss, precision, max_steps, reward, detect_p, terminated):
    """One step of every active env, in place (the particle world's `diffusion.step_kernel`).

    weights float64[E, K], cells int32[E, K] (written: each particle's cell after the step),
    tpm float32[E, H, W] (written: the normalised histogram after the step), datum
    float64[E, 2] (written: the forecast's mean position, from `tracks`), hist
    float64[2, H * W + 1] and factor float64[H * W + 1] scratch (factor all ones, and left
    so). Writes reward[E], detect_p[E, N] and terminated[E]; inactive envs are left untouched
    with reward 0."""
    e_count, h, w = tpm.shape
    n_uav = heading.shape[1]
    r2 = float(radius) * float(radius)
    for e in range(e_count):
        if not _begin_step(e, active, reward, terminated, detect_p):
            continue
        _write_cells(params, table_cells, e, t[e] + 1, cells[e], h, w)
        mass = _scatter(weights[e], cells[e], hist2)
        hist = hist2[0]
        r = 0.0
        for u in range(n_uav):
            x, y = _move_in_place(pos, heading, speed, controls, e, u, max_turn, max_accel,
                                  min_speed, max_speed, w, h)
            i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
            seen = 0.0
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    if _in_footprint(i, j, x, y, r2):
                        seen += hist[i * w + j]
            p = precision * seen / mass if mass > 0.0 else 0.0
            detect_p[e, u] = p
            r += _reward_term(p)
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    if _in_footprint(i, j, x, y, r2):
                        hist[i * w + j] *= p_miss
            mass -= (1.0 - p_miss) * seen
        scale = 1.0 / mass if mass > 0.0 else 0.0
        _carry_back(weights[e], weights[e], cells[e], factor, pos[e], radius, r2, p_miss, scale,
                    h, w)
        _write_tpm(hist, scale, tpm, e)
        reward[e] = r
        t[e] += 1
        terminated[e] = t[e] >= max_steps
        _write_datum(tracks, e, t[e], datum)


@njit(cache=True, inline="always")
def _carry_back(src, dst, row_c, factor, pose, radius, r2, p_miss, scale, h, w):
    """dst[K] = src[K] * tp^(the number of footprints of the UAVs at pose[N, >= 2] holding
    each particle's cell row_c[k]) * scale: the team's misses carried from the cells to the
    particles. factor float64[H * W + 1] of ones, left so."""
    for u in range(pose.shape[0]):
        x, y = float(pose[u, 0]), float(pose[u, 1])
        i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                if _in_footprint(i, j, x, y, r2):
                    factor[i * w + j] *= p_miss
    for k in range(src.shape[0]):
        dst[k] = src[k] * factor[np.uint32(row_c[k])] * scale
    for u in range(pose.shape[0]):  # back to ones: only the footprints' cells moved
        x, y = float(pose[u, 0]), float(pose[u, 1])
        i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                factor[i * w + j] = 1.0


@njit(cache=True, nogil=True)
def datum_tracks(params, prior, mask, tracks):
    """tracks[e, t] = sum_k prior[k] * position of particle k at t, t = 0..T, for the envs
    in `mask`: the forecast's mean position, in closed form. Particle k is at x0 + v1 min(t,
    tj) + v2 max(0, t - tj); grouped by the first step b = floor(tj) + 1 after its jibe, the
    sum is X0 + t (V1 - V1(b <= t)) + B(b <= t) + t V2(b <= t), with V1, V2 and B = (v1 - v2) tj
    prior-weighted sums and (b <= t) their cumulative sums over b: O(K + T) per env."""
    steps = tracks.shape[1]
    for e in range(params.shape[0]):
        if not mask[e]:
            continue
        jibed = np.zeros((steps, 6))  # per b: V1 (x, y), B (x, y), V2 (x, y)
        x0 = y0 = v1x = v1y = 0.0
        for k in range(params.shape[2]):
            p = prior[k]
            x0 += p * np.float64(params[e, 0, k])
            y0 += p * np.float64(params[e, 1, k])
            ax, ay = np.float64(params[e, 2, k]), np.float64(params[e, 3, k])
            v1x += p * ax
            v1y += p * ay
            tj = np.float64(params[e, 6, k])
            if tj < steps - 1:
                b = int(tj) + 1  # tj >= 0
                bx, by = np.float64(params[e, 4, k]), np.float64(params[e, 5, k])
                jibed[b, 0] += p * ax
                jibed[b, 1] += p * ay
                jibed[b, 2] += p * (ax - bx) * tj
                jibed[b, 3] += p * (ay - by) * tj
                jibed[b, 4] += p * bx
                jibed[b, 5] += p * by
        acc = np.zeros(6)
        for s in range(steps):
            for j in range(6):
                acc[j] += jibed[s, j]
            tt = float(s)
            tracks[e, s, 0] = x0 + tt * (v1x - acc[0]) + acc[2] + tt * acc[4]
            tracks[e, s, 1] = y0 + tt * (v1y - acc[1]) + acc[3] + tt * acc[5]


@njit(cache=True, nogil=True)
def ensemble_cells(table, weights, h, w, cells, track):
    """A fixed ensemble's table[K, T, 2] (x, y in cells) as cells[T, K] (i * W + j, H * W
    outside the area) and its weighted mean track[T, 2]: computed once, shared by every env."""
    for s in range(table.shape[1]):
        sx = sy = 0.0
        for k in range(table.shape[0]):
            x, y = np.float64(table[k, s, 0]), np.float64(table[k, s, 1])
            sx += weights[k] * x
            sy += weights[k] * y
            inside = 0.0 <= x < w and 0.0 <= y < h
            cells[s, k] = int(y) * w + int(x) if inside else h * w
        track[s, 0] = sx
        track[s, 1] = sy


@njit(cache=True, nogil=True)
def drift_params(u, centre, sigma, current, wind, leeway, out):
    """Particles of M scenarios from their uniforms, in place: out[M, PARAMS, K].

    u float64[M, K, 6] uniforms; out float32 (or float64); centre[M, 2] the last known
    position, sigma[M] its spread
    (cells); current[M, 2] and wind[M, 2] velocities (cells/step); leeway = (downwind
    coefficient, crosswind coefficient, relative noise, jibe rate per step). Each particle
    starts at centre + sigma * N(0, I) (Box-Muller on u[..., 0:2]), drifts at current +
    wind * (L_d along the wind + s L_c across it), its coefficients each times (1 + noise N(0, 1))
    (u[..., 2:4]), with the crosswind side s = +-1 (u[..., 4]) flipping once, at an
    exponential time of the jibe rate (u[..., 5]; never if the rate is 0)."""
    l_down, l_cross, noise, rate = leeway[0], leeway[1], leeway[2], leeway[3]
    for s in range(out.shape[0]):
        wx, wy = wind[s, 0], wind[s, 1]
        for k in range(out.shape[2]):
            radius = math.sqrt(-2.0 * math.log(u[s, k, 0]))
            out[s, 0, k] = centre[s, 0] + sigma[s] * radius * math.cos(2.0 * math.pi * u[s, k, 1])
            out[s, 1, k] = centre[s, 1] + sigma[s] * radius * math.sin(2.0 * math.pi * u[s, k, 1])
            g = math.sqrt(-2.0 * math.log(u[s, k, 2]))
            n1 = g * math.cos(2.0 * math.pi * u[s, k, 3])
            n2 = g * math.sin(2.0 * math.pi * u[s, k, 3])
            down = l_down * (1.0 + noise * n1)
            cross = l_cross * (1.0 + noise * n2) * (1.0 if u[s, k, 4] < 0.5 else -1.0)
            # the crosswind direction is the wind's turned by +90 degrees
            out[s, 2, k] = current[s, 0] + down * wx - cross * wy
            out[s, 3, k] = current[s, 1] + down * wy + cross * wx
            out[s, 4, k] = current[s, 0] + down * wx + cross * wy
            out[s, 5, k] = current[s, 1] + down * wy - cross * wx
            out[s, 6, k] = -math.log(u[s, k, 5]) / rate if rate > 0.0 else 1e30  # float32 too


# ------------------------------------------------------------- the planner's model of it
@planner.implements(planner.plan_work, ParticleModel)
def _plan_work(model, beam, joints, depth, n_uav):
    """(future[depth, K]: the particles' cells at t + 1, t + 2, ..., plans[2, beam, K]: this
    level's plans' weights and the next's, the histogram's and the factors' scratch)."""
    k = model.weights.shape[1]
    size = model.h * model.w + 1
    return (np.empty((depth, k), np.int32), np.empty((2, beam, k)),
            np.zeros((2, size)), np.ones(size))


@planner.implements(planner.plan_root, ParticleModel)
def _plan_root(model, work, e, depth):
    """The particles' cells at the next `depth` steps, and env e's weights as plan 0."""
    for d in range(depth):
        _write_cells(model.params, model.table_cells, e, model.t[e] + 1 + d, work[0][d],
                     model.h, model.w)
    work[1][0, 0] = model.weights[e]


@planner.implements(planner.plan_prepare, ParticleModel)
def _plan_prepare(model, work, cur, b, d):
    """Plan b's weights scattered on the cells of step d: one pass over K for its children."""
    return _scatter(work[1][cur, b], work[0][d], work[2])


@planner.implements(planner.plan_score, ParticleModel)
def _plan_score(model, work, b, d, mass, pose):
    """Each UAV's -ln(1 - p) on the histogram, a cell in m earlier UAVs' footprints holding
    tp^m of its weight; the histogram is left as it is."""
    hist = work[2][0]
    radius, h, w = model.radius, model.h, model.w
    r2 = float(radius) * float(radius)
    r = 0.0
    for u in range(pose.shape[0]):
        x, y = pose[u, 0], pose[u, 1]
        i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
        seen = 0.0
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                if _in_footprint(i, j, x, y, r2):
                    f = 1.0
                    for v in range(u):
                        if _in_footprint(i, j, pose[v, 0], pose[v, 1], r2):
                            f *= model.p_miss
                    seen += hist[i * w + j] * f
        p = model.precision * seen / mass if mass > 0.0 else 0.0
        r += _reward_term(p)
        mass -= (1.0 - model.p_miss) * seen
    return r, mass


@planner.implements(planner.plan_keep, ParticleModel)
def _plan_keep(model, work, cur, b, nxt, c, d, pose, mass):
    """The kept child's weights: its parent's with the team's misses carried to the particles
    (one pass over K), renormalised by the mass `plan_score` left."""
    r2 = float(model.radius) * float(model.radius)
    _carry_back(work[1][cur, b], work[1][nxt, c], work[0][d], work[3], pose, model.radius,
                r2, model.p_miss, 1.0 / mass if mass > 0.0 else 0.0, model.h, model.w)
