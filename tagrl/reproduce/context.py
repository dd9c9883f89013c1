"""Planning an experiment: its scales (the default for 2 CPU cores, `--paper`, `--quick`), what
the paper's text states (only that may be called "the paper's"), and the `Context` that turns a
scale and a grid cell into the `ExperimentRun`s to train -- every method's, seed-major, with its
derived overrides and its checkpoint interval."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tagrl.config import ConfigError, load_config
from tagrl.reproduce.methods import ALL, TAGRL, Method
from tagrl.reproduce.runs import ExperimentRun, Say
from tagrl.rl.schedule import Schedule

# --quick: a tiny scenario, for the tests (same code path, seconds per run)
QUICK = ("env.height=16", "env.width=16", "env.max_steps=20", "tagrl.num_envs=16",
         "ppo.hidden=32", "ppo.conv_channels=[4]", "ppo.num_minibatches=2",
         "train.torch_threads=1", "train.checkpoint_every=1000")
EVERY_ENV_STEPS = 102_400  # a checkpoint (scored held-out) per this many env-steps, any method
HELDOUT_EPISODES = 128  # episodes per kept checkpoint (the final one gets --eval-episodes)


@dataclass(frozen=True)
class Scale:
    """One experiment's settings at one scale."""

    budget_s: float
    repeats: int
    grid: dict[str, tuple] = dataclasses.field(default_factory=dict)


# What the paper's text states, with where: only these may be called "the paper's". (Its
# Section 5: "each experiment was repeated 30 times"; Fig. 6: "each method was executed for
# 300 s", t_max 50, 100, 200, 500; Fig. 7: 2, 3 and 5 UAVs.) The rest of `--paper` is ours.
STATED = {
    "fig4": {"repeats": "30 (Sec. 5)"},
    "fig5": {"repeats": "30 (Sec. 5)"},
    "fig6": {"repeats": "30 (Sec. 5)", "budget_s": "300 s (Sec. 5, Fig. 6)",
             "t_max": "[50, 100, 200, 500] (Sec. 5, Fig. 6)"},
    "fig7": {"repeats": "30 (Sec. 5)", "num_uavs": "[2, 3, 5] (Sec. 5, Fig. 7)"},
    "trajectory": {},
}


@dataclass
class Context:
    out: Path
    configs: Path
    say: Say
    memory_limit: int
    eval_episodes: int
    quick: bool
    paper: bool
    budget_s: float | None = None  # --budget-s, else the scale's
    budget_env_steps: int = 0  # --budget-env-steps: every run also stops there; 0: none
    repeats: int | None = None  # --repeats, else the scale's
    sets: tuple[str, ...] = ()  # --set overrides for every run, after the experiment's
    methods: tuple[Method, ...] = ALL  # --methods
    every_env_steps: int = EVERY_ENV_STEPS
    heldout_episodes: int = HELDOUT_EPISODES
    ray_cpus: float | None = None  # --ray: every run a Ray task with this many CPUs
    memory_cap: int = 0  # --memory-cap-gb: each run attempted under this address-space cap
    grid: dict[str, tuple] = dataclasses.field(default_factory=dict)  # --grid key=v1,v2

    def scale(self, default: Scale, paper: Scale, quick: Scale) -> Scale:
        base = quick if self.quick else paper if self.paper else default
        unknown = set(self.grid) - set(base.grid)
        if unknown:
            raise ConfigError(f"--grid: {', '.join(sorted(unknown))} is not a coordinate of "
                              f"this experiment (it has: {', '.join(base.grid) or 'none'})")
        return dataclasses.replace(base, budget_s=self.budget_s or base.budget_s,
                                   repeats=self.repeats or base.repeats,
                                   grid={**base.grid, **self.grid})

    def config(self, method: Method = TAGRL) -> str:
        return str(self.configs / method.file)

    def overrides(self, *extra: str) -> tuple[str, ...]:
        return (*(QUICK if self.quick else ()), *extra, *self.sets)

    def runs(self, scale: Scale, cell: tuple[tuple[str, Any], ...] = (),
             settings: tuple[str, ...] = (), only: tuple[Method, ...] | None = None
             ) -> list[ExperimentRun]:
        """Every method's runs of one cell (`settings`: its overrides), seed-major; each
        method's derived overrides come last (after --set), from the cell's TAGRL config."""
        base = self.overrides(*settings)
        tagrl_cfg = load_config(self.config(), list(base))
        plans = []  # per method: its overrides and its checkpoint interval in updates
        for m in only if only is not None else self.methods:
            overrides = (*base, *m.derive(tagrl_cfg))
            per_update = Schedule.of(load_config(self.config(m), list(overrides))
                                     ).env_steps_per_update
            plans.append((m, overrides, max(1, self.every_env_steps // per_update)))
        return [ExperimentRun(m.name, self.config(m), overrides, seed, scale.budget_s, cell,
                    checkpoint_every=every, budget_env_steps=self.budget_env_steps)
                for seed in range(scale.repeats) for m, overrides, every in plans]
