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


def test_the_held_out_suite_scores_every_policy_with_intervals(tmp_path, capsys):
    """`tagrl eval --suite held-out`: two training seeds' checkpoints (mode and sampled
    actions, t-intervals over the two) and every baseline with the planner (bootstrap over
    the episodes), one JSON line each, the table as CSV and markdown."""
    import json

    from services import cli
    from tagrl.train import Trainer

    ckpts = []
    for seed in (0, 1):
        cfg = tiny_config(tmp_path / f"s{seed}", *tiny(f"train.seed={seed}",
                                                        "train.total_env_steps=160"))
        Trainer(cfg).run()
        ckpts += ["--checkpoint", str(tmp_path / f"s{seed}" / "checkpoint.pt")]
    capsys.readouterr()
    assert cli.main(["eval", "--suite", "held-out", *ckpts, "--episodes", "8",
                     "--out", str(tmp_path / "suite")]) == 0
    rows = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [(r["policy"], r["actions"]) for r in rows] == [
        ("model", "mode"), ("model", "sampled"), ("random", "-"), ("sweep", "-"),
        ("greedy", "-"), ("planner", "-")]
    assert rows[0]["seeds"] == 2 and rows[0]["interval"] == "t over 2 seeds"
    for r in rows:
        est, lo, hi = r["found_rate"]
        assert lo <= est <= hi and r["seconds_per_decision"] > 0
    assert (tmp_path / "suite" / "held-out.csv").is_file()
    assert "| planner |" in (tmp_path / "suite" / "held-out.md").read_text()
    assert cli.main(["eval", "--suite", "nope", *ckpts]) == 2
    assert cli.main(["eval", *ckpts]) == 2  # two checkpoints need --suite
