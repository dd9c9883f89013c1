"""The particle belief of E envs (`env.motion: particles`): its state, its drift scenarios and
fixed ensembles; `SearchVecEnv` orchestrates it, the kernels (`tagrl.env.particles`) compute.

A drift scenario (drawn per env at each reset, from the env's own stream) is a leeway model,
the one search planning uses for a drifting object (SAROPS, OpenDrift's Leeway): a current and
a wind (speed and direction), and per particle a start around the last known position and a
drift velocity current + wind * (downwind coefficient along it + crosswind coefficient across
it), both coefficients with noise, the crosswind side flipping once at an exponential time (a
jibe). What is assumed rather than modelled: the wind and current are constant over an episode
and the drift between jibes is straight, so a particle's position is a closed-form function of
time (K x 7 numbers per env, no trajectory stored). A fixed ensemble (`env.ensemble_file`)
replaces the scenarios with K given trajectories shared by every env.

    state per env: weights[K] (float64), params[7, K] (float32: drift scenarios; the step
    streams them, so half the bytes is nearly half the time) or the shared table's cells,
    the cell of each particle[K], the forecast's mean track [T + 1, 2], the hidden target's
    particle (true_target mode)
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tagrl.config import ConfigError, EnvConfig
from tagrl.env import particles
from tagrl.random_streams import EnvStreams

ENSEMBLE_MAX_BYTES = 2 << 30  # an ensemble file's positions: beyond this it is refused
DRIFT_DRAWS = 4  # per reset, after the scenario's datum and spread: current and wind, each
# a speed and a direction
PARTICLE_UNIFORMS = 6  # per particle: start (2), coefficient noise (2), crosswind side, jibe


def load_ensemble(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(positions float32[K, T, 2], weights float64[K] summing to 1) of an ensemble file, or a
    ConfigError naming what is wrong (one line: the file, the array, the rule)."""
    where = f"env.ensemble_file: {path}"
    shape, dtype = ensemble_header(path)
    if math.prod(shape) * dtype.itemsize > ENSEMBLE_MAX_BYTES:
        raise ConfigError(f"{where}: positions {list(shape)} of {dtype} are over "
                          f"{ENSEMBLE_MAX_BYTES >> 30} GiB")
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            positions = np.asarray(data["positions"])
            weights = np.asarray(data["weights"]) if "weights" in data.files else None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{where}: not a readable .npz ({exc})") from None
    if positions.ndim != 3 or positions.shape[2] != 2 or min(positions.shape[:2]) < 1:
        raise ConfigError(f"{where}: positions must be [K, T, 2] (x, y in cells), got "
                          f"{list(positions.shape)}")
    if not np.issubdtype(positions.dtype, np.number) or not np.isfinite(positions).all():
        raise ConfigError(f"{where}: positions must be finite numbers")
    k = positions.shape[0]
    if weights is None:
        weights = np.full(k, 1.0 / k)
    else:
        if weights.shape != (k,) or not np.issubdtype(weights.dtype, np.number):
            raise ConfigError(f"{where}: weights must be [K] = [{k}] numbers, got "
                              f"{weights.dtype}{list(weights.shape)}")
        if not np.isfinite(weights).all() or weights.min() < 0 or weights.sum() <= 0:
            raise ConfigError(f"{where}: weights must be finite, >= 0 and not all 0")
        weights = weights.astype(np.float64) / weights.sum()
    return np.ascontiguousarray(positions, np.float32), weights


def ensemble_header(path: str) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) of an ensemble file's `positions`, read from its .npy header alone (so
    a file too large for memory is refused before it is loaded), or a ConfigError."""
    where = f"env.ensemble_file: {path}"
    try:
        with zipfile.ZipFile(path) as z, z.open("positions.npy") as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(f)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(f)
    except KeyError:
        raise ConfigError(f"{where}: no `positions` array") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{where}: not a readable .npz ({exc})") from None
    return tuple(shape), np.dtype(dtype)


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
    return config.particles * (12 + 4 * particles.PARAMS) + track, 0


@dataclass(frozen=True)
class BeliefView:
    """What a planner may read of E envs' particle beliefs (live arrays: read, never write):
    it predicts the belief exactly (`particles.particle_plan_choices`)."""

    weights: np.ndarray  # [E, K] float64, after the envs' last step
    params: np.ndarray  # [E, PARAMS, K] float32 drift scenarios, or [0, PARAMS, 0]
    table_cells: np.ndarray  # [T, K] int32 a fixed ensemble's cells, or [0, 0]
    step: np.ndarray  # [E] int32: each env's step t


class ParticleBelief:
    """The particle state of `num_envs` envs, reset, stepped and read by `SearchVecEnv`."""

    def __init__(self, config: EnvConfig, num_envs: int, seed: int, env_ids: np.ndarray):
        self.config = config
        e, h, w = num_envs, config.height, config.width
        steps = config.max_steps + 1
        if config.ensemble_file:
            table, self._file_weights = load_ensemble(config.ensemble_file)
            k = table.shape[0]
            self.params = np.zeros((0, particles.PARAMS, 0), np.float32)
            self.prior = self._file_weights  # every reset's weights, before any search
            # computed once, shared by every env: the cells, and one forecast (the mean track)
            self.table_cells = np.empty(table.shape[1::-1], np.int32)
            track = np.empty((table.shape[1], 2), np.float64)
            particles.ensemble_cells(table, self.prior, h, w, self.table_cells, track)
            del table
            self._table_speed = np.hypot(*(track[-1] - track[0])) / max(len(track) - 1, 1)
            self.tracks = track[np.minimum(np.arange(steps), len(track) - 1)][None]
        else:
            k = config.particles
            self.table_cells = np.zeros((0, 0), np.int32)
            self._file_weights = None
            self.params = np.zeros((e, particles.PARAMS, k), np.float32)
            self.prior = np.full(k, 1.0 / k)
            self.tracks = np.zeros((e, steps, 2), np.float64)
        self.num_particles = k
        self.weights = np.zeros((e, k), np.float64)
        self.cells = np.zeros((e, k), np.int32)
        self.target = np.zeros(e, np.int64)  # the hidden target's particle (true_target)
        self.hist = np.zeros((2, h * w + 1), np.float64)  # scratch of the kernels
        self.factor = np.ones(h * w + 1, np.float64)
        self._streams = EnvStreams(seed, "particles", env_ids)

    def reset(self, mask: np.ndarray, scenario: np.ndarray, u_target: np.ndarray) -> None:
        """New beliefs for the envs in `mask`: `scenario` float64[M, 4 + DRIFT_DRAWS] of their
        draws (datum x, y, spread, the base's (unused here), current speed and direction,
        wind speed and direction), `u_target` float64[M] the hidden target's draw."""
        if self._file_weights is None:
            self._draw_scenarios(mask, scenario)
        self.weights[mask] = self.prior
        cdf = np.cumsum(self.prior)
        self.target[mask] = np.minimum(np.searchsorted(cdf, u_target * cdf[-1], side="right"),
                                       self.num_particles - 1)

    def _draw_scenarios(self, mask: np.ndarray, u: np.ndarray) -> None:
        cfg = self.config
        centre, sigma = datum(cfg, u), spread(cfg, u)
        current = _vectors(cfg.current_range, u[:, 4], u[:, 5])
        wind = _vectors(cfg.wind_range, u[:, 6], u[:, 7])
        draws = self._streams.draw_for(mask, PARTICLE_UNIFORMS * self.num_particles)
        out = np.empty((len(u), particles.PARAMS, self.num_particles), np.float32)
        particles.drift_params(draws.reshape(len(u), self.num_particles, PARTICLE_UNIFORMS),
                               centre, sigma, current, wind, np.asarray(cfg.leeway, np.float64),
                               out)
        self.params[mask] = out
        particles.datum_tracks(self.params, self.prior, mask, self.tracks)

    def drift_speed(self, mask: np.ndarray) -> np.ndarray:
        """[M] the forecast's drift speed (cells/step) of the envs in `mask`: the speed of the
        prior's mean velocity before the jibes (a fixed ensemble: its mean track's, end to
        end)."""
        if self.table_cells.shape[0]:
            return np.full(int(mask.sum()), self._table_speed)
        v = np.einsum("k,mxk->mx", self.prior, self.params[mask, 2:4].astype(np.float64))
        return np.hypot(v[:, 0], v[:, 1])

    def histogram(self, mask: np.ndarray, t: np.ndarray, tpm: np.ndarray, datum: np.ndarray
                  ) -> None:
        """tpm[mask] = the beliefs' histograms at their steps t, datum[mask] their forecast."""
        particles.particle_histogram(self.weights, self.params, self.table_cells, self.tracks,
                                     t, mask, self.cells, self.hist, tpm, datum)

    def positions(self, e: int, t: int) -> np.ndarray:
        """float64[K, 2]: where env e's particles are at step t (drift scenarios; a fixed
        ensemble keeps only its cells)."""
        if self.table_cells.shape[0]:
            raise ValueError("positions: a fixed ensemble keeps its cells, not its positions")
        p = self.params[e].astype(np.float64)
        before, after = np.minimum(t, p[6]), np.maximum(0.0, t - p[6])
        return np.stack([p[0] + p[2] * before + p[4] * after,
                         p[1] + p[3] * before + p[5] * after], -1)

    def view(self, step: np.ndarray) -> BeliefView:
        """The belief for a planner, its envs at steps `step` (the env's live counters)."""
        return BeliefView(self.weights, self.params, self.table_cells, step)

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The belief's running state, by name: the live arrays (`SearchVecEnv.state_dict`
        copies them, `load_state_dict` fills them). Its histogram is the env's TPM."""
        return {"belief_weights": self.weights, "belief_params": self.params,
                "belief_tracks": self.tracks, "belief_target": self.target,
                "belief_draws": self._streams.counters}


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


def _vectors(speeds: tuple[float, float], u_speed: np.ndarray, u_dir: np.ndarray) -> np.ndarray:
    """[M, 2] velocities of speeds uniform in `speeds` and directions uniform in [0, 2 pi)."""
    lo, hi = speeds
    speed = lo + (hi - lo) * u_speed
    angle = 2.0 * math.pi * u_dir
    return np.stack([speed * np.cos(angle), speed * np.sin(angle)], -1)
