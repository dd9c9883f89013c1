"""The metric set: naming rules, the docs table, and what a real training run records."""

from __future__ import annotations

import re

import numpy as np
import pytest

from services.metrics import METRICS, Metrics, MetricsObserver, PrometheusSink
from tagrl.rl.schedule import group_offsets
from tests.support.runs import inline_trainer
from tests.support.configs import REPO, tiny, tiny_config

# few values each; never per env or per step
LABELS = {"group", "role", "worker", "rank", "layout"}


def test_names_units_and_labels_follow_the_conventions():
    for name, m in METRICS.items():
        assert re.fullmatch(r"tagrl_[a-z0-9_]+", name), name
        assert name.endswith("_total") == (m.kind == "counter"), name
        if m.kind == "histogram":
            assert name.endswith("_seconds") and list(m.buckets) == sorted(m.buckets), name
        assert set(m.labels) <= LABELS, name
        assert m.help.endswith("."), name


def test_docs_table_is_the_definition():
    rows = re.findall(r"^\| `(tagrl_\w+)` \| (\w+) \| ([^|]+) \| (.+) \|$",
                      (REPO / "docs" / "metrics.md").read_text(), re.M)
    documented = {name: (kind, re.findall(r"`(\w+)`", labels), meaning)
                  for name, kind, labels, meaning in rows}
    defined = {m.name: (m.kind, list(m.labels), m.help) for m in METRICS.values()}
    assert documented == defined


def test_unknown_names_and_labels_are_refused():
    metrics = Metrics(PrometheusSink())
    with pytest.raises(KeyError):
        metrics.inc("tagrl_nonsense_total")
    with pytest.raises(ValueError, match="labels"):
        metrics.inc("tagrl_env_steps_total", 1, env=3)


def test_a_training_run_records_consistent_metrics(tmp_path):
    cfg = tiny_config(tmp_path, *tiny("tagrl.num_envs=10", "tagrl.num_groups=5",
                                      "train.total_env_steps=100"))
    sink = PrometheusSink()
    summary = inline_trainer(cfg, observers=[MetricsObserver(Metrics(sink))]).run()
    value = sink.registry.get_sample_value
    updates = summary["updates"]
    per_group = [value("tagrl_env_steps_total", {"group": str(g)}) for g in range(5)]
    assert sum(per_group) == summary["env_steps"] and len(set(per_group)) == 1
    offsets = group_offsets(10, 5, 10)
    for g in range(5):
        assert value("tagrl_fragments_total", {"group": str(g)}) == updates
        assert value("tagrl_warmup_env_steps_total", {"group": str(g)}) == offsets[
            np.arange(10) * 5 // 10 == g].sum()
        assert value("tagrl_actor_restarts_total", {"group": str(g)}) == 0
    assert value("tagrl_update_duration_seconds_count") == updates
    assert value("tagrl_policy_version") == updates and value("tagrl_policy_lag") == 0
    assert value("tagrl_episode_return") == pytest.approx(summary["final_return"])
    assert value("tagrl_buffer_bytes", {"layout": "tagrl"}) == summary["buffer_bytes"]
    assert value("tagrl_buffer_bytes", {"layout": "full_episode"}) == summary[
        "buffer_bytes_full_episode"]
    for role in ("learner", "rollout"):
        assert value("tagrl_busy_seconds_total", {"role": role, "worker": "0"}) > 0
        assert value("tagrl_rss_bytes", {"role": role, "worker": "0"}) > 100e6
