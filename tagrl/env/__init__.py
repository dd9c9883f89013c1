"""The search world: the vectorised env, its worlds (`motion`), the planner, numba kernels and
thin framework adapters.

Framework adapters live in `tagrl.env.pettingzoo` and `tagrl.env.rllib` and import their
frameworks only there.
"""

from tagrl.env.search import (
    DISCRETE_CONTROLS,
    SearchObs,
    SearchVecEnv,
    StepInfo,
    observation_sizes,
    pose_features,
    pose_width,
    speed_limits,
)
from tagrl.env.scenarios import initial_map

__all__ = ["DISCRETE_CONTROLS", "SearchObs", "SearchVecEnv", "StepInfo", "initial_map",
           "observation_sizes", "pose_features", "pose_width", "speed_limits"]
