"""The committed policy tables' baselines, flown again: the first episodes of held-out-2048 and
drift-held-out-2048 as their episodes.csv recorded them, by today's worlds, planner and
patterns. Episode i of a suite is env i's first episode (fixed-length episodes end together,
in env order), and env i flies the same in any env that holds it, so a slice of 8 envs is
the suite's first 8 episodes. A change to a world, a kernel or the planner that moved one
bit of their flight shows here."""

from __future__ import annotations

import numpy as np
import pytest

from tagrl.config import load_config
from tagrl.evaluate import evaluation_env, make_policy, run_episodes
from tagrl.results.suite import read_episodes
from tests.support.configs import REPO

SLICE = 8
TABLES = {  # config, the suite's episodes, the baselines whose episodes are the env's own
    "search": ("configs/search.yaml", "docs/results/search/pool2-3072k-2048/episodes.csv",
               ("sweep", "greedy", "planner")),
    "drift": ("configs/drift.yaml", "docs/results/drift/held-out-2048/episodes.csv",
              ("sweep", "greedy", "planner", "expanding_square", "sector", "parallel_track",
               "creeping_line")),
}
CASES = [(table, policy) for table, (_, _, policies) in TABLES.items() for policy in policies]


@pytest.fixture(scope="module")
def committed():
    return {table: read_episodes(REPO / csv) for table, (_, csv, _) in TABLES.items()}


@pytest.mark.parametrize("table, policy", CASES)
def test_a_committed_suites_first_episodes_fly_again_identically(committed, table, policy):
    config_path, _, _ = TABLES[table]
    cfg = load_config(REPO / config_path, ["env.true_target=true"])
    flown = run_episodes(evaluation_env(cfg, SLICE), make_policy(cfg, policy, SLICE), SLICE)
    want = {k: v[:SLICE] for k, v in committed[table][(policy, "-", 0)].items()}
    np.testing.assert_array_equal(flown["found"], want["found"])
    np.testing.assert_array_equal(flown["time_to_find"], want["time_to_find"])
    for key in ("expected_detections", "return", "spread", "distance", "drift"):
        np.testing.assert_allclose(flown[key], want[key], rtol=1e-5, atol=1e-9, err_msg=key)
