"""The RLlib adapter trains under PPO on the new API stack (a real local Ray cluster)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow  # RLlib on a local Ray

ray = pytest.importorskip("ray")
pytest.importorskip("torch")

from tests.helpers import start_ray  # noqa: E402  (after the importorskips)


@pytest.fixture(scope="module")
def ray_local():
    start_ray(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ppo_trains_one_iteration(ray_local):
    from ray.rllib.algorithms.ppo import PPOConfig

    from tagrl.env.rllib import SearchMultiAgentEnv

    config = (
        PPOConfig()
        .environment(SearchMultiAgentEnv, env_config={"height": 8, "width": 8, "max_steps": 10,
                                                      "sensor_radius": 2})
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *a, **k: "shared")
        .env_runners(num_env_runners=0)
        .training(train_batch_size_per_learner=40, minibatch_size=20, num_epochs=1)
        .rl_module(model_config={"fcnet_hiddens": [16]})
    )
    algo = config.build_algo()
    try:
        result = algo.train()
    finally:
        algo.stop()
    assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 40
