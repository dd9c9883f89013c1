"""Aggregating an experiment's finished runs into rows: curve columns for the plots, one row per
run of a grid, one row per method of Fig. 4, the paper grid's planned memory. Plain data in,
plain rows out; writing them (CSV, markdown, PNG) is `render`'s and `plots`' job."""

from __future__ import annotations

from typing import Any

import numpy as np

from tagrl.config import load_config
from tagrl.reproduce.runs import Finished
from tagrl.resources import planned_memory
from tagrl.rl.buffer import paper_layout_bytes
from tagrl.rl.schedule import Schedule
from tagrl.results.stats import time_to_reach


def columns(points: list[dict[str, Any]]) -> dict[str, list]:
    """A curve's columns, as `plots.learning_curves` takes them."""
    return {"wall_s": [p["wall_s"] for p in points],
            "env_steps": [p["env_steps"] for p in points],
            "update": [p.get("update", i) for i, p in enumerate(points, 1)],  # RLlib: iterations
            "return": [p["return"] for p in points]}


def heldout_series(done: list[Finished]) -> list[dict[str, list]]:
    """Each run's held-out curve (its kept checkpoints' scores), as `learning_curves` takes."""
    return [columns(r.result.heldout) for r in done if r.result.heldout]


def training_series(done: list[Finished]) -> list[dict[str, list]]:
    return [columns(r.result.curve) for r in done]


def ok_runs(done: list[Finished], **cell: Any) -> list[Finished]:
    """The runs that trained, of the cell whose coordinates are `cell` (method= included)."""
    return [r for r in done if r.ok and all(
        (r.run.method if k == "method" else dict(r.run.cell)[k]) == v for k, v in cell.items())]


def methods(done: list[Finished]) -> list[str]:
    """The methods of `done`, in the order they ran."""
    return list(dict.fromkeys(r.run.method for r in done))


def cell_rows(done: list[Finished]) -> list[dict[str, Any]]:
    """One row per run of a grid experiment: its cell, status, held-out score and memory."""
    rows = []
    for r in done:
        res, s = r.result, r.result.summary
        rows.append({"method": r.run.method, "seed": r.run.seed, **dict(r.run.cell),
                     "status": res.status, "oom": res.oom, "score": r.score(),
                     "best_return": r.best, "memory_bytes": res.memory_bytes,
                     "memory_rule": res.memory_rule, "found_rate": r.score("found_rate"),
                     "planned_bytes": res.planned_bytes,
                     "env_steps": s.env_steps if s else None,
                     "peak_rss_bytes": s.peak_rss_bytes if s else None})
    return rows


def method_row(method: str, mine: list[Finished], target: float) -> dict[str, Any]:
    """Fig. 4's row of one method: seeds reaching `target` held-out and when, final held-out
    scores, best training returns, mean work and memory."""
    reach = [time_to_reach(c["wall_s"], c["return"], target) for c in heldout_series(mine)]
    summaries = [r.result.summary for r in mine]
    return {
        "method": method, "repeats": len(mine),
        "reached_90pct_sweep": sum(t is not None for t in reach),
        "time_to_90pct_sweep_s": [t for t in reach if t is not None],
        "heldout_return": [r.score() for r in mine],
        "heldout_found_rate": [r.score("found_rate") for r in mine],
        "best_training_return": [s.best_return for s in summaries],
        "updates": float(np.mean([s.updates for s in summaries])),
        "env_steps": float(np.mean([s.env_steps for s in summaries])),
        "buffer_bytes": summaries[0].buffer_bytes,
        "paper_layout_bytes": summaries[0].paper_layout_bytes,
        "peak_rss_bytes": float(np.mean([s.peak_rss_bytes for s in summaries])),
    }


def peer_row(points: list[dict[str, Any]]) -> dict[str, Any]:
    """Fig. 4's row of the RLlib peer (one run; its curve's points)."""
    rets = [p["return"] for p in points if p["return"] is not None]
    return {"method": "RLlib PPO", "repeats": 1, "reached_90pct_sweep": None,
            "best_training_return": [max(rets)] if rets else [],
            "updates": float(len(points)),
            "env_steps": float(points[-1]["env_steps"]) if points else 0.0}


def planned_wall(config_of: dict[str, str], t_max: tuple, num_envs: tuple
                 ) -> list[dict[str, Any]]:
    """Fig. 6's grid (the paper's t_max values, our E values) planned (`planned_memory`:
    process, buffer, update chunk) per method (`config_of`: its config file), with tagrl's
    buffer layout and with a per-agent one (a TPM per agent and one for the critic, float32:
    our reading of the paper's observations)."""
    rows = []
    for t in t_max:
        for e in num_envs:
            for method, path in config_of.items():
                cfg = load_config(path, [f"env.max_steps={t}", f"tagrl.num_envs={e}"])
                plan = planned_memory(cfg)
                ours = plan["total_bytes"]  # the same process with the paper's buffer:
                theirs = ours - plan["buffer_bytes"] + paper_layout_bytes(
                    cfg.env, e, Schedule.of(cfg).steps)
                rows.append({"t_max": t, "E": e, "method": method, "tagrl_bytes": ours,
                             "paper_layout_bytes": theirs})
    return rows

