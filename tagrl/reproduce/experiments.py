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

import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.config import Config, config_from_dict, load_config
from tagrl.evaluate import evaluate_with_intervals
from tagrl.reproduce import aggregate, dispatch, plots, render
from tagrl.reproduce.aggregate import columns, heldout_series, ok_runs, training_series
from tagrl.reproduce.context import Context, Scale
from tagrl.reproduce.methods import OC_MAPPO, TAGRL
from tagrl.reproduce.render import (estimate_row, eval_table, scaled_note, write_csv,
                                    write_summary)
from tagrl.reproduce.runs import ExperimentRun, Finished, Job, budget_words, curve_rows
from tagrl.results.stats import fmt_seeds

BASELINE_NAMES = ("random", "sweep", "greedy")
PANELS = [("wall_s", "wall-clock (s)"), ("update", "updates"),
          ("env_steps", "env-steps (warm-up counted)")]


# ----------------------------------------------------------------------- shared steps
def run_all(ctx: Context, name: str, runs: list[ExperimentRun]) -> list[Finished]:
    """Train every run (one after another, or as Ray tasks with --ray), each scored on the
    held-out episodes at its kept checkpoints and at the end; writes <name>_curves.csv,
    <name>_heldout.csv and <name>_eval.csv."""
    job = Job(name, str(ctx.out), ctx.memory_limit, ctx.heldout_episodes,
              ctx.eval_episodes, threads=max(1, math.floor(ctx.ray_cpus)) if ctx.ray_cpus else 0,
              memory_cap=ctx.memory_cap)
    done = dispatch.run_all(runs, job, ctx.ray_cpus)
    write_csv(ctx.out / f"{name}_curves.csv", [row for r in done for row in curve_rows(r, name)])
    write_csv(ctx.out / f"{name}_heldout.csv", [row for r in done for row in r.result.heldout])
    write_csv(ctx.out / f"{name}_eval.csv", [
        estimate_row(r.result.eval, method=r.run.method, seed=r.run.seed, **dict(r.run.cell))
        for r in done if r.result.eval])
    return done


def baselines(ctx: Context, cfg: Config) -> dict[str, dict]:
    """The heuristics on `cfg`'s scenario, on the held-out hidden-target episodes."""
    out = {}
    for name in BASELINE_NAMES:
        ctx.say(f"[baselines] {name}: {ctx.eval_episodes} episodes with the hidden target")
        out[name] = evaluate_with_intervals(cfg, name, ctx.eval_episodes)
    return out


# ----------------------------------------------------------------------- Fig. 4
FIG4 = (Scale(120, 5), Scale(300, 30), Scale(3, 1))


def fig4(ctx: Context) -> Path:
    """TAGRL vs OC-MAPPO and its matched controls (E = 256), RLlib PPO beside them, the
    heuristics as levels."""
    scale = ctx.scale(*FIG4)
    runs = ctx.runs(scale)
    cfg = load_config(ctx.config(), list(ctx.overrides()))
    levels = baselines(ctx, cfg)
    done = run_all(ctx, "fig4", runs)
    peer = rllib_peer(ctx, scale.budget_s)
    target = 0.9 * levels["sweep"]["return"][0]
    series: dict[str, list] = {}
    heldout: dict[str, list] = {}
    table, evals = [], []
    for method in aggregate.methods(done):
        mine = ok_runs(done, method=method)
        series[method] = training_series(mine)
        heldout[method] = heldout_series(mine)
        evals += [(f"{method} seed {r.run.seed}", r.result.eval) for r in mine]
        table.append(aggregate.method_row(method, mine, target))
    if peer is not None:
        series["RLlib PPO"] = [columns(peer)]
        table.append(aggregate.peer_row(peer))
    write_csv(ctx.out / "fig4_table.csv", [render.json_lists(row) for row in table])
    write_csv(ctx.out / "fig4_baselines.csv",
              [estimate_row(e, policy=n) for n, e in levels.items()])
    envs = cfg.tagrl.num_envs
    levels_r = {k: v["return"][0] for k, v in levels.items()}
    plots.learning_curves(ctx.out / "fig4.png", PANELS, heldout, levels_r,
                          f"Fig. 4: TAGRL vs OC-MAPPO and matched controls (E = {envs}), "
                          "held-out", y_label=f"held-out return ({ctx.heldout_episodes} "
                          "hidden-target episodes)")
    plots.learning_curves(ctx.out / "fig4_training.png", PANELS[::2], series, levels_r,
                          f"Fig. 4, training return (E = {envs})")
    lines = [scaled_note(ctx, "fig4", scale, FIG4[1]), "", "![fig4](fig4.png)", "",
             f"Held-out curves: every kept checkpoint (one per {ctx.every_env_steps:,} "
             f"env-steps) scored on {ctx.heldout_episodes} hidden-target episodes, the same "
             "for every method; bands are mean ± one standard deviation over the seeds. "
             "Training returns: `fig4_training.png`.", "",
             f"Time to 90% of the sweep heuristic's held-out return ({target:.3f}) over the "
             "seeds that got there; final held-out return and found rate "
             f"({ctx.eval_episodes} episodes per seed); the intervals are 95% t-intervals "
             "over the seeds (n given):", "", *render.method_table(table),
             "", "Final policies and the heuristics on the held-out episodes (95% bootstrap "
             "intervals over the episodes; trained policies sample their actions, as in "
             "training):", "", *eval_table([*((n, v) for n, v in levels.items()), *evals])]
    return write_summary(ctx, "fig4", "Fig. 4: TAGRL vs OC-MAPPO", lines)


def rllib_peer(ctx: Context, budget_s: float) -> list[dict[str, Any]] | None:
    """The RLlib PPO peer (`rllib_peer.py`) on the TAGRL config, in its own process; its
    curve's points, or None if it failed (said, and Fig. 4 goes on without it)."""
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
    done = run_all(ctx, "fig5", runs)
    series, heldout = {}, {}
    lines = [scaled_note(ctx, "fig5", scale, FIG5[1], (TAGRL,)), "", "![fig5](fig5.png)", "",
             "Held-out curves (kept checkpoints on the hidden-target episodes) against wall "
             "time, updates and env-steps; 95% t-intervals over the seeds:", "",
             "| E | held-out return | found rate | best training return | updates | "
             "env-steps |", "|---|---|---|---|---|---|"]
    for e in scale.grid["num_envs"]:
        mine = ok_runs(done, E=e)
        series[f"TAGRL (E = {e})"] = training_series(mine)
        heldout[f"TAGRL (E = {e})"] = heldout_series(mine)
        lines.append(f"| {e} | {fmt_seeds([r.score() for r in mine])} | "
                     f"{fmt_seeds([r.score('found_rate') for r in mine])} | "
                     f"{fmt_seeds([r.best for r in mine])} | "
                     f"{np.mean([r.result.summary.updates for r in mine]):,.0f} | "
                     f"{np.mean([r.result.summary.env_steps for r in mine]):,.0f} |")
    plots.learning_curves(ctx.out / "fig5.png", PANELS, heldout, {},
                          "Fig. 5: TAGRL with different numbers of envs, held-out",
                          y_label="held-out return")
    plots.learning_curves(ctx.out / "fig5_training.png", PANELS, series, {},
                          "Fig. 5, training return")
    return write_summary(ctx, "fig5", "Fig. 5: number of environments", lines)


# ----------------------------------------------------------------------- Fig. 6
FIG6 = (Scale(20, 5, {"t_max": (50, 100, 200, 500), "num_envs": (32, 128, 512)}),
        Scale(300, 30, {"t_max": (50, 100, 200, 500), "num_envs": (32, 64, 128, 256, 512)}),
        Scale(3, 1, {"t_max": (20,), "num_envs": (8,)}))


def fig6(ctx: Context) -> Path:
    """Held-out return within a budget over t_max x E, every method, with the memory wall."""
    scale = ctx.scale(*FIG6)
    t_max, num_envs = scale.grid["t_max"], scale.grid["num_envs"]
    runs = [run for t in t_max for e in num_envs
            for run in ctx.runs(scale, (("t_max", t), ("E", e)),
                                (f"env.max_steps={t}", f"tagrl.num_envs={e}"))]
    rows = aggregate.cell_rows(run_all(ctx, "fig6", runs))
    write_csv(ctx.out / "fig6_cells.csv", rows)
    plots.score_grid(ctx.out / "fig6.png", rows, "E", "E (envs)",
                     f"Fig. 6: held-out return of the final policy after {scale.budget_s:g} s",
                     "t_max", "t_max", log_x=True)
    wall = aggregate.planned_wall(
        {"TAGRL (G = 5)": ctx.config(TAGRL), "OC-MAPPO (G = 1)": ctx.config(OC_MAPPO)},
        FIG6[1].grid["t_max"], FIG6[1].grid["num_envs"])
    lines = [scaled_note(ctx, "fig6", scale, FIG6[1]), "", "![fig6](fig6.png)", "",
             "Held-out return of each run's final policy (95% t-intervals over the seeds), "
             "planned learner memory per method:", "",
             *render.grid_table(rows, t_max, num_envs), "",
             render.memory_wall(wall, ctx.memory_limit)]
    return write_summary(ctx, "fig6", "Fig. 6: t_max x E within a budget", lines)


# ----------------------------------------------------------------------- Fig. 7
FIG7 = (Scale(30, 5, {"num_uavs": (2, 3, 5)}), Scale(300, 30, {"num_uavs": (2, 3, 5)}),
        Scale(3, 1, {"num_uavs": (3,)}))


def fig7(ctx: Context) -> Path:
    """2, 3 and 5 UAVs, every method, the random baseline of each N as a level."""
    scale = ctx.scale(*FIG7)
    runs = [run for n in scale.grid["num_uavs"]
            for run in ctx.runs(scale, (("N", n),), (f"env.num_uavs={n}",))]
    rows = aggregate.cell_rows(run_all(ctx, "fig7", runs))
    write_csv(ctx.out / "fig7_cells.csv", rows)
    levels = {n: baselines(ctx, load_config(ctx.config(), list(ctx.overrides(f"env.num_uavs={n}"))))
              for n in scale.grid["num_uavs"]}
    write_csv(ctx.out / "fig7_baselines.csv", [
        estimate_row(e, policy=name, N=n) for n, got in levels.items() for name, e in got.items()])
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
    from tagrl.env import SearchVecEnv
    from tagrl.evaluate import fly
    from tagrl.rl.checkpoint import load_verified, restore_model
    from tagrl.rl.rollout import ModelPolicy

    scale = ctx.scale(*TRAJECTORY)
    mine = None  # the policy's held-out evaluation, if trained here (run_all made it)
    if checkpoint is None:
        run = ctx.runs(scale, (("continuous", 1),), ("env.action_mode=continuous",),
                       only=(TAGRL,))[0]
        trained = run_all(ctx, "trajectory", [run])[0]
        checkpoint, mine = str(trained.out_dir / "checkpoint.pt"), trained.result.eval
    config, state = load_verified(checkpoint)
    cfg = config_from_dict(config.to_dict(), ["env.true_target=false"])
    env = SearchVecEnv(cfg.env, num_envs=1, seed=cfg.env.seed)
    flight = fly(env, ModelPolicy(restore_model(cfg, state), seed=0, greedy=True))
    tpm, pos, heading = flight.tpm, flight.pos, flight.heading
    ret = float(flight.rewards.sum())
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
        estimate_row(e, policy=n) for n, e in {**levels, "TAGRL (continuous)": mine}.items()])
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
