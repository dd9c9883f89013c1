"""The PPO loss against a hand-written reference, and one learner update end to end."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tagrl.config import ConfigError, EnvConfig, PPOConfig
from tagrl.rl.buffer import Rollout
from tagrl.rl.gae import compute_gae
from tagrl.rl.mappo import (
    Learner,
    _non_finite_fields,
    explained_variance,
    make_batch,
    mappo_loss,
)
from tagrl.rl.models import ActorCritic, map_layout
from tests.support.batches import CFG, SPEC, random_batch

def test_loss_matches_reference():
    torch.manual_seed(0)
    model = ActorCritic(SPEC, CFG)
    mb = random_batch()
    out = mappo_loss(model, mb, CFG)
    # Reference, element by element.
    maps = mb.maps
    logits = model.actor(maps, mb.agent).detach().numpy()
    values = model.critic(model.critic_encoder(maps), mb.state).detach().numpy()
    pol, ent, kl, clipped = [], [], [], []
    for i in range(10):
        for u in range(2):
            z = logits[i, u] - logits[i, u].max()
            logp = z - math.log(np.exp(z).sum())
            ratio = math.exp(logp[mb.actions[i, u]] - mb.old_log_prob[i, u].item())
            a = mb.advantages[i].item()
            pol.append(-min(ratio * a, min(max(ratio, 0.8), 1.2) * a))
            ent.append(-(np.exp(logp) * logp).sum())
            kl.append((ratio - 1) - math.log(ratio))
            clipped.append(abs(ratio - 1) > 0.2)
    value_loss = 0.5 * np.mean((values - mb.returns.numpy()) ** 2)  # ValueNorm still identity
    assert out.policy_loss.item() == pytest.approx(np.mean(pol), rel=1e-5)
    assert out.entropy.item() == pytest.approx(np.mean(ent), rel=1e-5)
    assert out.value_loss.item() == pytest.approx(value_loss, rel=1e-5)
    assert out.approx_kl == pytest.approx(np.mean(kl), rel=1e-4, abs=1e-7)
    assert out.clip_frac == pytest.approx(np.mean(clipped))
    total = np.mean(pol) + 0.05 * value_loss - 0.005 * np.mean(ent)
    assert out.loss.item() == pytest.approx(total, rel=1e-5)


def test_update_raises_log_prob_of_advantaged_actions():
    cfg = PPOConfig(hidden=16, conv_channels=(4,), epochs=4, num_minibatches=2, adv_norm=False)
    torch.manual_seed(0)
    model = ActorCritic(SPEC, cfg)
    mb = random_batch(b=64)
    mb = dataclasses.replace(mb, actions=torch.zeros_like(mb.actions), advantages=torch.ones(64))
    maps = mb.maps
    with torch.no_grad():
        before, _, _ = model.evaluate(maps, mb.agent, mb.state, mb.actions)
    mb = dataclasses.replace(mb, old_log_prob=before)
    stats = Learner(model, cfg, seed=0).update(mb)
    with torch.no_grad():
        after, _, _ = model.evaluate(maps, mb.agent, mb.state, mb.actions)
    assert set(stats) == {"policy_loss", "value_loss", "entropy", "approx_kl", "clip_frac",
                          "explained_variance"}
    assert all(math.isfinite(v) for v in stats.values())
    assert (after > before).all()
    assert stats["approx_kl"] > 0


def test_make_batch_flattens_time_major_with_gae():
    cfg = EnvConfig(height=6, width=6)
    ro = Rollout.allocate(cfg, num_envs=3, steps=4, map_layout=map_layout((6, 6), 1))
    rng = np.random.default_rng(0)
    ro.rewards[:] = rng.random((4, 3))
    ro.old_values[:] = rng.random((4, 3))
    ro.next_values[:] = rng.random((4, 3))
    ro.terminated[2, 1] = True
    ro.truncated[3] = True
    ro.maps[:] = rng.random(ro.maps.shape)
    b = make_batch(ro, 0.9, 0.8)
    adv, ret = compute_gae(ro.rewards, ro.old_values, ro.next_values, ro.terminated,
                           ro.truncated, 0.9, 0.8)
    assert b.size == 12 and b.maps.shape == (12, 2, 2, 16)  # 6x6 padded to 8x8
    np.testing.assert_array_equal(b.advantages.numpy(), adv.reshape(-1))
    np.testing.assert_array_equal(b.returns.numpy(), ret.reshape(-1))
    np.testing.assert_array_equal(b.maps[5].numpy(), ro.maps[1, 2])  # row t*E + e


def test_explained_variance():
    y = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(y, y) == pytest.approx(1.0)
    assert explained_variance(torch.zeros(4), y) == pytest.approx(0.0)
    assert math.isnan(explained_variance(y, torch.ones(4)))


def test_a_minibatch_in_chunks_gets_the_gradients_of_the_whole():
    """An update takes a minibatch's gradients chunk by chunk (ppo.chunk_mib); weighted by
    their shares, uneven chunks add up to the gradients and loss terms of one pass."""
    torch.manual_seed(0)
    model = ActorCritic(SPEC, CFG)
    learner = Learner(model, CFG, seed=0)
    batch, idx = random_batch(b=40), torch.randperm(40)[:37]

    def grads(rows):
        model.zero_grad(set_to_none=True)
        loss, terms = learner._backward(batch, idx, rows, len(idx))
        return loss, terms, [p.grad.clone() for p in model.parameters() if p.grad is not None]

    loss, terms, whole = grads(37)
    assert loss == mappo_loss(model, batch.select(idx), CFG).loss  # one chunk: the same floats
    chunked_loss, chunked_terms, chunked = grads(5)  # 7 chunks of 5 and one of 2
    assert chunked_loss.item() == pytest.approx(loss.item(), rel=1e-5)
    assert chunked_terms == pytest.approx(terms, rel=1e-4, abs=1e-7)
    assert len(chunked) == len(whole)
    for a, b in zip(chunked, whole, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)


def test_chunk_rows_follow_the_float32_size_of_a_map():
    batch = random_batch(b=10)  # 8 x 8 maps: 256 float32 bytes per env-step
    assert batch.chunk_rows(1) == 4096 and batch.chunk_rows(0) == 10
    assert dataclasses.replace(batch, maps=batch.maps.half()).chunk_rows(1) == 4096


def test_the_finiteness_check_finds_nan_and_inf_in_any_chunk_and_not_an_overflowing_sum():
    batch = random_batch(b=10)
    huge = dataclasses.replace(batch, returns=torch.full((10,), 3e38))  # sum overflows float32
    assert _non_finite_fields(huge, rows=4) == []
    for bad in (float("nan"), float("inf"), -float("inf")):
        maps = batch.maps.clone()
        maps[9, 1, 0, 3] = bad  # in the last, short chunk
        values = batch.old_values.clone()
        values[2] = bad
        broken = dataclasses.replace(batch, maps=maps, old_values=values)
        assert _non_finite_fields(broken, rows=4) == ["maps", "old_values"]


def test_maps_kept_for_a_local_view_are_pooled_once_with_the_same_floats():
    """With a local view the buffer keeps every cell and the encoders read them pooled: an
    update pools its batch once (`Batch.with_pooled_maps`), and a minibatch's loss and
    gradients are the floats of pooling it inside the encoder."""
    spec = dataclasses.replace(SPEC, map_shape=(16, 16))
    cfg = dataclasses.replace(CFG, map_pool=2, local_view=3)
    torch.manual_seed(0)
    model = ActorCritic(spec, cfg)
    g = torch.Generator().manual_seed(1)
    batch = dataclasses.replace(random_batch(b=12),
                                maps=torch.rand(12, *map_layout((16, 16), 1, 2), generator=g))
    pooled = batch.with_pooled_maps(model, rows=5)  # chunks of 5, 5 and 2
    assert torch.equal(pooled.pooled, model.actor.encoder.pooled(batch.maps))
    assert pooled.pooled.shape == (12, *map_layout((16, 16), 1, 2, cells=False))
    assert pooled.with_pooled_maps(model, rows=5) is pooled
    assert random_batch().with_pooled_maps(ActorCritic(SPEC, CFG), rows=5).pooled is None

    def loss_and_grads(mb):
        model.zero_grad(set_to_none=True)
        loss = mappo_loss(model, mb, cfg).loss
        loss.backward()
        return loss, [p.grad.clone() for p in model.parameters() if p.grad is not None]

    idx = torch.tensor([7, 0, 3, 11])
    once, every = loss_and_grads(pooled.select(idx)), loss_and_grads(batch.select(idx))
    assert torch.equal(once[0], every[0])
    assert all(torch.equal(a, b) for a, b in zip(once[1], every[1], strict=True))


def test_bfloat16_matmuls_keep_the_loss_and_its_gradients_float32_and_close():
    """`ppo.matmul_dtype: bfloat16` runs the networks under bf16 autocast: the outputs, the
    loss and the gradients stay float32 (weights and Adam untouched), within bf16's rounding
    of the float32 loss; float32 is the default and autocast-free."""
    assert PPOConfig().matmul_dtype == "float32"
    torch.manual_seed(0)
    exact = ActorCritic(SPEC, CFG)
    bf16 = ActorCritic(SPEC, dataclasses.replace(CFG, matmul_dtype="bfloat16"))
    bf16.load_state_dict(exact.state_dict())
    mb = random_batch()

    def loss_and_grads(model):
        model.zero_grad(set_to_none=True)
        out = mappo_loss(model, mb, CFG)
        out.loss.backward()
        return out, [p.grad for p in model.parameters() if p.grad is not None]

    (a, grads_a), (b, grads_b) = loss_and_grads(exact), loss_and_grads(bf16)
    assert b.loss.dtype == torch.float32 and all(g.dtype == torch.float32 for g in grads_b)
    assert not torch.equal(a.loss, b.loss)  # bf16 did run
    assert b.loss.item() == pytest.approx(a.loss.item(), rel=0.02, abs=1e-3)
    flat_a, flat_b = (torch.cat([g.flatten() for g in gs]) for gs in (grads_a, grads_b))
    assert F.cosine_similarity(flat_a, flat_b, dim=0) > 0.99
    _, log_prob = bf16.act(mb.maps, mb.agent, None)
    assert log_prob.dtype == torch.float32 and torch.isfinite(log_prob).all()
    assert bf16.value(mb.maps, mb.state).dtype == torch.float32


def test_matmul_dtype_is_validated():
    with pytest.raises(ConfigError, match=r"^ppo\.matmul_dtype: must be float32 or bfloat16"):
        PPOConfig(matmul_dtype="float16").validate()
