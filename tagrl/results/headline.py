"""The policy tables, generated from a suite's CSV (`tagrl.results.suite.write_suite`'s): the
model's row and every baseline's, the model's paired comparisons with their verdicts, the
sentence that says whether it beats the baselines it must beat on both measures, its gap to
the planner and, if the CSV has them, the strata. Nothing in a block is typed by hand.

    python -m tagrl.results.headline CSV --page docs/results.md --block drift
        --beat greedy,expanding_square,sector,parallel_track,creeping_line [--check]
    python -m tagrl.results.headline --tables docs/results/tables.yaml [--check]

A block sits between `<!-- NAME:begin ... -->` and `<!-- NAME:end -->` in its page; --check
writes nothing and exits 1 if one differs from what its CSV gives. `--tables` regenerates the
committed tables its file lists, each into its page, and their one-row-each summary into
README.md's `summary` block.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path
from typing import Any

import yaml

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


def not_better(paired: dict[str, Any], beat: list[str]) -> list[str]:
    """"baseline (measure)" of every verdict against `beat` that is not better."""
    missing = [b for b in beat if b not in paired]
    if missing:
        raise ValueError(f"--beat: {', '.join(missing)} not among the comparisons "
                         f"({', '.join(paired)})")
    return [f"{b} ({label})" for b in beat for key, label, _ in MEASURES
            if paired[b]["found_rate_verdict" if key == "found_rate" else "time_verdict"]
            != "better"]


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
    short = not_better(paired, beat)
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


def split_strata(model: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The model's strata by field, those that drew one value for every episode left out
    (nothing to split)."""
    return {k: parts for k, parts in (model.get("strata") or {}).items() if len(parts) > 1}


def strata_ahead(strata: dict[str, list[dict[str, Any]]], beat: list[str]) -> tuple[int, int]:
    """(cells ahead, cells): the stratum-by-baseline cells of `beat` where the model is better
    on both measures."""
    cells = [st["paired"][b] for parts in strata.values() for st in parts for b in beat
             if b in st["paired"]]
    ahead = sum(all(verdict_words(p, m) == "better" for m in ("found_rate", "time"))
                for p in cells)
    return ahead, len(cells)


def _strata(model: dict[str, Any], beat: list[str]) -> list[str]:
    """The strata table and whether the model is ahead of each of `beat` on both measures in
    every one."""
    strata = split_strata(model)
    if not strata:
        return []
    against = list(next(iter(strata.values()))[0]["paired"])
    lines = ["", "By stratum (the episodes in thirds of what their scenario drew; each cell the "
             "found rate, then the time to find, verdicts as above):", "",
             "| by | stratum | episodes | " + " | ".join(against) + " |",
             "|---|---|---|" + "---|" * len(against)]
    for key, parts in strata.items():
        for st in parts:
            lo, hi = st["range"]
            cells = [f"{verdict_words(st['paired'][b], 'found_rate')} / "
                     f"{verdict_words(st['paired'][b], 'time')}" for b in against]
            lines.append(f"| {key} | [{lo:.2f}, {hi:.2f}] | {st['episodes']} | "
                         + " | ".join(cells) + " |")
    ahead, total = strata_ahead(strata, beat)
    if total:
        lines += ["", f"- **Ahead of {', '.join(beat)} on both measures in every stratum: "
                  f"{'yes' if ahead == total else 'no'}** ({ahead} of {total} stratum-by-"
                  "baseline cells better on both)."]
    return lines


def summary(tables: dict[str, dict[str, Any]], rows: dict[str, list[dict[str, Any]]],
            page: Path, where: Path) -> list[str]:
    """The summary block of `page`: one row per committed table (`--tables`' file, at
    `where`), the model's found rate and time to find, whether it beats the baselines it must
    on both measures overall and in every stratum, its gap to the planner, and a link to the
    full table."""
    lines = ["Generated by `python -m tagrl.results.headline --tables "
             f"{os.path.relpath(where, page.parent)}` from each table's suite: the model "
             "trained from its seeds (95% t over them), mode actions; the verdicts paired on "
             "the same episodes, as its full table says:", "",
             "| policy | suite | found rate | time to find | beats on both measures | "
             "... in every stratum | against the planner (found / time) | full table |",
             "|---|---|---|---|---|---|---|---|"]
    for name, table in tables.items():
        model = model_row(rows[name])
        beat = list(table["beat"])
        short = not_better(model["paired"], beat)
        ahead, cells = strata_ahead(split_strata(model), beat)
        planner = model["paired"].get("planner")
        gap = ("-" if planner is None else f"{verdict_words(planner, 'found_rate')} / "
               f"{verdict_words(planner, 'time')}")
        full = where.parent / table["page"]
        link = f"{os.path.relpath(full, page.parent)}#{table['anchor']}"
        lines.append(
            f"| {name} (`{table['config']}`) | {table['suite_name']} ({model['episodes']}) | "
            f"{fmt_ci(model['found_rate'])} | {fmt_ci(model['mean_time_to_find'], 1)} | "
            f"{', '.join(beat)}: {'yes' if not short else 'no'} | "
            + (f"{'yes' if ahead == cells else 'no'} ({ahead} of {cells} cells)" if cells
               else "-") + f" | {gap} | [{full.name}]({link}) |")
    return lines


def table_blocks(where: Path) -> tuple[dict[Path, str], dict[Path, str]]:
    """({page: its text now}, {page: its text generated}) for `--tables` at `where`: every
    table's block in its page, and the summary block of the summary page."""
    try:
        spec = yaml.safe_load(where.read_text())
    except yaml.YAMLError as exc:
        raise ValueError(f"{where}: not YAML ({exc})") from None
    if not isinstance(spec, dict) or not isinstance(spec.get("tables"), dict):
        raise ValueError(f"{where}: needs `summary` (a page) and `tables` (by name)")
    now: dict[Path, str] = {}
    new: dict[Path, str] = {}
    rows = {}
    for name, table in spec["tables"].items():
        page = (where.parent / table["page"]).resolve()
        csv_path = (where.parent / table["suite"]).resolve()
        rows[name] = read_rows(csv_path)
        now.setdefault(page, page.read_text())
        new[page] = updated(new.get(page, now[page]), table["block"],
                            render(rows[name], list(table["beat"]),
                                   os.path.relpath(csv_path, page.parent)))
    page = (where.parent / spec["summary"]).resolve()
    now.setdefault(page, page.read_text())
    new[page] = updated(new.get(page, now[page]), "summary",
                        summary(spec["tables"], rows, page, where.resolve()))
    return now, new


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tagrl.results.headline",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("csv", type=Path, nargs="?",
                        help="a suite's CSV (tagrl eval --suite --out)")
    parser.add_argument("--page", type=Path, help="a page with the markers")
    parser.add_argument("--block", help="the markers' name")
    parser.add_argument("--beat", default="", help="comma-separated baselines to beat")
    parser.add_argument("--tables", type=Path,
                        help="instead: every committed table of this file and the summary")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if a block differs from its CSV's")
    args = parser.parse_args(argv)
    if args.tables is not None:
        return _tables(args.tables, args.check)
    if args.csv is None or args.page is None or args.block is None:
        parser.error("CSV, --page and --block (or --tables)")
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


def _tables(where: Path, check: bool) -> int:
    try:
        now, new = table_blocks(where)
    except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
        print(f"headline: {exc}", file=sys.stderr)
        return 2
    stale = [page for page in new if new[page] != now[page]]
    if check:
        for page in stale:
            print(f"stale: {page.name}'s tables (regenerate: python -m tagrl.results.headline "
                  f"--tables {where})", file=sys.stderr)
        return 1 if stale else 0
    for page in stale:
        page.write_text(new[page])
        print(f"headline: {page}'s tables written", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
