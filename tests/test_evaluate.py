"""tagrl.evaluate: one seed rule for every evaluator (held-out starts), repeatable summaries."""

from __future__ import annotations

import numpy as np

from tagrl.env import SearchVecEnv
from tagrl.evaluate import HELD_OUT_SEED, evaluate, evaluation_env
from tests.helpers import tiny, tiny_config


def test_evaluation_envs_start_where_training_does_not(tmp_path):
    cfg = tiny_config(tmp_path, *tiny("env.start_mode=random"))
    train_starts = SearchVecEnv(cfg.env, num_envs=16).reset().state
    eval_env = evaluation_env(cfg, 16)
    again = SearchVecEnv(cfg.env, num_envs=16, seed=cfg.env.seed + HELD_OUT_SEED).reset().state
    eval_starts = eval_env.reset().state
    assert not np.array_equal(train_starts, eval_starts)
    np.testing.assert_array_equal(eval_starts, again)


def test_an_evaluation_is_repeatable(tmp_path):
    cfg = tiny_config(tmp_path, *tiny("env.start_mode=random", "env.true_target=true"))
    first, second = (evaluate(cfg, "random", 12, num_envs=4) for _ in range(2))
    assert first == second and first["episodes"] == 12
    assert {"mean_return", "found_rate", "mean_time_to_find", "expected_detections"} <= set(first)
