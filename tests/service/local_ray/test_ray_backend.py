"""The Ray backend on a real local Ray instance: same fragments and first update as the inline
backend, exact resume (sync and overlap), policy lag, placement errors, the evaluation actor.
Faults (dead, hung and lost actors): `test_ray_faults.py`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import ray
import torch

from services import ray_cluster
from services.ray_collector import RayCollector
from services.run import train
from tagrl.config import ConfigError, load_config
from tagrl.plan import plan_run
from tagrl.rl.checkpoint import load_checkpoint
from tagrl.rl.collector import InlineCollector
from tagrl.rl.models import build_model
from tagrl.rl.schedule import Schedule, fragment_steps, group_offsets
from tests.support.commands import strip_timing
from tests.support.configs import tiny
from tests.support.ray_nodes import ray_plan

TINY = tiny("tagrl.num_envs=10", "tagrl.num_groups=5", "ppo.num_minibatches=2",
            "train.checkpoint_every=1", "train.total_env_steps=80", "env.start_mode=random")
pytestmark = [pytest.mark.slow, pytest.mark.usefixtures("local_ray")]


def config(tmp_path, *extra):
    return load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path}", *extra])


# a scenario distribution: every env draws its loss point, spread and base at each reset
SCENARIOS = ("env.initial_map=gaussian", "env.target_region=[1, 1, 7, 7]",
             "env.sigma_range=[0.5, 2]", "env.start_mode=base")


@pytest.mark.parametrize("groups, workers, scenario, shared", [
    (1, 1, (), True), (5, 5, (), True), (5, 2, SCENARIOS, True), (5, 2, (), False)])
def test_fragments_match_inline(tmp_path, groups, workers, scenario, shared):
    """Actors over the groups (one per group, or two holding whole groups) collect the inline
    backend's fragments: envs at the same time offsets, the same step counts, the same sampled
    actions and maps (and, with a scenario distribution, the same scenarios) -- written into
    the learner's shared buffers in place (the actors are on its node) or, with
    ray.shared_memory false, through the object store."""
    cfg = config(tmp_path, f"tagrl.num_groups={groups}", *scenario,
                 f"ray.shared_memory={str(shared).lower()}", f"ray.num_rollout_workers={workers}")
    model = build_model(cfg, seed=0)
    inline, remote = (InlineCollector(cfg, Schedule.of(cfg), seed=3),
                      RayCollector(cfg, ray_plan(cfg), seed=3))
    try:
        assert remote.num_workers == workers
        assert inline.warmup(model) == remote.warmup(model) == group_offsets(10, groups, 10).sum()
        for version in range(2):
            a, b = inline.collect(model, version), remote.collect(model, version)
            for name, value in vars(a.rollout).items():
                np.testing.assert_allclose(getattr(b.rollout, name), value, rtol=1e-5,
                                           atol=1e-6, err_msg=name)
            np.testing.assert_array_equal(b.rollout.actions, a.rollout.actions)
            np.testing.assert_array_equal(b.episodes.env_id, a.episodes.env_id)
            assert b.policy_version == version
            assert remote.in_place == (set(range(workers)) if shared else set())
        steps = fragment_steps(10, groups)
        expected = (group_offsets(10, groups, 10) + 2 * steps) % 10
        for state in (inline.state_dict(), remote.state_dict()):
            np.testing.assert_array_equal(state["env"]["step_count"], expected)
        files = [Path(p) for p in remote._shared.spec.paths] if shared else []
        assert all(f.exists() for f in files)
    finally:
        remote.close()
    assert not any(f.exists() for f in files)  # the shared buffers go with the collector


@pytest.mark.parametrize("groups", [1, 5])
def test_sync_first_update_matches_inline(tmp_path, groups):
    """Same seed, one update: the same metrics and the same weights as the inline backend.
    Tolerance: critic outputs can differ in the last float bit between batch sizes, so
    losses and weights agree to rtol 1e-4 rather than bit for bit."""
    runs = {}
    for name in ["inline", "ray"]:
        cfg = config(tmp_path / name, f"tagrl.num_groups={groups}", "train.total_env_steps=1",
                     f"ray.num_rollout_workers={min(groups, 2)}")  # 2 actors: the 2-CPU default
        summary = train(cfg, name)
        assert summary["updates"] == 1 and summary["backend"] == name
        lines = (tmp_path / name / "metrics.jsonl").read_text().splitlines()
        runs[name] = (strip_timing(lines)[0], load_checkpoint(tmp_path / name / "checkpoint.pt"))
    (m_inline, (_, s_inline)), (m_ray, (_, s_ray)) = runs["inline"], runs["ray"]
    assert m_ray.keys() == m_inline.keys()
    for key, value in m_inline.items():
        if value is None:  # "skipped" of an update that was not
            assert m_ray[key] is None, key
        else:
            assert m_ray[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key
    for key, value in s_inline["model"].items():
        torch.testing.assert_close(s_ray["model"][key], value, rtol=1e-4, atol=1e-6, msg=key)
    for key, value in s_inline["collector"]["env"].items():
        torch.testing.assert_close(s_ray["collector"]["env"][key], value, msg=key)


@pytest.mark.parametrize("mode", ["sync", "overlap"])
def test_resume_continues_exactly(tmp_path, mode):
    """Four updates in one go, or two, then a resumed two: the same weights bit for bit and the
    same metrics log. Resumed on another number of actors, the same within float rounding
    (critic sums over other batch sizes)."""
    two = "ray.num_rollout_workers=2"  # two actors over the five groups keep the test short
    full = config(tmp_path / "a", f"ray.mode={mode}", two)
    train(full, "ray")
    half = config(tmp_path / "b", f"ray.mode={mode}", two, "train.total_env_steps=40",
                  "train.checkpoint_every=100")
    assert train(half, "ray")["updates"] == 2
    shutil.copytree(tmp_path / "b", tmp_path / "c")  # the same first half, resumed on one actor
    for run, workers in [("b", 2), ("c", 1)]:
        rest = config(tmp_path / run, f"ray.mode={mode}", f"ray.num_rollout_workers={workers}")
        summary = train(rest, "ray", resume=True)
        assert summary["updates"] == 4 and summary["workers"] == workers
    _, a = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    for run, tol in [("b", 0.0), ("c", 1e-4)]:
        _, b = load_checkpoint(tmp_path / run / "checkpoint.pt")
        for key, value in a["model"].items():
            torch.testing.assert_close(b["model"][key], value, rtol=tol, atol=tol, msg=key)
    metrics = [strip_timing((tmp_path / r / "metrics.jsonl").read_text().splitlines())
               for r in "ab"]
    assert metrics[0] == metrics[1]
    lags = [m["policy_lag"] for m in metrics[0]]
    assert lags == ([0, 1, 1, 1] if mode == "overlap" else [0, 0, 0, 0])


def test_overlap_state_carries_the_next_fragments_weights(tmp_path):
    """Pipelined, the state holds the weights of the fragment in flight (and the env state from
    its start), so that a resumed run collects it again; other modes refuse such a state."""
    cfg = config(tmp_path, "ray.mode=overlap")
    model = build_model(cfg, seed=0)
    remote = RayCollector(cfg, ray_plan(cfg), seed=3)
    try:
        remote.warmup(model)
        first = remote.collect(model, 0)  # starts fragment 1 with the same weights
        assert first.policy_version == 0
        state = remote.state_dict()
        assert state["pending"]["version"] == 0
        steps = fragment_steps(10, 5)
        expected = (group_offsets(10, 5, 10) + steps) % 10  # the start of fragment 1
        np.testing.assert_array_equal(state["env"]["step_count"], expected)
        assert remote.collect(model, 1).policy_version == 0  # lag 1
    finally:
        remote.close()
    sync = RayCollector(config(tmp_path), ray_plan(config(tmp_path)), seed=3)
    try:
        with pytest.raises(ConfigError, match=r"ray\.mode overlap"):
            sync.load_state_dict(state)
    finally:
        sync.close()
    with pytest.raises(ConfigError, match=r"ray\.mode: overlap"):
        train(cfg, "inline")


def test_placement_that_cannot_fit_is_a_config_error(tmp_path):
    """The plan refuses it, before any actor or file exists."""
    with pytest.raises(ConfigError, match=r"STRICT_SPREAD.*1 node"):
        train(config(tmp_path, "ray.placement_strategy=STRICT_SPREAD",
                     "ray.num_rollout_workers=2"), "ray")
    with pytest.raises(ConfigError, match="cpus_per_worker"):
        train(config(tmp_path, "ray.cpus_per_worker=1", "ray.num_rollout_workers=5"), "ray")
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


def test_train_on_ray_with_the_evaluation_actor(tmp_path):
    cfg = config(tmp_path, "ray.eval_every_updates=1", "ray.eval_episodes=4")
    summary = train(cfg, "ray")
    assert ray.is_initialized()  # joined the running instance, left it running
    assert summary["backend"] == "ray" and summary["evaluations"] >= 1
    rows = [json.loads(x) for x in (tmp_path / "eval.jsonl").read_text().splitlines()]
    assert rows[-1]["update"] == summary["updates"]  # the final checkpoint is evaluated
    assert {"eval_return", "found_rate", "mean_time_to_find", "env_steps"} <= set(rows[-1])
    assert all(r["episodes"] == 4 for r in rows)
    assert len(rows) == summary["evaluations"]


def test_the_evaluation_actor_goes_where_its_server_can_be_reached():
    """A loopback server pins the evaluation actor to this node; a routable one (TLS and a
    token, as tagrl asks off loopback) lets Ray place it on any node."""
    from services.eval_actor import placement

    here = placement("127.0.0.1:50051")
    assert (here.node_id, here.soft) == (ray.get_runtime_context().get_node_id(), False)
    assert placement("10.1.2.3:50051") == placement("[2001:db8::1]:443") == "DEFAULT"


def test_learner_actor_holds_the_gpus(tmp_path):
    """ray.learner_num_gpus > 0 moves the trainer into a LearnerActor with those GPUs; on a
    logical GPU without CUDA (this CPU machine) it says so and updates on the CPU. Errors that
    the trainer raises there arrive as the same one-line errors."""
    cfg = config(tmp_path, "ray.learner_num_gpus=1")
    summary = train(cfg, "ray")
    assert (summary["learner"], summary["learner_device"]) == ("actor", "cpu")
    assert summary["updates"] == 4 and (tmp_path / "checkpoint.pt").is_file()
    with pytest.raises(ConfigError, match="already holds a run"):
        train(cfg, "ray")
    with pytest.raises(ConfigError, match="learner_num_gpus: 2 GPUs asked"):
        train(config(tmp_path / "x", "ray.learner_num_gpus=2"), "ray")


def test_actors_default_to_one_per_cpu_holding_whole_groups(tmp_path):
    """ray.num_rollout_workers 0 on this 2-CPU instance: 2 actors (groups 0-2, 3-4), not one
    per group; a count that is set stays. The run writes its plan; its config stays the
    user's."""
    plan = ray_plan(config(tmp_path))
    assert (plan.workers, plan.worker_groups) == (2, ((0, 1, 2), (3, 4)))
    assert plan.worker_envs == ((0, 6), (6, 10))  # 10 envs, 2 per group
    assert plan_run(config(tmp_path, "ray.num_rollout_workers=5"), "ray",
                    ray_cluster.probe()).workers == 5
    summary = train(config(tmp_path, "train.total_env_steps=20"), "ray")
    assert summary["workers"] == 2
    assert json.loads((tmp_path / "plan.json").read_text())["worker_envs"] == [[0, 6], [6, 10]]
    assert json.loads((tmp_path / "config.json").read_text())["ray"]["num_rollout_workers"] == 0
