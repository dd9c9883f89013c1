"""The paper's experiments (Figs. 4-10) as `tagrl reproduce EXPERIMENT`: each writes CSV (every
curve point of every run), PNG figures and a markdown summary into its output directory.

Defaults are scaled to finish in minutes on 2 CPU cores (shorter budgets, fewer repeats and
grid points; the summary says what was scaled); `--paper` gives the paper's settings. TAGRL is
configs/paper.yaml (Table 3, G = 5), OC-MAPPO configs/oc_mappo.yaml (the same, G = 1); each run
is a `tagrl train` process with a fixed, recorded seed.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.config import config_from_dict, load_config
from tagrl.reproduce import plots
from tagrl.evaluate import evaluate_with_intervals
from tagrl.reproduce.runs import Run, Say, curve_rows, evaluate_run, fmt_ci, train
from tagrl.stats import bootstrap_ci, time_to_reach
from tagrl.resources import planned_memory
from tagrl.rl.buffer import paper_layout_bytes
from tagrl.rl.schedule import Schedule

METHODS = {"TAGRL": "paper.yaml", "OC-MAPPO": "oc_mappo.yaml"}
BASELINE_NAMES = ("random", "sweep", "greedy")
# --quick: a tiny scenario, for the tests (same code path, seconds per run)
QUICK = ("env.height=16", "env.width=16", "env.max_steps=20", "tagrl.num_envs=16",
         "ppo.hidden=32", "ppo.conv_channels=[4]", "ppo.num_minibatches=2",
         "train.torch_threads=1", "train.checkpoint_every=1000")


@dataclass(frozen=True)
class Scale:
    """One experiment's settings at one scale."""

    budget_s: float
    repeats: int
    grid: dict[str, tuple] = dataclasses.field(default_factory=dict)


@dataclass
class Context:
    out: Path
    configs: Path
    say: Say
    memory_limit: int
    eval_episodes: int
    quick: bool
    paper: bool
    train_command: tuple[str, ...]  # `tagrl train` as a command line (the CLI's own)
    budget_s: float | None = None  # --budget-s, else the scale's
    repeats: int | None = None  # --repeats, else the scale's
    sets: tuple[str, ...] = ()  # --set overrides for every run, after the experiment's

    def scale(self, default: Scale, paper: Scale, quick: Scale) -> Scale:
        base = quick if self.quick else paper if self.paper else default
        return dataclasses.replace(base, budget_s=self.budget_s or base.budget_s,
                                   repeats=self.repeats or base.repeats)

    def config(self, method: str) -> str:
        return str(self.configs / METHODS[method])

    def overrides(self, *extra: str) -> tuple[str, ...]:
        return (*(QUICK if self.quick else ()), *extra, *self.sets)


# ----------------------------------------------------------------------- shared steps
def run_all(ctx: Context, name: str, runs: list[Run]) -> list[dict[str, Any]]:
    """Train every run, then evaluate each trained policy with the hidden target; writes
    <name>_curves.csv and <name>_eval.csv."""
    results = []
    for i, run in enumerate(runs, 1):
        results.append(train(run, ctx.out, ctx.memory_limit, ctx.say, f"[{name} {i}/{len(runs)}]",
                             ctx.train_command))
    write_csv(ctx.out / f"{name}_curves.csv", [row for r in results for row in curve_rows(r, name)])
    ctx.say(f"[{name}] evaluating {sum(r['status'] == 'ok' for r in results)} trained policies "
            f"on {ctx.eval_episodes} hidden-target episodes each")
    for r in results:
        r["eval"] = evaluate_run(r, ctx.eval_episodes)
    write_csv(ctx.out / f"{name}_eval.csv", [
        {"method": r["run"].method, "seed": r["run"].seed, **dict(r["run"].cell),
         **{k: json.dumps(v) for k, v in r["eval"].items() if k != "policy"}}
        for r in results if r["eval"] is not None])
    return results


def found(results: list[dict[str, Any]]) -> str:
    """The hidden-target found rate of runs: one run's with its interval, else the mean over
    the runs with a bootstrap interval over them."""
    evals = [r["eval"] for r in results if r.get("eval")]
    if len(evals) == 1:
        return fmt_ci(evals[0]["found_rate"])
    return fmt_ci(bootstrap_ci([e["found_rate"][0] for e in evals]))


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def columns(points: list[dict[str, Any]]) -> tuple[list, list, list]:
    """A curve's (wall_s, env_steps, return) columns, as `plots.learning_curves` takes them."""
    return ([p["wall_s"] for p in points], [p["env_steps"] for p in points],
            [p["return"] for p in points])


def best(result: dict[str, Any]) -> float | None:
    return result["summary"]["best_return"] if result["status"] == "ok" else None


def baselines(ctx: Context, config_path: str, overrides: tuple[str, ...]) -> dict[str, dict]:
    cfg = load_config(config_path, list(overrides))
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


def scaled_note(ctx: Context, scale: Scale, paper: Scale) -> str:
    if ctx.paper:
        return "Settings: the paper's."
    changes = [f"budget {scale.budget_s:g} s per run (paper {paper.budget_s:g} s)",
               f"{scale.repeats} repeat(s) (paper {paper.repeats})"]
    for key, values in scale.grid.items():
        if tuple(values) != tuple(paper.grid.get(key, values)):
            changes.append(f"{key} {list(values)} (paper {list(paper.grid[key])})")
    if ctx.quick:
        changes.append("a tiny scenario (--quick: " + ", ".join(QUICK) + ")")
    return "Scaled down to run on this machine: " + "; ".join(changes) + "."


def write_summary(ctx: Context, name: str, title: str, lines: list[str]) -> Path:
    path = ctx.out / f"{name}.md"
    path.write_text(f"# {title}\n\n" + "\n".join(lines) + "\n")
    return path


# ----------------------------------------------------------------------- Fig. 4
FIG4 = (Scale(120, 5), Scale(300, 30), Scale(3, 1))


def fig4(ctx: Context) -> Path:
    """TAGRL vs OC-MAPPO (E = 256), RLlib PPO beside them, the heuristics as levels."""
    scale = ctx.scale(*FIG4)
    runs = [Run(m, ctx.config(m), ctx.overrides(), seed, scale.budget_s)
            for seed in range(scale.repeats) for m in METHODS]
    levels = baselines(ctx, ctx.config("TAGRL"), ctx.overrides())
    envs = load_config(ctx.config("TAGRL"), list(ctx.overrides())).tagrl.num_envs
    results = run_all(ctx, "fig4", runs)
    peer = rllib_peer(ctx, scale.budget_s)
    target = 0.9 * levels["sweep"]["return"][0]
    series: dict[str, list] = {}
    table, evals = [], []
    for method in METHODS:
        mine = [r for r in results if r["run"].method == method]
        series[method] = [columns(r["curve"]) for r in mine]
        reach = [time_to_reach(w, y, target) for w, _, y in series[method]]
        reached = [t for t in reach if t is not None]
        summaries = [r["summary"] for r in mine]
        evaluation = [r["eval"] for r in mine]
        evals += [(f"{method} seed {r['run'].seed}", e) for r, e in zip(mine, evaluation,
                                                                          strict=True)]
        table.append({
            "method": method, "repeats": len(mine), "reached_90pct_sweep": len(reached),
            "time_to_90pct_sweep_s": bootstrap_ci(reached),
            "best_return": bootstrap_ci([s["best_return"] for s in summaries]),
            "final_return": bootstrap_ci([s["final_return"] for s in summaries]),
            "env_steps": float(np.mean([s["env_steps"] for s in summaries])),
            "buffer_bytes": summaries[0]["buffer_bytes"],
            "paper_layout_bytes": summaries[0]["paper_layout_bytes"],
            "peak_rss_bytes": float(np.mean([s["peak_rss_bytes"] for s in summaries])),
            "found_rate": bootstrap_ci([e["found_rate"][0] for e in evaluation]),
        })
    if peer is not None:
        series["RLlib PPO"] = [columns(peer)]
        got = time_to_reach(series["RLlib PPO"][0][0], series["RLlib PPO"][0][2], target)
        rets = [p["return"] for p in peer if p["return"] is not None]
        table.append({"method": "RLlib PPO", "repeats": 1,
                      "reached_90pct_sweep": int(got is not None),
                      "time_to_90pct_sweep_s": bootstrap_ci([got] if got is not None else []),
                      "best_return": bootstrap_ci([max(rets)] if rets else []),
                      "final_return": bootstrap_ci(rets[-1:]),
                      "env_steps": float(peer[-1]["env_steps"]) if peer else 0.0})
    write_csv(ctx.out / "fig4_table.csv", [{k: (json.dumps(v) if isinstance(v, tuple) else v)
                                            for k, v in row.items()} for row in table])
    write_csv(ctx.out / "fig4_baselines.csv", [
        {"policy": n, **{k: json.dumps(v) for k, v in e.items() if k != "policy"}}
        for n, e in levels.items()])
    plots.learning_curves(ctx.out / "fig4.png", [("wall_s", "wall-clock (s)"),
                                                 ("env_steps", "env-steps")],
                          series, {k: v["return"][0] for k, v in levels.items()},
                          f"Fig. 4: TAGRL vs OC-MAPPO (E = {envs})")
    lines = [scaled_note(ctx, scale, FIG4[1]), "", "![fig4](fig4.png)", "",
             f"Time to 90% of the sweep heuristic's return ({target:.3f}), mean over the "
             "repeats that got there with a 95% bootstrap interval; memory per run:", "",
             "| method | reached | time to 90% sweep (s) | best return | final return | "
             "env-steps | buffer bytes (paper layout) | peak RSS (MiB) |",
             "|---|---|---|---|---|---|---|---|"]
    for row in table:
        mem = (f"{row['buffer_bytes']:,} ({row['paper_layout_bytes']:,})"
               if "buffer_bytes" in row else "-")
        rss = f"{row['peak_rss_bytes'] / 2**20:,.0f}" if "peak_rss_bytes" in row else "-"
        lines.append(f"| {row['method']} | {row['reached_90pct_sweep']}/{row['repeats']} | "
                     f"{fmt_ci(row['time_to_90pct_sweep_s'], 1)} | {fmt_ci(row['best_return'])} "
                     f"| {fmt_ci(row['final_return'])} | {row['env_steps']:,.0f} | {mem} | {rss} |")
    lines += ["", "Evaluation with the hidden true target (95% bootstrap intervals; trained "
              "policies sample their actions, as in training):", "",
              *eval_table([*((n, v) for n, v in levels.items()), *evals])]
    return write_summary(ctx, "fig4", "Fig. 4: TAGRL vs OC-MAPPO", lines)


def rllib_peer(ctx: Context, budget_s: float) -> list[dict] | None:
    path = ctx.out / "fig4_rllib.jsonl"
    ctx.say(f"[fig4 peer] RLlib PPO for {budget_s:g} s ...")
    argv = [sys.executable, "-m", "tagrl.reproduce.rllib_peer", "--config",
            ctx.config("TAGRL"), "--budget-s", str(budget_s), "--out", str(path)]
    for kv in ctx.overrides():
        argv += ["--set", kv]
    proc = subprocess.run([*argv, *(["--quick"] if ctx.quick else [])], capture_output=True,
                          text=True)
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
FIG5 = (Scale(30, 2, {"num_envs": (16, 32, 64, 128, 256)}),
        Scale(300, 5, {"num_envs": (16, 32, 64, 128, 256)}),
        Scale(3, 1, {"num_envs": (16,)}))


def fig5(ctx: Context) -> Path:
    """TAGRL with E in 16 .. 256."""
    scale = ctx.scale(*FIG5)
    runs = [Run("TAGRL", ctx.config("TAGRL"), ctx.overrides(f"tagrl.num_envs={e}"), seed,
                scale.budget_s, (("E", e),))
            for e in scale.grid["num_envs"] for seed in range(scale.repeats)]
    results = run_all(ctx, "fig5", runs)
    series = {}
    lines = [scaled_note(ctx, scale, FIG5[1]), "", "![fig5](fig5.png)", "",
             "| E | repeats | best return | final return | env-steps | found rate (hidden "
             "target) |", "|---|---|---|---|---|---|"]
    for e in scale.grid["num_envs"]:
        mine = [r for r in results if dict(r["run"].cell)["E"] == e]
        series[f"TAGRL (E = {e})"] = [columns(r["curve"]) for r in mine]
        lines.append(f"| {e} | {len(mine)} | {fmt_ci(bootstrap_ci([best(r) for r in mine]))} | "
                     f"{fmt_ci(bootstrap_ci([r['summary']['final_return'] for r in mine]))} | "
                     f"{np.mean([r['summary']['env_steps'] for r in mine]):,.0f} | "
                     f"{found(mine)} |")
    plots.learning_curves(ctx.out / "fig5.png", [("wall_s", "wall-clock (s)"),
                                                 ("env_steps", "env-steps")], series, {},
                          "Fig. 5: TAGRL with different numbers of envs")
    return write_summary(ctx, "fig5", "Fig. 5: number of environments", lines)


# ----------------------------------------------------------------------- Fig. 6
FIG6 = (Scale(20, 1, {"t_max": (50, 100, 200), "num_envs": (32, 128, 512)}),
        Scale(300, 1, {"t_max": (50, 100, 200, 500), "num_envs": (32, 64, 128, 256, 512)}),
        Scale(3, 1, {"t_max": (20,), "num_envs": (8,)}))


def fig6(ctx: Context) -> Path:
    """Best return within a budget over t_max x E, both methods, with the memory wall."""
    scale = ctx.scale(*FIG6)
    runs = [Run(m, ctx.config(m), ctx.overrides(f"env.max_steps={t}", f"tagrl.num_envs={e}"),
                seed, scale.budget_s, (("t_max", t), ("E", e)))
            for t in scale.grid["t_max"] for e in scale.grid["num_envs"] for m in METHODS
            for seed in range(scale.repeats)]
    results = run_all(ctx, "fig6", runs)
    rows = [{"method": r["run"].method, "seed": r["run"].seed, **dict(r["run"].cell),
             "status": r["status"], "best_return": best(r), "planned_bytes": r["planned_bytes"],
             "env_steps": r["summary"]["env_steps"] if r["status"] == "ok" else None,
             "peak_rss_bytes": r["summary"]["peak_rss_bytes"] if r["status"] == "ok" else None}
            for r in results]
    write_csv(ctx.out / "fig6_cells.csv", rows)
    plots.best_return_grid(ctx.out / "fig6.png", rows, "E", "E (envs)",
                           f"Fig. 6: best return within {scale.budget_s:g} s", "t_max", "t_max",
                           log_x=True)
    lines = [scaled_note(ctx, scale, FIG6[1]), "", "![fig6](fig6.png)", "",
             "| t_max | E | TAGRL best return | OC-MAPPO best return | TAGRL / OC-MAPPO found "
             "rate | TAGRL / OC-MAPPO planned MiB |", "|---|---|---|---|---|---|"]
    for t in scale.grid["t_max"]:
        for e in scale.grid["num_envs"]:
            cell = {m: [r for r in rows if (r["t_max"], r["E"], r["method"]) == (t, e, m)]
                    for m in METHODS}

            def show(rs):
                if any(r["status"] == "out_of_memory" for r in rs):
                    return "out of memory"
                return f"{np.mean([r['best_return'] for r in rs]):.3f}"

            runs_of = {m: [r for r in results if r["run"].method == m
                           and dict(r["run"].cell) == {"t_max": t, "E": e}] for m in METHODS}
            lines.append(f"| {t} | {e} | {show(cell['TAGRL'])} | {show(cell['OC-MAPPO'])} | "
                         f"{found(runs_of['TAGRL'])} / {found(runs_of['OC-MAPPO'])} | "
                         f"{cell['TAGRL'][0]['planned_bytes'] / 2**20:,.1f} / "
                         f"{cell['OC-MAPPO'][0]['planned_bytes'] / 2**20:,.1f} |")
    lines += ["", memory_wall(ctx)]
    return write_summary(ctx, "fig6", "Fig. 6: t_max x E within a budget", lines)


def memory_wall(ctx: Context) -> str:
    """The paper's grid planned in tagrl's buffer layout and in the paper's (a TPM per agent
    and one for the critic, float32), against this machine's memory."""
    limit = ctx.memory_limit / 2**30
    lines = [f"Planned learner memory on the paper's grid, against the {limit:.1f} GiB"
             " available here (tagrl layout / the paper's layout; OOM: over the limit):", "",
             "| t_max | E | TAGRL (G = 5) | OC-MAPPO (G = 1) |", "|---|---|---|---|"]
    for t in FIG6[1].grid["t_max"]:
        for e in FIG6[1].grid["num_envs"]:
            cells = []
            for method in METHODS:
                cfg = load_config(ctx.config(method), [f"env.max_steps={t}",
                                                       f"tagrl.num_envs={e}"])
                ours = planned_memory(cfg)["total_bytes"]
                theirs = paper_layout_bytes(cfg.env, e, Schedule.of(cfg).steps)
                flag = lambda b: " OOM" if b > ctx.memory_limit else ""  # noqa: E731
                cells.append(f"{ours / 2**30:.2f}{flag(ours)} / {theirs / 2**30:.2f}"
                             f"{flag(theirs)} GiB")
            lines.append(f"| {t} | {e} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------- Fig. 7
FIG7 = (Scale(30, 1, {"num_uavs": (2, 3, 5)}), Scale(300, 3, {"num_uavs": (2, 3, 5)}),
        Scale(3, 1, {"num_uavs": (3,)}))


def fig7(ctx: Context) -> Path:
    """2, 3 and 5 UAVs, both methods."""
    scale = ctx.scale(*FIG7)
    runs = [Run(m, ctx.config(m), ctx.overrides(f"env.num_uavs={n}"), seed, scale.budget_s,
                (("N", n),))
            for n in scale.grid["num_uavs"] for m in METHODS for seed in range(scale.repeats)]
    results = run_all(ctx, "fig7", runs)
    rows = [{"method": r["run"].method, "seed": r["run"].seed, "N": dict(r["run"].cell)["N"],
             "status": r["status"], "best_return": best(r), "planned_bytes": r["planned_bytes"],
             "final_return": r["summary"]["final_return"] if r["status"] == "ok" else None}
            for r in results]
    write_csv(ctx.out / "fig7_cells.csv", rows)
    plots.best_return_grid(ctx.out / "fig7.png", rows, "N", "UAVs",
                           f"Fig. 7: best return within {scale.budget_s:g} s by number of UAVs")
    lines = [scaled_note(ctx, scale, FIG7[1]), "", "![fig7](fig7.png)", "",
             "| UAVs | TAGRL best return | OC-MAPPO best return | TAGRL found rate | OC-MAPPO "
             "found rate |", "|---|---|---|---|---|"]
    for n in scale.grid["num_uavs"]:
        got = {m: [r["best_return"] for r in rows if (r["N"], r["method"]) == (n, m)]
               for m in METHODS}
        runs_of = {m: [r for r in results if r["run"].method == m
                       and dict(r["run"].cell)["N"] == n] for m in METHODS}
        lines.append(f"| {n} | {fmt_ci(bootstrap_ci(got['TAGRL']))} | "
                     f"{fmt_ci(bootstrap_ci(got['OC-MAPPO']))} | {found(runs_of['TAGRL'])} | "
                     f"{found(runs_of['OC-MAPPO'])} |")
    return write_summary(ctx, "fig7", "Fig. 7: number of UAVs", lines)


# ----------------------------------------------------------------------- Figs. 8-10
TRAJECTORY = (Scale(120, 1), Scale(1800, 1), Scale(3, 1))


def trajectory(ctx: Context, checkpoint: str | None = None) -> Path:
    """A trained continuous-action policy's UAV paths and the TPM at several times."""
    from tagrl.baselines import decode_poses
    from tagrl.env import SearchVecEnv
    from tagrl.rl.checkpoint import load_verified, restore_model
    from tagrl.rl.rollout import ModelPolicy

    scale = ctx.scale(*TRAJECTORY)
    if checkpoint is None:
        run = Run("TAGRL", ctx.config("TAGRL"), ctx.overrides("env.action_mode=continuous"), 0,
                  scale.budget_s, (("continuous", 1),))
        result = run_all(ctx, "trajectory", [run])[0]
        checkpoint = str(result["out_dir"] / "checkpoint.pt")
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
    lines = [scaled_note(ctx, scale, TRAJECTORY[1]), "", f"Checkpoint: `{checkpoint}`; "
             f"continuous actions; episode return {ret:.3f} (found probability "
             f"{1 - np.exp(-ret):.3f}).", "", "![trajectory](trajectory.png)", "",
             "Animated: `trajectory.gif`."]
    return write_summary(ctx, "trajectory", "Figs. 8-10: learned trajectories", lines)


EXPERIMENTS: dict[str, Callable[..., Path]] = {
    "fig4": fig4, "fig5": fig5, "fig6": fig6, "fig7": fig7, "trajectory": trajectory,
}
