"""End-to-end env-steps/s of `tagrl train` beside RLlib PPO on the same task, same machine.

    python -m benchmarks.rllib_throughput [--seconds 60] [--skip-rllib]

The task: 32x32 grid, 2 UAVs, t_max 50 (configs/smoke.yaml's env). Both sides train MAPPO/PPO
with hidden size 128, 4 epochs, 2 minibatches and a batch of E * ceil(t_max / G) = 2560
env-steps per update. RLlib (new API stack, one shared policy, default MLP [128, 128] over the
flat observation of `tagrl.env.rllib.SearchMultiAgentEnv`) is run with its sampling on the
local env runner and, separately, with one remote env runner; the faster counts. tagrl runs
inline with E = 256, G = 5.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time

ENV = {"height": 32, "width": 32, "num_uavs": 2, "max_steps": 50, "sensor_radius": 3}


def tagrl_steps_per_s(seconds: float, overrides: list[str]) -> dict:
    from tagrl.config import load_config
    from tagrl.train import Trainer

    out = tempfile.mkdtemp(prefix="tagrl-bench-")
    try:
        cfg = load_config("configs/smoke.yaml", [
            f"run.out_dir={out}", f"train.time_budget_s={seconds}", "train.log_every_s=1e9",
            "train.total_env_steps=1000000000", "tagrl.num_envs=256", "tagrl.num_groups=5",
            "ppo.num_minibatches=2", "ppo.epochs=4", *overrides,
        ])
        with open(os.devnull, "w") as devnull:
            return Trainer(cfg, log=devnull).run()
    finally:
        shutil.rmtree(out, ignore_errors=True)


def rllib_steps_per_s(seconds: float, remote_runners: int) -> float:
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig

    from tagrl.env.rllib import SearchMultiAgentEnv

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        config = (
            PPOConfig()
            .environment(SearchMultiAgentEnv, env_config=ENV)
            .multi_agent(policies={"shared"},
                         policy_mapping_fn=lambda agent_id, *a, **k: "shared")
            .env_runners(num_env_runners=remote_runners,
                         num_cpus_per_env_runner=1 if remote_runners else 0)
            .training(train_batch_size_per_learner=2560, minibatch_size=1280, num_epochs=4,
                      gamma=0.99, lambda_=0.95, lr=3e-4, clip_param=0.2, vf_loss_coeff=0.05,
                      entropy_coeff=0.005)
            .rl_module(model_config={"fcnet_hiddens": [128, 128]})
        )
        algo = config.build_algo()
        try:
            algo.train()  # warm-up iteration, not timed
            start_steps = _sampled(algo)
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                result = algo.train()
            elapsed = time.perf_counter() - t0
            return (_sampled(algo, result) - start_steps) / elapsed
        finally:
            algo.stop()
    finally:
        ray.shutdown()


def _sampled(algo, result: dict | None = None) -> int:
    result = result if result is not None else algo.train()
    return int(result["env_runners"]["num_env_steps_sampled_lifetime"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--skip-rllib", action="store_true")
    args = parser.parse_args()
    rows = {}
    summary = tagrl_steps_per_s(args.seconds, [])
    rows["tagrl inline (E=256, G=5)"] = summary["env_steps_per_s"]
    print(json.dumps({"tagrl": summary}), flush=True)
    if not args.skip_rllib:
        for runners in (0, 1):
            rows[f"RLlib PPO, {runners} remote env runners"] = rllib_steps_per_s(args.seconds,
                                                                                 runners)
    best_rllib = max((v for k, v in rows.items() if k.startswith("RLlib")), default=None)
    print("| trainer | env-steps/s | vs best RLlib |")
    print("|---|---:|---:|")
    for name, value in rows.items():
        ratio = f"{value / best_rllib:.1f}x" if best_rllib else "-"
        print(f"| {name} | {value:,.0f} | {ratio} |")


if __name__ == "__main__":
    main()
