"""Evaluation: a policy (a checkpoint's or a baseline) for N episodes on envs of its own.

One module for every evaluator -- `tagrl eval`, the evaluation actor and `tagrl reproduce` --
so all follow one seed rule: evaluation envs start from `env.seed + HELD_OUT_SEED`, draws that
training (whose envs start from `env.seed`) never makes, and a trained policy samples its
actions from a stream of its own. Summaries are means (`evaluate`) or means with 95%
percentile-bootstrap intervals over the episodes (`evaluate_with_intervals`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.baselines import BASELINES, Policy, decode_poses
from tagrl.config import Config, ConfigError, config_from_dict
from tagrl.env import SearchObs, SearchVecEnv
from tagrl.env.scenarios import SCENARIO_FIELDS
from tagrl.patterns import PATTERN_POLICIES, PATTERNS
from tagrl.results.suite import episode_intervals, suite_rows


def run_episodes(env: SearchVecEnv, policy: Policy, episodes: int) -> dict[str, np.ndarray]:
    """The first `episodes` episodes that finish, one entry each: return, expected detections
    sum(p), (meaningful with `true_target`) found and the time-to-find (-1 if not), and the
    scenario each drew (`SCENARIO_FIELDS`: spread, distance, drift)."""
    if episodes < 1:
        raise ValueError(f"episodes: must be >= 1, got {episodes}")
    returns, detections, found, times, scenarios = [], [], [], [], []
    obs = env.reset()
    while len(returns) < episodes:
        obs, _, terminated, info = env.step(policy.act(obs))
        if terminated.any():
            policy.episode_end(terminated)
            returns += info.episode_return[terminated].tolist()
            detections += info.expected_detections[terminated].tolist()
            found += info.target_found[terminated].tolist()
            times += info.time_to_find[terminated].tolist()
            scenarios += info.scenario[terminated].tolist()
    drawn = np.asarray(scenarios[:episodes], np.float64).reshape(-1, len(SCENARIO_FIELDS))
    return {"return": np.asarray(returns[:episodes]),
            "expected_detections": np.asarray(detections[:episodes]),
            "found": np.asarray(found[:episodes], bool),
            "time_to_find": np.asarray(times[:episodes]),
            # what each episode's scenario drew (the same for every policy: a stratum's key)
            **{name: drawn[:, i] for i, name in enumerate(SCENARIO_FIELDS)}}


@dataclass(frozen=True)
class Flight:
    """One episode of one env, step by step (`fly`)."""

    tpm: np.ndarray  # [T + 1, H, W] float32: the belief before the first step and after each
    pos: np.ndarray  # [T + 1, N, 2] float32: the UAVs' positions (x, y) in cells
    heading: np.ndarray  # [T + 1, N] float32: radians from +x towards +y
    detection_p: np.ndarray  # [T, N] float32: p_t^u of each UAV's look at each step (Eq. 5)
    rewards: np.ndarray  # [T] float64: the team's reward -sum_u ln(1 - p_t^u)

    @property
    def found_probability(self) -> float:
        """1 - exp(-R): the chance that the episode found the target."""
        return float(1.0 - np.exp(-self.rewards.sum()))

    def cumulative_found(self) -> np.ndarray:
        """[T + 1]: 1 - exp(-return so far) after each step (0 at the start)."""
        return 1.0 - np.exp(-np.concatenate([[0.0], np.cumsum(self.rewards)]))


def fly(env: SearchVecEnv, policy: Policy, env_index: int = 0,
        progress: Any = None) -> Flight:
    """The first episode of env `env_index` from a reset of `env` (all its envs stepped
    together, so the scenario is the one that env draws), flown by `policy`; `progress(t, T,
    found so far)` after each step if given."""
    obs = env.reset()
    cfg = env.config

    def look(o: SearchObs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, h, _ = decode_poses(o, cfg)
        return o.tpm[env_index].copy(), p[env_index], h[env_index]

    frames = [look(obs)]
    seen, rewards = [], []
    done, ret = False, 0.0
    while not done:
        obs, reward, terminated, info = env.step(policy.act(obs))
        done = bool(terminated[env_index])
        seen.append(info.detection_p[env_index].copy())
        rewards.append(float(reward[env_index]))
        ret += rewards[-1]
        frames.append(look(info.final_obs if done else obs))  # it resets after the last step
        if progress is not None:
            progress(len(rewards), cfg.max_steps, 1.0 - math.exp(-ret))
    tpm, pos, heading = (np.asarray(x) for x in zip(*frames, strict=True))
    return Flight(tpm, pos, heading, np.asarray(seen), np.asarray(rewards))


POLICIES = {**BASELINES, **PATTERN_POLICIES}  # every policy but a model, by name
HELD_OUT_SEED = 7919  # evaluation envs: env.seed + this; training's start at env.seed
MAX_EVAL_ENVS = 64


def evaluation_env(config: Config, num_envs: int) -> SearchVecEnv:
    return SearchVecEnv(config.env, num_envs=num_envs, seed=config.env.seed + HELD_OUT_SEED)


def make_policy(config: Config, name: str, num_envs: int, state: dict[str, Any] | None = None,
                greedy: bool = False) -> Policy:
    """`state`'s model ("model": a checkpoint's, mode actions with `greedy`) or a baseline."""
    if name == "model":  # torch, imported for a model only: baselines and the CLI stay light
        from tagrl.rl.checkpoint import restore_model
        from tagrl.rl.rollout import ModelPolicy

        return ModelPolicy(restore_model(config, state), seed=config.env.seed, greedy=greedy)
    return POLICIES[name](config.env, num_envs)


def summarize(ep: dict[str, np.ndarray], true_target: bool) -> dict[str, float]:
    """Mean return, found-probability 1 - exp(-R), expected detections sum(p) and, with
    `true_target`, found rate and mean time-to-find of `run_episodes`'s episodes."""
    returns = ep["return"]
    out = {
        "episodes": len(returns),
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()),
        "found_probability": float((1.0 - np.exp(-returns)).mean()),
        "expected_detections": float(ep["expected_detections"].mean()),
    }
    if true_target:
        found = ep["found"]
        out["found_rate"] = float(found.mean())
        out["mean_time_to_find"] = (float(ep["time_to_find"][found].mean()) if found.any()
                                    else None)
    return out


def evaluate_on(env: SearchVecEnv, policy: Policy, episodes: int) -> dict[str, float]:
    """`summarize` of `episodes` episodes of `policy` on `env` (envs chosen by the caller)."""
    return summarize(run_episodes(env, policy, episodes), env.config.true_target)


def evaluate(config: Config, name: str, episodes: int, num_envs: int = MAX_EVAL_ENVS,
             state: dict[str, Any] | None = None, greedy: bool = False) -> dict[str, float]:
    """`summarize` of `episodes` episodes of policy `name` on `config`'s held-out envs."""
    return evaluate_on(evaluation_env(config, num_envs),
                       make_policy(config, name, num_envs, state, greedy), episodes)


def held_out_episodes(config: Config, name: str, episodes: int,
                      state: dict[str, Any] | None = None, greedy: bool = False
                      ) -> dict[str, np.ndarray]:
    """`run_episodes` of policy `name` (a model samples its actions, as trained; mode actions
    with `greedy`) with the hidden true target on the held-out envs. Episode i is the same
    scenario and target walk for every policy (each env's draws advance once per step
    whatever it does), so policies compare episode by episode."""
    cfg = config_from_dict(config.to_dict(), ["env.true_target=true"])
    n = min(episodes, MAX_EVAL_ENVS)
    return run_episodes(evaluation_env(cfg, n), make_policy(cfg, name, n, state, greedy),
                        episodes)


def evaluate_with_intervals(config: Config, name: str, episodes: int,
                            state: dict[str, Any] | None = None, greedy: bool = False
                            ) -> dict[str, Any]:
    """`held_out_episodes`' found rate, mean time-to-find, mean return, 1 - exp(-R) and
    expected detections, each as (estimate, low, high) with a 95% bootstrap interval over the
    episodes."""
    return episode_intervals(name, held_out_episodes(config, name, episodes, state, greedy))


def evaluate_checkpoint(path: str | Path, episodes: int, num_envs: int, greedy: bool,
                        overrides: Sequence[str] = ()) -> dict[str, float]:
    """`evaluate` a checkpoint file's policy on its scenario, changed by `section.key=value`
    overrides (e.g. env.true_target=true); adds the checkpoint's update and env-steps."""
    from tagrl.rl.checkpoint import load_verified

    cfg, state = load_verified(path)
    return evaluate_state(config_from_dict(cfg.to_dict(), overrides), state, episodes,
                          num_envs, greedy)


def evaluate_state(config: Config, state: dict[str, Any], episodes: int, num_envs: int,
                   greedy: bool) -> dict[str, float]:
    """`evaluate` a loaded checkpoint's policy; adds its update and env-steps."""
    counters = state["counters"]
    return {"update": counters["updates"], "env_steps": counters["env_steps"],
            **evaluate(config, "model", episodes, num_envs, state, greedy)}


# `tagrl eval --suite NAME`: named held-out sets, each this many hidden-target episodes on the
# evaluation envs (env.seed + HELD_OUT_SEED, which training never draws from). Episodes have
# a fixed length, so each env's episodes come in rounds and held-out-2048 begins with
# held-out's 512: four times the episodes, half as wide intervals over them.
# drift-held-out (and drift-held-out-2048, beginning with its 512): the same rule on a
# particle-world checkpoint (configs/drift.yaml), where the IAMSAR patterns join the baselines
SUITES = {"held-out": 512, "held-out-2048": 2048, "drift-held-out": 512,
          "drift-held-out-2048": 2048}
SUITE_POLICIES = ("random", "sweep", "greedy", "planner")
# the heuristics a trained policy is to beat, and the planner: its margin to the ceiling
PAIRED_AGAINST = ("sweep", "greedy", "planner", *PATTERNS)


def suite_policies(config: Config, suite: str) -> tuple[str, ...]:
    """The baselines of suite `suite` on `config`'s scenario: the IAMSAR patterns too in the
    particle world; the drift suite needs one (a ConfigError otherwise)."""
    drift = config.env.motion == "particles"
    if suite.startswith("drift") and not drift:
        raise ConfigError(f"--suite: {suite} needs the particle world (env.motion: particles, "
                          "e.g. configs/drift.yaml)")
    return (*SUITE_POLICIES, *PATTERNS) if drift else SUITE_POLICIES
def evaluate_suite(config: Config, states: Sequence[dict[str, Any]], episodes: int,
                   policies: Sequence[str] = SUITE_POLICIES, say: Any = None,
                   baselines: dict[str, tuple[dict[str, np.ndarray], float]] | None = None,
                   by: Sequence[str] = (), episodes_out: dict[str, Any] | None = None
                   ) -> list[dict[str, Any]]:
    """One row per policy on the suite's episodes: the trained model of each of `states`
    (several training seeds) with mode and with sampled actions, then each baseline. Each of
    SUITE_KEYS is (estimate, low, high): for several seeds the mean over them with its
    95% t-interval, else the 95% bootstrap interval over the episodes; `interval` says which,
    `seconds_per_decision` what a decision of one env cost. A model's row also holds `paired`:
    for each of PAIRED_AGAINST among `policies`, its found rate and time to find against the
    baseline's on the same episodes (`tagrl.results.stats.paired_difference`) with a verdict.
    `baselines` (policy -> its episodes and cost) keeps the baselines' episodes between calls
    on the same suite: a policy there is not run again. With `by` (SCENARIO_FIELDS), a
    model's row also holds `strata`: per field the suite's episodes split into thirds of what
    they drew (`strata`), each with the paired comparisons on its episodes alone.
    `episodes_out`, if given, receives every run's episodes by (policy, actions, seed) for
    `write_episodes`. The rows are `tagrl.results.suite.suite_rows` of the episodes."""
    unknown = sorted(set(by) - set(SCENARIO_FIELDS))
    if unknown:
        raise ConfigError(f"--by: {', '.join(unknown)} is not one of "
                          f"{', '.join(SCENARIO_FIELDS)}")
    baselines = {} if baselines is None else baselines
    runs = [("model", s, g) for g in (True, False) for s in states] + [
        (p, None, False) for p in policies]
    scored: dict[tuple[str, bool], list[tuple[dict[str, np.ndarray], float]]] = {}
    for name, state, greedy in runs:
        if name in baselines:
            scored[(name, False)] = [baselines[name]]
            continue
        if say is not None:
            say(f"suite: {name}{' (mode)' if name == 'model' and greedy else ''}: {episodes} "
                "episodes")
        t0 = time.perf_counter()
        ep = held_out_episodes(config, name, episodes, state, greedy)
        cost = (time.perf_counter() - t0) / (episodes * config.env.max_steps)
        scored.setdefault((name, greedy), []).append((ep, cost))
        if name != "model":
            baselines[name] = (ep, cost)
    if episodes_out is not None:
        for (name, greedy), results in scored.items():
            actions = ("mode" if greedy else "sampled") if name == "model" else "-"
            for seed, (ep, _) in enumerate(results):
                episodes_out[(name, actions, seed)] = ep
    against = [b for b in PAIRED_AGAINST if b in policies]
    return suite_rows(scored, episodes, against, {b: baselines[b][0] for b in against}, by)


