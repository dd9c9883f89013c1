"""Baselines, the evaluation loop and config errors on the command line."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from harness.reference import bayes_ref, detection_ref, diffuse_ref, footprint_ref, move_ref
from tagrl.baselines import (
    GreedyPolicy,
    PlannerPolicy,
    RandomPolicy,
    SweepPolicy,
    decode_poses,
    map_centre,
    sweep_waypoints,
)
from tagrl.config import EnvConfig
from tagrl.env import SearchVecEnv, kernels, speed_limits
from tagrl.evaluate import evaluate_on

SMOKE = EnvConfig(height=32, width=32, max_steps=50, sensor_radius=3, true_target=True)


def test_decode_poses_inverts_features():
    for mode in ["discrete", "continuous"]:
        cfg = EnvConfig(height=20, width=30, start_mode="random", action_mode=mode)
        env = SearchVecEnv(cfg, num_envs=4, seed=1)
        pos, heading, speed = decode_poses(env.reset(), cfg)
        np.testing.assert_allclose(pos, env.pos, atol=1e-4)
        np.testing.assert_allclose(np.cos(heading), np.cos(env.heading), atol=1e-5)
        np.testing.assert_allclose(speed, env.speed, atol=1e-5)


def test_sweep_tours_stay_inside_area():
    for cfg in [SMOKE, EnvConfig(num_uavs=3), EnvConfig(height=5, width=40, sensor_radius=1)]:
        tours = sweep_waypoints(cfg)
        assert len(tours) == cfg.num_uavs
        for tour in tours:
            assert ((tour >= 0) & (tour <= (cfg.width, cfg.height))).all()


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_sweep_beats_random(mode):
    cfg = EnvConfig(**{**SMOKE.__dict__, "action_mode": mode})
    results = {}
    for name, policy in [("random", RandomPolicy(cfg, 32)), ("sweep", SweepPolicy(cfg, 32))]:
        results[name] = evaluate_on(SearchVecEnv(cfg, num_envs=32, seed=0), policy, 64)
    assert results["sweep"]["mean_return"] > 1.5 * results["random"]["mean_return"]
    assert results["sweep"]["found_rate"] > results["random"]["found_rate"]
    for r in results.values():
        assert 0 < r["found_probability"] < 1
        assert r["episodes"] == 64


@pytest.mark.slow  # starts `tagrl` processes
def test_eval_bad_config_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env:\n  sensor_radiuss: 3\n")
    out = subprocess.run([sys.executable, "-m", "services.cli", "eval", "--config", str(bad)],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
    assert "env.sensor_radiuss: unknown key" in out.stderr


def greedy_ref(tpm, pos, heading, speed, candidates, cfg):
    """The greedy look-ahead from the reference equations, one env at a time: diffuse; per
    UAV in order, the first candidate whose next footprint holds the most probability, then
    that footprint's miss before the next UAV chooses."""
    h, w = cfg.height, cfg.width
    lo, hi = speed_limits(cfg)
    max_accel = cfg.max_accel if cfg.action_mode == "continuous" else 0.0
    out = np.zeros(heading.shape, np.int64)
    for e in range(len(tpm)):
        m = diffuse_ref(tpm[e][None])[0]
        for u in range(cfg.num_uavs):
            sums = []
            for turn, accel in candidates:
                x, y, _, _ = move_ref(float(pos[e, u, 0]), float(pos[e, u, 1]),
                                      float(heading[e, u]), float(speed[e, u]), turn, accel,
                                      math.radians(cfg.max_turn_deg), max_accel, lo, hi, w, h)
                fp = footprint_ref(float(np.float32(x)), float(np.float32(y)),
                                   cfg.sensor_radius, h, w)
                sums.append((detection_ref(m, fp, 1.0), fp))
            best = max(range(len(sums)), key=lambda k: (sums[k][0], -k))
            out[e, u] = best
            m = bayes_ref(m, sums[best][1], cfg.p_miss)
    return out


@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_greedy_choices_match_the_reference_on_odd_grids_edges_and_corners(mode):
    cfg = EnvConfig(height=9, width=7, num_uavs=3, sensor_radius=2, max_steps=20,
                    start_mode="random", action_mode=mode, initial_map="gaussian")
    env = SearchVecEnv(cfg, num_envs=6, seed=3)
    env.reset()
    # UAVs in corners, on edges and heading out of the area
    env.pos[0] = [[0.0, 0.0], [7.0, 9.0], [0.0, 9.0]]
    env.heading[0] = [math.pi, -math.pi / 2, math.pi / 2]
    env.pos[1] = [[3.5, 0.2], [6.9, 4.5], [3.5, 4.5]]
    policy = GreedyPolicy(cfg, 6)
    rng = np.random.default_rng(0)
    for _ in range(4):
        env._write_features()  # the poses set by hand, as the policy sees them
        obs = env.obs
        choice = kernels.greedy_choices(
            env.tpm, env.pos, env.heading, env.speed, policy.candidates, policy._max_turn,
            policy._max_accel, *speed_limits(cfg), cfg.sensor_radius, cfg.p_miss)
        ref = greedy_ref(env.tpm, env.pos, env.heading, env.speed, policy.candidates, cfg)
        np.testing.assert_array_equal(choice, ref)
        actions = policy.act(obs)  # decoded poses give the same choices
        if mode == "discrete":
            np.testing.assert_array_equal(actions, ref)
        else:
            np.testing.assert_array_equal(actions, policy.candidates[ref][..., ::-1])
        random_actions = (rng.integers(0, 3, (6, 3)) if mode == "discrete"
                          else rng.uniform(-1, 1, (6, 3, 2)).astype(np.float32))
        env.step(random_actions)


@pytest.mark.slow  # starts `tagrl` processes
@pytest.mark.parametrize("mode", ["discrete", "continuous"])
def test_greedy_beats_random_and_the_cli_runs_it(mode):
    cfg = EnvConfig(**{**SMOKE.__dict__, "action_mode": mode})
    greedy = evaluate_on(SearchVecEnv(cfg, num_envs=32, seed=0), GreedyPolicy(cfg, 32), 64)
    rand = evaluate_on(SearchVecEnv(cfg, num_envs=32, seed=0), RandomPolicy(cfg, 32), 64)
    assert greedy["mean_return"] > 1.5 * rand["mean_return"]
    if mode == "discrete":
        out = subprocess.run([sys.executable, "-m", "services.cli", "eval", "--config",
                              "configs/smoke.yaml", "--policy", "greedy", "--episodes", "8",
                              "--num-envs", "8"], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["policy"] == "greedy"


def test_the_sweep_follows_each_envs_loss_point():
    """With a scenario distribution the sweep centres each env's tours on that env's loss
    point (read from its map), and so finds the target far more often than tours fixed on
    the area's centre would."""
    cfg = EnvConfig(height=48, width=48, num_uavs=2, max_steps=60, sensor_radius=3,
                    initial_map="gaussian", initial_sigma=1.5,
                    target_region=(6.0, 6.0, 42.0, 42.0), true_target=True)
    env = SearchVecEnv(cfg, num_envs=16, seed=3)
    sweep = SweepPolicy(cfg, 16)
    obs = env.reset()
    sweep.act(obs)
    for e in range(16):
        (cx, cy), _ = map_centre(obs.tpm[e])
        tour = sweep.tours[e, :, :sweep.lengths[e].max()].reshape(-1, 2)
        centre = (tour.min(axis=0) + tour.max(axis=0)) / 2
        assert np.hypot(*(centre - (cx, cy))) < 4.0  # the box, clipped at the edges
    follows = evaluate_on(SearchVecEnv(cfg, num_envs=16, seed=3), SweepPolicy(cfg, 16), 48)
    fixed = EnvConfig(**{**cfg.__dict__, "target_region": None})
    blind = SweepPolicy(fixed, 16)  # tours around the centre, whatever the map says
    centre = evaluate_on(SearchVecEnv(cfg, num_envs=16, seed=3), blind, 48)
    assert follows["found_rate"] > centre["found_rate"] + 0.2


def brute_force_values(cfg: EnvConfig, env: SearchVecEnv, depth: int) -> np.ndarray:
    """value[a]: the best summed reward over `depth` steps that starts with joint action a
    (a = a_0 + 3 a_1 for two UAVs), by stepping copies of the env through every sequence."""
    joints = [(a0, a1) for a1 in range(3) for a0 in range(3)]  # UAV 0's digit first
    state = env.state_dict()

    def best_from(prefix: tuple) -> float:
        if len(prefix) == depth:
            sim = SearchVecEnv(cfg, num_envs=1, seed=0)
            sim.load_state_dict(state)
            total = 0.0
            for a in prefix:
                _, reward, _, _ = sim.step(np.asarray([joints[a]], np.int64))
                total += float(reward[0])
            return total
        return max(best_from((*prefix, a)) for a in range(9))

    return np.array([best_from((a,)) for a in range(9)])


@pytest.mark.parametrize("depth", [1, 2, 3])
def test_the_planner_matches_exhaustive_search_on_a_tiny_grid(depth):
    """With a beam wide enough to prune nothing, the planner's first action is one of the best
    by brute force over every joint sequence of `depth` steps (on a 7 x 9 grid where UAVs
    clip at the edges and footprints overlap)."""
    cfg = EnvConfig(height=7, width=9, num_uavs=2, max_steps=20, sensor_radius=2,
                    initial_map="gaussian", initial_sigma=1.2, target_position=(6.5, 4.0),
                    start_poses=((1.0, 1.0, 0.0), (2.0, 1.0, 90.0)), observe_time=False)
    env = SearchVecEnv(cfg, num_envs=1, seed=0)
    obs = env.reset()
    for _ in range(2):  # away from the start, the map diffused
        obs, *_ = env.step(np.asarray([[1, 0]]))
    values = brute_force_values(cfg, env, depth)
    planner = PlannerPolicy(cfg, 1, depth=depth, beam=9 ** max(depth - 1, 1))
    a = planner.act(obs)[0]
    assert values[a[0] + 3 * a[1]] == pytest.approx(values.max(), abs=1e-9)
    pruned = PlannerPolicy(cfg, 1, depth=depth, beam=2).act(obs)[0]  # a narrow beam: valid
    assert ((0 <= pruned) & (pruned <= 2)).all()


def test_the_planner_collects_more_than_greedy_and_never_plans_past_the_end():
    """Looking 3 steps ahead for the whole team beats one step for each UAV in turn (random
    starts, a spread-out map: the smoke scenario's point map saturates both)."""
    cfg = EnvConfig(**{**SMOKE.__dict__, "true_target": True, "start_mode": "random",
                       "initial_map": "gaussian", "initial_sigma": 3.0})
    got = {name: evaluate_on(SearchVecEnv(cfg, num_envs=16, seed=0), policy, 32)
           for name, policy in [("greedy", GreedyPolicy(cfg, 16)),
                                ("planner", PlannerPolicy(cfg, 16, depth=3, beam=8))]}
    assert got["planner"]["mean_return"] > got["greedy"]["mean_return"]
    assert got["planner"]["expected_detections"] > got["greedy"]["expected_detections"]
    planner = PlannerPolicy(cfg, 2, depth=5)
    planner.t[:] = [cfg.max_steps - 2, 0]
    np.testing.assert_array_equal(np.clip(cfg.max_steps - planner.t, 1, 5), [2, 5])
    with pytest.raises(ValueError, match="depth and beam"):
        PlannerPolicy(cfg, 1, depth=0)
