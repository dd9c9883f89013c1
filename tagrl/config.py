"""Typed configuration: frozen dataclasses, one source of truth, loaded from YAML.

Every section is a frozen dataclass whose fields carry their defaults and a docstring-style
comment. `load_config(path, overrides)` builds a `Config`, rejects unknown keys by name, checks
types and ranges, and raises one `ConfigError` (a `ValueError`) naming the offending key, so a
bad scenario never reaches a numba kernel.

Scenario defaults (grid size, sensor radius, speed, probabilities) are tagrl's own assumptions:
the TAGRL paper (Wei et al., Drones 2024, 8, 536) does not give them.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import re
import reprlib
import socket
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml


class ConfigError(ValueError):
    """A configuration value is missing, unknown, mistyped or out of range."""


MAX_CONFIG_BYTES = 1 << 20  # a config is a few KiB; a larger file is refused before parsing
_SHOW = reprlib.Repr()  # (keyword arguments need Python 3.12)
_SHOW.maxstring = _SHOW.maxother = 60
_SHOW.maxlist = _SHOW.maxtuple = _SHOW.maxdict = 4
_SHOW.maxlevel = 2


def _show(value: object) -> str:
    """`repr(value)`, cut short: an error message quotes a value, never expands it."""
    return _SHOW.repr(value)


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads YAML 1.2 floats such as `1e9` and `3E-4` as numbers
    (YAML 1.1, PyYAML's default, would make them strings), and refuses what a config never
    needs but an attacker can use: aliases (`*a`, which nest into billion-laughs bombs) and
    duplicate keys (where the last would silently win)."""

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, f"aliases (*{event.anchor}) are not allowed in a config",
                event.start_mark)
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if not isinstance(key, typing.Hashable):
                continue  # SafeLoader's own check refuses it below
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {_show(key)}", key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def parse_yaml(text: str, where: str) -> Any:
    """Parse YAML (a SafeLoader subclass: no arbitrary objects); every failure is one
    ConfigError line naming `where`."""
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError(f"{where}: invalid YAML{at}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{where}: invalid YAML: {str(exc).splitlines()[0]}") from None
    except RecursionError:
        raise ConfigError(f"{where}: invalid YAML: nested too deeply") from None


def resumable(default: Any) -> Any:
    """A field that may differ on `--resume` (budgets, logging, threads, placement, serving,
    where the run lives): it does not change the run's maths. Every other field must match
    the run being resumed."""
    return field(default=default, metadata={"resumable": True})


@dataclass(frozen=True)
class EnvConfig:
    """The search scenario. Units: cells for lengths, cells/step for speeds, degrees for angles.

    Coordinates: x runs along columns (width), y along rows (height); cell (row i, col j) has its
    centre at (x, y) = (j + 0.5, i + 0.5); a heading of 0 points along +x, 90 along +y.
    """

    height: int = 64
    """Rows of the target probability map (assumption: the paper gives no size)."""
    width: int = 64
    """Columns of the target probability map (assumption)."""
    num_uavs: int = 2
    """Number of UAVs N (assumption; the paper's Fig. 7 varies it)."""
    max_steps: int = 200
    """Episode length t_max; the episode terminates (not truncates) after this many steps."""
    sensor_radius: int = 3
    """Footprint: cells whose centres lie within this many cells of the UAV (assumption)."""
    p_miss: float = 0.1
    """tp in Eq. 2: probability that the sensor misses a target inside its footprint."""
    precision: float | None = None
    """Precise(.) in Eq. 5, constant over the footprint; None means 1 - p_miss."""
    action_mode: Literal["discrete", "continuous"] = "discrete"
    """discrete: forward / turn left / turn right (ours: the paper does not give its action
    space); continuous: (acceleration, turn rate) in [-1, 1]^2, the controls of the paper's
    Eq. 3 (its text calls omega an angular acceleration; its equation, d alpha / dt = omega,
    makes it a turn rate)."""
    speed: float = 1.0
    """Initial speed; the constant speed in discrete mode."""
    max_turn_deg: float = 30.0
    """Heading change of a full turn action per step."""
    min_speed: float = 0.5
    """Continuous mode: lower speed limit."""
    max_speed: float = 2.0
    """Continuous mode: upper speed limit."""
    max_accel: float = 0.25
    """Continuous mode: speed change of a full acceleration action per step."""
    observe_time: bool = True
    """Add the remaining-time fraction to observation and state (a time-limited task is only
    Markov with it); configs/paper.yaml turns it off to match the paper."""
    target_position: tuple[float, float] | None = None
    """Target's last-known position (x, y); None means the centre of the area."""
    initial_map: Literal["point", "gaussian", "file", "given"] = "point"
    """Initial TPM: all mass in the target's cell, a normalised Gaussian around it, the map in
    `initial_map_file` (diffusion world), or "given": the belief is handed to the env in
    memory (`SearchVecEnv(prior=...)`: a map, or the particle world's ensemble; a mission's,
    `tagrl.mission.world`)."""
    initial_map_file: str | None = None
    """initial_map file: an .npy of float[height, width] (row 0 the y = 0 edge), >= 0, not all
    0, normalised on load; set `target_position` to its datum, which the patterns and the
    planner's forecast read."""
    initial_sigma: float = 2.0
    """Standard deviation of the Gaussian initial map, in cells."""
    target_region: tuple[float, float, float, float] | None = None
    """Scenario distribution: (x_min, y_min, x_max, y_max) from which each env draws its
    target's last-known position, uniformly, at every reset; None keeps `target_position`."""
    sigma_range: tuple[float, float] | None = None
    """Scenario distribution: (low, high) from which each env draws its Gaussian initial map's
    sigma, uniformly, at every reset (needs initial_map gaussian); None keeps initial_sigma."""
    start_mode: Literal["fixed", "random", "base"] = "fixed"
    """UAV start poses: `start_poses` (or the default line), uniform in `start_region`, or
    "base": side by side at a base drawn uniformly along the bottom edge, heading +y."""
    start_poses: tuple[tuple[float, float, float], ...] | None = None
    """Fixed mode: one (x, y, heading_deg) per UAV; None spaces the UAVs along the y=1 line,
    heading +y."""
    start_region: tuple[float, float, float, float] | None = None
    """Random mode: (x_min, y_min, x_max, y_max); None is the whole area. Headings uniform."""
    true_target: bool = False
    """Evaluation mode: a hidden target moves as the world assumes (a random walk in the
    diffusion world, one of the particles in the particle world) and is detected with
    probability `precision` inside a footprint; episodes report whether and when."""
    motion: Literal["diffusion", "particles"] = "diffusion"
    """How the target moves: the paper's 3x3 diffusion of the TPM (Eq. 1), or the particle
    belief (`tagrl.env.motion.particles`): K drifting particles whose weighted histogram is
    the TPM."""
    particles: int = 4096
    """K, the particles of each env's belief (motion: particles)."""
    ensemble_file: str | None = None
    """motion: particles, a fixed ensemble shared by every env: an .npz of `positions` [K, T, 2]
    (x, y in cells, T >= 1; time past T - 1 stays at the last) and optional `weights` [K];
    None draws a drift scenario per env at each reset (the fields below)."""
    current_range: tuple[float, float] = (0.0, 0.05)
    """Drift scenarios: the current's speed (cells/step), uniform in the range; its direction
    uniform."""
    wind_range: tuple[float, float] = (0.0, 6.0)
    """Drift scenarios: the wind's speed (cells/step it would move an object of leeway 1),
    uniform in the range; its direction uniform."""
    leeway: tuple[float, float, float, float] = (0.03, 0.01, 0.25, 0.01)
    """Drift scenarios: (downwind leeway coefficient, crosswind coefficient, their relative
    noise per particle, jibe rate per step: the crosswind side flips once, at an exponential
    time)."""
    seed: int = 0
    """Seed of the env's random streams (start poses, true target) where no other is given;
    training derives its envs' seed from train.seed."""

    @property
    def detection_precision(self) -> float:
        return 1.0 - self.p_miss if self.precision is None else self.precision

    @property
    def target_xy(self) -> tuple[float, float]:
        if self.target_position is None:
            return (self.width / 2.0, self.height / 2.0)
        return self.target_position

    def validate(self) -> None:
        _check(1 <= self.height <= MAX_WIDTH, "env.height", f"must be in [1, {MAX_WIDTH:,}]",
               self.height)
        _check(1 <= self.width <= MAX_WIDTH, "env.width", f"must be in [1, {MAX_WIDTH:,}]",
               self.width)
        _check(1 <= self.num_uavs <= 1024, "env.num_uavs", "must be in [1, 1024]",
               self.num_uavs)
        _check(1 <= self.max_steps <= MAX_COUNT, "env.max_steps",
               f"must be in [1, {MAX_COUNT:,}]", self.max_steps)
        _check(
            1 <= self.sensor_radius <= max(self.height, self.width),
            "env.sensor_radius",
            f"must be in [1, max(height, width) = {max(self.height, self.width)}]",
            self.sensor_radius,
        )
        _check(0.0 < self.p_miss < 1.0, "env.p_miss", "must be in (0, 1)", self.p_miss)
        if self.precision is not None:
            _check(0.0 < self.precision <= 1.0, "env.precision", "must be in (0, 1]",
                   self.precision)
        reach = float(max(self.height, self.width))  # cells a UAV could cross in one step
        _check(0.0 <= self.speed <= reach, "env.speed",
               f"must be in [0, max(height, width) = {reach:g}] cells per step", self.speed)
        _check(0.0 <= self.max_turn_deg <= 180.0, "env.max_turn_deg", "must be in [0, 180]",
               self.max_turn_deg)
        _check(0.0 <= self.min_speed <= self.max_speed, "env.min_speed",
               "must be in [0, max_speed]", self.min_speed)
        _check(self.max_speed <= reach, "env.max_speed",
               f"must be at most max(height, width) = {reach:g} cells per step", self.max_speed)
        _check(0.0 <= self.max_accel <= reach, "env.max_accel",
               f"must be in [0, max(height, width) = {reach:g}] cells per step per step",
               self.max_accel)
        _check(self.initial_sigma > 0.0, "env.initial_sigma", "must be > 0", self.initial_sigma)
        x, y = self.target_xy
        _check(0.0 <= x <= self.width and 0.0 <= y <= self.height, "env.target_position",
               f"must lie in [0, {self.width}] x [0, {self.height}]", self.target_position)
        if self.start_poses is not None:
            _check(len(self.start_poses) == self.num_uavs, "env.start_poses",
                   f"needs one (x, y, heading_deg) per UAV ({self.num_uavs})", self.start_poses)
            for px, py, _ in self.start_poses:
                _check(0.0 <= px <= self.width and 0.0 <= py <= self.height, "env.start_poses",
                       f"positions must lie in [0, {self.width}] x [0, {self.height}]",
                       self.start_poses)
        for name in ("start_region", "target_region"):
            region = getattr(self, name)
            if region is not None:
                _check(len(region) == 4, f"env.{name}", "needs (x_min, y_min, x_max, y_max)",
                       region)
                x0, y0, x1, y1 = region
                _check(0.0 <= x0 <= x1 <= self.width and 0.0 <= y0 <= y1 <= self.height,
                       f"env.{name}", f"must be x_min <= x_max in [0, {self.width}], "
                       f"y_min <= y_max in [0, {self.height}]", region)
        _check(1 <= self.particles <= MAX_COUNT, "env.particles",
               f"must be in [1, {MAX_COUNT:,}]", self.particles)
        for name in ("current_range", "wind_range"):
            lo, hi = getattr(self, name)
            _check(0.0 <= lo <= hi <= reach, f"env.{name}",
                   f"needs 0 <= low <= high <= max(height, width) = {reach:g}", (lo, hi))
        down, cross, noise, rate = self.leeway
        _check(0.0 <= down <= 1.0 and 0.0 <= cross <= 1.0 and 0.0 <= noise <= 1.0
               and 0.0 <= rate <= 1.0, "env.leeway", "needs (downwind, crosswind, noise, "
               "jibe rate), each in [0, 1]", self.leeway)
        _check(self.ensemble_file is None or self.motion == "particles", "env.ensemble_file",
               "needs env.motion: particles", self.ensemble_file)
        _check((self.initial_map == "file") == (self.initial_map_file is not None),
               "env.initial_map_file", "goes with env.initial_map: file (and it needs one)",
               self.initial_map_file)
        if self.initial_map == "file":
            _check(self.motion == "diffusion", "env.initial_map",
                   "file needs env.motion: diffusion (particles start from a datum and a "
                   "spread, or from env.ensemble_file)", self.initial_map)
            _check(self.target_region is None, "env.target_region",
                   "draws a loss point, which a map from a file does not have", self.target_region)
        if self.initial_map == "given":
            _check(self.ensemble_file is None, "env.ensemble_file",
                   "goes with a belief from a file, not env.initial_map: given", self.ensemble_file)
            _check(self.target_region is None, "env.target_region",
                   "draws a loss point, which a given belief does not have", self.target_region)
        if self.sigma_range is not None:
            _check(len(self.sigma_range) == 2 and 0.0 < self.sigma_range[0]
                   <= self.sigma_range[1], "env.sigma_range", "needs 0 < low <= high",
                   self.sigma_range)
            _check(self.initial_map == "gaussian", "env.sigma_range",
                   "needs env.initial_map: gaussian", self.sigma_range)

    @property
    def randomized(self) -> bool:
        """Whether each reset draws its own scenario (loss point, spread or base)."""
        return (self.target_region is not None or self.sigma_range is not None
                or self.start_mode == "base")


@dataclass(frozen=True)
class TagrlConfig:
    """The TAGRL schedule (Eq. 21): E envs in G time-offset groups."""

    num_envs: int = 256
    """E, environments stepped together (Table 3: 256)."""
    num_groups: int = 5
    """G, time-offset groups (Table 3: 5); each update collects ceil(t_max / G) steps per env.
    1 is the full-episode OC-MAPPO baseline."""

    def validate(self) -> None:
        _check(1 <= self.num_envs <= MAX_COUNT, "tagrl.num_envs", f"must be in [1, {MAX_COUNT:,}]",
               self.num_envs)
        _check(1 <= self.num_groups <= self.num_envs, "tagrl.num_groups",
               f"must be in [1, num_envs = {self.num_envs}]", self.num_groups)


@dataclass(frozen=True)
class PPOConfig:
    """MAPPO hyper-parameters (Table 3 where it gives them)."""

    gamma: float = 0.99
    """Discount (Table 3)."""
    lam: float = 0.95
    """GAE lambda (Table 3)."""
    epochs: int = 4
    """Passes over each batch (Table 3: update epochs 4)."""
    num_minibatches: int = 4
    """Minibatches per epoch, split over env-steps (all N agents of a step stay together)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the actor (Table 3)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic (Table 3)."""
    value_coef: float = 0.05
    """Value-loss coefficient (Table 3)."""
    entropy_coef: float = 0.005
    """Entropy bonus coefficient (Table 3)."""
    clip: float = 0.2
    """PPO ratio clip epsilon (Table 3)."""
    max_grad_norm: float = 10.0
    """Global gradient-norm clip, applied to actor and critic separately (MAPPO's default)."""
    hidden: int = 128
    """Hidden size of actor and critic MLPs (Table 3)."""
    map_scale: Literal["raw", "max", "log"] = "raw"
    """How the TPM enters the encoder: raw probabilities (cells ~1e-4 on a 64x64 map), divided
    by the map's maximum (the shape, not the mass), or log1p(H * W * p) (a uniform map is
    log 2, searched cells go to 0, the mass is kept); the buffer stores the scaled maps."""
    conv_channels: tuple[int, ...] = (8, 16)
    """Channels of the TPM conv encoder: a 4x4 stride-4 conv, then one 2x2 stride-2 conv per
    further entry."""
    map_pool: int = 1
    """The encoder reads the scaled map averaged over map_pool x map_pool blocks (2: a quarter
    of its FLOPs, docs/performance.md), the local view still every cell; 1: the map itself."""
    local_view: int = 0
    """Side (cells, odd) of an egocentric crop of the scaled map around each UAV, rotated to
    its heading, that the actor reads beside the global encoding (which sees the map at the
    encoder's stride, 8 cells by default, coarser than a 7-cell sensor footprint); 0: none."""
    critic_local_view: bool = False
    """The centralised critic reads every UAV's crop too (needs local_view; with
    shared_encoder it reads the actor's crop features, otherwise it has its own crop layer)."""
    shared_encoder: bool = True
    """One TPM encoder for actor and critic (trained by the actor's optimiser on the whole
    loss); false gives the critic its own (docs/performance.md compares the two)."""
    value_norm: bool = True
    """Normalise reward-to-go with running statistics (MAPPO's ValueNorm)."""
    adv_norm: bool = True
    """Normalise advantages over the batch."""
    matmul_dtype: Literal["float32", "bfloat16"] = "float32"
    """The networks' convolutions and matrix products in this dtype (`torch.autocast`; the
    weights, the loss and the optimiser stay float32): bfloat16 had 3.3x and 4.5x the fp32
    GEMM peak on CPUs with bf16 units, where it made the update 1.3-1.6x faster but whole
    training no faster by interleaved rounds, and under a hundredth of it on one without
    (docs/performance.md); it changes the floats, and configs/search.yaml's policy learned
    worse with it at matched env-steps (docs/results.md); float32 is exact."""
    chunk_mib: int = 16
    """MiB of (float32) maps that one forward/backward pass of an update takes at most: a
    larger minibatch is split into chunks whose gradients add up to the minibatch's (the same
    update up to float rounding), so an update holds this much beyond the buffer, not a
    copy of a minibatch and its activations; 0 never splits."""

    def validate(self) -> None:
        _check(0.0 <= self.gamma <= 1.0, "ppo.gamma", "must be in [0, 1]", self.gamma)
        _check(0.0 <= self.lam <= 1.0, "ppo.lam", "must be in [0, 1]", self.lam)
        _check(self.epochs >= 1, "ppo.epochs", "must be >= 1", self.epochs)
        _check(self.num_minibatches >= 1, "ppo.num_minibatches", "must be >= 1",
               self.num_minibatches)
        _check(self.actor_lr > 0.0, "ppo.actor_lr", "must be > 0", self.actor_lr)
        _check(self.critic_lr > 0.0, "ppo.critic_lr", "must be > 0", self.critic_lr)
        _check(self.value_coef >= 0.0, "ppo.value_coef", "must be >= 0", self.value_coef)
        _check(self.entropy_coef >= 0.0, "ppo.entropy_coef", "must be >= 0", self.entropy_coef)
        _check(0.0 < self.clip < 1.0, "ppo.clip", "must be in (0, 1)", self.clip)
        _check(self.max_grad_norm > 0.0, "ppo.max_grad_norm", "must be > 0", self.max_grad_norm)
        _check(1 <= self.hidden <= MAX_WIDTH, "ppo.hidden", f"must be in [1, {MAX_WIDTH:,}]",
               self.hidden)
        _check(1 <= len(self.conv_channels) <= 16 and min(self.conv_channels) >= 1
               and max(self.conv_channels) <= MAX_WIDTH, "ppo.conv_channels",
               f"must be 1 to 16 layers of 1 to {MAX_WIDTH:,} channels", self.conv_channels)
        _check(self.map_pool in (1, 2, 4), "ppo.map_pool", "must be 1, 2 or 4", self.map_pool)
        _check(self.local_view == 0 or (self.local_view >= 1 and self.local_view % 2 == 1),
               "ppo.local_view", "must be 0 (none) or an odd number of cells", self.local_view)
        _check(not self.critic_local_view or self.local_view > 0, "ppo.critic_local_view",
               "needs ppo.local_view > 0 (the crop the critic reads)", self.critic_local_view)
        _check(self.matmul_dtype in ("float32", "bfloat16"), "ppo.matmul_dtype",
               "must be float32 or bfloat16", self.matmul_dtype)
        _check(self.chunk_mib >= 0, "ppo.chunk_mib", "must be >= 0", self.chunk_mib)


@dataclass(frozen=True)
class WarmStartConfig:
    """Behaviour cloning from the planner before PPO (`tagrl.warm_start`): the actor fits
    the planner's decisions and the critic their returns, then PPO goes on from there. Off
    (0 episodes) unless set; its time counts in train.time_budget_s."""

    planner_episodes: int = 0
    """Whole episodes the planner (`tagrl eval --policy planner`) flies, in that many envs at
    once, on scenarios of their own (neither training's nor the held-out suite's); 0: off."""
    epochs: int = 10
    """Passes of behaviour cloning over the planner's env-steps."""
    minibatch: int = 512
    """Env-steps per gradient step of the cloning."""
    lr: float = 1e-3
    """Adam learning rate of actor and critic while cloning (fresh optimisers; PPO's start
    anew after it)."""

    def validate(self) -> None:
        _check(0 <= self.planner_episodes <= MAX_COUNT, "warm_start.planner_episodes",
               f"must be in [0, {MAX_COUNT:,}]", self.planner_episodes)
        _check(self.epochs >= 1, "warm_start.epochs", "must be >= 1", self.epochs)
        _check(self.minibatch >= 1, "warm_start.minibatch", "must be >= 1", self.minibatch)
        _check(self.lr > 0.0, "warm_start.lr", "must be > 0", self.lr)


@dataclass(frozen=True)
class TrainConfig:
    """When to stop, how to store, what to log."""

    total_env_steps: int = resumable(1_000_000)
    """Stop after this many collected env-steps (warm-up steps not counted)."""
    time_budget_s: float = resumable(0.0)
    """Also stop after this many seconds of training; 0 means no limit."""
    seed: int = 0
    """Seed of the networks, action sampling, minibatch order and the envs."""
    tpm_dtype: Literal["float32", "float16"] = "float32"
    """Storage type of the buffer's TPMs (float16 halves the dominant term)."""
    torch_threads: int = resumable(0)
    """torch intra-op threads; 0 means one per CPU core."""
    log_every_s: float = resumable(5.0)
    """Seconds between progress lines on stderr."""
    checkpoint_every: int = resumable(50)
    """Updates between checkpoints (a final one is always written)."""
    keep_checkpoints: int = resumable(5)
    """Checkpoints kept in run.out_dir/checkpoints/ (the newest is also checkpoint.pt)."""
    max_skipped_updates: int = resumable(3)
    """An update whose data, loss or gradients hold NaN/inf is skipped (weights and optimiser
    state kept); this many in a row stop the run with an error and a checkpoint."""

    def validate(self) -> None:
        _check(self.total_env_steps >= 1, "train.total_env_steps", "must be >= 1",
               self.total_env_steps)
        _check(0 <= self.seed < 2**63, "train.seed", "must be in [0, 2**63)", self.seed)
        _check(self.time_budget_s >= 0.0, "train.time_budget_s", "must be >= 0",
               self.time_budget_s)
        _check(self.torch_threads >= 0, "train.torch_threads", "must be >= 0",
               self.torch_threads)
        _check(self.log_every_s > 0.0, "train.log_every_s", "must be > 0", self.log_every_s)
        _check(self.checkpoint_every >= 1, "train.checkpoint_every", "must be >= 1",
               self.checkpoint_every)
        _check(self.keep_checkpoints >= 1, "train.keep_checkpoints", "must be >= 1",
               self.keep_checkpoints)
        _check(self.max_skipped_updates >= 1, "train.max_skipped_updates", "must be >= 1",
               self.max_skipped_updates)


Placement = Literal["PACK", "SPREAD", "STRICT_PACK", "STRICT_SPREAD"]


@dataclass(frozen=True)
class RayConfig:
    """The Ray backend (`tagrl train --backend ray`, a submitted job's entrypoint): placement and
    pipelining of rollout actors around one learner. Ignored by the inline backend, except
    that `mode: overlap` needs Ray."""

    num_rollout_workers: int = resumable(0)
    """Rollout actors; 0 means one per time-offset group (G) but no more than the cluster has
    CPUs, each then holding whole groups (on 2 CPUs: 2 actors, groups 0-2 and 3-4). A
    multiple of G splits each group's envs over several actors; any count in [1, num_envs]
    trains the same fragments."""
    mode: Literal["sync", "overlap"] = "sync"
    """sync: actors collect with the newest weights while the learner waits (policy lag 0, the
    paper's semantics, the same fragments as the inline backend); overlap: actors collect the
    next fragment with the current weights while the learner updates (policy lag 1; the PPO
    ratio is taken against the behaviour policy that acted)."""
    shared_memory: bool = resumable(True)
    """Rollout actors on the learner's node write their fragments into the learner's buffers
    in /dev/shm (no object store, no copy); false, or too little room in /dev/shm, sends them
    through the object store like actors on other nodes."""
    cpus_per_worker: float = resumable(0.0)
    """Ray CPUs per rollout actor (fractional allowed); 0 means min(1, cluster CPUs / actors).
    Each actor pins its torch and numba threads to max(1, floor(cpus_per_worker))."""
    learner_num_gpus: float = resumable(0.0)
    """GPUs for the learner; 0 runs the learner in the driver process on CPU."""
    num_learners: int = resumable(1)
    """Data-parallel learners (at most one per rollout actor): each trains on the fragments of
    its share of the rollout actors, which reach it through the object store, and they
    all-reduce their gradients (torch.distributed: gloo on CPUs, NCCL on GPUs), so N learners
    make the update one learner makes on the whole batch, up to float rounding. The first is
    the driver (or the learner actor), the others are actors with `learner_num_gpus` GPUs
    each; 1 is one learner. Checkpoints resume with any number."""
    learner_num_cpus: float = resumable(0.0)
    """Ray CPUs of each learner after the first (`num_learners` > 1), which then pins its torch
    threads to max(1, floor(this)); 0 gives them the rollout actors' share (`cpus_per_worker`)
    and the threads of `train.torch_threads` (0: this node's cores over the learners)."""
    placement_strategy: Placement = resumable("PACK")
    """Placement group strategy of the rollout actors; SPREAD puts them on different nodes."""
    eval_every_updates: int = resumable(0)
    """Evaluate the newest checkpoint with a separate actor every this many updates (greedy
    policy, hidden true target; results in eval.jsonl); 0 turns the evaluation actor off."""
    eval_episodes: int = resumable(128)
    """Episodes per evaluation."""
    max_restarts: int = resumable(3)
    """Restarts of a failed rollout actor (per actor, over the run) before the run stops; a
    restarted actor is warmed up to its group's time offset again and its fragment is redone."""
    fragment_timeout_s: float = resumable(600.0)
    """A rollout actor that returns no fragment in this many seconds is taken as hung: it is
    killed and restarted (warm-ups and other calls get G times this plus 120 s, for up to G - 1
    fragments' worth of steps and a new process's start)."""

    def validate(self) -> None:
        _check(self.num_rollout_workers >= 0, "ray.num_rollout_workers", "must be >= 0",
               self.num_rollout_workers)
        _check(self.cpus_per_worker >= 0.0, "ray.cpus_per_worker", "must be >= 0",
               self.cpus_per_worker)
        _check(self.learner_num_cpus >= 0.0, "ray.learner_num_cpus", "must be >= 0",
               self.learner_num_cpus)
        _check(self.learner_num_gpus >= 0.0, "ray.learner_num_gpus", "must be >= 0",
               self.learner_num_gpus)
        _check(self.num_learners >= 1, "ray.num_learners", "must be >= 1", self.num_learners)
        _check(self.eval_every_updates >= 0, "ray.eval_every_updates", "must be >= 0",
               self.eval_every_updates)
        _check(self.eval_episodes >= 1, "ray.eval_episodes", "must be >= 1", self.eval_episodes)
        _check(self.max_restarts >= 0, "ray.max_restarts", "must be >= 0", self.max_restarts)
        _check(self.fragment_timeout_s > 0.0, "ray.fragment_timeout_s", "must be > 0",
               self.fragment_timeout_s)


def is_loopback(address: str) -> bool:
    """Whether `host:port` names only this machine's loopback interface: an IP address in
    127.0.0.0/8 or ::1, or a name every address of which is one ("localhost"). A name that
    does not resolve, or any other address, is not loopback."""
    host = address.rsplit(":", 1)[0] if ":" in address else address
    host = host.removeprefix("[").removesuffix("]")
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except (OSError, UnicodeError):
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


@dataclass(frozen=True)
class ServeConfig:
    """The gRPC checkpoint and policy service (`tagrl serve`; with the Ray backend the learner
    serves its run's checkpoints at `address`)."""

    address: str = resumable("")
    """host:port to listen on; empty means no server (the evaluation actor then uses one on
    127.0.0.1 with a free port). Any address but loopback needs TLS and a token."""
    tls_cert: str = resumable("")
    """PEM certificate chain file for TLS."""
    tls_key: str = resumable("")
    """PEM private key file for TLS."""
    token_file: str = resumable("")
    """File holding the bearer token every call must carry ("authorization: Bearer TOKEN");
    health checks stay open."""
    max_concurrent_rpcs: int = resumable(32)
    """Unary calls (Act, ListCheckpoints) in progress at once, and open streams; more are
    refused with RESOURCE_EXHAUSTED (health checks are always answered)."""
    max_message_mb: int = resumable(64)
    """Largest request in MiB; larger ones are refused with RESOURCE_EXHAUSTED."""
    max_act_batch: int = resumable(0)
    """Largest Act batch B; larger ones get INVALID_ARGUMENT. 0: sized to the machine, so
    that max_concurrent_rpcs calls of B maps fit in an eighth of the available memory."""

    max_missions: int = resumable(64)
    """MissionService sessions open at once; more are refused with RESOURCE_EXHAUSTED."""
    max_missions_per_client: int = resumable(8)
    """... of which one client address may hold this many."""
    mission_idle_s: float = resumable(600.0)
    """A mission session with no call for this long is ended (its id then NOT_FOUND)."""

    def validate(self) -> None:
        if self.address:
            host, sep, port = self.address.rpartition(":")
            _check(bool(sep and host) and port.isdigit() and 0 <= int(port) <= 65535,
                   "serve.address", "must be host:port", self.address)
            if not is_loopback(self.address):
                _check(bool(self.tls_cert and self.tls_key and self.token_file),
                       "serve.address", "is not loopback: give serve.tls_cert, serve.tls_key "
                       "and serve.token_file (TLS and a bearer token)", self.address)
        _check(bool(self.tls_cert) == bool(self.tls_key), "serve.tls_cert",
               "and serve.tls_key go together", (self.tls_cert, self.tls_key))
        _check(self.max_concurrent_rpcs >= 1, "serve.max_concurrent_rpcs", "must be >= 1",
               self.max_concurrent_rpcs)
        _check(1 <= self.max_message_mb <= 2047, "serve.max_message_mb",
               "must be in [1, 2047] (gRPC's sizes are 32-bit)", self.max_message_mb)
        _check(self.max_act_batch >= 0, "serve.max_act_batch", "must be >= 0 (0: automatic)",
               self.max_act_batch)
        _check(1 <= self.max_missions_per_client <= self.max_missions <= 1 << 16,
               "serve.max_missions_per_client", "needs 1 <= max_missions_per_client <= "
               "max_missions <= 65536", (self.max_missions_per_client, self.max_missions))
        _check(self.mission_idle_s > 0, "serve.mission_idle_s", "must be > 0",
               self.mission_idle_s)


@dataclass(frozen=True)
class RunConfig:
    """Where a run writes."""

    out_dir: str = resumable("runs/default")
    """Directory for checkpoints, metrics.jsonl and config.json."""
    metrics_port: int = resumable(0)
    """Prometheus metrics: the inline backend serves /metrics on this port, and a local Ray
    instance that the run starts exports on it; 0 turns the inline exporter off and lets Ray
    pick its port. (A Ray cluster exports on the port its nodes were started with.)"""
    metrics_address: str = resumable("127.0.0.1")
    """Address the inline exporter listens on; loopback unless set otherwise."""

    def validate(self) -> None:
        _check(bool(self.out_dir.strip()), "run.out_dir", "must not be empty", self.out_dir)
        _check("\0" not in self.out_dir, "run.out_dir", "must not hold a NUL byte",
               self.out_dir)
        _check(len(self.out_dir.encode()) < 4096 and all(
            len(part.encode()) <= 255 for part in self.out_dir.split("/")), "run.out_dir",
            "must be a path of names of at most 255 bytes (4095 in all)", self.out_dir)
        _check(0 <= self.metrics_port <= 65535, "run.metrics_port", "must be in [0, 65535]",
               self.metrics_port)
        _check(bool(self.metrics_address.strip()), "run.metrics_address", "must not be empty",
               self.metrics_address)


@dataclass(frozen=True)
class Config:
    """The whole run configuration; sections map to the top-level YAML keys."""

    env: EnvConfig = field(default_factory=EnvConfig)
    tagrl: TagrlConfig = field(default_factory=TagrlConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    warm_start: WarmStartConfig = field(default_factory=WarmStartConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    ray: RayConfig = field(default_factory=RayConfig)
    serve: ServeConfig = field(default_factory=ServeConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def validate(self) -> None:
        for f in dataclasses.fields(self):
            getattr(self, f.name).validate()
        # G groups need G distinct time offsets t_max * g / G
        _check(self.tagrl.num_groups <= self.env.max_steps, "tagrl.num_groups",
               f"must be at most env.max_steps = {self.env.max_steps}", self.tagrl.num_groups)
        # every minibatch gets at least one of an update's E * ceil(t_max / G) env-steps
        rows = self.tagrl.num_envs * -(-self.env.max_steps // self.tagrl.num_groups)
        _check(self.ppo.num_minibatches <= rows, "ppo.num_minibatches",
               f"must be at most the {rows:,} env-steps of an update (tagrl.num_envs x "
               "ceil(env.max_steps / tagrl.num_groups))", self.ppo.num_minibatches)
        if self.ppo.local_view:
            widest = 2 * max(self.env.height, self.env.width) + 1
            _check(self.ppo.local_view <= widest, "ppo.local_view",
                   f"must be at most 2 max(height, width) + 1 = {widest} (a crop that covers "
                   "the map from any cell)", self.ppo.local_view)
        workers = self.ray.num_rollout_workers  # 0: resolved by the run's plan (tagrl.plan)
        _check(workers <= self.tagrl.num_envs, "ray.num_rollout_workers",
               f"must be at most tagrl.num_envs = {self.tagrl.num_envs}", workers)
        if workers:  # else checked when the run's plan sizes its actors
            _check(self.ray.num_learners <= workers, "ray.num_learners",
                   f"must be at most ray.num_rollout_workers = {workers} (a learner trains on "
                   "its rollout actors' fragments)", self.ray.num_learners)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


MAX_COUNT = 1 << 22  # envs, episodes or steps: far past any machine's memory at any grid
MAX_WIDTH = 1 << 16  # a layer's width or channels (the memory plan refuses what does not fit)


def _check(ok: bool, key: str, rule: str, value: object) -> None:
    if not ok:
        fail(key, rule, value)


def fail(key: str, rule: str, value: object) -> None:
    """Raise the ConfigError "KEY: RULE, got VALUE" (the value quoted, cut short)."""
    raise ConfigError(f"{key}: {rule}, got {_show(value)}")


def _coerce(value: Any, hint: Any, key: str) -> Any:
    """Check `value` against a field's type hint; convert lists to tuples, ints to floats."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(value, inner, key)
    if origin is Literal:
        if value not in args:
            raise ConfigError(f"{key}: must be one of {', '.join(map(repr, args))}, "
                              f"got {_show(value)}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key}: must be a list, got {_show(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: must have {len(args)} items, got {_show(value)}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in pairs)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: must be true or false, got {_show(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: must be an integer, got {_show(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(
            value
        ):
            raise ConfigError(f"{key}: must be a finite number, got {_show(value)}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: must be a string, got {_show(value)}")
        return value
    if dataclasses.is_dataclass(hint):  # a nested section (a mission's area, say)
        return build_section(hint, value, key)
    raise TypeError(f"unsupported config type {hint!r} for {key}")  # programming error


def build_section(cls: type, data: dict[str, Any] | None, prefix: str,
                  exclude: frozenset[str] = frozenset()) -> Any:
    """Build the dataclass `cls` from a mapping, rejecting unknown keys (and `exclude`d fields,
    which only code sets) by their full name, `prefix.key` (`key` at the top, prefix "")."""
    data = {} if data is None else data
    where = prefix or "the file"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: must be a mapping, got {_show(data)}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)} - exclude
    unknown = sorted(set(data) - names)

    def key(name: str) -> str:
        return f"{prefix}.{name}" if prefix else name

    if unknown:
        raise ConfigError(f"{key(unknown[0])}: unknown key (known: {', '.join(sorted(names))})")
    missing = [f.name for f in dataclasses.fields(cls) if f.name not in data
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"{key(missing[0])}: missing (a required key)")
    kwargs = {k: _coerce(v, hints[k], key(k)) for k, v in data.items()}
    return cls(**kwargs)


def env_config_from_dict(data: dict[str, Any] | None) -> EnvConfig:
    """An `EnvConfig` from a plain mapping (the adapters' `env_config`), validated."""
    cfg = build_section(EnvConfig, data, "env")
    cfg.validate()
    return cfg


def parse_override(text: str) -> tuple[list[str], Any]:
    """`section.key=value` -> (["section", "key"], value parsed as YAML)."""
    if "=" not in text:
        raise ConfigError(f"--set {text}: expected section.key=value")
    key, raw = text.split("=", 1)
    path = key.strip().split(".")
    if len(path) != 2 or not all(path):
        raise ConfigError(f"--set {text}: expected section.key=value")
    return path, parse_yaml(raw, f"--set {_show(text)}")


def config_from_dict(data: dict[str, Any] | None, overrides: Sequence[str] = ()) -> Config:
    """Build and validate a `Config` from a YAML-shaped mapping and `section.key=value` strings."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"config: the top level must be a mapping, got {_show(data)}")
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for text in overrides:
        (section, key), value = parse_override(text)
        target = data.setdefault(section, {})
        if not isinstance(target, dict):
            raise ConfigError(f"{section}: must be a mapping, got {_show(target)}")
        target[key] = value
    sections = {f.name: f for f in dataclasses.fields(Config)}
    unknown = sorted(set(data) - set(sections))
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown section (known: {', '.join(sorted(sections))})")
    hints = typing.get_type_hints(Config)
    cfg = Config(**{name: build_section(hints[name], data.get(name), name) for name in sections})
    cfg.validate()
    return cfg


def read_yaml(path: str | Path, what: str = "config") -> Any:
    """The YAML document of a file of at most MAX_CONFIG_BYTES (a config or a mission): every
    failure is one ConfigError line naming the file."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what} ({exc.strerror})") from None
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(f"{path}: a {what} is at most {MAX_CONFIG_BYTES >> 20} MiB")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    return parse_yaml(text, str(path))


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> Config:
    """Load a YAML config file, apply overrides, validate; errors name the key."""
    return config_from_dict(read_yaml(path), overrides)


def resumable_keys() -> frozenset[str]:
    """`section.key` of every `resumable` field."""
    return frozenset(f"{section.name}.{f.name}" for section in dataclasses.fields(Config)
                     for f in dataclasses.fields(section.default_factory())
                     if f.metadata.get("resumable"))


def config_difference(saved: dict, new: dict) -> str | None:
    """The first `section.key` that differs between two configs' dicts and may not."""
    resumable = resumable_keys()
    for section, values in saved.items():
        for key, value in values.items():
            if f"{section}.{key}" not in resumable and new[section][key] != value:
                return f"{section}.{key}"
    return None
