"""Networks: the quadtree encoder is a real convolution stack, init gains, sampling, ValueNorm."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tagrl.config import ConfigError, PPOConfig, load_config
from tagrl.random_streams import EnvStreams
from tagrl.rl.models import (
    ActorCritic,
    MapEncoder,
    ModelSpec,
    ValueNorm,
    build_model,
    config_map_layout,
    map_layout,
)


def conv_reference(enc: MapEncoder, tpm: torch.Tensor) -> torch.Tensor:
    """The encoder's features computed with F.conv2d (NCHW) from the same weights, on the map
    average-pooled first where the encoder pools."""
    x = F.avg_pool2d(F.pad(tpm, enc.pad).unsqueeze(1), enc.pool)
    for k, lin in enumerate(enc.convs):
        ks = 4 if k == 0 else 2
        c_in = lin.in_features // (ks * ks)
        weight = lin.weight.reshape(lin.out_features, ks, ks, c_in).permute(0, 3, 1, 2)
        x = F.relu(F.conv2d(x, weight, lin.bias, stride=ks))
    return x.permute(0, 2, 3, 1)  # NHWC, like MapEncoder.features


@pytest.mark.parametrize(("h", "w"), [(32, 32), (9, 7), (17, 23), (1, 1), (64, 40)])
@pytest.mark.parametrize("channels", [(5,), (4, 6), (3, 4, 5)])
@pytest.mark.parametrize("pool", [1, 2, 4])
def test_encoder_equals_conv2d_stack(h, w, channels, pool):
    torch.manual_seed(0)
    enc = MapEncoder((h, w), channels, hidden=8, pool=pool)
    tpm = torch.rand(3, h, w)
    got = enc.features(enc.prepare(tpm))
    torch.testing.assert_close(got, conv_reference(enc, tpm), rtol=1e-5, atol=1e-6)
    assert enc(enc.prepare(tpm)).shape == (3, 8)
    assert enc.prepare(tpm).shape == (3, *map_layout((h, w), len(channels), pool))
    # maps prepared pooled (what a buffer without a local view holds) read the same
    pooled = enc.prepare(tpm, cells=False)
    assert pooled.shape == (3, *map_layout((h, w), len(channels), pool, cells=False))
    assert torch.equal(pooled, enc.pooled(enc.prepare(tpm)))
    assert torch.equal(enc.features(pooled), got)


@pytest.mark.parametrize(("local_view", "cells"), [(0, 16 * 16 // 4), (3, 16 * 16)])
def test_prepared_maps_are_pooled_unless_a_local_view_reads_cells(local_view, cells):
    """With map_pool 2 the networks' input (and so the buffer's maps) is pooled unless a local
    view crops the cells; pooled maps act and value as every cell does."""
    cfg = load_config("configs/smoke.yaml", ["env.height=16", "env.width=16", "ppo.map_pool=2",
                                             f"ppo.local_view={local_view}"])
    model = build_model(cfg, seed=0)
    assert config_map_layout(cfg) == (1, 1, cells)
    tpm = torch.rand(5, 16, 16)
    maps = model.prepare_maps(tpm)
    assert maps.shape == (5, 1, 1, cells)
    if local_view == 0:
        agent = torch.rand(5, cfg.env.num_uavs, model.spec.agent_dim)
        state = torch.rand(5, model.spec.state_dim)
        uniform = torch.rand(5, cfg.env.num_uavs, model.noise_width)
        every_cell = model.actor.encoder.prepare(tpm)
        for a, b in zip(model.act_value(maps, agent, state, uniform),
                        model.act_value(every_cell, agent, state, uniform), strict=True):
            assert torch.equal(a, b)


def test_unpooled_layout_is_unchanged():
    """map_pool 1 orders the cells as before pooling existed (the quadtree of 4x4 patches, row
    major inside each), so exact runs and old checkpoints' buffers stay bit-for-bit."""
    cells = torch.arange(16 * 16, dtype=torch.float64).reshape(1, 16, 16)
    order = MapEncoder((16, 16), (4, 4), hidden=4).prepare(cells)[0].reshape(-1)
    # cell (0, 0) of the layout: its first 4x4 patch, then the one to its right, ...
    first_patch = [r * 16 + c for r in range(4) for c in range(4)]
    assert order[:16].long().tolist() == first_patch
    assert order[16:20].long().tolist() == [4, 5, 6, 7]


def test_map_pool_is_validated():
    with pytest.raises(ConfigError, match=r"^ppo\.map_pool: must be 1, 2 or 4"):
        PPOConfig(map_pool=3).validate()


@pytest.mark.parametrize("scale", ["max", "log"])
def test_map_scales(scale):
    """The scaled input is the raw encoder's input of the map scaled cell by cell in numpy."""
    tpm = np.random.default_rng(0).random((3, 9, 7)) ** 4 * 1e-3
    if scale == "max":
        ref = tpm / tpm.max(axis=(1, 2), keepdims=True)
    else:
        ref = np.log1p(9 * 7 * tpm)
    raw = MapEncoder((9, 7), (4,), hidden=8)
    got = MapEncoder((9, 7), (4,), hidden=8, scale=scale).prepare(torch.from_numpy(tpm))
    torch.testing.assert_close(got, raw.prepare(torch.from_numpy(ref)), rtol=1e-5, atol=1e-7)


SPEC = ModelSpec(map_shape=(12, 10), agent_dim=11, state_dim=9, continuous=False)


def make_model(spec: ModelSpec = SPEC) -> ActorCritic:
    torch.manual_seed(0)
    return ActorCritic(spec, PPOConfig(hidden=32, conv_channels=(4, 8)))


def test_actor_equals_mlp_over_concatenated_features():
    """The actor's split first layer is the layer of the MAPPO actor: trunk(concat(z, a_n))."""
    model = make_model()
    tpm, agent, _ = batch()
    maps = model.prepare_maps(tpm)
    actor = model.actor
    z = actor.encoder(maps).unsqueeze(1).expand(-1, agent.shape[1], -1)
    reference = actor.head(actor.trunk(torch.cat([z, agent], dim=-1)))
    torch.testing.assert_close(actor(maps, agent), reference, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("shared", [True, False])
def test_shared_encoder_is_trained_by_the_actor_only(shared):
    """Shared: one encoder, in the actor's parameters and not the critic's (so each optimiser
    steps each parameter once); the value loss still reaches it. Separate: one each."""
    torch.manual_seed(0)
    model = ActorCritic(SPEC, PPOConfig(hidden=32, conv_channels=(4, 8), shared_encoder=shared))
    actor = {id(p) for p in model.actor.parameters()}
    critic = {id(p) for p in model.critic.parameters()}
    assert not actor & critic
    assert (model.critic_encoder is model.actor.encoder) == shared
    tpm, agent, state = batch()
    maps = model.prepare_maps(tpm)
    _, _, values = model.evaluate(maps, agent, state, torch.zeros(6, 2, dtype=torch.long))
    values.sum().backward()  # value gradient only
    reached = model.actor.encoder.out[0].weight.grad
    assert (reached is not None and reached.abs().sum() > 0) == shared


def test_orthogonal_init_gains():
    model = make_model()
    head = model.actor.head.weight  # [3, 32]: orthonormal rows times 0.01
    torch.testing.assert_close(head @ head.T, 1e-4 * torch.eye(3), rtol=1e-4, atol=1e-7)
    value = model.critic.head.weight  # [1, 32]: unit norm
    assert value.norm().item() == pytest.approx(1.0, rel=1e-5)
    hidden = model.actor.trunk[2].weight  # square: orthogonal times sqrt(2)
    torch.testing.assert_close(hidden @ hidden.T, 2.0 * torch.eye(32), rtol=1e-4, atol=1e-4)
    assert all((m.bias == 0).all() for m in [model.actor.head, model.critic.head])


def uniforms(model, b, n, seed=0):
    """[b, n, noise_width] uniforms from the per-env streams the rollout uses."""
    draw = EnvStreams(seed, "policy", np.arange(b)).draw(n * model.noise_width,
                                                         dtype=np.float32)
    return torch.from_numpy(draw).view(b, n, -1)


def batch(b=6, n=2, spec=SPEC):
    g = torch.Generator().manual_seed(1)
    tpm = torch.rand(b, *spec.map_shape, generator=g)
    agent = torch.rand(b, n, spec.agent_dim, generator=g)
    state = torch.rand(b, spec.state_dim, generator=g)
    return tpm, agent, state


@pytest.mark.parametrize("continuous", [False, True])
def test_act_log_prob_matches_evaluate(continuous):
    spec = ModelSpec((12, 10), 11, 9, continuous)
    model = make_model(spec)
    tpm, agent, state = batch(spec=spec)
    maps = model.prepare_maps(tpm)
    actions, log_prob = model.act(maps, agent, uniforms(model, 6, 2))
    assert actions.shape == ((6, 2, 2) if continuous else (6, 2))
    lp, entropy, values = model.evaluate(maps, agent, state, actions)
    torch.testing.assert_close(lp, log_prob)
    torch.testing.assert_close(model.value(maps, state), values.detach())  # ValueNorm: identity
    a2, lp2, v2 = model.act_value(maps, agent, state, uniforms(model, 6, 2))
    torch.testing.assert_close(a2, actions)
    torch.testing.assert_close(lp2, log_prob)
    torch.testing.assert_close(v2, values.detach())
    assert entropy.shape == (6, 2)
    if continuous:
        dist = torch.distributions.Normal(model.actor(maps, agent), model.actor.log_std.exp())
        torch.testing.assert_close(lp, dist.log_prob(actions).sum(-1))
        torch.testing.assert_close(entropy, dist.entropy().sum(-1))
    else:
        dist = torch.distributions.Categorical(logits=model.actor(maps, agent))
        torch.testing.assert_close(lp, dist.log_prob(actions))
        torch.testing.assert_close(entropy, dist.entropy())


def test_sampling_follows_the_policy_and_greedy_is_argmax():
    model = make_model()
    with torch.no_grad():
        model.actor.head.weight.mul_(300.0)  # make the policy far from uniform
    tpm, agent, _ = batch(b=1, n=1)
    maps = model.prepare_maps(tpm).expand(20000, -1, -1, -1)
    agent = agent.expand(20000, -1, -1)
    actions, _ = model.act(maps, agent, uniforms(model, 20000, 1))
    probs = F.softmax(model.actor(maps[:1], agent[:1]), -1)[0, 0]
    freq = torch.bincount(actions[:, 0], minlength=3) / 20000
    torch.testing.assert_close(freq, probs.detach(), atol=0.015, rtol=0)
    greedy, _ = model.act(maps[:1], agent[:1], None)
    assert greedy.item() == probs.argmax().item()


def test_continuous_sampling_is_gaussian_around_the_mean():
    spec = ModelSpec((12, 10), 11, 9, True)
    model = make_model(spec)
    tpm, agent, _ = batch(b=1, n=1, spec=spec)
    maps = model.prepare_maps(tpm).expand(20000, -1, -1, -1)
    agent = agent.expand(20000, -1, -1)
    actions, _ = model.act(maps, agent, uniforms(model, 20000, 1))
    mean = model.actor(maps[:1], agent[:1])[0, 0].detach()
    std = model.actor.log_std.exp().detach()
    z = (actions[:, 0] - mean) / std  # [20000, 2]: standard normal per component
    torch.testing.assert_close(z.mean(0), torch.zeros(2), atol=0.03, rtol=0)
    torch.testing.assert_close(z.std(0), torch.ones(2), atol=0.03, rtol=0)
    assert abs(float((z[:, 0] * z[:, 1]).mean())) < 0.03  # Box-Muller pairs uncorrelated
    greedy, _ = model.act(maps[:1], agent[:1], None)
    torch.testing.assert_close(greedy[0, 0], mean)


def test_agents_share_the_map_but_not_their_features():
    model = make_model()
    tpm, agent, _ = batch()
    maps = model.prepare_maps(tpm)
    out = model.actor(maps, agent)
    swapped = model.actor(maps, agent.flip(1))
    torch.testing.assert_close(swapped, out.flip(1))


def test_value_norm_round_trip_and_statistics():
    vn = ValueNorm()
    x = torch.tensor([1.0, 2.0, 3.0])
    torch.testing.assert_close(vn.denormalize(vn.normalize(x)), x)
    g = torch.Generator().manual_seed(0)
    for _ in range(50):
        vn.update(5.0 + 2.0 * torch.randn(1000, generator=g))
    y = vn.normalize(5.0 + 2.0 * torch.randn(100000, generator=g))
    assert y.mean().item() == pytest.approx(0.0, abs=0.02)
    assert y.std().item() == pytest.approx(1.0, abs=0.02)
    off = ValueNorm(enabled=False)
    off.update(x * 100)
    torch.testing.assert_close(off.normalize(x), x)


def test_value_is_denormalised_critic_output():
    model = make_model()
    model.value_norm.update(torch.tensor([10.0, 30.0]))
    tpm, _, state = batch()
    maps = model.prepare_maps(tpm)
    mean, var = 20.0, 100.0
    expected = model.critic(model.critic_encoder(maps), state) * math.sqrt(var) + mean
    torch.testing.assert_close(model.value(maps, state), expected.detach(), rtol=1e-4, atol=1e-4)
    assert np.isfinite(model.value(maps, state).numpy()).all()
