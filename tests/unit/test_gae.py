"""compute_gae against a plain Python loop and hand-worked cases."""

from __future__ import annotations

import numpy as np
import pytest

from tagrl.rl.gae import compute_gae


def gae_loop(r, v, nv, term, trunc, gamma, lam):
    """One env, scalar loop: the definition, written out."""
    adv = [0.0] * len(r)
    nxt = 0.0
    for t in reversed(range(len(r))):
        bootstrap = 0.0 if term[t] else nv[t]
        delta = r[t] + gamma * bootstrap - v[t]
        carry = 0.0 if (term[t] or trunc[t]) else nxt
        adv[t] = delta + gamma * lam * carry
        nxt = adv[t]
    return np.array(adv), np.array(adv) + np.array(v)


@pytest.mark.parametrize("trailing", [(), (3,)])
def test_matches_python_loop(trailing):
    rng = np.random.default_rng(0)
    shape = (13, 7, *trailing)
    r = rng.random(shape).astype(np.float32)
    v = rng.normal(size=shape).astype(np.float32)
    nv = rng.normal(size=shape).astype(np.float32)
    term = rng.random(shape) < 0.1
    trunc = (rng.random(shape) < 0.1) & ~term
    trunc[-1] |= ~term[-1]
    adv, ret = compute_gae(r, v, nv, term, trunc, 0.97, 0.9)
    flat = [np.reshape(x, (13, -1)) for x in (r, v, nv, term, trunc)]
    for k in range(flat[0].shape[1]):
        a_ref, r_ref = gae_loop(*(x[:, k] for x in flat), 0.97, 0.9)
        np.testing.assert_allclose(adv.reshape(13, -1)[:, k], a_ref, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(ret.reshape(13, -1)[:, k], r_ref, rtol=1e-5, atol=1e-6)


def test_reward_only_at_last_step_zero_critic():
    """r = (0, 0, 1), V = 0, terminated at the end: A_t = (gamma*lam)^(2-t)."""
    r = np.array([[0.0], [0.0], [1.0]], np.float32)
    z = np.zeros_like(r)
    term = np.array([[False], [False], [True]])
    adv, ret = compute_gae(r, z, z, term, np.zeros_like(term), 0.9, 0.5)
    np.testing.assert_allclose(adv[:, 0], [0.45**2, 0.45, 1.0], rtol=1e-6)
    np.testing.assert_allclose(ret, adv)


def test_constant_critic_lambda_one_gives_discounted_return():
    """lam = 1: returns are the Monte Carlo discounted returns, whatever the constant V."""
    r = np.array([[1.0], [2.0], [3.0]], np.float32)
    v = np.full_like(r, 5.0)
    term = np.array([[False], [False], [True]])
    _, ret = compute_gae(r, v, v, term, np.zeros_like(term), 0.5, 1.0)
    np.testing.assert_allclose(ret[:, 0], [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3], rtol=1e-6)


def test_termination_is_eq_23_and_truncation_bootstraps():
    r = np.array([[1.0, 1.0]], np.float32)
    v = np.array([[0.25, 0.25]], np.float32)
    nv = np.array([[4.0, 4.0]], np.float32)
    term = np.array([[True, False]])
    trunc = np.array([[False, True]])
    adv, ret = compute_gae(r, v, nv, term, trunc, 0.9, 0.95)
    assert adv[0, 0] == pytest.approx(1.0 - 0.25)  # Adv(T) = r(T) - V(T)
    assert adv[0, 1] == pytest.approx(1.0 + 0.9 * 4.0 - 0.25)  # bootstrap from V(s_T+1)
    np.testing.assert_allclose(ret, adv + v)


def test_episode_boundary_inside_fragment_cuts_the_recursion():
    r = np.array([[0.0], [0.0], [5.0]], np.float32)
    z = np.zeros_like(r)
    term = np.array([[False], [True], [False]])
    trunc = np.array([[False], [False], [True]])
    adv, _ = compute_gae(r, z, z, term, trunc, 1.0, 1.0)
    np.testing.assert_allclose(adv[:, 0], [0.0, 0.0, 5.0])


def test_shape_mismatch_is_a_clear_error():
    a = np.zeros((3, 2), np.float32)
    with pytest.raises(ValueError, match="next_values"):
        compute_gae(a, a, np.zeros((3, 3), np.float32), a > 0, a > 0, 0.9, 0.9)
