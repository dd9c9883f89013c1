"""The fused `step_kernel` against the public kernels composed in Algorithm 2's order, and
against the pure-Python reference step."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.reference import step_ref
from tagrl.env import kernels
from tagrl.env.motion import diffusion
from tests.support.files import random_maps

PARAMS = {"max_turn": math.radians(30), "max_accel": 0.25, "min_speed": 0.5, "max_speed": 2.0}


def make_state(e, n, h, w, seed):
    rng = np.random.default_rng(seed)
    tpm = random_maps(h, w, e, seed)
    pos = (rng.random((e, n, 2)) * (w, h)).astype(np.float32)
    pos[0, :] = (0.2, 0.3)  # UAVs on top of each other in a corner: overlapping footprints
    heading = rng.uniform(-math.pi, math.pi, (e, n)).astype(np.float32)
    speed = rng.uniform(0.5, 2.0, (e, n)).astype(np.float32)
    controls = rng.uniform(-1, 1, (e, n, 2)).astype(np.float32)
    return tpm, pos, heading, speed, controls


def composed_step(tpm, pos, heading, speed, controls, radius, p_miss, precision):
    """Algorithm 2 built from the public kernels, one UAV at a time."""
    e, n = heading.shape
    h, w = tpm.shape[1:]
    m = kernels.diffuse(tpm)
    pos, heading, speed = kernels.move_uavs(pos, heading, speed, controls, PARAMS["max_turn"],
                                            PARAMS["max_accel"], PARAMS["min_speed"],
                                            PARAMS["max_speed"], w, h)
    reward = np.zeros(e)
    ps = np.zeros((e, n))
    for u in range(n):
        fp = kernels.footprint_mask(np.ascontiguousarray(pos[:, u]), radius, h, w)
        p = kernels.detection_probability(m, fp, precision)
        ps[:, u] = p
        reward += -np.log(1.0 - np.minimum(p, kernels.P_MAX))
        m = kernels.bayes_update(m, fp, p_miss)
    return m, pos, heading, speed, reward, ps


def run_fused(tpm, pos, heading, speed, controls, radius, p_miss, precision, max_steps=3,
              active=None, t=None):
    e, n = heading.shape
    tpm, pos, heading, speed = tpm.copy(), pos.copy(), heading.copy(), speed.copy()
    t = np.zeros(e, np.int32) if t is None else t
    active = np.ones(e, bool) if active is None else active
    reward = np.zeros(e, np.float32)
    detect_p = np.zeros((e, n), np.float32)
    terminated = np.zeros(e, bool)
    diffusion.step_kernel(tpm, pos, heading, speed, t, controls, active, PARAMS["max_turn"],
                        PARAMS["max_accel"], PARAMS["min_speed"], PARAMS["max_speed"], radius,
                        p_miss, precision, max_steps, reward, detect_p, terminated)
    return tpm, pos, heading, speed, t, reward, detect_p, terminated


@pytest.mark.parametrize(("h", "w"), [(1, 1), (2, 3), (17, 23), (5, 40)])
@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("radius", [1, 4])
def test_fused_step_agrees_with_composed_kernels(h, w, n, radius):
    state = make_state(6, n, h, w, seed=h * w + n)
    fused = run_fused(*state, radius, 0.2, 0.8)
    m, pos, heading, speed, reward, ps = composed_step(*state, radius, 0.2, 0.8)
    np.testing.assert_allclose(fused[0], m, rtol=1e-6, atol=1e-8)
    np.testing.assert_array_equal(fused[1], pos)
    np.testing.assert_array_equal(fused[2], heading)
    np.testing.assert_array_equal(fused[3], speed)
    np.testing.assert_allclose(fused[5], reward, rtol=1e-6)
    np.testing.assert_allclose(fused[6], ps, rtol=1e-6)


@pytest.mark.parametrize(("h", "w"), [(2, 3), (17, 23)])
def test_fused_step_agrees_with_python_reference(h, w):
    tpm, pos, heading, speed, controls = make_state(3, 2, h, w, seed=7)
    fused = run_fused(tpm, pos, heading, speed, controls, 2, 0.1, 0.9)
    for e in range(3):
        uavs = [[float(pos[e, u, 0]), float(pos[e, u, 1]), float(heading[e, u]),
                 float(speed[e, u])] for u in range(2)]
        ctrl = [(float(controls[e, u, 0]), float(controls[e, u, 1])) for u in range(2)]
        m, out, reward, ps = step_ref(tpm[e], uavs, ctrl, radius=2, p_miss=0.1, precision=0.9,
                                      **PARAMS)
        np.testing.assert_allclose(fused[0][e], m, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(fused[1][e], [u[:2] for u in out], rtol=1e-5, atol=1e-5)
        assert fused[5][e] == pytest.approx(reward, rel=1e-5)
        np.testing.assert_allclose(fused[6][e], ps, rtol=1e-5)


def test_inactive_envs_are_untouched_and_counters_terminate():
    state = make_state(4, 2, 9, 11, seed=8)
    active = np.array([True, False, True, False])
    t = np.array([0, 0, 2, 5], np.int32)
    tpm, pos, _heading, _speed, t, reward, _, terminated = run_fused(
        *state, 2, 0.1, 0.9, max_steps=3, active=active, t=t
    )
    np.testing.assert_array_equal(tpm[~active], state[0][~active])
    np.testing.assert_array_equal(pos[~active], state[1][~active])
    np.testing.assert_array_equal(reward[~active], 0.0)
    np.testing.assert_array_equal(t, [1, 0, 3, 5])
    np.testing.assert_array_equal(terminated, [False, False, True, False])


def test_reward_is_minus_sum_log_one_minus_p_and_clamped():
    """All mass in one cell under two UAVs with precision 1: p = 1 is clamped, reward finite."""
    tpm = np.ones((1, 1, 1), np.float32)
    pos = np.full((1, 2, 2), 0.5, np.float32)
    heading = np.zeros((1, 2), np.float32)
    speed = np.zeros((1, 2), np.float32)
    controls = np.zeros((1, 2, 2), np.float32)
    *_, reward, detect_p, _ = run_fused(tpm, pos, heading, speed, controls, 1, 0.5, 1.0)
    # First UAV: p = 1 (clamped); map -> 0.5 * 1 / (0.5 + 0) = 1 again, so the second too.
    assert np.isfinite(reward).all()
    assert reward[0] == pytest.approx(-2 * math.log(1 - kernels.P_MAX), rel=1e-5)
    np.testing.assert_allclose(detect_p[0], [1.0, 1.0])
