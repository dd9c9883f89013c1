"""SearchVecEnv: E search environments in preallocated arrays; the numba kernels do the work.

The class only orchestrates: it owns the arrays, maps actions to controls, has its world's
motion (`tagrl.env.motion`: the diffusion world or the particle world) step the belief and
the UAVs, keeps the final observation of envs that terminated, auto-resets them and keeps
per-env step counters. Arrays returned by `reset`/`step` are views of the env's own buffers
(PufferLib / EnvPool style): copy what you keep past the next `step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from tagrl.config import ConfigError, EnvConfig
from tagrl.env import kernels
from tagrl.env.motion import Kinematics, Prior, World, make_motion
from tagrl.env.scenarios import BASE_DRAW, SCENARIO_FIELDS, spread
from tagrl.random_streams import EnvStreams

DISCRETE_ACTIONS = ("forward", "left", "right")
# state that checkpoints of format 2 written before it existed lack
_SINCE_FORMAT_2 = {"_datum", "scenario"}
# (turn, accel) fractions per discrete action; +turn rotates from +x towards +y.
DISCRETE_CONTROLS = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0]], np.float32)


@dataclass(frozen=True)
class SearchObs:
    """Observations of E envs, N agents. The TPM is stored once per env, not per agent."""

    tpm: np.ndarray  # [E, H, W] float32, shared by the N agents and the critic
    agent: np.ndarray  # [E, N, Da] float32: all poses, own one-hot id [, remaining time]
    state: np.ndarray  # [E, Ds] float32: all poses [, remaining time] (critic, with tpm)
    # [E, 2] float64: the forecast's mean target position (x, y) at each env's step -- what a
    # search planner knows before searching: the loss point in the diffusion world (which
    # does not drift), the prior mean of the particles in the particle world
    datum: np.ndarray | None = None
    # the world's belief as the planner's exact model (`Motion.plan_model`: live arrays, read
    # only; None in final observations)
    belief: NamedTuple | None = None


@dataclass(frozen=True)
class StepInfo:
    """Per-env extras of one step; episode fields are valid where `terminated`."""

    final_obs: SearchObs  # observation of the terminal state, before the auto-reset
    detection_p: np.ndarray  # [E, N] float32: p_t^u of each UAV this step (Eq. 5)
    episode_return: np.ndarray  # [E] float64: R = sum of rewards of the finished episode
    found_probability: np.ndarray  # [E] float64: 1 - exp(-R), the paper's found-probability
    expected_detections: np.ndarray  # [E] float64: sum over steps and UAVs of p_t^u (algorithm.md)
    target_found: np.ndarray  # [E] bool: true_target mode, hidden target detected
    time_to_find: np.ndarray  # [E] int32: step of first detection (1-based), -1 if never
    # [E, 3] float64: the finished episode's scenario (SCENARIO_FIELDS), for stratified reports
    scenario: np.ndarray | None = None


def pose_width(config: EnvConfig) -> int:
    """Pose features per UAV in the agent and state vectors (`kernels.write_features`)."""
    return kernels.POSE_FEATURES + (config.action_mode == "continuous")


def observation_sizes(config: EnvConfig) -> tuple[int, int]:
    """(Da, Ds): lengths of the agent and state feature vectors."""
    per_uav = pose_width(config)
    time = int(config.observe_time)
    n = config.num_uavs
    return n * per_uav + n + time, n * per_uav + time


def speed_limits(config: EnvConfig) -> tuple[float, float]:
    """(min, max) speed: the configured range in continuous mode; [speed, speed] in discrete
    mode, where the kinematics kernel then keeps the speed constant."""
    if config.action_mode == "continuous":
        return config.min_speed, config.max_speed
    return config.speed, config.speed


def pose_features(config: EnvConfig, pos: np.ndarray, heading: np.ndarray, speed: np.ndarray,
                  remaining: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The observation's (agent[B, N, Da], state[B, Ds]) features of B envs' poses, as the env
    writes them: pos[B, N, 2] in cells, heading[B, N] in radians, speed[B, N] in cells/step,
    `remaining` the fraction of the episode left (needed if `config.observe_time`)."""
    b = len(pos)
    da, ds = observation_sizes(config)
    agent, state = np.zeros((b, config.num_uavs, da), np.float32), np.zeros((b, ds), np.float32)
    steps = np.full(b, (1.0 - (remaining or 0.0)) * config.max_steps)
    lo, hi = speed_limits(config)
    kernels.write_features(
        np.ascontiguousarray(pos, np.float32), np.ascontiguousarray(heading, np.float32),
        np.ascontiguousarray(speed, np.float32), steps, config.width, config.height, lo, hi,
        config.max_steps, config.action_mode == "continuous", config.observe_time, agent, state)
    return agent, state


class SearchVecEnv:
    """E independent search environments stepped together.

    `step(actions)` takes int[E, N] in {0: forward, 1: left, 2: right} (discrete) or
    float32[E, N, 2] (acceleration, turn rate) in [-1, 1] (continuous; clipped). Episodes last
    `max_steps` and end *terminated*; envs auto-reset, their final observation in
    `StepInfo.final_obs`. `step(actions, active=mask)` advances only the envs in `mask`, which
    is how a TAGRL warm-up puts env groups at different time offsets (`step_count` tells).

    Randomness (random start poses, the true target) comes from per-env counter-based streams
    keyed by `seed` and each env's global index `env_ids[e]` (default 0..E-1): env i behaves the
    same in any `SearchVecEnv` that holds it, which lets a Ray worker step a slice of the envs
    of a single-process run and reproduce it exactly. `prior` is the belief to start from when
    it is given in memory rather than read from the config's file (a mission's: a map
    float32[H, W] summing to 1, or a particle `Ensemble`).
    """

    def __init__(self, config: EnvConfig, num_envs: int, seed: int | None = None,
                 env_ids: np.ndarray | None = None, prior: Prior | None = None):
        config.validate()
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs: must be an integer >= 1, got {num_envs!r}")
        env_ids = np.arange(num_envs) if env_ids is None else np.asarray(env_ids)
        if env_ids.shape != (num_envs,) or not np.issubdtype(env_ids.dtype, np.integer):
            raise ValueError(f"env_ids: needs int[{num_envs}], got "
                             f"{env_ids.dtype}{list(env_ids.shape)}")
        if config.initial_map == "given" and prior is None:
            raise ConfigError("env.initial_map: given is a belief handed to the env in memory "
                              "(a mission's); a config chooses point, gaussian or file")
        if prior is not None and config.initial_map != "given":
            raise ValueError("prior: a belief handed to the env needs env.initial_map: given")
        self.config = config
        self.num_envs = num_envs
        self.num_agents = config.num_uavs
        e, n, h, w = num_envs, config.num_uavs, config.height, config.width
        self.agent_dim, self.state_dim = observation_sizes(config)
        self.continuous = config.action_mode == "continuous"
        lo, hi = speed_limits(config)
        self._kinematics = Kinematics(math.radians(config.max_turn_deg),
                                      config.max_accel if self.continuous else 0.0, lo, hi)
        seed = config.seed if seed is None else seed
        # One draw per reset of an env (poses, target, scenario) and one per step (target walk).
        self._start_streams = EnvStreams(seed, "env-start", env_ids)
        self._walk_streams = EnvStreams(seed, "target-walk", env_ids)

        # State, preallocated.
        self.tpm = np.zeros((e, h, w), np.float32)
        self.pos = np.zeros((e, n, 2), np.float32)
        self.heading = np.zeros((e, n), np.float32)
        self.speed = np.zeros((e, n), np.float32)
        self.step_count = np.zeros(e, np.int32)
        self._agent_vec = np.zeros((e, n, self.agent_dim), np.float32)
        self._state_vec = np.zeros((e, self.state_dim), np.float32)
        self._return = np.zeros(e, np.float64)
        self._detections = np.zeros(e, np.float64)
        self._found_step = np.full(e, -1, np.int32)
        self._datum = np.zeros((e, 2), np.float64)
        # Step outputs, preallocated.
        self._reward = np.zeros(e, np.float32)
        self._terminated = np.zeros(e, np.bool_)
        self._detect_p = np.zeros((e, n), np.float32)
        self._controls = np.zeros((e, n, 2), np.float32)
        self._all_active = np.ones(e, np.bool_)
        # the belief: the map itself (diffusion) or drifting particles whose histogram it is
        self.motion = make_motion(
            config, World(self.tpm, self._datum, self.pos, self.heading, self.speed,
                          self.step_count, self._reward, self._detect_p, self._terminated),
            seed, env_ids, prior)
        # Final observations of envs that terminated in the last step, and their episode stats.
        self._final_tpm = np.zeros((e, h, w), np.float32)
        self._final_agent = np.zeros((e, n, self.agent_dim), np.float32)
        self._final_state = np.zeros((e, self.state_dim), np.float32)
        self._ep_return = np.zeros(e, np.float64)
        self._ep_detections = np.zeros(e, np.float64)
        self._ep_found = np.zeros(e, np.bool_)
        self._ep_time_to_find = np.full(e, -1, np.int32)
        self.scenario = np.zeros((e, len(SCENARIO_FIELDS)), np.float64)  # running episodes'
        self._ep_scenario = np.zeros((e, len(SCENARIO_FIELDS)), np.float64)
        self._final_datum = np.zeros((e, 2), np.float64)
        self.obs = SearchObs(self.tpm, self._agent_vec, self._state_vec, self._datum,
                             self.motion.plan_model())
        self._final_obs = SearchObs(self._final_tpm, self._final_agent, self._final_state,
                                    self._final_datum)

    # ----------------------------------------------------------------------- public API
    @property
    def map_shape(self) -> tuple[int, int]:
        return self.config.height, self.config.width

    def reset(self, seed: int | None = None) -> SearchObs:
        """Reset every env to t = 0; `seed` restarts the env's random streams from it."""
        if seed is not None:
            self._start_streams.reseed(seed)
            self._walk_streams.reseed(seed)
        self._reset_envs(np.ones(self.num_envs, np.bool_))
        self._write_features()
        return self.obs

    def step(
        self, actions: np.ndarray, active: np.ndarray | None = None
    ) -> tuple[SearchObs, np.ndarray, np.ndarray, StepInfo]:
        """Advance the active envs one step: returns (obs, reward[E], terminated[E], info)."""
        self._set_controls(actions)
        active = self._check_active(active)
        self.motion.step(self._controls, active, self._kinematics)
        if self.config.true_target:
            u = self._walk_streams.draw(1 + self.num_agents, advance=active)
            found = self.motion.target_found(active, u[:, 0], u[:, 1:])
            first = found & (self._found_step < 0)
            self._found_step[first] = self.step_count[first]
        self._return += self._reward
        self._detections += self._detect_p.sum(axis=1)
        self._write_features()
        done = self._terminated
        if done.any():
            self._finish_episodes(done)
        info = StepInfo(
            final_obs=self._final_obs,
            detection_p=self._detect_p,
            episode_return=self._ep_return,
            found_probability=1.0 - np.exp(-self._ep_return),
            expected_detections=self._ep_detections,
            target_found=self._ep_found,
            time_to_find=self._ep_time_to_find,
            scenario=self._ep_scenario,
        )
        return self.obs, self._reward, self._terminated, info

    def step_at(self, pos: np.ndarray, heading: np.ndarray
                ) -> tuple[SearchObs, np.ndarray, np.ndarray, StepInfo]:
        """`step` with the UAVs where they report being, pos[E, N, 2] (cells) and heading
        [E, N] (radians), instead of where actions would take them: the belief's motion and
        each UAV's look from there (real UAVs flying a mission, `tagrl.mission.session`).
        The speed feature (continuous mode) reads 0 in a final observation."""
        e, n = self.num_envs, self.num_agents
        pos, heading = np.asarray(pos, np.float32), np.asarray(heading, np.float32)
        if pos.shape != (e, n, 2) or heading.shape != (e, n):
            raise ValueError(f"step_at: needs pos[{e}, {n}, 2] and heading[{e}, {n}], got "
                             f"{list(pos.shape)} and {list(heading.shape)}")
        self.pos[...], self.heading[...] = pos, heading
        still = (np.zeros((e, n, 2), np.float32) if self.continuous
                 else np.zeros((e, n), np.int64))
        kin = self._kinematics
        # the kinematics leave every UAV in place
        self._kinematics = Kinematics(kin.max_turn, kin.max_accel, 0.0, 0.0)
        try:
            out = self.step(still)
        finally:
            self._kinematics = kin
            self.speed[...] = min(max(self.config.speed, kin.min_speed), kin.max_speed)
            self._write_features()
        return out

    def next_poses(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(pos[E, N, 2], heading[E, N]) where `actions` would take the UAVs from where they
        are, the env unchanged (a mission's waypoints)."""
        self._set_controls(actions)
        kin = self._kinematics
        pos, heading, _ = kernels.move_uavs(
            self.pos, self.heading, self.speed, self._controls, kin.max_turn, kin.max_accel,
            kin.min_speed, kin.max_speed, self.config.width, self.config.height)
        return pos, heading

    def footprints(self) -> np.ndarray:
        """bool[E, N, H, W]: each UAV's current sensor footprint (for tests and rendering)."""
        h, w = self.map_shape
        flat = kernels.footprint_mask(self.pos.reshape(-1, 2), self.config.sensor_radius, h, w)
        return flat.reshape(self.num_envs, self.num_agents, h, w)

    def running_found_probability(self) -> np.ndarray:
        """float64[E]: 1 - exp(-return so far) of the running episodes."""
        return 1.0 - np.exp(-self._return)

    _STATE_FIELDS = ("tpm", "pos", "heading", "speed", "step_count", "_return",
                     "_detections", "_found_step", "_datum", "scenario")

    def state_dict(self) -> dict:
        """Copies of the running state and stream counters (for exact resumption): per-env
        arrays [E, ...] only, so the states of envs split over workers concatenate."""
        return {name: array.copy() for name, array in self._state_arrays().items()}

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict()` output (arrays or CPU tensors) into the env's own buffers."""
        for name, target in self._state_arrays().items():
            if name in _SINCE_FORMAT_2 and name not in state:
                continue  # an older checkpoint: shown again from the env's next reset
            value = np.asarray(state[name])
            if value.shape != target.shape:
                raise ValueError(f"env state: {name} has shape {value.shape}, this env "
                                 f"{target.shape} (different config or num_envs?)")
            target[...] = value
        self._write_features()

    def _state_arrays(self) -> dict[str, np.ndarray]:
        """The live arrays of the running state, by name (the motion's too: the map is
        `tpm`)."""
        out = {name: getattr(self, name) for name in self._STATE_FIELDS}
        out["start_draws"] = self._start_streams.counters
        out["walk_draws"] = self._walk_streams.counters
        out.update(self.motion.state_arrays())
        return out

    # ----------------------------------------------------------------------- internals
    def _set_controls(self, actions: np.ndarray) -> None:
        e, n = self.num_envs, self.num_agents
        actions = np.asarray(actions)
        if self.continuous:
            if actions.shape != (e, n, 2) or not np.issubdtype(actions.dtype, np.number):
                raise ValueError(
                    f"actions: continuous mode needs float[{e}, {n}, 2] (accel, turn), "
                    f"got {actions.dtype}{list(actions.shape)}"
                )
            if not np.isfinite(actions).all():
                raise ValueError("actions: continuous actions must be finite")
            # (accel, turn) -> kernel controls (turn, accel), clipped to [-1, 1].
            np.clip(actions[..., ::-1], -1.0, 1.0, out=self._controls)
            return
        if actions.shape != (e, n) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(
                f"actions: discrete mode needs int[{e}, {n}] in {{0, 1, 2}}, "
                f"got {actions.dtype}{list(actions.shape)}"
            )
        if actions.min() < 0 or actions.max() > 2:
            raise ValueError(f"actions: discrete actions must be 0, 1 or 2 {DISCRETE_ACTIONS}")
        np.take(DISCRETE_CONTROLS, actions, axis=0, out=self._controls)

    def _check_active(self, active: np.ndarray | None) -> np.ndarray:
        if active is None:
            return self._all_active
        active = np.asarray(active)
        if active.shape != (self.num_envs,) or active.dtype != np.bool_:
            raise ValueError(f"active: needs bool[{self.num_envs}], got "
                             f"{active.dtype}{list(active.shape)}")
        return active

    def _finish_episodes(self, done: np.ndarray) -> None:
        self._final_tpm[done] = self.tpm[done]
        self._final_agent[done] = self._agent_vec[done]
        self._final_state[done] = self._state_vec[done]
        self._final_datum[done] = self._datum[done]
        self._ep_return[done] = self._return[done]
        self._ep_detections[done] = self._detections[done]
        self._ep_found[done] = self._found_step[done] >= 0
        self._ep_time_to_find[done] = self._found_step[done]
        self._ep_scenario[done] = self.scenario[done]
        self._reset_envs(done)
        self._write_features()

    def _reset_envs(self, mask: np.ndarray) -> None:
        cfg = self.config
        n = self.num_agents
        # Per env: x, y, heading of each UAV, the target's draw, then the scenario's (loss
        # point x, y, spread, base [, the drift's]): fixed scenarios keep their draws whatever
        # the distributions add.
        u = self._start_streams.draw(3 * n + 1 + self.motion.scenario_draws, advance=mask)[mask]
        u_scenario = u[:, 3 * n + 1:]
        self.motion.reset(mask, u_scenario, u[:, 3 * n])
        self.step_count[mask] = 0
        self._return[mask] = 0.0
        self._detections[mask] = 0.0
        self._found_step[mask] = -1
        kin = self._kinematics
        self.speed[mask] = min(max(cfg.speed, kin.min_speed), kin.max_speed)
        if cfg.start_mode == "random":
            x0, y0, x1, y1 = cfg.start_region or (0.0, 0.0, float(cfg.width), float(cfg.height))
            self.pos[mask, :, 0] = x0 + (x1 - x0) * u[:, 0:n]
            self.pos[mask, :, 1] = y0 + (y1 - y0) * u[:, n:2 * n]
            self.heading[mask] = math.pi * (2.0 * u[:, 2 * n:3 * n] - 1.0)
        elif cfg.start_mode == "base":  # side by side, one cell apart, at a base on y = 1
            offsets = np.arange(n) - (n - 1) / 2.0
            base = (n / 2.0) + (cfg.width - n) * u_scenario[:, BASE_DRAW]
            self.pos[mask, :, 0] = np.clip(base[:, None] + offsets, 0.0, float(cfg.width))
            self.pos[mask, :, 1] = min(1.0, cfg.height / 2.0)
            self.heading[mask] = math.pi / 2.0
        else:
            poses = np.asarray(self._fixed_poses(), np.float64)
            self.pos[mask] = poses[:, :2]
            self.heading[mask] = np.radians(poses[:, 2])
        self._record_scenarios(mask, u_scenario)

    def _record_scenarios(self, mask: np.ndarray, u: np.ndarray) -> None:
        """`scenario`[mask]: each new episode's spread, start-to-datum distance and drift."""
        start = self.pos[mask].mean(axis=1)
        self.scenario[mask, 0] = spread(self.config, u)
        self.scenario[mask, 1] = np.hypot(*(self._datum[mask] - start).T)
        self.scenario[mask, 2] = self.motion.drift_speed(mask)

    def _fixed_poses(self) -> tuple[tuple[float, float, float], ...]:
        cfg = self.config
        if cfg.start_poses is not None:
            return cfg.start_poses
        n = cfg.num_uavs
        y = min(1.0, cfg.height / 2.0)
        return tuple((cfg.width * (u + 1) / (n + 1), y, 90.0) for u in range(n))

    def _write_features(self) -> None:
        cfg, kin = self.config, self._kinematics
        kernels.write_features(
            self.pos, self.heading, self.speed, self.step_count, cfg.width, cfg.height,
            kin.min_speed, kin.max_speed, cfg.max_steps, self.continuous, cfg.observe_time,
            self._agent_vec, self._state_vec,
        )
