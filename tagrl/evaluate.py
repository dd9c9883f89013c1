"""Run a policy on a `SearchVecEnv` for a number of episodes and summarise them."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.baselines import Policy
from tagrl.config import Config, config_from_dict
from tagrl.env import SearchVecEnv
from tagrl.rl.checkpoint import load_checkpoint, restore_model
from tagrl.rl.rollout import ModelPolicy


def run_episodes(env: SearchVecEnv, policy: Policy, episodes: int) -> dict[str, np.ndarray]:
    """The first `episodes` episodes that finish, one entry each: return, expected detections
    sum(p), and (meaningful with `true_target`) found and the time-to-find (-1 if not)."""
    if episodes < 1:
        raise ValueError(f"episodes: must be >= 1, got {episodes}")
    returns, detections, found, times = [], [], [], []
    obs = env.reset()
    while len(returns) < episodes:
        obs, _, terminated, info = env.step(policy.act(obs))
        if terminated.any():
            policy.episode_end(terminated)
            returns += info.episode_return[terminated].tolist()
            detections += info.expected_detections[terminated].tolist()
            found += info.target_found[terminated].tolist()
            times += info.time_to_find[terminated].tolist()
    return {"return": np.asarray(returns[:episodes]),
            "expected_detections": np.asarray(detections[:episodes]),
            "found": np.asarray(found[:episodes], bool),
            "time_to_find": np.asarray(times[:episodes])}


def evaluate(env: SearchVecEnv, policy: Policy, episodes: int) -> dict[str, float]:
    """Mean return, found-probability 1 - exp(-R), expected detections sum(p) and, with
    `true_target`, found rate and mean time-to-find, over the first `episodes` that finish."""
    ep = run_episodes(env, policy, episodes)
    returns = ep["return"]
    out = {
        "episodes": episodes,
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "found_probability": float((1.0 - np.exp(-returns)).mean()),
        "expected_detections": float(ep["expected_detections"].mean()),
    }
    if env.config.true_target:
        found = ep["found"]
        out["found_rate"] = float(found.mean())
        out["mean_time_to_find"] = (float(ep["time_to_find"][found].mean()) if found.any()
                                    else None)
    return out


def evaluate_saved(config: Config, state: dict[str, Any], episodes: int, num_envs: int,
                   greedy: bool) -> dict[str, float]:
    """`evaluate` the policy of a loaded checkpoint (`load_checkpoint`) on `config`'s scenario;
    adds the checkpoint's update and env-steps."""
    policy = ModelPolicy(restore_model(config, state), seed=config.env.seed, greedy=greedy)
    summary = evaluate(SearchVecEnv(config.env, num_envs=num_envs), policy, episodes)
    counters = state["counters"]
    return {"update": counters["updates"], "env_steps": counters["env_steps"], **summary}


def evaluate_checkpoint(path: str | Path, episodes: int, num_envs: int, greedy: bool,
                        overrides: Sequence[str] = ()) -> dict[str, float]:
    """`evaluate_saved` of a checkpoint file, its scenario changed by `section.key=value`
    overrides (e.g. env.true_target=true)."""
    cfg, state = load_checkpoint(path)
    return evaluate_saved(config_from_dict(cfg.to_dict(), overrides), state, episodes,
                          num_envs, greedy)
