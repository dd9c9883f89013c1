"""Networks: a shared actor over each UAV's observation and a centralised critic over the state.

Both read the env's one TPM per env-step through a small conv encoder, concatenated with the
pose/id/time features. The actor encodes each map once and broadcasts it to the env's N agents,
so a forward pass over E envs runs E map encodings, not E*N. Orthogonal init: gain sqrt(2) for
hidden layers, 0.01 for the policy head, 1 for the value head (MAPPO / CleanRL practice).
Sampling transforms uniforms that the caller draws (`tagrl.random_streams`): no global RNG,
and an env's actions do not depend on which other envs share its batch.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from tagrl.config import Config, PPOConfig
from tagrl.env import observation_sizes, pose_width

LOG_2PI = math.log(2.0 * math.pi)


def cpu_multiplies_bf16() -> bool:
    """Whether this CPU has bf16 matrix units (oneDNN's check: AVX-512 BF16 or AMX). Without
    them torch emulates bf16 products far below float32's rate (under a hundredth of it on the
    AVX2 host of docs/performance.md), so `ppo.matmul_dtype: bfloat16` only slows training there.
    True where torch cannot tell."""
    check = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    try:
        return True if check is None else bool(check())
    except RuntimeError:
        return True


def orthogonal(layer: nn.Module, gain: float) -> nn.Module:
    if layer.weight.is_meta:  # shapes only (the memory plan): a QR on meta would import
        return layer  # torch's Python decompositions, 2 s and 75 MiB of every run's start
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


def quadtree_patches(tpm: torch.Tensor, levels: int, pool: int = 1) -> torch.Tensor:
    """[B, H, W] -> [B, H/D, W/D, D*D] with D = 4 * 2^(levels-1) * pool, pixels in quadtree
    order.

    Each output cell lists its D x D pixels grouped coarse to fine: 2x2 blocks of 2x2 blocks ...
    of 4x4 patches (of pool x pool blocks). In this order every stride-k (k = patch size)
    convolution of the encoder reads its input patches as a plain reshape of the previous
    layer's output, and a pool x pool average is a mean over the last pool^2 entries, so the
    whole encoder needs one rearranging copy of its input and none of its activations.
    """
    b, h, w = tpm.shape
    d = 4 * 2 ** (levels - 1) * pool
    digits = [2] * (levels - 1) + [4] + ([pool] if pool > 1 else [])
    n = len(digits)
    x = tpm.reshape(b, h // d, *digits, w // d, *digits)
    y_dims = range(2, 2 + n)
    x_dims = range(3 + n, 3 + 2 * n)
    order = [0, 1, 2 + n] + [dim for pair in zip(y_dims, x_dims, strict=True) for dim in pair]
    return x.permute(order).reshape(b, h // d, w // d, d * d)


def map_layout(map_shape: tuple[int, int], levels: int, pool: int = 1, cells: bool = True
               ) -> tuple[int, int, int]:
    """(H/D, W/D, D*D): the shape of one TPM in padded quadtree patches, D = 4 * 2^(levels-1)
    * pool, every cell kept; with `cells` False (H/D, W/D, D*D / pool^2), the map averaged over
    pool x pool blocks as the encoder reads it."""
    d = 4 * 2 ** (levels - 1) * pool
    return (-(-map_shape[0] // d), -(-map_shape[1] // d), d * d // (1 if cells else pool * pool))


class MapEncoder(nn.Module):
    """tpm[B, H, W] -> [B, hidden]: a 4x4 stride-4 conv, then 2x2 stride-2 convs, then linear;
    with `pool` > 1 all of it on the map averaged over pool x pool blocks.

    The map is smooth (it is diffused every step), so a stride-4 first layer loses little.
    Non-overlapping convolutions are linear maps of flattened patches: with the input in
    quadtree order each layer is one GEMM over a reshape, with no im2col and no layout copies
    (cheaper than `nn.Conv2d`'s im2col on the CPU; `test_models.py` checks the
    encoder against `F.conv2d`). Grids are zero-padded to a multiple of the total stride.
    `prepare` keeps every cell (for a local view's crops) or pools them; `features` reads
    either, pooling cells itself. Pooling is a memory-bound pass that costs about what the
    GEMMs it shrinks save (docs/performance.md), so without a local view the rollout stores
    pooled maps; with one, an update pools the batch once for its epochs (`Batch.pooled`).
    """

    def __init__(self, map_shape: tuple[int, int], channels: tuple[int, ...], hidden: int,
                 scale: str = "raw", pool: int = 1):
        super().__init__()
        h, w = map_shape
        self.scale = scale
        self.levels = len(channels)
        self.pool = pool
        stride = 4 * 2 ** (self.levels - 1) * pool
        self.pad = (0, (-w) % stride, 0, (-h) % stride)
        fan_ins = [16] + [4 * c for c in channels[:-1]]
        self.convs = nn.ModuleList(orthogonal(nn.Linear(f, c), math.sqrt(2.0))
                                   for f, c in zip(fan_ins, channels, strict=True))
        self.layout = map_layout(map_shape, self.levels, pool)
        self.pooled_layout = map_layout(map_shape, self.levels, pool, cells=False)
        flat = self.layout[0] * self.layout[1] * channels[-1]
        self.out = nn.Sequential(orthogonal(nn.Linear(flat, hidden), math.sqrt(2.0)), nn.ReLU())
        # The quadtree order as one gather over the flattened padded map (index_select does
        # not materialise the 2*levels+3-dimensional permute of `quadtree_patches`).
        hp, wp = h + self.pad[3], w + self.pad[1]
        self.padded_shape = (hp, wp)
        with torch.device("cpu"):  # real indices, even where the weights are built on the
            cells = torch.arange(hp * wp, dtype=torch.float64).reshape(1, hp, wp)  # meta
            order = quadtree_patches(cells, self.levels, pool).reshape(-1).long()  # device
        self.register_buffer("order", order, persistent=False)

    def prepare(self, tpm: torch.Tensor, cells: bool = True) -> torch.Tensor:
        """Maps [B, H, W] (any float dtype) -> scaled, padded float32 quadtree patches
        [B, *layout], or with `cells` False already `pooled` [B, *pooled_layout].

        Encoders with the same channel count share this input: compute it once per batch.
        """
        tpm = tpm.float()
        if self.scale == "max":
            tpm = tpm / tpm.amax(dim=(1, 2), keepdim=True).clamp_min(1e-30)
        elif self.scale == "log":
            tpm = torch.log1p(tpm * float(tpm.shape[1] * tpm.shape[2]))
        if any(self.pad):
            tpm = F.pad(tpm, self.pad)
        flat = torch.index_select(tpm.reshape(tpm.shape[0], -1), 1, self.order)
        maps = flat.view(tpm.shape[0], *self.layout)
        return maps if cells else self.pooled(maps)

    def pooled(self, maps: torch.Tensor) -> torch.Tensor:
        """Prepared maps [B, *layout] or [B, *pooled_layout] -> [B, *pooled_layout] float32:
        the mean of each cell's pool x pool block (the last pool^2 entries in quadtree order);
        maps that are pooled already (or an encoder that does not pool) pass unchanged."""
        if self.pool == 1 or maps.shape[-1] == self.pooled_layout[2]:
            return maps.float()
        b, hd, wd, _ = maps.shape
        return maps.view(b, hd, wd, -1, self.pool * self.pool).float().mean(-1)

    def features(self, maps: torch.Tensor) -> torch.Tensor:
        """Conv features [B, H/D, W/D, channels[-1]] (channels-last) of prepared maps."""
        b, hd, wd, _ = maps.shape
        x = self.pooled(maps)
        for conv in self.convs:
            x = F.relu(conv(x.reshape(b, hd, wd, -1, conv.in_features)))
        return x.reshape(b, hd, wd, -1)

    def forward(self, maps: torch.Tensor) -> torch.Tensor:
        """Prepared maps (see `prepare`) -> [B, hidden]."""
        return self.out(self.features(maps).flatten(1))


class LocalView(nn.Module):
    """(maps, pose[B, N, 4]) -> [B, N, hidden]: each UAV's K x K crop of the map, centred on it
    and rotated to its heading, with an in-grid mask, through a linear layer.

    Crop pixel (i, j) is the map's cell that holds the point pos + (i - K//2) * heading
    + (j - K//2) * left, where left is the heading turned by +90 degrees (the way the "left"
    action turns), so "ahead" is always the same pixels. Outside the grid the map is 0 and the
    mask 0. pose holds the env's features 2x/W - 1, 2y/H - 1, cos, sin (`write_features`).
    Cost: one small matmul for the K*K points, one table lookup and one gather from the
    `encoder.prepare`d layout (nearest cell: a bilinear crop costs four, and the map is smooth).
    """

    def __init__(self, encoder: MapEncoder, map_shape: tuple[int, int], size: int, hidden: int):
        super().__init__()
        h, w = map_shape
        self.size = size
        half = size // 2
        # A table over the grid and a margin that holds every crop point of a UAV in the grid
        # (the kinematics keep 0 <= x <= W): cell -> its index in the prepared layout, -1
        # outside the grid. Points further out (poses sent from outside) are clamped onto it.
        self.margin = math.ceil(half * math.sqrt(2.0)) + 1
        m = self.margin
        with torch.device("cpu"):  # real tables, as in MapEncoder
            wp = encoder.padded_shape[1]
            rows, cols = torch.meshgrid(torch.arange(-m, h + m), torch.arange(-m, w + m),
                                        indexing="ij")
            inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
            position = torch.argsort(encoder.order)  # padded cell (row * Wp + col) -> layout
            cell = rows.clamp(0, h - 1) * wp + cols.clamp(0, w - 1)  # index
            table = torch.where(inside, position[cell], -1)
            self.register_buffer("table", table.reshape(-1), persistent=False)
            self.table_shape = (h + 2 * m, w + 2 * m)
            steps = torch.arange(-half, half + 1, dtype=torch.float32)
            ahead, left = (t.reshape(-1) for t in torch.meshgrid(steps, steps, indexing="ij"))
            one, zero = torch.ones_like(ahead), torch.zeros_like(ahead)
            # (x, y, cos, sin) in cells @ basis -> (col | row) of the K*K points
            basis = torch.stack([torch.cat([one, zero]), torch.cat([zero, one]),
                                 torch.cat([ahead, left]), torch.cat([-left, ahead])])
            self.register_buffer("basis", basis, persistent=False)  # [4, 2*K*K]
            self.register_buffer("to_cells", torch.tensor([w / 2, h / 2, 1.0, 1.0]),
                                 persistent=False)
            self.register_buffer("to_cells_shift", torch.tensor([w / 2, h / 2, 0.0, 0.0]),
                                 persistent=False)
        self.out = nn.Sequential(orthogonal(nn.Linear(2 * size * size, hidden), math.sqrt(2.0)),
                                 nn.ReLU())

    def crops(self, maps: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        """[B, N, 2, K, K]: the map and the in-grid mask of each UAV's crop."""
        b, n, _ = pose.shape
        kk, m = self.size ** 2, self.margin
        th, tw = self.table_shape
        cells = pose[..., :4] * self.to_cells + self.to_cells_shift  # x, y in cells
        points = (cells @ self.basis).floor_().add_(m)  # [B, N, 2*K*K]: col + m | row + m
        col = points[..., :kk].clamp_(0, tw - 1)
        row = points[..., kk:].clamp_(0, th - 1)
        index = self.table[(row * tw + col).long().view(b, -1)]  # [B, N*K*K]
        inside = index >= 0
        value = torch.gather(maps.reshape(b, -1), 1, index.clamp_(min=0))
        out = torch.empty(b, n, 2, kk, dtype=torch.float32, device=maps.device)
        out[:, :, 0] = torch.where(inside, value.float(), 0.0).view(b, n, kk)
        out[:, :, 1] = inside.view(b, n, kk)
        return out.view(b, n, 2, self.size, self.size)

    def forward(self, maps: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        return self.out(self.crops(maps, pose).flatten(2))


def mlp(d_in: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(
        orthogonal(nn.Linear(d_in, hidden), math.sqrt(2.0)), nn.ReLU(),
        orthogonal(nn.Linear(hidden, hidden), math.sqrt(2.0)), nn.ReLU(),
    )


@dataclass(frozen=True)
class ModelSpec:
    """What the networks need to know about the env."""

    map_shape: tuple[int, int]
    agent_dim: int
    state_dim: int
    continuous: bool  # Gaussian over (accel, turn) if True, else categorical over 3 actions
    pose_width: int = 4  # features per UAV pose in agent/state (`tagrl.env.pose_width`)

    @property
    def num_uavs(self) -> int:
        return self.agent_dim - self.state_dim  # the agent vector adds a one-hot id

    def poses(self, features: torch.Tensor) -> torch.Tensor:
        """state[..., Ds] or agent[..., Da] (both open with every UAV's pose) -> every UAV's
        (2x/W - 1, 2y/H - 1, cos, sin) [..., N, 4]."""
        n, per = self.num_uavs, self.pose_width
        return features[..., :n * per].unflatten(-1, (n, per))[..., :4]

    def own_pose(self, agent: torch.Tensor) -> torch.Tensor:
        """agent[B, N, Da] -> each agent's own (2x/W - 1, 2y/H - 1, cos, sin) [B, N, 4]."""
        n, per = self.num_uavs, self.pose_width
        one_hot = agent[..., n * per:n * per + n]  # [B, N, N]
        return (one_hot.unsqueeze(-1) * self.poses(agent)).sum(-2)


class Actor(nn.Module):
    """Shared policy: (maps, agent[B, N, Da]) -> logits[B, N, 3] or mean[B, N, 2].

    `maps` are `MapEncoder.prepare`d TPMs, one per env-step; `policy` takes their encoding.
    With `ppo.local_view` each agent also reads its egocentric crop (`LocalView`).
    """

    def __init__(self, spec: ModelSpec, cfg: PPOConfig):
        super().__init__()
        self.spec = spec
        self.encoder = MapEncoder(spec.map_shape, cfg.conv_channels, cfg.hidden, cfg.map_scale,
                                  cfg.map_pool)
        self.local = (LocalView(self.encoder, spec.map_shape, cfg.local_view, cfg.hidden)
                      if cfg.local_view else None)
        local = cfg.hidden if self.local is not None else 0
        self.trunk = mlp(cfg.hidden + spec.agent_dim + local, cfg.hidden)
        self.head = orthogonal(nn.Linear(cfg.hidden, 2 if spec.continuous else 3), 0.01)
        self.continuous = spec.continuous
        if spec.continuous:
            self.log_std = nn.Parameter(torch.full((2,), -0.5))

    def forward(self, maps: torch.Tensor, agent: torch.Tensor) -> torch.Tensor:
        return self.policy(self.encoder(maps), agent, maps)

    def local_features(self, maps: torch.Tensor, agent: torch.Tensor) -> torch.Tensor | None:
        """Each agent's crop features [B, N, hidden], or None without a local view."""
        return None if self.local is None else self.local(maps, self.spec.own_pose(agent))

    def policy(self, z: torch.Tensor, agent: torch.Tensor, maps: torch.Tensor,
               local: torch.Tensor | None = None) -> torch.Tensor:
        """z[B, hidden] (one map encoding per env-step), agent[B, N, Da] and the prepared maps
        (for the local view, unless its `local_features` are given) -> head outputs."""
        # trunk[0] acts on concat(z, agent_n[, local_n]) for each of the N agents; split its
        # weight so the map's part, W_z z + b, is computed once per env-step and broadcast: the
        # same layer, with E*N*hidden^2 fewer multiply-adds and no concatenated copy.
        first, h, da = self.trunk[0], z.shape[-1], agent.shape[-1]
        pre = (F.linear(z, first.weight[:, :h], first.bias).unsqueeze(1)
               + F.linear(agent, first.weight[:, h:h + da]))  # [B, N, hidden]
        if self.local is not None:
            if local is None:
                local = self.local_features(maps, agent)
            pre = pre + F.linear(local, first.weight[:, h + da:])
        return self.head(self.trunk[1:](pre))


class Critic(nn.Module):
    """Centralised value: (map encoding z[B, hidden], state[B, Ds][, every UAV's crop features
    local[B, N, hidden]]) -> normalised V[B].

    With its own encoder (`ppo.shared_encoder: false`) `encoder` encodes the maps for it (and
    `local`, with `ppo.critic_local_view`, crops them); otherwise both are None and the critic
    reads the actor's encoding and crop features of the same maps.
    """

    def __init__(self, spec: ModelSpec, cfg: PPOConfig):
        super().__init__()
        self.encoder = (None if cfg.shared_encoder
                        else MapEncoder(spec.map_shape, cfg.conv_channels, cfg.hidden,
                                        cfg.map_scale, cfg.map_pool))
        self.reads_local = cfg.critic_local_view
        self.local = (LocalView(self.encoder, spec.map_shape, cfg.local_view, cfg.hidden)
                      if self.reads_local and self.encoder is not None else None)
        local = spec.num_uavs * cfg.hidden if self.reads_local else 0
        self.trunk = mlp(cfg.hidden + spec.state_dim + local, cfg.hidden)
        self.head = orthogonal(nn.Linear(cfg.hidden, 1), 1.0)

    def forward(self, z: torch.Tensor, state: torch.Tensor,
                local: torch.Tensor | None = None) -> torch.Tensor:
        parts = [z, state] if local is None else [z, state, local.flatten(1)]
        return self.head(self.trunk(torch.cat(parts, dim=-1))).squeeze(-1)


class ValueNorm(nn.Module):
    """Running mean/variance of value targets with debiasing (MAPPO's ValueNorm).

    The critic regresses normalised targets; `denormalize` maps its output back to returns.
    Disabled, or before the first update, both maps are the identity.
    """

    def __init__(self, enabled: bool = True, beta: float = 0.99999, eps: float = 1e-5):
        super().__init__()
        self.enabled, self.beta, self.eps = enabled, beta, eps
        self.register_buffer("running_mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("running_mean_sq", torch.zeros((), dtype=torch.float64))
        self.register_buffer("debiasing_term", torch.zeros((), dtype=torch.float64))

    def _mean_var(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self.debiasing_term.item() == 0.0:  # no statistics yet: the identity map
            return torch.zeros((), dtype=torch.float64), torch.ones((), dtype=torch.float64)
        debias = self.debiasing_term.clamp(min=self.eps)
        mean = self.running_mean / debias
        var = (self.running_mean_sq / debias - mean**2).clamp(min=1e-2)
        return mean, var

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        if not self.enabled:
            return
        x = x.double()
        self.update_moments(x.mean(), (x**2).mean())

    @torch.no_grad()
    def update_moments(self, mean: torch.Tensor | float, mean_sq: torch.Tensor | float) -> None:
        """`update` from the batch's mean and mean square (a learner group's, over all its
        learners' rows)."""
        if not self.enabled:
            return
        b = self.beta
        self.running_mean.mul_(b).add_((1 - b) * mean)
        self.running_mean_sq.mul_(b).add_((1 - b) * mean_sq)
        self.debiasing_term.mul_(b).add_(1 - b)

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        mean, var = self._mean_var()
        return ((x - mean) / var.sqrt()).to(x.dtype)

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return x
        mean, var = self._mean_var()
        return (x * var.sqrt() + mean).to(x.dtype)


class ActorCritic(nn.Module):
    """Actor, critic and value normaliser: the unit whose weights move between roles.

    With `ppo.shared_encoder` the actor's map encoder is the critic's too: one encoding per
    env-step serves both heads, trained by the actor's optimiser on the whole loss (policy,
    value_coef * value, entropy), while the critic's optimiser holds its trunk and head.
    """

    def __init__(self, spec: ModelSpec, cfg: PPOConfig):
        super().__init__()
        self.spec = spec
        self.actor = Actor(spec, cfg)
        self.critic = Critic(spec, cfg)
        self.value_norm = ValueNorm(cfg.value_norm)
        self.bf16 = cfg.matmul_dtype == "bfloat16"

    def autocast(self) -> contextlib.AbstractContextManager:
        """The context the networks' passes run in: bf16 autocast on the weights' device
        (`ppo.matmul_dtype`), else none (float32, bit-for-bit); their outputs leave it as
        float32, so sampling, log-probabilities and the loss are float32 either way."""
        if not self.bf16:
            return contextlib.nullcontext()
        return torch.autocast(self.value_norm.running_mean.device.type, dtype=torch.bfloat16)

    @property
    def reads_cells(self) -> bool:
        """Whether the networks read the map's cells (a local view crops them) and not only
        the encoders' pooled input."""
        return self.actor.local is not None or self.critic.local is not None

    def prepare_maps(self, tpm: torch.Tensor) -> torch.Tensor:
        """TPMs [B, H, W] -> the networks' input [B, *config_map_layout], shared by actor and
        critic: every cell where a local view crops them, else pooled as the encoders read
        them (a buffer of pooled maps is pool^2 times smaller)."""
        return self.actor.encoder.prepare(tpm, cells=self.reads_cells)

    @property
    def critic_encoder(self) -> MapEncoder:
        return self.actor.encoder if self.critic.encoder is None else self.critic.encoder

    def encode(self, maps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(actor's, critic's) encodings [B, hidden] of prepared or pooled maps (one tensor if
        shared)."""
        pooled = self.actor.encoder.pooled(maps)  # once for both encoders (same layout)
        z = self.actor.encoder(pooled)
        return z, (z if self.critic.encoder is None else self.critic.encoder(pooled))

    @property
    def noise_width(self) -> int:
        """Uniforms per agent that `act` consumes: 3 (Gumbel-max) or 2 (Box-Muller)."""
        return 2 if self.spec.continuous else 3

    @torch.no_grad()
    def act(self, maps: torch.Tensor, agent: torch.Tensor, uniform: torch.Tensor | None
            ) -> tuple[torch.Tensor, torch.Tensor]:
        """Actions [B, N] (or [B, N, 2]) and their log-probabilities [B, N].

        `uniform` [B, N, noise_width] in (0, 1) draws a sample; None takes the mode (greedy).
        """
        with self.autocast():
            out = self.actor(maps, agent)
        return self._sample(out.float(), uniform)

    def _critic_local(self, maps: torch.Tensor, state: torch.Tensor,
                      actor_local: torch.Tensor | None) -> torch.Tensor | None:
        """The crop features [B, N, hidden] the critic reads (None if it reads none), at the
        state's poses: the actor's where they are shared (each UAV's own pose is its pose in
        the state)."""
        if not self.critic.reads_local:
            return None
        if self.critic.local is not None:
            return self.critic.local(maps, self.spec.poses(state))
        if actor_local is not None:
            return actor_local
        return self.actor.local(maps, self.spec.poses(state))

    def _forward(self, maps: torch.Tensor, agent: torch.Tensor, state: torch.Tensor,
                 pooled: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(actor head outputs, normalised V[B]), each map encoded and cropped once (encoded
        from `pooled`, the maps as the encoders read them, where given)."""
        with self.autocast():
            z_actor, z_critic = self.encode(maps if pooled is None else pooled)
            local = self.actor.local_features(maps, agent)
            out = self.actor.policy(z_actor, agent, maps, local)
            values = self.critic(z_critic, state, self._critic_local(maps, state, local))
        return out.float(), values.float()

    @torch.no_grad()
    def act_value(self, maps: torch.Tensor, agent: torch.Tensor, state: torch.Tensor,
                  uniform: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """`act` and `value` of the same env-steps, encoding each map once where shared."""
        out, values = self._forward(maps, agent, state)
        actions, log_prob = self._sample(out, uniform)
        return actions, log_prob, self.value_norm.denormalize(values)

    @torch.no_grad()
    def value(self, maps: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """Denormalised V(s) [B]."""
        with self.autocast():
            local = self._critic_local(maps, state, None)
            values = self.critic(self.critic_encoder(maps), state, local)
        return self.value_norm.denormalize(values.float())

    def evaluate(self, maps: torch.Tensor, agent: torch.Tensor, state: torch.Tensor,
                 actions: torch.Tensor, pooled: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(log_prob[B, N], entropy[B, N], normalised V[B]) of given actions, with gradients
        (`pooled`: `Batch.pooled`, the maps pooled once for many passes)."""
        out, values = self._forward(maps, agent, state, pooled)
        if self.spec.continuous:
            log_std = self.actor.log_std
            entropy = (0.5 * (1.0 + LOG_2PI) + log_std).sum().expand(out.shape[:-1])
            return gaussian_log_prob(out, log_std, actions), entropy, values
        log_p = F.log_softmax(out, dim=-1)
        entropy = -(log_p.exp() * log_p).sum(-1)
        return log_p.gather(-1, actions.unsqueeze(-1)).squeeze(-1), entropy, values

    def _sample(self, out: torch.Tensor, uniform: torch.Tensor | None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        if self.spec.continuous:
            actions = out
            if uniform is not None:  # Box-Muller: two uniforms -> two standard normals
                radius = torch.sqrt(-2.0 * torch.log(uniform[..., 0]))
                angle = (2.0 * math.pi) * uniform[..., 1]
                noise = torch.stack([radius * torch.cos(angle), radius * torch.sin(angle)], -1)
                actions = out + self.actor.log_std.exp() * noise
            return actions, gaussian_log_prob(out, self.actor.log_std, actions)
        log_p = F.log_softmax(out, dim=-1)
        if uniform is None:
            actions = log_p.argmax(-1)
        else:  # Gumbel-max
            actions = (log_p - torch.log(-torch.log(uniform))).argmax(-1)
        return actions, log_p.gather(-1, actions.unsqueeze(-1)).squeeze(-1)


def gaussian_log_prob(mean: torch.Tensor, log_std: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """log N(x; mean, exp(log_std)^2), summed over the last (action) dimension."""
    z = (x - mean) / log_std.exp()
    return (-0.5 * z**2 - log_std - 0.5 * LOG_2PI).sum(-1)


def config_map_layout(config: Config) -> tuple[int, int, int]:
    """`map_layout` of the maps that the networks `config` builds prepare (and the rollout
    buffer stores): every cell with a local view, else pooled (`ActorCritic.prepare_maps`)."""
    return map_layout((config.env.height, config.env.width), len(config.ppo.conv_channels),
                      config.ppo.map_pool, cells=config.ppo.local_view > 0)


def model_spec(config: Config) -> ModelSpec:
    agent_dim, state_dim = observation_sizes(config.env)
    return ModelSpec((config.env.height, config.env.width), agent_dim, state_dim,
                     config.env.action_mode == "continuous", pose_width(config.env))


def build_model(config: Config, seed: int) -> ActorCritic:
    """The networks, initialised from `seed` without touching torch's global RNG stream."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        return ActorCritic(model_spec(config), config.ppo)
