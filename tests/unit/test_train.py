"""`tagrl train` / `tagrl eval`: summary, files, exact resume, clear errors, learning."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from tagrl.config import ConfigError, load_config
from tagrl.rl.checkpoint import CheckpointError, load_checkpoint
from tests.support.runs import inline_trainer
from tests.support.commands import tagrl_cli, tagrl_main
from tests.support.configs import cli_sets, tiny

TINY = tiny("ppo.num_minibatches=2", "train.total_env_steps=160", "train.checkpoint_every=1")
SUMMARY_KEYS = {"env_steps", "updates", "wall_s", "env_steps_per_s", "buffer_bytes",
                "buffer_bytes_full_episode", "best_return", "final_return", "checkpoint"}


def sets(out_dir: Path, *extra: str) -> list[str]:
    return cli_sets(*TINY, f"run.out_dir={out_dir}", *extra)


@pytest.mark.slow  # starts `tagrl` processes
def test_train_cli_summary_files_and_eval(tmp_path, capsys):
    run = tagrl_cli("train", "--config", "configs/smoke.yaml", *sets(tmp_path / "r"))
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert SUMMARY_KEYS <= set(summary)
    assert summary["env_steps"] == 160 and summary["updates"] == 4  # 8 envs x 5 steps
    assert summary["buffer_bytes"] * 2 == summary["buffer_bytes_full_episode"]
    assert "[tagrl] warm-up" in run.stderr and "[tagrl] training" in run.stderr
    out = tmp_path / "r"
    assert (out / "checkpoint.pt").is_file() and (out / "config.json").is_file()
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["update"] for x in lines] == [1, 2, 3, 4]
    # The checkpoint loads with weights_only=True and evaluates.
    torch.load(out / "checkpoint.pt", weights_only=True)
    ev = tagrl_main(capsys, "eval", "--checkpoint", str(out / "checkpoint.pt"), "--episodes",
                    "4", "--num-envs", "4", "--set", "env.true_target=true")
    assert ev.returncode == 0, ev.stderr
    result = json.loads(ev.stdout)
    assert result["policy"] == "model" and result["episodes"] == 4
    assert {"mean_return", "found_probability", "found_rate", "mean_time_to_find"} <= set(result)


def test_resume_continues_exactly(tmp_path):
    base = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path / 'a'}"])
    inline_trainer(base).run()
    half = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path / 'b'}",
                                              "train.total_env_steps=80"])
    assert inline_trainer(half).run()["updates"] == 2
    resumed = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path / 'b'}"])
    summary = inline_trainer(resumed, resume=True).run()
    assert summary["updates"] == 4 and summary["env_steps"] == 160
    _, a = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    _, b = load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    for key, value in a["model"].items():
        torch.testing.assert_close(b["model"][key], value, rtol=0, atol=0, msg=key)
    torch.testing.assert_close(b["collector"]["env"]["tpm"], a["collector"]["env"]["tpm"])
    metrics_a = (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()
    metrics_b = (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()
    strip = [{k: v for k, v in json.loads(x).items() if "wall" not in k and "per_s" not in k}
             for x in metrics_a]
    assert strip == [{k: v for k, v in json.loads(x).items()
                      if "wall" not in k and "per_s" not in k} for x in metrics_b]


def test_existing_run_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "r"
    assert tagrl_main(capsys, "train", "--config", "configs/smoke.yaml",
                      *sets(out)).returncode == 0
    before = (out / "checkpoint.pt").read_bytes()
    again = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml", *sets(out))
    assert again.returncode == 2 and "already holds a run" in again.stderr
    changed = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml",
                         *sets(out, "ppo.clip=0.3"), "--resume")
    assert changed.returncode == 2 and "ppo.clip: differs" in changed.stderr
    assert (out / "checkpoint.pt").read_bytes() == before


@pytest.mark.parametrize(
    ("extra", "message"),
    [("ppo.clip=2", "ppo.clip: must be in (0, 1)"), ("tagrl.num_groups=0", "tagrl.num_groups"),
     ("train.total_env_steps=-1", "train.total_env_steps"), ("ppo.lr=1", "ppo.lr: unknown key"),
     ("train.tpm_dtype=int8", "train.tpm_dtype")],
)
def test_bad_values_exit_2_before_writing(tmp_path, capsys, extra, message):
    out = tmp_path / "never"
    run = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml", *sets(out, extra))
    assert run.returncode == 2
    assert run.stderr.strip().splitlines() == [run.stderr.strip()] and message in run.stderr
    assert not out.exists()


def test_resume_without_run_and_bad_checkpoint(tmp_path, capsys):
    cfg = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path}"])
    with pytest.raises(ConfigError, match=r"holds no checkpoint to resume"):
        inline_trainer(cfg, resume=True)
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a tagrl checkpoint"):
        load_checkpoint(bad)
    ev = tagrl_main(capsys, "eval", "--checkpoint", str(bad))
    assert ev.returncode == 2 and "not a tagrl checkpoint" in ev.stderr


def test_eval_baselines_from_config(capsys):
    for policy in ["random", "sweep"]:
        ev = tagrl_main(capsys, "eval", "--config", "configs/smoke.yaml", "--policy", policy,
                        "--episodes", "8", "--num-envs", "8")
        assert ev.returncode == 0, ev.stderr
        assert json.loads(ev.stdout)["policy"] == policy
    ev = tagrl_main(capsys, "eval", "--config", "configs/smoke.yaml", "--policy", "model")
    assert ev.returncode == 2 and "needs --checkpoint" in ev.stderr


def test_paper_and_oc_mappo_configs_load():
    paper = load_config("configs/paper.yaml")
    oc = load_config("configs/oc_mappo.yaml")
    assert (paper.ppo.gamma, paper.ppo.lam, paper.ppo.epochs) == (0.99, 0.95, 4)
    assert (paper.ppo.actor_lr, paper.ppo.critic_lr) == (3e-4, 1e-3)
    assert (paper.ppo.value_coef, paper.ppo.entropy_coef, paper.ppo.clip) == (0.05, 0.005, 0.2)
    assert (paper.ppo.hidden, paper.tagrl.num_envs, paper.tagrl.num_groups) == (128, 256, 5)
    assert oc.tagrl.num_groups == 1
    assert oc.to_dict() | {"tagrl": None, "run": None} == paper.to_dict() | {"tagrl": None,
                                                                            "run": None}


def test_the_search_config_is_the_paper_world_with_a_scenario_distribution():
    paper, search = load_config("configs/paper.yaml"), load_config("configs/search.yaml")
    assert search.env.randomized and not paper.env.randomized
    # Table 3's PPO; only how the map enters the encoder differs (ablations, results.md)
    assert replace(search.ppo, map_scale="raw", local_view=0, map_pool=1) == paper.ppo
    assert search.tagrl == paper.tagrl
    assert search.ppo.map_scale == "max" and search.ppo.local_view == 15
    assert search.ppo.map_pool == 2
    assert search.env.sigma_range == (4.0, 12.0)
    same = ("height", "width", "num_uavs", "max_steps", "sensor_radius", "p_miss")
    assert all(getattr(search.env, k) == getattr(paper.env, k) for k in same)
    # a budget in env-steps, the same policy on every machine; the time budget only a guard
    assert search.train.total_env_steps == 3_072_000 and search.train.time_budget_s == 3600
    assert (search.warm_start.planner_episodes, paper.warm_start.planner_episodes) == (256, 0)


def test_smoke_training_beats_random(tmp_path):
    """A fixed-seed short run on the smoke scenario clearly beats the random policy (~0.43)."""
    from tagrl.baselines import RandomPolicy
    from tagrl.env import SearchVecEnv
    from tagrl.evaluate import evaluate_on
    from tagrl.rl.rollout import ModelPolicy

    cfg = load_config("configs/smoke.yaml", ["train.total_env_steps=40000",
                                             "train.time_budget_s=0", f"run.out_dir={tmp_path}"])
    trainer = inline_trainer(cfg)
    trainer.run()
    env = SearchVecEnv(cfg.env, num_envs=64, seed=123)
    trained = evaluate_on(env, ModelPolicy(trainer.model, seed=1), 128)["mean_return"]
    env = SearchVecEnv(cfg.env, num_envs=64, seed=123)
    random = evaluate_on(env, RandomPolicy(cfg.env, 64, seed=1), 128)["mean_return"]
    assert trained > random + 0.15, (trained, random)


@pytest.mark.slow  # starts `tagrl` processes
def test_sigint_finishes_the_update_and_checkpoints(tmp_path):
    out = tmp_path / "r"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "train", "--config", "configs/smoke.yaml",
         *sets(out, "train.total_env_steps=100000000", "train.log_every_s=0.01")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        for line in proc.stderr:  # wait until updates are running
            if "[tagrl] update" in line:
                break
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout.strip().splitlines()[-1])
    assert summary["stopped"] == "interrupt" and summary["updates"] >= 1
    _, state = load_checkpoint(out / "checkpoint.pt")
    assert state["counters"]["updates"] == summary["updates"]


def test_continuous_actions_train_and_unknown_backend(tmp_path, capsys):
    run = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml",
                     *sets(tmp_path / "c", "env.action_mode=continuous",
                           "train.tpm_dtype=float16"))
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["updates"] == 4 and summary["stopped"] == "total_env_steps"
    bad = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml", *sets(tmp_path / "d"),
                     "--backend", "spark")
    assert bad.returncode == 2 and "--backend" in bad.stderr and not (tmp_path / "d").exists()
    assert bad.stderr.startswith("usage: tagrl train")


def test_resume_drops_metrics_written_after_the_checkpoint(tmp_path):
    out = tmp_path / "r"
    cfg = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={out}",
                                             "train.checkpoint_every=2"])
    inline_trainer(cfg).run()
    lines = (out / "metrics.jsonl").read_text().splitlines()
    # A crash after update 4 before its checkpoint: the newest checkpoint is update 2's.
    for name in ["checkpoint.pt", "checkpoints/update-00000004.pt",
                 "checkpoints/update-00000004.json"]:
        (out / name).unlink()
    with (out / "metrics.jsonl").open("a") as f:
        f.write('{"update": 5, "env_st')  # and a line torn by the crash
    inline_trainer(cfg, resume=True).run()
    again = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(x)["update"] for x in again] == [1, 2, 3, 4]
    assert [json.loads(x)["return"] for x in again] == [json.loads(x)["return"] for x in lines]


def test_the_first_update_projects_the_budget():
    from tagrl.config import load_config
    from tagrl.train import projection

    cfg = load_config("configs/search.yaml", ["train.total_env_steps=3000000",
                                              "train.time_budget_s=600"])
    line = projection(cfg, 10_240, 4_000.0)
    assert line.startswith("projected: 3,000,000 env-steps at 4,000/s, about 12.5 min more")
    assert "train.time_budget_s (600 s) stops it first, at about 2,410,240 env-steps" in line
    assert "stops it first" not in projection(cfg, 10_240, 10_000.0)
    # a warm start took 400 s of the budget before the first update: 200 s are left
    assert "stops it first" in projection(cfg, 10_240, 10_000.0, elapsed_s=400.0)
    late = projection(cfg, 10_240, 4_000.0, elapsed_s=300.0)
    assert "stops it first, at about 1,210,240 env-steps" in late


@pytest.mark.parametrize("native", [False, True])
def test_bfloat16_on_a_cpu_without_bf16_units_is_warned_of(tmp_path, capsys, monkeypatch, native):
    import services.run

    monkeypatch.setattr(services.run, "cpu_multiplies_bf16", lambda: native)
    run = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml",
                     *sets(tmp_path / "r", "ppo.matmul_dtype=bfloat16"))
    assert run.returncode == 0, run.stderr
    warned = "warning: ppo.matmul_dtype: bfloat16 on a CPU without bf16 matrix units"
    assert (warned in run.stderr) is not native
