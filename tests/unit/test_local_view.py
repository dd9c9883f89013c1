"""The egocentric crop (`ppo.local_view`, `ppo.critic_local_view`) against a plain-Python loop
reference, and who reads it."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from tagrl.config import ConfigError, EnvConfig, PPOConfig
from tagrl.env import pose_features
from tagrl.rl.models import ActorCritic, LocalView, MapEncoder, ModelSpec


def crop_reference(tpm: np.ndarray, x: float, y: float, heading: float, k: int) -> np.ndarray:
    """[2, K, K] by loops: the map in the cell that holds x, y + i * heading + j * left (0
    outside the grid), and whether that cell is in the grid."""
    h, w = tpm.shape
    c, s = math.cos(heading), math.sin(heading)
    out = np.zeros((2, k, k))
    for i in range(k):
        for j in range(k):
            a, b = i - k // 2, j - k // 2
            col, row = math.floor(x + a * c - b * s), math.floor(y + a * s + b * c)
            if 0 <= row < h and 0 <= col < w:
                out[:, i, j] = tpm[row, col], 1.0
    return out


@pytest.mark.parametrize(("h", "w", "channels", "pool"),
                         [(9, 7, (4,), 1), (13, 11, (2, 3), 1), (16, 16, (4,), 1),
                          (13, 11, (2, 3), 2), (9, 7, (4,), 4)])
def test_crops_equal_the_loop_reference(h, w, channels, pool):
    """Odd grids (padded by the encoder), poses at corners, edges, off-centre, any heading;
    an encoder that pools still gives the crops every cell."""
    rng = np.random.default_rng(3)
    tpm = rng.random((2, h, w)).astype(np.float32)
    enc = MapEncoder((h, w), channels, hidden=4, pool=pool)
    view = LocalView(enc, (h, w), 5, hidden=4)
    cfg = EnvConfig(height=h, width=w, num_uavs=3)
    pos = np.array([[[0.5, 0.5], [w - 0.5, 3.5], [2.3, h - 1.1]],
                    [[w / 2, h / 2], [0.2, h - 0.2], [w - 1.7, 0.9]]], np.float32)
    heading = rng.uniform(-math.pi, math.pi, (2, 3)).astype(np.float32)
    heading[0, 0] = 0.0
    agent, _ = pose_features(cfg, pos, heading, np.ones((2, 3), np.float32))
    spec = ModelSpec((h, w), agent.shape[-1], agent.shape[-1] - 3, False)
    pose = spec.own_pose(torch.from_numpy(agent))
    got = view.crops(enc.prepare(torch.from_numpy(tpm)), pose).numpy()
    for e in range(2):
        for u in range(3):
            ref = crop_reference(tpm[e], pos[e, u, 0], pos[e, u, 1], heading[e, u], 5)
            np.testing.assert_array_equal(got[e, u], ref)


def test_crop_is_the_map_slice_ahead_of_the_uav():
    """At a cell centre heading +x the crop is the slice around the cell: rows run ahead (+x),
    columns to the left (+y); heading +y turns it a quarter."""
    tpm = torch.arange(9 * 7, dtype=torch.float32).reshape(1, 9, 7)
    enc = MapEncoder((9, 7), (4,), hidden=4)
    view = LocalView(enc, (9, 7), 3, hidden=4)
    pose = torch.tensor([[[2 * 3.5 / 7 - 1, 2 * 4.5 / 9 - 1, 1.0, 0.0],
                          [2 * 3.5 / 7 - 1, 2 * 4.5 / 9 - 1, 0.0, 1.0]]])
    crops = view.crops(enc.prepare(tpm), pose)[0, :, 0]
    window = tpm[0, 3:6, 2:5]  # rows y 3..5, columns x 2..4 around cell (4, 3)
    torch.testing.assert_close(crops[0], window.T)  # crop[ahead, left] = map[y, x] at x+a, y+l
    torch.testing.assert_close(crops[1], window.flip(1))  # ahead = +y, left = -x


def test_actor_with_local_view_trains_its_crop_layer():
    spec = ModelSpec((12, 10), 11, 9, False)
    torch.manual_seed(0)
    model = ActorCritic(spec, PPOConfig(hidden=16, conv_channels=(4,), local_view=7))
    tpm = torch.rand(4, 12, 10)
    agent = torch.rand(4, 2, 11) * 2 - 1
    maps = model.prepare_maps(tpm)
    logp, entropy, values = model.evaluate(maps, agent, torch.rand(4, 9),
                                           torch.zeros(4, 2, dtype=torch.long))
    (logp.sum() + entropy.sum() + values.sum()).backward()
    assert model.actor.local.out[0].weight.grad.abs().sum() > 0
    actions, _ = model.act(maps, agent, None)
    assert actions.shape == (4, 2)


def _consistent_inputs(b: int, n: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    """(agent[B, N, Da], state[B, Ds]) of the same poses, as the env writes them."""
    state = torch.rand(b, 4 * n + 1) * 2 - 1
    ids = torch.eye(n).expand(b, n, n)
    poses = state[:, None, :4 * n].expand(b, n, 4 * n)
    return torch.cat([poses, ids, state[:, None, 4 * n:].expand(b, n, 1)], -1), state


@pytest.mark.parametrize("shared", [True, False])
def test_critic_with_local_view_reads_the_crops(shared):
    spec = ModelSpec((12, 10), 11, 9, False)
    torch.manual_seed(0)
    model = ActorCritic(spec, PPOConfig(hidden=16, conv_channels=(4,), local_view=7,
                                        critic_local_view=True, shared_encoder=shared))
    agent, state = _consistent_inputs(4)
    maps = model.prepare_maps(torch.rand(4, 12, 10))
    _, _, values = model.evaluate(maps, agent, state, torch.zeros(4, 2, dtype=torch.long))
    # The rollout's value (crops at the state's poses) is the update's (at the agents' own)
    torch.testing.assert_close(model.value_norm.denormalize(values), model.value(maps, state))
    values.sum().backward()
    crop_layer = model.actor.local if shared else model.critic.local
    assert crop_layer.out[0].weight.grad.abs().sum() > 0
    if not shared:
        assert model.actor.local.out[0].weight.grad is None


def test_critic_local_view_needs_a_crop():
    with pytest.raises(ConfigError, match=r"ppo\.critic_local_view: needs ppo\.local_view > 0"):
        PPOConfig(critic_local_view=True).validate()
