"""SearchVecEnv contract: shapes, determinism, auto-reset, time offsets, true target, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tagrl.config import EnvConfig
from tagrl.env import SearchVecEnv, initial_map, kernels

SMALL = EnvConfig(height=13, width=11, num_uavs=2, max_steps=7, sensor_radius=2)


def rollout(env: SearchVecEnv, steps: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    env.reset()
    out = []
    for _ in range(steps):
        if env.continuous:
            a = rng.uniform(-1, 1, (env.num_envs, env.num_agents, 2)).astype(np.float32)
        else:
            a = rng.integers(0, 3, (env.num_envs, env.num_agents))
        obs, reward, terminated, _info = env.step(a)
        out.append((obs.tpm.copy(), obs.agent.copy(), reward.copy(), terminated.copy()))
    return out


def test_shapes_and_dtypes():
    env = SearchVecEnv(SMALL, num_envs=5, seed=0)
    obs = env.reset()
    assert obs.tpm.shape == (5, 13, 11) and obs.tpm.dtype == np.float32
    # 2 UAVs x (x, y, cos, sin) + one-hot id (2) + remaining time
    assert obs.agent.shape == (5, 2, 11) and obs.state.shape == (5, 9)
    np.testing.assert_array_equal(obs.agent[:, 0, 8:10], [[1, 0]] * 5)
    np.testing.assert_array_equal(obs.agent[:, 1, 8:10], [[0, 1]] * 5)
    np.testing.assert_array_equal(obs.state[:, -1], 1.0)
    np.testing.assert_array_equal(obs.tpm[0], initial_map(SMALL))


def test_observe_time_off_and_continuous_speed_feature():
    cfg = EnvConfig(height=8, width=8, observe_time=False, action_mode="continuous",
                    max_steps=5, sensor_radius=1)
    env = SearchVecEnv(cfg, num_envs=2, seed=0)
    obs = env.reset()
    assert obs.agent.shape == (2, 2, 12) and obs.state.shape == (2, 10)
    assert np.abs(obs.agent).max() <= 1.0


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_same_seed_same_trajectory(mode):
    cfg = EnvConfig(height=13, width=11, max_steps=7, sensor_radius=2, action_mode=mode,
                    start_mode="random", true_target=True)
    a = rollout(SearchVecEnv(cfg, num_envs=4, seed=3), 20)
    b = rollout(SearchVecEnv(cfg, num_envs=4, seed=3), 20)
    c = rollout(SearchVecEnv(cfg, num_envs=4, seed=4), 20)
    for x, y in zip(a, b, strict=True):
        for u, v in zip(x, y, strict=True):
            np.testing.assert_array_equal(u, v)
    assert any(not np.array_equal(x[1], y[1]) for x, y in zip(a, c, strict=True))


def test_env_step_matches_kernels_and_reward_definition():
    """The env adds nothing to the math: one step equals the kernel composition."""
    env = SearchVecEnv(SMALL, num_envs=3, seed=0)
    env.reset()
    env.step(np.zeros((3, 2), np.int64))
    before = env.tpm.copy()
    actions = np.array([[1, 2], [0, 0], [2, 1]])
    _, reward, _, info = env.step(actions)
    m = kernels.diffuse(before)
    expected = np.zeros(3)
    for u in range(2):
        fp = kernels.footprint_mask(np.ascontiguousarray(env.pos[:, u]), 2, 13, 11)
        p = kernels.detection_probability(m, fp, 0.9)
        np.testing.assert_allclose(info.detection_p[:, u], p, rtol=1e-6)
        expected += -np.log(1 - p)
        m = kernels.bayes_update(m, fp, 0.1)
    np.testing.assert_allclose(reward, expected, rtol=1e-6)
    np.testing.assert_allclose(env.tpm, m, rtol=1e-6)
    assert (reward >= 0).all()


def test_auto_reset_keeps_final_observation_and_episode_stats():
    """The episode's return is the sum of its rewards, its expected detections the sum of
    its looks' p."""
    env = SearchVecEnv(SMALL, num_envs=2, seed=0)
    env.reset()
    total, looks = np.zeros(2), np.zeros(2)
    for t in range(SMALL.max_steps):
        obs, reward, terminated, info = env.step(np.zeros((2, 2), np.int64))
        total += reward
        looks += info.detection_p.sum(axis=1)
        assert terminated.all() == (t == SMALL.max_steps - 1)
    # Terminal observation: remaining time 0, map not the initial one; the live obs is reset.
    np.testing.assert_array_equal(info.final_obs.state[:, -1], 0.0)
    assert not np.array_equal(info.final_obs.tpm[0], initial_map(SMALL))
    np.testing.assert_array_equal(obs.tpm[0], initial_map(SMALL))
    np.testing.assert_array_equal(obs.state[:, -1], 1.0)
    np.testing.assert_array_equal(env.step_count, 0)
    np.testing.assert_allclose(info.episode_return, total, rtol=1e-6)
    np.testing.assert_allclose(info.found_probability, 1 - np.exp(-total), rtol=1e-6)
    np.testing.assert_allclose(info.expected_detections, looks, rtol=1e-6)
    assert ((info.found_probability > 0) & (info.found_probability < 1)).all()


def test_active_mask_sets_time_offsets():
    """Stepping only some envs puts them at different time offsets (the TAGRL warm-up)."""
    env = SearchVecEnv(SMALL, num_envs=3, seed=0)
    env.reset()
    offsets = np.array([0, 2, 5])
    for k in range(offsets.max()):
        _, reward, _, _ = env.step(np.zeros((3, 2), np.int64), active=offsets > k)
        assert reward[0] == 0.0
    np.testing.assert_array_equal(env.step_count, offsets)
    np.testing.assert_array_equal(env.tpm[0], initial_map(SMALL))
    # Offsets persist: the env at offset 5 terminates first.
    for k in range(2):
        _, _, terminated, _ = env.step(np.zeros((3, 2), np.int64))
        np.testing.assert_array_equal(terminated, [False, False, k == 1])


def test_true_target_reports_found_and_time():
    cfg = EnvConfig(height=9, width=9, max_steps=30, sensor_radius=3, true_target=True,
                    start_poses=((4.5, 4.5, 0.0),), num_uavs=1, speed=0.0)
    env = SearchVecEnv(cfg, num_envs=200, seed=0)
    env.reset()
    for _ in range(cfg.max_steps):
        _, _, terminated, info = env.step(np.zeros((200, 1), np.int64))
    assert terminated.all()
    # The UAV hovers over the target's start cell: almost every target is found, early.
    assert info.target_found.mean() > 0.9
    t = info.time_to_find[info.target_found]
    assert (t >= 1).all() and (t <= cfg.max_steps).all() and t.mean() < 5
    np.testing.assert_array_equal(info.time_to_find[~info.target_found], -1)


def test_fixed_start_poses_and_random_region():
    cfg = EnvConfig(height=10, width=20, start_poses=((1.0, 2.0, 90.0), (3.0, 4.0, 0.0)))
    env = SearchVecEnv(cfg, num_envs=2)
    env.reset()
    np.testing.assert_allclose(env.pos[1], [[1, 2], [3, 4]])
    np.testing.assert_allclose(env.heading[1], [math.pi / 2, 0.0], atol=1e-7)
    cfg = EnvConfig(height=10, width=20, start_mode="random", start_region=(2, 3, 4, 5))
    env = SearchVecEnv(cfg, num_envs=50)
    env.reset()
    assert ((env.pos[..., 0] >= 2) & (env.pos[..., 0] <= 4)).all()
    assert ((env.pos[..., 1] >= 3) & (env.pos[..., 1] <= 5)).all()


def test_gaussian_initial_map_is_normalised_and_centred():
    cfg = EnvConfig(height=21, width=31, initial_map="gaussian", initial_sigma=3.0,
                    target_position=(10.5, 5.5))
    m = initial_map(cfg)
    assert m.sum() == pytest.approx(1.0, rel=1e-5)
    assert np.unravel_index(m.argmax(), m.shape) == (5, 10)


@pytest.mark.parametrize(
    ("mode", "actions", "match"),
    [
        ("discrete", np.zeros((2, 3), np.int64), r"int\[2, 2\]"),
        ("discrete", np.full((2, 2), 3), "0, 1 or 2"),
        ("discrete", np.zeros((2, 2), np.float32), "int"),
        ("continuous", np.zeros((2, 2), np.float32), r"float\[2, 2, 2\]"),
        ("continuous", np.full((2, 2, 2), np.nan, np.float32), "finite"),
    ],
)
def test_bad_actions_raise_clear_errors(mode, actions, match):
    env = SearchVecEnv(EnvConfig(height=8, width=8, action_mode=mode), num_envs=2)
    env.reset()
    with pytest.raises(ValueError, match=match):
        env.step(actions)


def test_bad_num_envs_and_active():
    with pytest.raises(ValueError, match="num_envs"):
        SearchVecEnv(SMALL, num_envs=0)
    env = SearchVecEnv(SMALL, num_envs=2)
    env.reset()
    with pytest.raises(ValueError, match="active"):
        env.step(np.zeros((2, 2), np.int64), active=np.ones(3, bool))


def test_continuous_actions_change_speed_within_limits():
    cfg = EnvConfig(height=30, width=30, action_mode="continuous", min_speed=0.5, max_speed=2.0,
                    max_accel=0.5, speed=1.0)
    env = SearchVecEnv(cfg, num_envs=1)
    env.reset()
    accel_up = np.array([[[1.0, 0.0], [5.0, 0.0]]], np.float32)  # clipped to 1
    for _ in range(4):
        env.step(accel_up)
    np.testing.assert_allclose(env.speed, 2.0)
    env.step(np.array([[[-1.0, 1.0], [-1.0, -1.0]]], np.float32))
    np.testing.assert_allclose(env.speed, 1.5)
    np.testing.assert_allclose(env.heading, [[math.pi / 2 + math.radians(30),
                                              math.pi / 2 - math.radians(30)]], rtol=1e-6)


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
@pytest.mark.parametrize("observe_time", [True, False])
def test_pose_features_are_the_envs_features(mode, observe_time):
    """What `tagrl serve` builds from physical poses equals the env's own observation."""
    from tagrl.env import pose_features

    cfg = EnvConfig(height=9, width=7, num_uavs=3, action_mode=mode, observe_time=observe_time,
                    start_mode="random", max_steps=20)
    env = SearchVecEnv(cfg, 4, seed=1)
    env.reset()
    actions = (np.ones((4, 3), np.int64) if mode == "discrete"
               else np.full((4, 3, 2), 0.5, np.float32))
    for _ in range(3):
        env.step(actions, active=np.array([True, False, True, True]))
    agent, state = pose_features(cfg, env.pos, env.heading, env.speed)  # time 0 everywhere
    if not observe_time:
        np.testing.assert_allclose(agent, env.obs.agent, atol=1e-6)
        np.testing.assert_allclose(state, env.obs.state, atol=1e-6)
    for e in range(4):
        agent, state = pose_features(cfg, env.pos[e:e + 1], env.heading[e:e + 1],
                                     env.speed[e:e + 1], 1.0 - env.step_count[e] / 20)
        np.testing.assert_allclose(agent, env.obs.agent[e:e + 1], atol=1e-6)
        np.testing.assert_allclose(state, env.obs.state[e:e + 1], atol=1e-6)


# A scenario distribution on an odd-sized grid: loss point anywhere in a region, spread in a
# range, UAVs from a base on the bottom edge, the hidden target drawn from each env's own map.
RANDOM = EnvConfig(height=15, width=13, num_uavs=2, max_steps=6, sensor_radius=2,
                   initial_map="gaussian", target_region=(2.0, 3.0, 11.0, 12.0),
                   sigma_range=(0.8, 2.5), start_mode="base", true_target=True)


def moments(tpm: np.ndarray) -> tuple[float, float, float]:
    """(x, y, sigma) of a map's mass, by plain loops (the slow reference)."""
    h, w = tpm.shape
    total = sx = sy = 0.0
    for i in range(h):
        for j in range(w):
            total += tpm[i, j]
            sx += tpm[i, j] * (j + 0.5)
            sy += tpm[i, j] * (i + 0.5)
    cx, cy = sx / total, sy / total
    var = sum(tpm[i, j] * ((j + 0.5 - cx) ** 2 + (i + 0.5 - cy) ** 2)
              for i in range(h) for j in range(w)) / total / 2
    return cx, cy, math.sqrt(var)


def test_scenario_distribution_draws_its_scenarios_per_env():
    env = SearchVecEnv(RANDOM, num_envs=16, seed=4)
    obs = env.reset()
    centres = np.array([moments(m) for m in obs.tpm])
    assert len({round(c, 3) for c in centres[:, 0]}) == 16  # every env its own loss point
    # the Gaussian is clipped by the area's edges, so its mean lies near, not at, the draw
    assert (centres[:, 0] > 1.0).all() and (centres[:, 0] < 12.0).all()
    assert (centres[:, 1] > 2.0).all() and (centres[:, 1] < 13.0).all()
    assert (centres[:, 2] > 0.6).all() and (centres[:, 2] < 2.6).all()
    np.testing.assert_allclose(obs.tpm.sum(axis=(1, 2)), 1.0, rtol=1e-5)
    # the base: both UAVs side by side on y = 1, one cell apart, heading +y
    np.testing.assert_allclose(env.pos[:, :, 1], 1.0)
    np.testing.assert_allclose(env.pos[:, 1, 0] - env.pos[:, 0, 0], 1.0, atol=1e-5)
    np.testing.assert_allclose(env.heading, math.pi / 2, atol=1e-6)
    assert len({round(float(x), 3) for x in env.pos[:, 0, 0]}) == 16
    # the hidden target starts where its own env's map has mass
    assert all(obs.tpm[e, r, c] > 1e-6 for e, (r, c) in enumerate(env.motion.target))


def test_scenario_draws_do_not_depend_on_how_envs_are_split():
    """Env i draws the same scenarios alone in a slice (a Ray worker's) as among all E, at the
    first reset and at every auto-reset after it."""
    whole = SearchVecEnv(RANDOM, num_envs=6, seed=9)
    parts = [SearchVecEnv(RANDOM, num_envs=3, seed=9, env_ids=np.arange(3) + k)
             for k in (0, 3)]
    for env in (whole, *parts):
        env.reset()
    for _ in range(13):  # two auto-resets (t_max 6)
        whole.step(np.zeros((6, 2), np.int64))
        for p in parts:
            p.step(np.zeros((3, 2), np.int64))
        np.testing.assert_array_equal(whole.motion.target, np.concatenate(
            [p.motion.target for p in parts]))
        for name in ("tpm", "pos"):
            np.testing.assert_array_equal(getattr(whole, name), np.concatenate(
                [getattr(p, name) for p in parts]))


def test_a_fixed_scenario_keeps_its_draws():
    """Turning the distributions off gives the fixed scenario exactly: the same map for every
    env and the same start poses as before the distributions existed (3N + 1 draws a reset)."""
    fixed = EnvConfig(**{**RANDOM.__dict__, "target_region": None, "sigma_range": None,
                         "start_mode": "random"})
    assert not fixed.randomized and RANDOM.randomized
    env = SearchVecEnv(fixed, num_envs=4, seed=2)
    obs = env.reset()
    np.testing.assert_array_equal(obs.tpm, np.broadcast_to(initial_map(fixed), obs.tpm.shape))
    assert env._start_streams.counters.tolist() == [1, 1, 1, 1]


def test_scenario_distribution_errors_name_the_key():
    for bad, key in [({"target_region": (5.0, 0.0, 2.0, 4.0)}, "env.target_region"),
                     ({"sigma_range": (2.0, 1.0), "initial_map": "gaussian"}, "env.sigma_range"),
                     ({"sigma_range": (1.0, 2.0)}, "env.sigma_range")]:
        with pytest.raises(ValueError, match=key):
            EnvConfig(height=9, width=9, **bad).validate()
