"""tagrl.evaluate: one seed rule for every evaluator (held-out starts), repeatable summaries."""

from __future__ import annotations

import numpy as np

from tagrl.env import SearchVecEnv
from tagrl.evaluate import SUITES, HELD_OUT_SEED, evaluate, evaluation_env, held_out_episodes
from tagrl.results.stats import paired_difference
from tagrl.results.verdicts import paired_verdict
from tests.support.configs import tiny, tiny_config

SCENARIOS = ("env.initial_map=gaussian", "env.target_region=[1, 1, 7, 7]",
             "env.sigma_range=[0.5, 2]", "env.start_mode=base", "env.true_target=true")


def test_every_policy_meets_the_same_episodes(tmp_path):
    """Episode k of env i is one scenario and one target walk whatever the policy does (its
    draws advance once per step): the ground paired comparisons stand on."""
    cfg = tiny_config(tmp_path, *tiny(*SCENARIOS))
    envs = [evaluation_env(cfg, 4) for _ in range(2)]
    starts = [env.reset().tpm.copy() for env in envs]
    np.testing.assert_array_equal(*starts)
    rng = np.random.default_rng(0)
    for _episode in range(2):  # different actions; each episode ends in an auto-reset
        for _ in range(cfg.env.max_steps):
            obs = [env.step(rng.integers(0, 3, (4, cfg.env.num_uavs)))[0].tpm.copy()
                   for env in envs]
        np.testing.assert_array_equal(*obs)  # the next episode's initial maps
        a, b = (env.state_dict() for env in envs)
        for key in ("target", "pos", "heading", "start_draws", "walk_draws"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_paired_difference_over_episodes_and_seeds():
    a = np.array([[1.0, 0.0, 1.0, np.nan], [1.0, 1.0, 1.0, 1.0]])  # 2 seeds x 4 episodes
    b = np.array([0.0, 0.0, 1.0, 0.0])
    p = paired_difference(a, b)
    diffs = [1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 1.0]  # the 7 defined pairs
    assert p["pairs"] == 7 and p["difference"] == np.mean(diffs) == p["crossed"][0]
    np.testing.assert_allclose(p["over_episodes"][0], np.mean([1.0, 0.5, 0.0, 1.0]))
    np.testing.assert_allclose(p["over_seeds"][0], np.mean([1 / 3, 0.75]))
    assert paired_verdict(p, higher_is_better=True) == "inconclusive"
    one = paired_difference(a[1:], b)
    assert one["over_seeds"] is None and one["seeds"] == 1  # the episodes' spread alone
    big = paired_difference(np.ones((3, 100)), np.r_[np.zeros(90), np.ones(10)])
    assert paired_verdict(big, True) == "better" and paired_verdict(big, False) == "worse"


def test_the_crossed_bootstrap_matches_a_resampling_loop():
    """Each resample's statistic recomputed the slow way: the seeds and episodes its counts
    pick, as index lists, the table built and averaged over its defined pairs."""
    from tagrl.results.stats import RESAMPLES

    rng = np.random.default_rng(3)
    a = rng.normal(0.2, 1.0, (3, 17))
    a[rng.uniform(size=a.shape) < 0.2] = np.nan
    b = rng.normal(0.0, 1.0, 17)
    p = paired_difference(a, b, seed=5)
    draws = np.random.default_rng(5)
    seed_counts = draws.multinomial(3, np.full(3, 1 / 3), RESAMPLES)
    episode_counts = draws.multinomial(17, np.full(17, 1 / 17), RESAMPLES)
    boots = []
    for cs, ce in zip(seed_counts, episode_counts, strict=True):
        seeds = [s for s in range(3) for _ in range(cs[s])]
        episodes = [e for e in range(17) for _ in range(ce[e])]
        table = (a - b[None, :])[np.ix_(seeds, episodes)]
        boots.append(np.nanmean(table))
    want = np.quantile(boots, [0.025, 0.975])
    np.testing.assert_allclose(p["crossed"][1:], want, rtol=1e-12)
    np.testing.assert_allclose(p["difference"], np.nanmean(a - b[None, :]))


def test_two_trained_policies_pair_every_seed_with_every_seed():
    """b[Sb, n]: the estimate is the mean over every (seed of a, seed of b, episode) with both
    defined, and each resample, recomputed by loops from the same draws (a's seeds, then the
    episodes, then b's seeds), weighs a pair of seeds by how often both were drawn."""
    from tagrl.results.stats import RESAMPLES

    rng = np.random.default_rng(4)
    a = rng.normal(0.3, 1.0, (3, 11))
    b = rng.normal(0.0, 1.0, (2, 11))
    a[rng.uniform(size=a.shape) < 0.2] = np.nan
    b[rng.uniform(size=b.shape) < 0.2] = np.nan
    p = paired_difference(a, b, seed=7)
    triples = [a[s, e] - b[t, e] for s in range(3) for t in range(2) for e in range(11)
               if np.isfinite(a[s, e] - b[t, e])]
    assert p["pairs"] == len(triples)
    np.testing.assert_allclose(p["difference"], np.mean(triples))
    draws = np.random.default_rng(7)
    a_counts = draws.multinomial(3, np.full(3, 1 / 3), RESAMPLES)
    episode_counts = draws.multinomial(11, np.full(11, 1 / 11), RESAMPLES)
    b_counts = draws.multinomial(2, np.full(2, 1 / 2), RESAMPLES)
    boots = []
    for ca, ce, cb in zip(a_counts, episode_counts, b_counts, strict=True):
        values = [a[s, e] - b[t, e] for s in range(3) for _ in range(ca[s])
                  for t in range(2) for _ in range(cb[t]) for e in range(11)
                  for _ in range(ce[e])]
        values = [v for v in values if np.isfinite(v)]
        if values:
            boots.append(np.mean(values))
    np.testing.assert_allclose(p["crossed"][1:], np.quantile(boots, [0.025, 0.975]),
                               rtol=1e-10)
    flipped = paired_difference(b, a, seed=7)
    np.testing.assert_allclose(flipped["difference"], -p["difference"])


def test_the_crossed_interval_carries_the_seeds_and_the_episodes():
    rng = np.random.default_rng(0)
    # seeds that differ, episodes that do not: the episodes' interval alone is far too narrow
    seedy = np.repeat(rng.normal(0.3, 0.3, (5, 1)), 400, axis=1)
    p = paired_difference(seedy + rng.normal(0, 1e-3, (5, 400)), np.zeros(400))
    width = p["crossed"][2] - p["crossed"][1]
    assert width > 10 * (p["over_episodes"][2] - p["over_episodes"][1])
    assert width > 0.5 * (p["over_seeds"][2] - p["over_seeds"][1])
    # episodes that differ, identical seeds: as wide as the episodes' interval
    episodic = np.tile(rng.normal(0.1, 1.0, 400), (5, 1))
    q = paired_difference(episodic, np.zeros(400))
    np.testing.assert_allclose(q["crossed"][2] - q["crossed"][1],
                               q["over_episodes"][2] - q["over_episodes"][1], rtol=0.15)


def test_equivalence_is_two_one_sided_tests_on_the_crossed_interval():
    from tagrl.results.verdicts import equivalent

    rng = np.random.default_rng(1)
    same = paired_difference(rng.normal(0, 0.05, (5, 2000)), np.zeros(2000))
    assert equivalent(same, 0.02) and not equivalent(same, 0.0001)
    apart = paired_difference(rng.normal(0.05, 0.05, (5, 2000)), np.zeros(2000))
    assert not equivalent(apart, 0.02)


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
    from tests.support.runs import inline_trainer

    ckpts = []
    for seed in (0, 1):
        cfg = tiny_config(tmp_path / f"s{seed}", *tiny(f"train.seed={seed}",
                                                        "train.total_env_steps=160"))
        inline_trainer(cfg).run()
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
    paired = rows[0]["paired"]
    assert set(paired) == {"sweep", "greedy", "planner"} and "paired" not in rows[2]
    assert paired["sweep"]["found_rate"]["pairs"] == 16  # 2 seeds x 8 episodes
    assert paired["sweep"]["found_rate_verdict"] in ("better", "worse", "inconclusive")
    assert (tmp_path / "suite" / "held-out.csv").is_file()
    import csv

    episodes = list(csv.DictReader((tmp_path / "suite" / "held-out_episodes.csv").open()))
    assert len(episodes) == 8 * (2 * 2 + 4)  # 2 seeds x 2 modes, 4 baselines; 8 each
    first = next(e for e in episodes if e["policy"] == "sweep" and e["episode"] == "3")
    assert set(first) >= {"found", "time_to_find", "expected_detections", "spread"}
    found = [int(e["found"]) for e in episodes if e["policy"] == "model"
             and e["actions"] == "mode"]
    assert np.mean(found) == rows[0]["found_rate"][0]  # the mean over the 2 seeds' rates
    table = (tmp_path / "suite" / "held-out.md").read_text()
    assert "| planner |" in table and "| model | mode | greedy |" in table
    assert cli.main(["eval", "--suite", "nope", *ckpts]) == 2
    assert cli.main(["eval", *ckpts]) == 2  # two checkpoints need --suite


def test_the_larger_suite_begins_with_the_smaller(tmp_path):
    """Fixed-length episodes on MAX_EVAL_ENVS envs end in rounds, so held-out-2048's first 512
    episodes are held-out's (here 128 and 256 episodes, on 64 envs as both suites)."""
    assert SUITES == {"held-out": 512, "held-out-2048": 2048, "drift-held-out": 512,
                      "drift-held-out-2048": 2048}
    cfg = tiny_config(tmp_path, *tiny(*SCENARIOS[:-1]), "env.max_steps=6")
    short, long = (held_out_episodes(cfg, "sweep", n) for n in (128, 256))
    for key, values in short.items():
        np.testing.assert_array_equal(values, long[key][:128])


def test_episodes_record_their_scenario_and_the_suite_splits_by_it(tmp_path):
    """Each episode records what its scenario drew (spread, distance, drift), the same for
    every policy; `by` splits the suite's episodes in thirds of it and compares the model
    with each baseline on each third alone."""
    import pytest

    from tagrl.config import ConfigError
    from tagrl.evaluate import evaluate_suite
    from tagrl.results.suite import strata, write_suite
    from tagrl.rl.checkpoint import load_verified
    from tests.support.runs import inline_trainer

    cfg = tiny_config(tmp_path / "run", *tiny(*SCENARIOS, "train.total_env_steps=160"))
    a = held_out_episodes(cfg, "sweep", 12)
    b = held_out_episodes(cfg, "random", 12)
    np.testing.assert_array_equal(a["spread"], b["spread"])
    np.testing.assert_array_equal(a["distance"], b["distance"])
    assert ((a["spread"] >= 0.5) & (a["spread"] <= 2)).all() and (a["drift"] == 0).all()
    assert a["distance"].min() > 0
    parts = strata(a["spread"])
    assert [m.sum() for *_, m in parts] == [4, 4, 4] and parts[0][0] == a["spread"].min()
    assert len(strata(a["drift"])) == 1  # nothing drifts in the diffusion world
    inline_trainer(cfg).run()
    _, state = load_verified(tmp_path / "run" / "checkpoint.pt")
    rows = evaluate_suite(cfg, [state], 12, policies=("sweep",), by=("spread", "distance"))
    model = rows[0]
    assert set(model["strata"]) == {"spread", "distance"}
    assert sum(s["episodes"] for s in model["strata"]["spread"]) == 12
    assert model["strata"]["spread"][0]["paired"]["sweep"]["found_rate"]["pairs"] == 4
    table = write_suite(rows, tmp_path / "suite", "held-out").read_text()
    assert "By stratum" in table and "| model | mode | spread | [" in table
    with pytest.raises(ConfigError, match="--by: colour is not one of"):
        evaluate_suite(cfg, [state], 4, policies=("sweep",), by=("colour",))
