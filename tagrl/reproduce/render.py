"""Rendering an experiment's rows: CSV files, markdown tables, the settings note (what this run
used against what the paper states) and the summary page with its computed claims."""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from tagrl.reproduce import claims
from tagrl.reproduce.context import QUICK, STATED, Context, Scale
from tagrl.reproduce.methods import Method
from tagrl.results.stats import fmt_ci, fmt_seeds


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """`rows` as CSV, every key any row has a column (in first-seen order)."""
    keys: list[str] = []
    for row in rows:
        keys += [k for k in row if k not in keys]
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def estimate_row(estimates: dict[str, Any], **first: Any) -> dict[str, Any]:
    """One evaluation (`evaluate_with_intervals`) as a CSV row, each estimate as JSON."""
    return {**first, **{k: json.dumps(v) for k, v in estimates.items() if k != "policy"}}


def json_lists(row: dict[str, Any]) -> dict[str, Any]:
    """A row with its list values as JSON (one CSV cell each)."""
    return {k: (json.dumps(v) if isinstance(v, list) else v) for k, v in row.items()}


def eval_table(evals: list[tuple[str, dict]]) -> list[str]:
    lines = ["| policy | episodes | found rate | time to find (steps) | return | 1 - exp(-R) "
             "| expected detections |", "|---|---|---|---|---|---|---|"]
    for name, e in evals:
        lines.append(f"| {name} | {e['episodes']} | {fmt_ci(e['found_rate'])} | "
                     f"{fmt_ci(e['time_to_find'], 1)} | {fmt_ci(e['return'])} | "
                     f"{fmt_ci(e['one_minus_exp_minus_r'])} | "
                     f"{fmt_ci(e['expected_detections'])} |")
    return lines


def method_table(rows: list[dict[str, Any]]) -> list[str]:
    """Fig. 4's table, a row per method (`aggregate.method_row` / `peer_row`)."""
    lines = ["| method | seeds | reached | time to 90% sweep (s) | held-out return | "
             "found rate | best training return | updates | env-steps | buffer bytes "
             "(paper layout) | peak RSS (MiB) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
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
    return lines


def grid_table(rows: list[dict[str, Any]], t_max: tuple, num_envs: tuple) -> list[str]:
    """Fig. 6's table: per (t_max, E) cell each method's held-out score over the seeds (or
    why it ran out of memory) and its planned memory (`aggregate.cell_rows`)."""
    names = list(dict.fromkeys(r["method"] for r in rows))
    lines = ["| t_max | E | " + " | ".join(names) + " | planned MiB (" + " / ".join(names)
             + ") |", "|---|---|" + "---|" * (len(names) + 1)]

    def show(rs: list[dict[str, Any]]) -> str:
        oom = [r["oom"] for r in rs if r["status"] == "out_of_memory"]
        if oom:
            return f"out of memory ({', '.join(sorted(set(oom)))})"
        return fmt_seeds([r["score"] for r in rs])

    for t in t_max:
        for e in num_envs:
            cell = {m: [r for r in rows if (r["t_max"], r["E"], r["method"]) == (t, e, m)]
                    for m in names}
            lines.append(f"| {t} | {e} | " + " | ".join(show(cell[m]) for m in names) + " | "
                         + " / ".join(f"{cell[m][0]['planned_bytes'] / 2**20:,.1f}"
                                      for m in names) + " |")
    return lines


def memory_wall(rows: list[dict[str, Any]], limit: int) -> str:
    """The planned memory of Fig. 6's grid (`aggregate.planned_wall`) against `limit`."""
    names = list(dict.fromkeys(r["method"] for r in rows))
    lines = [f"Planned learner memory on Fig. 6's grid (the paper's t_max values, our E "
             f"values), against the {limit / 2**30:.1f} GiB available here (tagrl layout / a "
             "per-agent layout, our reading of the paper's; OOM: over the limit):", "",
             "| t_max | E | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]

    def gib(b: int) -> str:
        return f"{b / 2**30:.2f}" + (" OOM" if b > limit else "")

    cells = dict.fromkeys((r["t_max"], r["E"]) for r in rows)
    for t, e in cells:
        mine = {r["method"]: r for r in rows if (r["t_max"], r["E"]) == (t, e)}
        lines.append(f"| {t} | {e} | " + " | ".join(
            f"{gib(mine[m]['tagrl_bytes'])} / {gib(mine[m]['paper_layout_bytes'])} GiB"
            for m in names) + " |")
    return "\n".join(lines)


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
