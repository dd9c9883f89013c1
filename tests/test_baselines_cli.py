"""Baselines, the evaluation loop and config errors on the command line."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tagrl.baselines import RandomPolicy, SweepPolicy, decode_poses, sweep_waypoints
from tagrl.config import EnvConfig
from tagrl.env import SearchVecEnv
from tagrl.evaluate import evaluate

SMOKE = EnvConfig(height=32, width=32, max_steps=50, sensor_radius=3, true_target=True)


def test_decode_poses_inverts_features():
    for mode in ["discrete", "continuous"]:
        cfg = EnvConfig(height=20, width=30, start_mode="random", action_mode=mode)
        env = SearchVecEnv(cfg, num_envs=4, seed=1)
        pos, heading = decode_poses(env.reset(), cfg)
        np.testing.assert_allclose(pos, env.pos, atol=1e-4)
        np.testing.assert_allclose(np.cos(heading), np.cos(env.heading), atol=1e-5)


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
        results[name] = evaluate(SearchVecEnv(cfg, num_envs=32, seed=0), policy, 64)
    assert results["sweep"]["mean_return"] > 1.5 * results["random"]["mean_return"]
    assert results["sweep"]["found_rate"] > results["random"]["found_rate"]
    for r in results.values():
        assert 0 < r["found_probability"] < 1
        assert r["episodes"] == 64


def test_expected_detections_is_the_episode_sum_of_p():
    env = SearchVecEnv(SMOKE, num_envs=3, seed=0)
    env.reset()
    total = np.zeros(3)
    for _ in range(SMOKE.max_steps):
        _, _, terminated, info = env.step(np.zeros((3, 2), np.int64))
        total += info.detection_p.sum(axis=1)
    assert terminated.all()
    np.testing.assert_allclose(info.expected_detections, total, rtol=1e-6)


def test_eval_bad_config_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("env:\n  sensor_radiuss: 3\n")
    out = subprocess.run([sys.executable, "-m", "services.cli", "eval", "--config", str(bad)],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert len(out.stderr.strip().splitlines()) == 1
    assert "env.sensor_radiuss: unknown key" in out.stderr
