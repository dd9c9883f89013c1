"""The peer: RLlib 2.60 PPO on a tagrl scenario through `tagrl.env.rllib.SearchMultiAgentEnv`,
for a wall-clock budget (and optionally an env-step budget), its return curve as JSON lines
(one per training iteration).

    python -m tagrl.reproduce.rllib_peer --config configs/paper.yaml --budget-s 45 --out F
        [--env-steps N]
        [--set section.key=value ...] [--seed S] [--quick]

Table 3's settings (gamma, lambda, 4 epochs, clip, value and entropy coefficients, hidden 128,
and both learning rates: `TwoRateLearner` gives the actor's parameters Adam at 3e-4 and the
critic's -- its own encoder and value head, RLlib's default of unshared layers -- Adam at 1e-3,
as tagrl's learner does) and the sampling settings that were fastest here (one env runner with
8 envs, batch 4000 in 8 minibatches; benchmarks/ray_throughput.py). Every agent
gets the team reward, so RLlib's episode return is N times tagrl's; the curve is divided by N.
The wall clock starts before the algorithm is built, as `tagrl train`'s includes its warm-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time


CRITIC_PARAMS = ("encoder.critic_encoder.", "vf.")  # RLlib's PPO module, unshared layers


def two_rate_learner(critic_lr: float) -> type:
    """RLlib's PPO learner with two Adam optimisers per module: the policy's parameters at the
    config's `lr`, the value function's (encoder.critic_encoder.*, vf.*) at `critic_lr`."""
    import torch
    from ray.rllib.algorithms.ppo.torch.ppo_torch_learner import PPOTorchLearner

    class TwoRateLearner(PPOTorchLearner):
        def configure_optimizers_for_module(self, module_id, config=None):
            module = self._module[module_id]
            actor, critic = [], []
            for name, param in module.named_parameters():
                (critic if name.startswith(CRITIC_PARAMS) else actor).append(param)
            if not critic:
                raise RuntimeError("RLlib's PPO module has no separate value-function "
                                   "parameters (vf_share_layers?)")
            for name, params, lr in (("actor", actor, config.lr), ("critic", critic, critic_lr)):
                self.register_optimizer(module_id=module_id, optimizer_name=name,
                                        optimizer=torch.optim.Adam(params), params=params,
                                        lr_or_lr_schedule=lr)

    return TwoRateLearner


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="RLlib PPO on a tagrl scenario")
    parser.add_argument("--config", required=True)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--budget-s", type=float, required=True)
    parser.add_argument("--env-steps", type=int, default=0,
                        help="also stop once this many env-steps are sampled (0: no limit)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--quick", action="store_true", help="tiny batches (tests)")
    args = parser.parse_args(argv)

    from tagrl.config import load_config

    cfg = load_config(args.config, args.set)
    t0 = time.perf_counter()
    import ray
    from ray.rllib.algorithms.ppo import PPOConfig

    from tagrl.env.rllib import SearchMultiAgentEnv

    runners, envs, batch, minibatches = (0, 1, 200, 2) if args.quick else (1, 8, 4000, 8)
    ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False,
             logging_level="ERROR")
    ppo = cfg.ppo
    algo = (
        PPOConfig()
        .environment(SearchMultiAgentEnv, env_config=dataclasses.asdict(cfg.env))
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
        .env_runners(num_env_runners=runners, num_envs_per_env_runner=envs,
                     num_cpus_per_env_runner=1 if runners else 0)
        .training(train_batch_size_per_learner=batch, minibatch_size=batch // minibatches,
                  num_epochs=ppo.epochs, gamma=ppo.gamma, lambda_=ppo.lam, lr=ppo.actor_lr,
                  clip_param=ppo.clip, vf_loss_coeff=ppo.value_coef,
                  entropy_coeff=ppo.entropy_coef, learner_class=two_rate_learner(ppo.critic_lr))
        .rl_module(model_config={"fcnet_hiddens": [ppo.hidden, ppo.hidden]})
        .debugging(seed=args.seed)
    ).build_algo()
    n = cfg.env.num_uavs
    with open(args.out, "w") as out:
        while True:  # at least one iteration, then until a budget is spent
            result = algo.train()
            runner = result["env_runners"]
            ret = runner.get("episode_return_mean")
            sampled = int(runner["num_env_steps_sampled_lifetime"])
            out.write(json.dumps({
                "wall_s": round(time.perf_counter() - t0, 3),
                "env_steps": sampled,
                "return": None if ret is None or ret != ret else ret / n}) + "\n")
            out.flush()
            if time.perf_counter() - t0 >= args.budget_s or 0 < args.env_steps <= sampled:
                break
    algo.stop()
    ray.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
