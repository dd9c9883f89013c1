"""The peer: RLlib 2.60 PPO on a tagrl scenario through `tagrl.env.rllib.SearchMultiAgentEnv`,
for a wall-clock budget (and optionally an env-step budget), its return curve as JSON lines
(one per training iteration).

    python -m tagrl.reproduce.rllib_peer --config configs/paper.yaml --budget-s 45 --out F
        [--env-steps N] [--sampling fastest|tagrl-batch|quick]
        [--set section.key=value ...] [--seed S]

`build_algo` is the project's one RLlib PPO set-up, used by Fig. 4 (`tagrl reproduce`) and by
the throughput comparison (`benchmarks.ray_throughput --parts rllib`): every setting derived
from the config and printed -- Table 3's gamma, lambda, epochs, clip, value and entropy
coefficients and hidden size, and both learning rates (`TwoRateLearner` gives the actor's
parameters Adam at `ppo.actor_lr` and the critic's -- its own encoder and value head, RLlib's
default of unshared layers -- Adam at `ppo.critic_lr`, as tagrl's learner does) -- and a
`Sampling` (the fastest found here: one env runner with 8 envs, batch 4000 in 8 minibatches).
Every agent gets the team reward, so RLlib's episode return is N times tagrl's; the curve is
divided by N. The wall clock starts before the algorithm is built, as `tagrl train`'s includes
its warm-up.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

from tagrl.config import Config
from tagrl.log import say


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


@dataclass(frozen=True)
class Sampling:
    """How RLlib samples and batches (its own knobs; tagrl's config has no equivalent)."""

    runners: int  # remote env runners; 0 samples in the driver
    envs_per_runner: int
    batch: int  # env-steps per training iteration
    minibatches: int

    def describe(self) -> str:
        where = (f"{self.runners} runner x {self.envs_per_runner} envs" if self.runners
                 else "local sampling")
        return f"{where}, batch {self.batch}, {self.minibatches} minibatches"


SAMPLINGS = {
    "fastest": Sampling(1, 8, 4000, 8),  # the fastest found here (benchmarks.ray_throughput)
    "tagrl-batch": Sampling(0, 1, 2560, 2),  # tagrl's smoke batch: E = 256 x T = 10, 2 minibatches
    "quick": Sampling(0, 1, 200, 2),  # tests
}


def ppo_settings(cfg: Config, sampling: Sampling) -> dict[str, Any]:
    """RLlib's PPO training settings of `cfg` (the critic's learning rate goes to
    `TwoRateLearner`)."""
    ppo = cfg.ppo
    return {"train_batch_size_per_learner": sampling.batch,
            "minibatch_size": sampling.batch // sampling.minibatches, "num_epochs": ppo.epochs,
            "gamma": ppo.gamma, "lambda_": ppo.lam, "lr": ppo.actor_lr,
            "critic_lr": ppo.critic_lr, "clip_param": ppo.clip,
            "vf_loss_coeff": ppo.value_coef, "entropy_coeff": ppo.entropy_coef,
            "fcnet_hiddens": [ppo.hidden, ppo.hidden]}


def build_algo(cfg: Config, sampling: Sampling, seed: int = 0) -> Any:
    """RLlib PPO on `cfg`'s scenario with `cfg`'s settings (needs a connected Ray); prints
    them."""
    from ray.rllib.algorithms.ppo import PPOConfig

    from tagrl.env.rllib import SearchMultiAgentEnv

    settings = ppo_settings(cfg, sampling)
    say(f"rllib peer: {sampling.describe()}; " + ", ".join(f"{k} {v}" for k, v in
                                                          settings.items()))
    training = {k: v for k, v in settings.items() if k not in ("critic_lr", "fcnet_hiddens")}
    return (
        PPOConfig()
        .environment(SearchMultiAgentEnv, env_config=dataclasses.asdict(cfg.env))
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
        .env_runners(num_env_runners=sampling.runners,
                     num_envs_per_env_runner=sampling.envs_per_runner,
                     num_cpus_per_env_runner=1 if sampling.runners else 0)
        .training(**training, learner_class=two_rate_learner(settings["critic_lr"]))
        .rl_module(model_config={"fcnet_hiddens": settings["fcnet_hiddens"]})
        .debugging(seed=seed)
    ).build_algo()


def init_ray() -> None:
    """A local Ray for the peer alone (its driver's logs stay out of the curve's output)."""
    import ray

    ray.init(num_cpus=os.cpu_count(), include_dashboard=False, log_to_driver=False,
             logging_level="ERROR")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="RLlib PPO on a tagrl scenario")
    parser.add_argument("--config", required=True)
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--budget-s", type=float, required=True)
    parser.add_argument("--env-steps", type=int, default=0,
                        help="also stop once this many env-steps are sampled (0: no limit)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", required=True)
    parser.add_argument("--sampling", choices=SAMPLINGS, default="fastest")
    args = parser.parse_args(argv)

    from tagrl.config import load_config

    cfg = load_config(args.config, args.set)
    t0 = time.perf_counter()
    import ray

    init_ray()
    algo = build_algo(cfg, SAMPLINGS[args.sampling], args.seed)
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
