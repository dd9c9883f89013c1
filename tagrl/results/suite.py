"""A suite's statistics and tables: the rows `tagrl eval --suite` prints (one per policy, the
model's paired comparisons and strata), their CSV and markdown, and every episode as CSV so
that anyone can pair them again (`tagrl.results.compare`, `tagrl.results.headline`)."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.env.scenarios import SCENARIO_FIELDS
from tagrl.results.stats import bootstrap_ci, fmt_ci, paired_difference, t_ci
from tagrl.results.verdicts import EQUIVALENCE, equivalent, paired_verdict, verdict_words

SUITE_KEYS = {"mean_return": "return", "expected_detections": "expected_detections",
              "found_rate": "found_rate", "mean_time_to_find": "time_to_find"}


def episode_intervals(name: str, ep: dict[str, np.ndarray]) -> dict[str, Any]:
    """`evaluate_with_intervals` of episodes already run."""
    found = ep["found"]
    return {
        "policy": name, "episodes": len(found),
        "found_rate": bootstrap_ci(found.astype(float)),
        "time_to_find": bootstrap_ci(ep["time_to_find"][found]),
        "return": bootstrap_ci(ep["return"]),
        "one_minus_exp_minus_r": bootstrap_ci(1.0 - np.exp(-ep["return"])),
        "expected_detections": bootstrap_ci(ep["expected_detections"]),
    }


def suite_rows(scored: dict[tuple[str, bool], list[tuple[dict[str, np.ndarray], float]]],
               episodes: int, against: Sequence[str],
               baselines: dict[str, dict[str, np.ndarray]], by: Sequence[str] = ()
               ) -> list[dict[str, Any]]:
    """A suite's table (`tagrl.evaluate.evaluate_suite`): one row per (policy, mode actions)
    of `scored` (its runs' episodes and seconds per decision, one run per training seed). Each
    of SUITE_KEYS is (estimate, low, high): for several seeds the mean over them with its 95%
    t-interval, else the 95% bootstrap interval over the episodes; a model's row also holds
    `paired` (against each of `against`, whose episodes `baselines` holds) and with `by` its
    `strata`."""
    rows = []
    for (name, greedy), results in scored.items():
        many = len(results) > 1
        row: dict[str, Any] = {
            "policy": name, "actions": ("mode" if greedy else "sampled") if name == "model"
            else "-", "seeds": len(results), "episodes": episodes,
            "interval": (f"t over {len(results)} seeds" if many
                         else "bootstrap over episodes")}
        intervals = [episode_intervals(name, ep) for ep, _ in results]
        for key, source in SUITE_KEYS.items():
            values = [r[source] for r in intervals]
            if many:
                ests = [v[0] for v in values if v is not None]
                row[key] = list(t_ci(ests)) if ests else None
            else:
                row[key] = None if values[0] is None else list(values[0])
        row["seconds_per_decision"] = float(np.mean([c for _, c in results]))
        if name == "model":
            models = [ep for ep, _ in results]
            row["paired"] = {b: paired_against(models, baselines[b]) for b in against}
            if by:
                row["strata"] = {key: [
                    {"range": [lo, hi], "episodes": int(mask.sum()),
                     "paired": {b: paired_against(masked(models, mask),
                                                  masked(baselines[b], mask))
                                for b in against}}
                    for lo, hi, mask in strata(models[0][key])] for key in by}
        rows.append(row)
    return rows


def strata(values: np.ndarray, parts: int = 3) -> list[tuple[float, float, np.ndarray]]:
    """(low, high, mask) of `parts` strata of the episodes by `values` (what each drew): cut
    at the empirical quantiles, so each holds about the same number of episodes; values that
    do not vary make one stratum."""
    if np.ptp(values) == 0:
        return [(float(values.min()), float(values.max()), np.ones(len(values), bool))]
    edges = np.quantile(values, np.linspace(0, 1, parts + 1))
    out = []
    for i in range(parts):
        lo, hi = edges[i], edges[i + 1]
        mask = (values >= lo) & ((values < hi) if i < parts - 1 else (values <= hi))
        if mask.any():
            out.append((float(lo), float(hi), mask))
    return out


Runs = dict[str, np.ndarray] | list[dict[str, np.ndarray]]


def masked(runs: Runs, mask: np.ndarray) -> Runs:
    """The episodes `mask` selects of one run's episodes, or of each of several runs."""
    if isinstance(runs, dict):
        return {k: v[mask] for k, v in runs.items()}
    return [masked(run, mask) for run in runs]


def paired_against(models: Sequence[dict[str, np.ndarray]],
                   base: dict[str, np.ndarray] | Sequence[dict[str, np.ndarray]]
                   ) -> dict[str, Any]:
    """A model's episodes (one run per training seed) against a baseline's on the same
    episodes (or another model's, one run per its own seeds): found rate (higher is better)
    and time to find (lower; pairs where both found), each `paired_difference` with its
    `paired_verdict` and whether it is `equivalent` within EQUIVALENCE."""
    def times(ep: dict[str, np.ndarray]) -> np.ndarray:
        return np.where(ep["found"], ep["time_to_find"], np.nan)

    bases = [base] if isinstance(base, dict) else list(base)
    b_found = np.stack([b["found"] for b in bases]).astype(float)
    b_times = np.stack([times(b) for b in bases])
    if isinstance(base, dict):  # a baseline: one run, b[n]
        b_found, b_times = b_found[0], b_times[0]
    found = paired_difference(np.stack([m["found"] for m in models]).astype(float), b_found)
    time_ = paired_difference(np.stack([times(m) for m in models]), b_times)
    return {"found_rate": found, "found_rate_verdict": paired_verdict(found, True),
            "found_rate_equivalent": equivalent(found, EQUIVALENCE["found_rate"]),
            "mean_time_to_find": time_, "time_verdict": paired_verdict(time_, False),
            "time_equivalent": equivalent(time_, EQUIVALENCE["mean_time_to_find"])}


SUITE_ROW_KEYS = ("policy", "actions", "seeds", "episodes", "interval", *SUITE_KEYS,
                  "seconds_per_decision", "paired", "strata")


def write_suite(rows: list[dict[str, Any]], out: Path, name: str) -> Path:
    """`evaluate_suite`'s rows as out/<name>.csv (intervals and paired comparisons as JSON)
    and out/<name>.md (the table, then the models' paired comparisons); returns the
    markdown's path."""
    out.mkdir(parents=True, exist_ok=True)
    fields = list(dict.fromkeys(k for row in rows for k in row))
    with (out / f"{name}.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows({k: json.dumps(v) if isinstance(v, list | dict) else v
                          for k, v in row.items()} for row in rows)
    extra = [k for k in fields if k not in SUITE_ROW_KEYS]  # a caller's own columns
    lines = ["| policy | actions | seeds | found rate | mean time to find | expected "
             "detections | return | interval | s / decision |" + "".join(f" {k} |" for k in extra),
             "|---|---|---|---|---|---|---|---|---|" + "---|" * len(extra)]
    for r in rows:
        lines.append(f"| {r['policy']} | {r['actions']} | {r['seeds']} | "
                     f"{fmt_ci(r['found_rate'])} | {fmt_ci(r['mean_time_to_find'], 1)} | "
                     f"{fmt_ci(r['expected_detections'])} | {fmt_ci(r['mean_return'])} | "
                     f"{r['interval']} | {r['seconds_per_decision']:.2e} |"
                     + "".join(f" {r.get(k, '-')} |" for k in extra))
    paired = [(r, b, p) for r in rows for b, p in r.get("paired", {}).items()]
    if paired:
        lines += ["", "Paired on the same episodes (model minus baseline; 95% intervals of a "
                  "two-way bootstrap over the seeds and the episodes together, so they carry "
                  "both; better / worse: the interval on one side of 0; \"same\": within "
                  f"±{EQUIVALENCE['found_rate']} found rate or "
                  f"±{EQUIVALENCE['mean_time_to_find']:g} steps by two one-sided tests at "
                  "0.05):", "",
                  "| policy | actions | against | found rate difference | verdict | time to find "
                  "difference (both found) | verdict |", "|---|---|---|---|---|---|---|"]
        for r, b, p in paired:
            lines.append(f"| {r['policy']} | {r['actions']} | {b} | "
                         f"{fmt_paired(p['found_rate'], 3)} | {verdict_words(p, 'found_rate')} | "
                         f"{fmt_paired(p['mean_time_to_find'], 1)} | {verdict_words(p, 'time')} |")
    strata_rows = [(r, key, st) for r in rows for key, sts in r.get("strata", {}).items()
                   for st in sts]
    if strata_rows:
        lines += ["", "By stratum (the suite's episodes in thirds of what each scenario drew; "
                  "paired as above, on the stratum's episodes alone):", "",
                  "| policy | actions | by | stratum | episodes | against | found rate "
                  "difference | verdict | time to find difference | verdict |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for r, key, st in strata_rows:
            lo, hi = st["range"]
            for b, p in st["paired"].items():
                lines.append(f"| {r['policy']} | {r['actions']} | {key} | [{lo:.2f}, {hi:.2f}] "
                             f"| {st['episodes']} | {b} | {fmt_paired(p['found_rate'], 3)} | "
                             f"{verdict_words(p, 'found_rate')} | "
                             f"{fmt_paired(p['mean_time_to_find'], 1)} | "
                             f"{verdict_words(p, 'time')} |")
    path = out / f"{name}.md"
    path.write_text("\n".join(lines) + "\n")
    return path


EPISODE_COLUMNS = ("found", "time_to_find", "expected_detections", "return",
                   *SCENARIO_FIELDS)


def write_episodes(episodes: dict[tuple[str, str, int], dict[str, np.ndarray]], path: Path
                   ) -> Path:
    """Every run's episodes (`evaluate_suite`'s `episodes_out`) as one CSV, a row per policy,
    actions, seed (the model's training seed, by position; 0 for a baseline) and episode,
    so that anyone can pair them again: found, time to find (-1: never), expected
    detections, return and what the scenario drew."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["policy", "actions", "seed", "episode", *EPISODE_COLUMNS])
        for (name, actions, seed), ep in episodes.items():
            for i in range(len(ep["found"])):
                writer.writerow([name, actions, seed, i, int(ep["found"][i]),
                                 int(ep["time_to_find"][i]),
                                 *(f"{float(ep[k][i]):.6g}" for k in EPISODE_COLUMNS[2:])])
    return path


def read_episodes(path: Path) -> dict[tuple[str, str, int], dict[str, np.ndarray]]:
    """`write_episodes`'s CSV back: every run's episodes by (policy, actions, seed), in
    episode order, as `run_episodes` gives them."""
    columns: dict[tuple[str, str, int], dict[str, list[float]]] = {}
    with Path(path).open(newline="") as f:
        for row in csv.DictReader(f):
            run = columns.setdefault((row["policy"], row["actions"], int(row["seed"])),
                                     {k: [] for k in EPISODE_COLUMNS})
            for k in EPISODE_COLUMNS:
                run[k].append(float(row[k]))
    return {key: {k: (np.asarray(v, bool) if k == "found" else np.asarray(v))
                  for k, v in run.items()} for key, run in columns.items()}


def fmt_paired(p: dict[str, Any], digits: int) -> str:
    ci = p["crossed"]
    if ci is None:
        return "-"
    return f"{ci[0]:+.{digits}f} [{ci[1]:+.{digits}f}, {ci[2]:+.{digits}f}]"
