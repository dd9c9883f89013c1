"""Run a policy on a `SearchVecEnv` for a number of episodes and summarise them."""

from __future__ import annotations

import numpy as np

from tagrl.baselines import Policy
from tagrl.env import SearchVecEnv


def evaluate(env: SearchVecEnv, policy: Policy, episodes: int) -> dict[str, float]:
    """Mean return, found-probability 1 - exp(-R), expected detections sum(p) and, with
    `true_target`, found rate and mean time-to-find, over the first `episodes` that finish."""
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
    returns_a = np.asarray(returns[:episodes])
    out = {
        "episodes": episodes,
        "mean_return": float(returns_a.mean()),
        "std_return": float(returns_a.std()),
        "found_probability": float((1.0 - np.exp(-returns_a)).mean()),
        "expected_detections": float(np.mean(detections[:episodes])),
    }
    if env.config.true_target:
        found_a = np.asarray(found[:episodes])
        times_a = np.asarray(times[:episodes])
        out["found_rate"] = float(found_a.mean())
        out["mean_time_to_find"] = float(times_a[found_a].mean()) if found_a.any() else None
    return out
