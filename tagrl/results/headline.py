"""The README's policy tables, generated from a suite's CSV (`tagrl.results.suite.write_suite`'s,
e.g. docs/results/drift/drift-held-out.csv): the model's row and every baseline's, the
model's paired comparisons with their verdicts, the sentence that says whether it beats the
baselines it must beat on both measures, its gap to the planner and, if the CSV has them,
the strata. Nothing in the block is typed by hand.

    python -m tagrl.results.headline CSV --page README.md --block drift
        --beat greedy,expanding_square,sector,parallel_track,creeping_line [--check]

The block sits between `<!-- NAME:begin ... -->` and `<!-- NAME:end -->` in the page; --check
writes nothing and exits 1 if it differs from what the CSV gives.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path
from typing import Any

from tagrl.results.blocks import updated
from tagrl.results.suite import fmt_paired
from tagrl.results.verdicts import EQUIVALENCE, verdict_words
from tagrl.results.stats import fmt_ci

MEASURES = (("found_rate", "found rate", 3), ("mean_time_to_find", "time to find", 1))


def read_rows(path: Path) -> list[dict[str, Any]]:
    """A suite CSV's rows, their JSON cells (intervals, paired comparisons, strata) parsed."""
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for key, value in row.items():
            if value and value[0] in "[{":
                row[key] = json.loads(value)
    return rows


def model_row(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The headline model: its mode-action row with paired comparisons."""
    for row in rows:
        if row.get("paired") and row.get("actions") == "mode":
            return row
    raise ValueError("no model row with mode actions and paired comparisons")


def render(rows: list[dict[str, Any]], beat: list[str], source: str) -> list[str]:
    """The block's lines: the table, the paired comparisons, the verdict sentences."""
    model = model_row(rows)
    seeds, episodes = int(model["seeds"]), int(model["episodes"])
    lines = [f"Generated from `{source}` (`python -m tagrl.results.headline`): {episodes} "
             f"held-out episodes; the model trained from {seeds} seed{'s' * (seeds != 1)}, mode "
             "actions, its "
             "intervals 95% t over the seeds; the others' 95% bootstraps over the episodes.",
             "", "| policy | found rate | mean time to find | expected detections | "
             "s / decision |", "|---|---|---|---|---|"]
    for row in rows:
        if row.get("actions") == "sampled":
            continue  # the model's sampled-action row: in the CSV
        name = f"model ({seeds} seed{'s' * (seeds != 1)})" if row is model else row["policy"]
        lines.append(f"| {name} | {fmt_ci(row['found_rate'])} | "
                     f"{fmt_ci(row['mean_time_to_find'], 1)} | "
                     f"{fmt_ci(row['expected_detections'])} | "
                     f"{float(row['seconds_per_decision']):.1e} |")
    paired = model["paired"]
    lines += ["", "Paired on the same episodes, model minus baseline, 95% intervals of a "
              "two-way bootstrap over the seeds and the episodes together (time to find: the "
              "episodes both found); better / worse: the interval on one side of 0; same: "
              f"within ±{EQUIVALENCE['found_rate']:g} found rate or "
              f"±{EQUIVALENCE['mean_time_to_find']:g} steps by two one-sided tests at 0.05:",
              "", "| against | found rate | verdict | time to find | verdict |",
              "|---|---|---|---|---|"]
    for name, p in paired.items():
        lines.append(f"| {name} | {fmt_paired(p['found_rate'], 3)} | "
                     f"{verdict_words(p, 'found_rate')} | "
                     f"{fmt_paired(p['mean_time_to_find'], 1)} | {verdict_words(p, 'time')} |")
    missing = [b for b in beat if b not in paired]
    if missing:
        raise ValueError(f"--beat: {', '.join(missing)} not among the comparisons "
                         f"({', '.join(paired)})")
    short = [f"{b} ({label})" for b in beat for key, label, _ in MEASURES
             if paired[b]["found_rate_verdict" if key == "found_rate" else "time_verdict"]
             != "better"]
    lines += ["", (f"- **Beats {', '.join(beat)} on both measures: yes** (every verdict "
                   "above is better)." if not short else
                   f"- **Beats {', '.join(beat)} on both measures: no**; not better against "
                   f"{', '.join(short)}.")]
    if "planner" in paired:
        p = paired["planner"]
        lines.append(f"- **The gap to the planner**: found rate {fmt_paired(p['found_rate'], 3)} "
                     f"({verdict_words(p, 'found_rate')}), time to find "
                     f"{fmt_paired(p['mean_time_to_find'], 1)} steps "
                     f"({verdict_words(p, 'time')}).")
    return lines + _strata(model, beat)


def _strata(model: dict[str, Any], beat: list[str]) -> list[str]:
    """The strata table (fields that drew one value for every episode left out: nothing to
    split) and whether the model is ahead of each of `beat` on both measures in every one."""
    strata = {k: parts for k, parts in (model.get("strata") or {}).items() if len(parts) > 1}
    if not strata:
        return []
    against = list(next(iter(strata.values()))[0]["paired"])
    lines = ["", "By stratum (the episodes in thirds of what their scenario drew; each cell the "
             "found rate, then the time to find, verdicts as above):", "",
             "| by | stratum | episodes | " + " | ".join(against) + " |",
             "|---|---|---|" + "---|" * len(against)]
    ahead = total = 0
    for key, parts in strata.items():
        for st in parts:
            lo, hi = st["range"]
            cells = [f"{verdict_words(st['paired'][b], 'found_rate')} / "
                     f"{verdict_words(st['paired'][b], 'time')}" for b in against]
            lines.append(f"| {key} | [{lo:.2f}, {hi:.2f}] | {st['episodes']} | "
                         + " | ".join(cells) + " |")
            for b in beat:
                if b in st["paired"]:
                    total += 1
                    ahead += all(verdict_words(st["paired"][b], m) == "better"
                                 for m in ("found_rate", "time"))
    if total:
        lines += ["", f"- **Ahead of {', '.join(beat)} on both measures in every stratum: "
                  f"{'yes' if ahead == total else 'no'}** ({ahead} of {total} stratum-by-"
                  "baseline cells better on both)."]
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tagrl.results.headline",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("csv", type=Path, help="a suite's CSV (tagrl eval --suite --out)")
    parser.add_argument("--page", type=Path, required=True, help="a page with the markers")
    parser.add_argument("--block", required=True, help="the markers' name")
    parser.add_argument("--beat", default="", help="comma-separated baselines to beat")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if the block differs from the CSV's")
    args = parser.parse_args(argv)
    try:
        source = os.path.relpath(args.csv, args.page.parent)  # as the page links it
        lines = render(read_rows(args.csv), [b for b in args.beat.split(",") if b], source)
        page = args.page.read_text()
        text = updated(page, args.block, lines)
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
        print(f"headline: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if text != page:
            print(f"stale: {args.page}'s {args.block} block (regenerate: python -m "
                  f"tagrl.results.headline {args.csv} --page {args.page} --block "
                  f"{args.block} --beat {args.beat})", file=sys.stderr)
            return 1
        return 0
    args.page.write_text(text)
    print(f"headline: {args.page}'s {args.block} block written", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
