"""The RLlib adapter trains under PPO on the new API stack (a real local Ray cluster)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow  # RLlib on a local Ray

ray = pytest.importorskip("ray")
pytest.importorskip("torch")

from tests.support.configs import tiny_config  # noqa: E402  (after the importorskips)
from tests.support.ray_nodes import start_ray  # noqa: E402


@pytest.fixture(scope="module")
def ray_local():
    start_ray(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ppo_trains_one_iteration(ray_local, tmp_path):
    """The project's one RLlib peer (`rllib_peer.build_algo`, Fig. 4's and the throughput
    benchmark's), its settings from the config."""
    from tagrl.reproduce.rllib_peer import SAMPLINGS, build_algo, ppo_settings

    cfg = tiny_config(tmp_path)
    settings = ppo_settings(cfg, SAMPLINGS["quick"])
    assert (settings["lr"], settings["critic_lr"]) == (cfg.ppo.actor_lr, cfg.ppo.critic_lr)
    assert settings["fcnet_hiddens"] == [cfg.ppo.hidden] * 2
    algo = build_algo(cfg, SAMPLINGS["quick"])
    try:
        result = algo.train()
    finally:
        algo.stop()
    assert result["env_runners"]["num_env_steps_sampled_lifetime"] >= 200
