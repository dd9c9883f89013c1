"""Two trained policies on the same held-out episodes, paired: the check a change that moves
the floats must pass before it becomes a default (issue #39: "learning unchanged at matched
env-steps"), from the `episodes.csv` files that `benchmarks.search_ablations` writes, so
anyone can recompute it from committed data.

    python -m tagrl.results.compare A.csv B.csv [--a-policy "model: base"]
        [--b-policy "model: base"] [--actions mode] [--by spread,distance] [--out F.md]

A minus B on found rate and time to find (pairs where both found), over the episodes and
every seed of each (`tagrl.results.stats.paired_difference` with two seed sets: a two-way bootstrap
over A's seeds, B's seeds and the episodes), overall and per stratum (thirds of what each
episode's scenario drew), each with its verdict: better / worse (the 95% interval on one side
of 0), "same" (within the suite's margins by two one-sided tests), or inconclusive. The last
line says "unchanged" only where both measures are "same" overall.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.env.scenarios import SCENARIO_FIELDS
from tagrl.results.suite import Runs, fmt_paired, masked, paired_against, read_episodes, strata
from tagrl.results.verdicts import EQUIVALENCE, verdict_words


def runs_of(episodes: dict, policy: str, actions: str, path: str) -> Runs:
    """A model's runs (one per training seed, in seed order) with `actions`, a baseline's one
    run (its actions "-") as itself, or a one-line error."""
    if (policy, "-", 0) in episodes:
        return episodes[(policy, "-", 0)]
    runs = [ep for (name, act, _), ep in sorted(episodes.items(), key=lambda kv: kv[0][2])
            if name == policy and act == actions]
    if not runs:
        names = sorted({f"{name} ({act})" for name, act, _ in episodes})
        raise SystemExit(f"compare: {path} has no runs of {policy!r} with {actions} actions; "
                         f"it has {', '.join(names)}")
    return runs


def compare(a: list[dict[str, np.ndarray]], b: Runs, by: list[str]) -> list[dict[str, Any]]:
    """Rows (by, range, episodes, paired): all the episodes, then each stratum of each field
    (a baseline as `b` gives exactly the suite table's paired cells)."""
    rows = [{"by": "all", "range": None, "episodes": len(a[0]["found"]),
             "paired": paired_against(a, b)}]
    for key in by:
        for lo, hi, mask in strata(a[0][key]):
            rows.append({"by": key, "range": (lo, hi), "episodes": int(mask.sum()),
                         "paired": paired_against(masked(a, mask), masked(b, mask))})
    return rows


def verdict(paired: dict[str, Any]) -> str:
    found, time_ = verdict_words(paired, "found_rate"), verdict_words(paired, "time")
    if found == "same" and time_ == "same":
        return "unchanged: the same found rate and time to find by two one-sided tests"
    return f"found rate {found}, time to find {time_}"


def render(rows: list[dict[str, Any]], names: tuple[str, str], seeds: tuple[int, int],
           paths: tuple[str, str]) -> str:
    lines = [f"{names[0]} of `{paths[0]}` ({seeds[0]} seeds) minus {names[1]} of `{paths[1]}` "
             f"({seeds[1]} seeds), paired on "
             "the same episodes (95% intervals of a two-way bootstrap over both seed sets and "
             "the episodes; \"same\": within "
             f"±{EQUIVALENCE['found_rate']} found rate or ±{EQUIVALENCE['mean_time_to_find']:g} "
             "steps by two one-sided tests at 0.05):", "",
             "| by | stratum | episodes | found rate difference | verdict | time to find "
             "difference (both found) | verdict |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        p, rng = row["paired"], row["range"]
        stratum = "-" if rng is None else f"[{rng[0]:.2f}, {rng[1]:.2f}]"
        lines.append(f"| {row['by']} | {stratum} | {row['episodes']} | "
                     f"{fmt_paired(p['found_rate'], 3)} | {verdict_words(p, 'found_rate')} | "
                     f"{fmt_paired(p['mean_time_to_find'], 1)} | {verdict_words(p, 'time')} |")
    lines += ["", f"Overall: {verdict(rows[0]['paired'])}."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("a", help="episodes.csv of policy A")
    ap.add_argument("b", help="episodes.csv of policy B")
    ap.add_argument("--a-policy", default="model: base")
    ap.add_argument("--b-policy", default="model: base")
    ap.add_argument("--actions", default="mode", choices=("mode", "sampled"))
    ap.add_argument("--by", default="spread,distance",
                    help=f"strata, of {', '.join(SCENARIO_FIELDS)} ('' for none)")
    ap.add_argument("--out", default=None, help="also write the table to this file")
    args = ap.parse_args(argv)
    by = [k for k in args.by.split(",") if k]
    unknown = sorted(set(by) - set(SCENARIO_FIELDS))
    if unknown:
        ap.error(f"--by: {', '.join(unknown)} is not one of {', '.join(SCENARIO_FIELDS)}")
    try:
        a = runs_of(read_episodes(Path(args.a)), args.a_policy, args.actions, args.a)
        b = runs_of(read_episodes(Path(args.b)), args.b_policy, args.actions, args.b)
    except (OSError, KeyError, ValueError) as err:
        raise SystemExit(f"compare: cannot read the episodes: {err}") from None
    if isinstance(a, dict):
        raise SystemExit(f"compare: {args.a_policy!r} is a baseline; A must be a trained model")
    first = b if isinstance(b, dict) else b[0]
    if len(a[0]["found"]) != len(first["found"]) or any(
            not np.allclose(a[0][k], first[k]) for k in SCENARIO_FIELDS):
        raise SystemExit(f"compare: {args.a} and {args.b} are not the same episodes (their "
                         "counts or drawn scenarios differ): pair only runs of one suite")
    seeds = (len(a), 1 if isinstance(b, dict) else len(b))
    text = render(compare(a, b, by), (args.a_policy, args.b_policy), seeds, (args.a, args.b))
    if args.out:
        Path(args.out).write_text(text)
    sys.stdout.write(text)


if __name__ == "__main__":
    main()
