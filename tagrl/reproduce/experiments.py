"""The paper's experiments (Figs. 4-10) as `tagrl reproduce EXPERIMENT`: each writes CSV (every
curve point of every run), PNG figures and a markdown summary into its output directory.

Defaults are scaled to run on 2 CPU cores (shorter budgets, fewer seeds and grid points; each
summary says what it used against what the paper states); `--paper` gives the paper's stated
settings and our choice where it states none. The methods (`methods.py`) are TAGRL
(configs/paper.yaml, Table 3, G = 5), OC-MAPPO (configs/oc_mappo.yaml, G = 1) and OC-MAPPO's
two matched controls; each run is a `tagrl train` process with a fixed, recorded seed. Runs
are scored on held-out hidden-target episodes, and `claims.py` turns the CSVs into verdicts.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.config import Config, ConfigError, config_from_dict, load_config
from tagrl.evaluate import evaluate_with_intervals
from tagrl.reproduce import claims, dispatch, plots
from tagrl.reproduce.methods import ALL, OC_MAPPO, TAGRL, Method
from tagrl.reproduce.runs import Job, Run, Say, budget_words, curve_rows
from tagrl.resources import planned_memory
from tagrl.stats import fmt_ci, fmt_seeds, time_to_reach
from tagrl.rl.buffer import paper_layout_bytes
from tagrl.rl.schedule import Schedule

BASELINE_NAMES = ("random", "sweep", "greedy")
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
             ) -> list[Run]:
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
        return [Run(m.name, self.config(m), overrides, seed, scale.budget_s, cell,
                    checkpoint_every=every, budget_env_steps=self.budget_env_steps)
                for seed in range(scale.repeats) for m, overrides, every in plans]


# ----------------------------------------------------------------------- shared steps
def run_all(ctx: Context, name: str, runs: list[Run]) -> list[dict[str, Any]]:
    """Train every run (one after another, or as Ray tasks with --ray), each scored on the
    held-out episodes at its kept checkpoints and at the end; writes <name>_curves.csv,
    <name>_heldout.csv and <name>_eval.csv."""
    job = Job(name, str(ctx.out), ctx.memory_limit, ctx.heldout_episodes,
              ctx.eval_episodes, threads=max(1, math.floor(ctx.ray_cpus)) if ctx.ray_cpus else 0,
              memory_cap=ctx.memory_cap)
    results = dispatch.run_all(runs, job, ctx.ray_cpus)
    write_csv(ctx.out / f"{name}_curves.csv", [row for r in results for row in curve_rows(r, name)])
    write_csv(ctx.out / f"{name}_heldout.csv",
              [row for r in results for row in r.get("heldout", [])])
    write_csv(ctx.out / f"{name}_eval.csv", [
        {"method": r["run"].method, "seed": r["run"].seed, **dict(r["run"].cell),
         **{k: json.dumps(v) for k, v in r["eval"].items() if k != "policy"}}
        for r in results if r.get("eval")])
    return results


def score(result: dict[str, Any], key: str = "return") -> float | None:
    """A run's final policy on the held-out episodes (its `eval`'s estimate of `key`)."""
    return result["eval"][key][0] if result.get("eval") else None


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def columns(points: list[dict[str, Any]]) -> dict[str, list]:
    """A curve's columns, as `plots.learning_curves` takes them."""
    return {"wall_s": [p["wall_s"] for p in points],
            "env_steps": [p["env_steps"] for p in points],
            "update": [p.get("update", i) for i, p in enumerate(points, 1)],  # RLlib: iterations
            "return": [p["return"] for p in points]}


def best(result: dict[str, Any]) -> float | None:
    return result["summary"]["best_return"] if result["status"] == "ok" else None


def baselines(ctx: Context, cfg: Config) -> dict[str, dict]:
    """The heuristics on `cfg`'s scenario, on the held-out hidden-target episodes."""
    out = {}
    for name in BASELINE_NAMES:
        ctx.say(f"[baselines] {name}: {ctx.eval_episodes} episodes with the hidden target")
        out[name] = evaluate_with_intervals(cfg, name, ctx.eval_episodes)
    return out


def eval_table(evals: list[tuple[str, dict]]) -> list[str]:
    lines = ["| policy | episodes | found rate | time to find (steps) | return | 1 - exp(-R) "
             "| expected detections |", "|---|---|---|---|---|---|---|"]
    for name, e in evals:
        lines.append(f"| {name} | {e['episodes']} | {fmt_ci(e['found_rate'])} | "
                     f"{fmt_ci(e['time_to_find'], 1)} | {fmt_ci(e['return'])} | "
                     f"{fmt_ci(e['one_minus_exp_minus_r'])} | "
                     f"{fmt_ci(e['expected_detections'])} |")
    return lines


def scaled_note(ctx: Context, name: str, scale: Scale, paper: Scale,
                used: tuple[Method, ...] | None = None) -> str:
    """What this run used against what the paper states (`STATED`) or, where it states
    nothing, what `--paper` uses; `used`: the methods, if not every one of --methods."""
    stated = STATED[name]

    def against(key: str, theirs: Any) -> str:
        if key in stated:
            return f"paper: {stated[key]}"
        return f"not stated in the paper; --paper uses {theirs}"

    parts = [f"budget {scale.budget_s:g} s per run "
             f"({against('budget_s', f'{paper.budget_s:g} s')})"
             + (f" or {ctx.budget_env_steps:,} env-steps (--budget-env-steps), whichever "
                "comes first" if ctx.budget_env_steps else ""),
             f"{scale.repeats} seed(s) per setting ({against('repeats', paper.repeats)})"]
    for key, values in scale.grid.items():
        parts.append(f"{key} {list(values)} "
                     f"({against(key, list(paper.grid.get(key, values)))})")
    if ctx.quick:
        parts.append("a tiny scenario (--quick: " + ", ".join(QUICK) + ")")
    parts.append("methods: " + "; ".join(f"{m.name} = {m.doc}" for m in used or ctx.methods))
    return ("Settings" + (" (--paper)" if ctx.paper else "") + ": " + "; ".join(parts) + ".")


def write_summary(ctx: Context, name: str, title: str, lines: list[str]) -> Path:
    """<name>.md: the experiment's lines and its claims' rows (claims.json has them all)."""
    path = ctx.out / f"{name}.md"
    table = claims.write(ctx.out)
    mine = [row for row in table[2:] if row.startswith(f"| `{name}.")]
    if mine:
        lines = [*lines, "", "## Claims (computed from the CSVs here)", "", *table[:2], *mine]
    path.write_text(f"# {title}\n\n" + "\n".join(lines) + "\n")
    return path


def heldout_series(results: list[dict[str, Any]]) -> list[dict[str, list]]:
    """Each run's held-out curve (its kept checkpoints' scores), as `learning_curves` takes."""
    return [columns(r["heldout"]) for r in results if r.get("heldout")]


# ----------------------------------------------------------------------- Fig. 4
FIG4 = (Scale(120, 5), Scale(300, 30), Scale(3, 1))


def fig4(ctx: Context) -> Path:
    """TAGRL vs OC-MAPPO and its matched controls (E = 256), RLlib PPO beside them, the
    heuristics as levels."""
    scale = ctx.scale(*FIG4)
    runs = ctx.runs(scale)
    levels = baselines(ctx, load_config(ctx.config(), list(ctx.overrides())))
    envs = load_config(ctx.config(), list(ctx.overrides())).tagrl.num_envs
    results = run_all(ctx, "fig4", runs)
    peer = rllib_peer(ctx, scale.budget_s)
    target = 0.9 * levels["sweep"]["return"][0]
    series: dict[str, list] = {}
    heldout: dict[str, list] = {}
    table, evals = [], []
    for method in dict.fromkeys(r["run"].method for r in results):
        mine = [r for r in results if r["run"].method == method and r["status"] == "ok"]
        series[method] = [columns(r["curve"]) for r in mine]
        heldout[method] = heldout_series(mine)
        reach = [time_to_reach(c["wall_s"], c["return"], target) for c in heldout[method]]
        summaries = [r["summary"] for r in mine]
        evals += [(f"{method} seed {r['run'].seed}", r["eval"]) for r in mine]
        table.append({
            "method": method, "repeats": len(mine),
            "reached_90pct_sweep": sum(t is not None for t in reach),
            "time_to_90pct_sweep_s": [t for t in reach if t is not None],
            "heldout_return": [score(r) for r in mine],
            "heldout_found_rate": [score(r, "found_rate") for r in mine],
            "best_training_return": [s["best_return"] for s in summaries],
            "updates": float(np.mean([s["updates"] for s in summaries])),
            "env_steps": float(np.mean([s["env_steps"] for s in summaries])),
            "buffer_bytes": summaries[0]["buffer_bytes"],
            "paper_layout_bytes": summaries[0]["paper_layout_bytes"],
            "peak_rss_bytes": float(np.mean([s["peak_rss_bytes"] for s in summaries])),
        })
    if peer is not None:
        series["RLlib PPO"] = [columns(peer)]
        rets = [p["return"] for p in peer if p["return"] is not None]
        table.append({"method": "RLlib PPO", "repeats": 1, "reached_90pct_sweep": None,
                      "best_training_return": [max(rets)] if rets else [],
                      "updates": float(len(peer)),
                      "env_steps": float(peer[-1]["env_steps"]) if peer else 0.0})
    write_csv(ctx.out / "fig4_table.csv", [{k: (json.dumps(v) if isinstance(v, list) else v)
                                            for k, v in row.items()} for row in table])
    write_csv(ctx.out / "fig4_baselines.csv", [
        {"policy": n, **{k: json.dumps(v) for k, v in e.items() if k != "policy"}}
        for n, e in levels.items()])
    panels = [("wall_s", "wall-clock (s)"), ("update", "updates"),
              ("env_steps", "env-steps (warm-up counted)")]
    levels_r = {k: v["return"][0] for k, v in levels.items()}
    plots.learning_curves(ctx.out / "fig4.png", panels, heldout, levels_r,
                          f"Fig. 4: TAGRL vs OC-MAPPO and matched controls (E = {envs}), "
                          "held-out", y_label=f"held-out return ({ctx.heldout_episodes} "
                          "hidden-target episodes)")
    plots.learning_curves(ctx.out / "fig4_training.png", panels[::2], series, levels_r,
                          f"Fig. 4, training return (E = {envs})")
    lines = [scaled_note(ctx, "fig4", scale, FIG4[1]), "", "![fig4](fig4.png)", "",
             f"Held-out curves: every kept checkpoint (one per {ctx.every_env_steps:,} "
             f"env-steps) scored on {ctx.heldout_episodes} hidden-target episodes, the same "
             "for every method; bands are mean ± one standard deviation over the seeds. "
             "Training returns: `fig4_training.png`.", "",
             f"Time to 90% of the sweep heuristic's held-out return ({target:.3f}) over the "
             "seeds that got there; final held-out return and found rate "
             f"({ctx.eval_episodes} episodes per seed); the intervals are 95% t-intervals "
             "over the seeds (n given):", "",
             "| method | seeds | reached | time to 90% sweep (s) | held-out return | "
             "found rate | best training return | updates | env-steps | buffer bytes "
             "(paper layout) | peak RSS (MiB) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in table:
        mem = (f"{row['buffer_bytes']:,} ({row['paper_layout_bytes']:,})"
               if "buffer_bytes" in row else "-")
        rss = f"{row['peak_rss_bytes'] / 2**20:,.0f}" if "peak_rss_bytes" in row else "-"
        reached = ("-" if row["reached_90pct_sweep"] is None
                   else f"{row['reached_90pct_sweep']}/{row['repeats']}")
        lines.append(f"| {row['method']} | {row['repeats']} | {reached} | "
                     f"{fmt_seeds(row.get('time_to_90pct_sweep_s', []), 1)} | "
                     f"{fmt_seeds(row.get('heldout_return', []))} | "
                     f"{fmt_seeds(row.get('heldout_found_rate', []))} | "
                     f"{fmt_seeds(row['best_training_return'])} | {row['updates']:,.0f} | "
                     f"{row['env_steps']:,.0f} | {mem} | {rss} |")
    lines += ["", "Final policies and the heuristics on the held-out episodes (95% bootstrap "
              "intervals over the episodes; trained policies sample their actions, as in "
              "training):", "", *eval_table([*((n, v) for n, v in levels.items()), *evals])]
    return write_summary(ctx, "fig4", "Fig. 4: TAGRL vs OC-MAPPO", lines)


def rllib_peer(ctx: Context, budget_s: float) -> list[dict] | None:
    path = ctx.out / "fig4_rllib.jsonl"
    ctx.say(f"[fig4 peer] RLlib PPO for {budget_words(budget_s, ctx.budget_env_steps)} ...")
    argv = [sys.executable, "-m", "tagrl.reproduce.rllib_peer", "--config",
            ctx.config(), "--budget-s", str(budget_s), "--env-steps",
            str(ctx.budget_env_steps), "--out", str(path)]
    for kv in ctx.overrides():
        argv += ["--set", kv]
    proc = subprocess.run([*argv, "--sampling", "quick" if ctx.quick else "fastest"],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        ctx.say(f"[fig4 peer] RLlib failed: {(proc.stderr.strip().splitlines() or ['?'])[-1]}")
        return None
    points = [json.loads(x) for x in path.read_text().splitlines()]
    write_csv(ctx.out / "fig4_rllib_curve.csv", [{"method": "RLlib PPO", **p} for p in points])
    rets = [p["return"] for p in points if p["return"] is not None]
    ctx.say(f"[fig4 peer] RLlib PPO: {points[-1]['env_steps']:,} env-steps, best return "
            f"{max(rets) if rets else float('nan'):.3f}")
    return points


# ----------------------------------------------------------------------- Fig. 5
FIG5 = (Scale(30, 5, {"num_envs": (16, 32, 64, 128, 256)}),
        Scale(300, 30, {"num_envs": (16, 32, 64, 128, 256)}),
        Scale(3, 1, {"num_envs": (8, 16)}))


def fig5(ctx: Context) -> Path:
    """TAGRL with E in 16 .. 256 (the controls do not apply: one method, E varies)."""
    scale = ctx.scale(*FIG5)
    runs = [run for e in scale.grid["num_envs"]
            for run in ctx.runs(scale, (("E", e),), (f"tagrl.num_envs={e}",),
                                only=(TAGRL,))]
    results = run_all(ctx, "fig5", runs)
    series, heldout = {}, {}
    lines = [scaled_note(ctx, "fig5", scale, FIG5[1], (TAGRL,)), "", "![fig5](fig5.png)", "",
             "Held-out curves (kept checkpoints on the hidden-target episodes) against wall "
             "time, updates and env-steps; 95% t-intervals over the seeds:", "",
             "| E | held-out return | found rate | best training return | updates | "
             "env-steps |", "|---|---|---|---|---|---|"]
    for e in scale.grid["num_envs"]:
        mine = [r for r in results if dict(r["run"].cell)["E"] == e and r["status"] == "ok"]
        series[f"TAGRL (E = {e})"] = [columns(r["curve"]) for r in mine]
        heldout[f"TAGRL (E = {e})"] = heldout_series(mine)
        lines.append(f"| {e} | {fmt_seeds([score(r) for r in mine])} | "
                     f"{fmt_seeds([score(r, 'found_rate') for r in mine])} | "
                     f"{fmt_seeds([best(r) for r in mine])} | "
                     f"{np.mean([r['summary']['updates'] for r in mine]):,.0f} | "
                     f"{np.mean([r['summary']['env_steps'] for r in mine]):,.0f} |")
    panels = [("wall_s", "wall-clock (s)"), ("update", "updates"),
              ("env_steps", "env-steps (warm-up counted)")]
    plots.learning_curves(ctx.out / "fig5.png", panels, heldout, {},
                          "Fig. 5: TAGRL with different numbers of envs, held-out",
                          y_label="held-out return")
    plots.learning_curves(ctx.out / "fig5_training.png", panels, series, {},
                          "Fig. 5, training return")
    return write_summary(ctx, "fig5", "Fig. 5: number of environments", lines)


# ----------------------------------------------------------------------- Fig. 6
FIG6 = (Scale(20, 5, {"t_max": (50, 100, 200, 500), "num_envs": (32, 128, 512)}),
        Scale(300, 30, {"t_max": (50, 100, 200, 500), "num_envs": (32, 64, 128, 256, 512)}),
        Scale(3, 1, {"t_max": (20,), "num_envs": (8,)}))


def cell_rows(results: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per run of a grid experiment: its cell, status, held-out score and memory."""
    return [{"method": r["run"].method, "seed": r["run"].seed, **dict(r["run"].cell),
             "status": r["status"], "oom": r.get("oom"), "score": score(r),
             "best_return": best(r), "memory_bytes": r.get("memory_bytes"),
             "memory_rule": r.get("memory_rule"),
             "found_rate": score(r, "found_rate"), "planned_bytes": r["planned_bytes"],
             "env_steps": r["summary"]["env_steps"] if r["status"] == "ok" else None,
             "peak_rss_bytes": r["summary"]["peak_rss_bytes"] if r["status"] == "ok" else None}
            for r in results]


def fig6(ctx: Context) -> Path:
    """Held-out return within a budget over t_max x E, every method, with the memory wall."""
    scale = ctx.scale(*FIG6)
    runs = [run for t in scale.grid["t_max"] for e in scale.grid["num_envs"]
            for run in ctx.runs(scale, (("t_max", t), ("E", e)),
                                (f"env.max_steps={t}", f"tagrl.num_envs={e}"))]
    results = run_all(ctx, "fig6", runs)
    rows = cell_rows(results)
    write_csv(ctx.out / "fig6_cells.csv", rows)
    plots.score_grid(ctx.out / "fig6.png", rows, "E", "E (envs)",
                     f"Fig. 6: held-out return of the final policy after {scale.budget_s:g} s",
                     "t_max", "t_max", log_x=True)
    names = list(dict.fromkeys(r["method"] for r in rows))
    lines = [scaled_note(ctx, "fig6", scale, FIG6[1]), "", "![fig6](fig6.png)", "",
             "Held-out return of each run's final policy (95% t-intervals over the seeds), "
             "planned learner memory per method:", "",
             "| t_max | E | " + " | ".join(names) + " | planned MiB (" + " / ".join(names)
             + ") |", "|---|---|" + "---|" * (len(names) + 1)]
    for t in scale.grid["t_max"]:
        for e in scale.grid["num_envs"]:
            cell = {m: [r for r in rows if (r["t_max"], r["E"], r["method"]) == (t, e, m)]
                    for m in names}

            def show(rs):
                oom = [r["oom"] for r in rs if r["status"] == "out_of_memory"]
                if oom:
                    return f"out of memory ({', '.join(sorted(set(oom)))})"
                return fmt_seeds([r["score"] for r in rs])

            lines.append(f"| {t} | {e} | " + " | ".join(show(cell[m]) for m in names) + " | "
                         + " / ".join(f"{cell[m][0]['planned_bytes'] / 2**20:,.1f}"
                                      for m in names) + " |")
    lines += ["", memory_wall(ctx)]
    return write_summary(ctx, "fig6", "Fig. 6: t_max x E within a budget", lines)


def memory_wall(ctx: Context) -> str:
    """The paper's grid planned (`planned_memory`: process, buffer, update chunk) with tagrl's
    buffer layout and with the paper's (a TPM per agent and one for the critic, float32),
    against this machine's memory."""
    limit = ctx.memory_limit / 2**30
    lines = [f"Planned learner memory on the paper's grid, against the {limit:.1f} GiB"
             " available here (tagrl layout / the paper's layout; OOM: over the limit):", "",
             "| t_max | E | TAGRL (G = 5) | OC-MAPPO (G = 1) |", "|---|---|---|---|"]
    for t in FIG6[1].grid["t_max"]:
        for e in FIG6[1].grid["num_envs"]:
            cells = []
            for method in (TAGRL, OC_MAPPO):
                cfg = load_config(ctx.config(method), [f"env.max_steps={t}",
                                                       f"tagrl.num_envs={e}"])
                plan = planned_memory(cfg)
                ours = plan["total_bytes"]  # the same process with the paper's buffer:
                theirs = ours - plan["buffer_bytes"] + paper_layout_bytes(
                    cfg.env, e, Schedule.of(cfg).steps)
                flag = lambda b: " OOM" if b > ctx.memory_limit else ""  # noqa: E731
                cells.append(f"{ours / 2**30:.2f}{flag(ours)} / {theirs / 2**30:.2f}"
                             f"{flag(theirs)} GiB")
            lines.append(f"| {t} | {e} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------- Fig. 7
FIG7 = (Scale(30, 5, {"num_uavs": (2, 3, 5)}), Scale(300, 30, {"num_uavs": (2, 3, 5)}),
        Scale(3, 1, {"num_uavs": (3,)}))


def fig7(ctx: Context) -> Path:
    """2, 3 and 5 UAVs, every method, the random baseline of each N as a level."""
    scale = ctx.scale(*FIG7)
    runs = [run for n in scale.grid["num_uavs"]
            for run in ctx.runs(scale, (("N", n),), (f"env.num_uavs={n}",))]
    results = run_all(ctx, "fig7", runs)
    rows = cell_rows(results)
    write_csv(ctx.out / "fig7_cells.csv", rows)
    levels = {n: baselines(ctx, load_config(ctx.config(), list(ctx.overrides(f"env.num_uavs={n}"))))
              for n in scale.grid["num_uavs"]}
    write_csv(ctx.out / "fig7_baselines.csv", [
        {"policy": name, "N": n, **{k: json.dumps(v) for k, v in e.items() if k != "policy"}}
        for n, got in levels.items() for name, e in got.items()])
    plots.score_grid(ctx.out / "fig7.png", rows, "N", "UAVs",
                     f"Fig. 7: held-out return after {scale.budget_s:g} s by number of UAVs")
    names = list(dict.fromkeys(r["method"] for r in rows))
    lines = [scaled_note(ctx, "fig7", scale, FIG7[1]), "", "![fig7](fig7.png)", "",
             "Held-out return of each run's final policy (95% t-intervals over the seeds) "
             "and the heuristics' on the same episodes:", "",
             "| UAVs | " + " | ".join(names) + " | random | sweep | greedy |",
             "|---|" + "---|" * (len(names) + 3)]
    for n in scale.grid["num_uavs"]:
        got = [fmt_seeds([r["score"] for r in rows if (r["N"], r["method"]) == (n, m)])
               for m in names]
        heur = [f"{levels[n][b]['return'][0]:.3f}" for b in BASELINE_NAMES]
        lines.append(f"| {n} | " + " | ".join(got + heur) + " |")
    return write_summary(ctx, "fig7", "Fig. 7: number of UAVs", lines)


# ----------------------------------------------------------------------- Figs. 8-10
TRAJECTORY = (Scale(120, 1), Scale(1800, 1), Scale(3, 1))  # one policy drawn: no seeds


def trajectory(ctx: Context, checkpoint: str | None = None) -> Path:
    """A trained continuous-action policy's UAV paths and the TPM at several times."""
    from tagrl.baselines import decode_poses
    from tagrl.env import SearchVecEnv
    from tagrl.rl.checkpoint import load_verified, restore_model
    from tagrl.rl.rollout import ModelPolicy

    scale = ctx.scale(*TRAJECTORY)
    mine = None  # the policy's held-out evaluation, if trained here (run_all made it)
    if checkpoint is None:
        run = ctx.runs(scale, (("continuous", 1),), ("env.action_mode=continuous",),
                       only=(TAGRL,))[0]
        result = run_all(ctx, "trajectory", [run])[0]
        checkpoint, mine = str(result["out_dir"] / "checkpoint.pt"), result["eval"]
    config, state = load_verified(checkpoint)
    cfg = config_from_dict(config.to_dict(), ["env.true_target=false"])
    env = SearchVecEnv(cfg.env, num_envs=1, seed=cfg.env.seed)
    policy = ModelPolicy(restore_model(cfg, state), seed=0, greedy=True)
    obs = env.reset()
    tpm, pos, heading = [obs.tpm[0].copy()], [], []

    def pose(o) -> None:
        p, h, _ = decode_poses(o, cfg.env)
        pos.append(p[0])
        heading.append(h[0])

    pose(obs)
    done, ret = False, 0.0
    while not done:
        obs, reward, terminated, info = env.step(policy.act(obs))
        done = bool(terminated[0])
        ret += float(reward[0])
        last = info.final_obs if done else obs  # the env resets itself after the last step
        tpm.append(last.tpm[0].copy())
        pose(last)
    steps = len(tpm) - 1
    snaps = sorted({0, steps // 4, steps // 2, steps})
    plots.trajectory(ctx.out / "trajectory.png", ctx.out / "trajectory.gif",
                     np.asarray(tpm), np.asarray(pos), np.asarray(heading), snaps,
                     f"Figs. 8-10: one greedy episode, return {ret:.3f}")
    write_csv(ctx.out / "trajectory.csv", [
        {"t": t, "uav": u, "x": float(pos[t][u][0]), "y": float(pos[t][u][1]),
         "heading": float(heading[t][u])} for t in range(steps + 1) for u in range(len(pos[0]))])
    mine = mine or evaluate_with_intervals(config, "model", ctx.eval_episodes, state)
    levels = baselines(ctx, config)  # on the checkpoint's own scenario
    write_csv(ctx.out / "trajectory_baselines.csv", [
        {"policy": n, **{k: json.dumps(v) for k, v in e.items() if k != "policy"}}
        for n, e in {**levels, "TAGRL (continuous)": mine}.items()])
    lines = [scaled_note(ctx, "trajectory", scale, TRAJECTORY[1], (TAGRL,)), "",
             f"Checkpoint: `{checkpoint}`; continuous actions; episode return {ret:.3f} "
             f"(found probability {1 - np.exp(-ret):.3f}).", "",
             "![trajectory](trajectory.png)", "", "Animated: `trajectory.gif`.", "",
             "The policy and the heuristics in continuous mode on the held-out "
             "hidden-target episodes (95% bootstrap intervals over the episodes):", "",
             *eval_table([("TAGRL (continuous)", mine), *levels.items()])]
    return write_summary(ctx, "trajectory", "Figs. 8-10: learned trajectories", lines)


EXPERIMENTS: dict[str, Callable[..., Path]] = {
    "fig4": fig4, "fig5": fig5, "fig6": fig6, "fig7": fig7, "trajectory": trajectory,
}
