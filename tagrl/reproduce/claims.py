"""The paper's claims as functions of the CSVs `tagrl reproduce` writes, each with its statistic,
its decision rule and a computed verdict: agrees, disagrees, inconclusive or not run.

    python -m tagrl.reproduce.claims DIR [--results-md docs/results.md] [--check]

reads DIR's CSVs (DIR/<file>, else every DIR/<experiment>*/<file>), writes DIR/claims.json and
DIR/claims.md and, with --results-md, puts the table between the claims markers of that page;
--check writes nothing and exits 1 if any of them differs from what the CSVs give.

The score of a run is its final policy's mean return on the held-out hidden-target episodes
(`<experiment>_eval.csv`: the same episodes for every method). Two methods are compared with
Welch's t-test over their seeds: "agrees" needs p < ALPHA one-sided in the paper's direction
and at least MIN_SEEDS seeds per method, "disagrees" the same the other way; anything else is
"inconclusive", with the reason.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.reproduce.methods import CONTROLS
from tagrl.stats import fmt_seeds, stratified_welch, welch

ALPHA = 0.05
MIN_SEEDS = 5
BEGIN, END = "<!-- claims:begin (generated: python -m tagrl.reproduce.claims) -->", \
    "<!-- claims:end -->"
WELCH_RULE = (f"Welch t-test on the runs' held-out returns, one-sided p < {ALPHA}, "
              f">= {MIN_SEEDS} runs per method")

Rows = list[dict[str, Any]]


def read_csv(root: Path, experiment: str, name: str, grid_only: bool = False) -> Rows | None:
    """root/<name>, else the rows of every root/<experiment>*/<name> (e.g. fig6/ and a
    separately run cell in fig6-wall/), or with `grid_only` of root/<experiment>/<name> only
    (the experiment's own grid, where a cell run again apart would count twice); None if
    there is none."""
    pattern = experiment if grid_only else f"{experiment}*"
    paths = [root / name] if (root / name).is_file() else sorted(
        p for p in root.glob(f"{pattern}/{name}") if p.is_file())
    if not paths:
        return None
    rows: Rows = []
    for path in paths:
        with path.open(newline="") as f:
            rows += list(csv.DictReader(f))
    return rows


def scores(rows: Rows | None, method: str, **cell: Any) -> list[float]:
    """The held-out return of each seed of `method` in `cell` (an eval CSV's rows)."""
    return [json.loads(r["return"])[0] for r in rows or []
            if r["method"] == method and all(str(r.get(k)) == str(v) for k, v in cell.items())]


def compare(claim: dict[str, Any], a: list[float], b: list[float], names: tuple[str, str]
            ) -> dict[str, Any]:
    """`claim` with the comparison "mean(a) > mean(b)" filled in."""
    t, p = welch(a, b)
    _, p_back = welch(b, a)
    if not a or not b:
        verdict, why = "not run", f"no runs of {names[0] if not a else names[1]}"
    else:
        verdict, why = judge(min(len(a), len(b)), p, p_back,
                             f"n = {len(a)} / {len(b)} runs, fewer than {MIN_SEEDS}")
    return {**claim, "rule": WELCH_RULE, "n": [len(a), len(b)],
            "statistic": f"{names[0]} {fmt_seeds(a)} vs {names[1]} {fmt_seeds(b)}",
            "t": _finite(t), "p": _finite(p), "verdict": verdict, "why": why}


def judge(fewest: int, p: float, p_back: float, too_few: str, detail: str = ""
          ) -> tuple[str, str]:
    """(verdict, why): inconclusive with `too_few` when the fewest runs on a side are under
    MIN_SEEDS, else the decision rule, its reason after `detail` if given."""
    if fewest < MIN_SEEDS:
        return "inconclusive", too_few
    verdict, why = decide(p, p_back)
    return verdict, f"{detail}, {why}" if detail else why


def decide(p: float, p_back: float) -> tuple[str, str]:
    """The decision rule on one-sided p-values in the paper's direction (`p`) and against it
    (`p_back`), with enough seeds: (verdict, why)."""
    if p < ALPHA:
        return "agrees", f"p = {p:.3g}"
    if p_back < ALPHA:
        return "disagrees", f"the other way: p = {p_back:.3g}"
    return "inconclusive", f"p = {p:.3g} (and {p_back:.3g} the other way)"


def slope_test(x: Any, y: Any, fewest: int, too_few: str) -> tuple[float, str, str]:
    """(one-sided p, verdict, why) of "the OLS slope of y on x (a log2) is > 0", inconclusive
    with `too_few` when the fewest runs behind a point are under MIN_SEEDS."""
    from scipy import stats

    fit = stats.linregress(x, y)
    p = float(fit.pvalue / 2 if fit.slope > 0 else 1 - fit.pvalue / 2)
    return p, *judge(fewest, p, 1 - p, too_few, f"slope {fit.slope:+.3f} per doubling")


def _finite(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 6)


# ----------------------------------------------------------------------- the claims
def fig4_claims(root: Path) -> list[dict[str, Any]]:
    rows = read_csv(root, "fig4", "fig4_eval.csv")
    out = []
    tagrl = scores(rows, "TAGRL")
    for control in (m.name for m in CONTROLS):
        out.append(compare({"id": f"fig4.tagrl_beats_{_slug(control)}",
                            "figure": "Fig. 4",
                            "paper": "TAGRL learns faster and reaches a higher reward than "
                                     "OC-MAPPO with the same 256 envs" + (
                                         "" if control == "OC-MAPPO" else
                                         f" (control: {control})")},
                           tagrl, scores(rows, control), ("TAGRL", control)))
    table = read_csv(root, "fig4", "fig4_table.csv") or []
    mem = {r["method"]: r for r in table if r.get("buffer_bytes")}
    claim = {"id": "fig4.tagrl_needs_less_memory", "figure": "Fig. 4",
             "paper": "TAGRL stores one-fifth of the interaction data (G = 5) and needs "
                      "significantly less memory",
             "rule": "TAGRL's rollout buffer <= 1/5 of OC-MAPPO's (+5%) and its mean peak "
                     "RSS below OC-MAPPO's", "n": [1, 1], "t": None, "p": None}
    if "TAGRL" in mem and "OC-MAPPO" in mem:
        buf = int(mem["TAGRL"]["buffer_bytes"]) / int(mem["OC-MAPPO"]["buffer_bytes"])
        rss = float(mem["TAGRL"]["peak_rss_bytes"]) / float(mem["OC-MAPPO"]["peak_rss_bytes"])
        ok = buf <= 1.05 / 5 and rss < 1
        out.append({**claim, "statistic": f"buffer ratio {buf:.3f}, peak RSS ratio {rss:.3f}",
                    "verdict": "agrees" if ok else "disagrees",
                    "why": "deterministic buffer plan; peak RSS measured per run"})
    else:
        out.append({**claim, "statistic": "-", "verdict": "not run",
                    "why": "no fig4_table.csv"})
    return out


def fig5_claims(root: Path) -> list[dict[str, Any]]:
    rows = read_csv(root, "fig5", "fig5_eval.csv") or []
    claim = {"id": "fig5.more_envs_learn_better", "figure": "Fig. 5",
             "paper": "with fewer parallel envs the curve fluctuates more and reaches a lower "
                      "reward",
             "rule": f"OLS slope of the runs' held-out return on log2 E > 0, one-sided p < "
                     f"{ALPHA}, >= {MIN_SEEDS} seeds per E", "t": None}
    envs = sorted({int(r["E"]) for r in rows})
    x = np.log2([int(r["E"]) for r in rows]) if rows else np.array([])
    y = [json.loads(r["return"])[0] for r in rows]
    per_e = [sum(int(r["E"]) == e for r in rows) for e in envs]
    stat = "; ".join(f"E = {e}: {fmt_seeds(scores(rows, 'TAGRL', E=e))}" for e in envs)
    if len(envs) < 2:
        return [{**claim, "n": per_e, "statistic": stat or "-", "p": None,
                 "verdict": "not run", "why": "fewer than two values of E"}]
    p, verdict, why = slope_test(
        x, y, min(per_e), f"{min(per_e)} seed(s) at some E, fewer than {MIN_SEEDS}")
    return [{**claim, "n": per_e, "statistic": stat, "p": round(float(p), 6),
             "verdict": verdict, "why": why}, *fig5_update_claims(root, envs)]


def fig5_update_claims(root: Path, envs: list[int]) -> list[dict[str, Any]]:
    """Fig. 5 at equal update counts: for each E and the next E of the grid, the held-out
    return of the checkpoints kept at one update by runs of both (a run keeps one per
    102,400 env-steps, so E and 2E meet where the smaller has taken twice the env-steps; of
    such updates the one with the most runs on both sides, then the latest), the larger E
    ahead by Welch's test over those runs."""
    rows = read_csv(root, "fig5", "fig5_heldout.csv") or []
    kept: dict[int, dict[int, dict[int, float]]] = {}  # E -> seed -> update -> return
    for r in rows:
        kept.setdefault(int(r["E"]), {}).setdefault(int(r["seed"]), {})[int(r["update"])] = \
            float(r["return"])
    out = []
    for small, big in itertools.pairwise(envs):
        def at(e: int, u: int) -> list[float]:
            return [r[u] for r in kept.get(e, {}).values() if u in r]

        updates = {u for r in kept.get(small, {}).values() for u in r} & \
            {u for r in kept.get(big, {}).values() for u in r}
        u = max(updates, key=lambda u: (min(len(at(small, u)), len(at(big, u))), u),
                default=None)
        claim = {"id": f"fig5.more_envs_learn_better_per_update_e{small}_e{big}",
                 "figure": "Fig. 5",
                 "paper": "with fewer parallel envs the curve reaches a lower reward (at the "
                          f"same update: {big} against {small} envs"
                          + ("" if u is None else f", update {u}") + ")"}
        if u is None:
            out.append({**claim, "rule": WELCH_RULE, "n": [0, 0], "statistic": "-",
                        "t": None, "p": None, "verdict": "not run",
                        "why": "no update at which runs of both kept a checkpoint"})
            continue
        out.append(compare(claim, at(big, u), at(small, u), (f"E = {big}", f"E = {small}")))
    return out


STRATA_RULE = (f"stratified Welch t-test over the grid's E (the mean of the per-E differences "
               f"of held-out returns), one-sided p < {ALPHA}, >= {MIN_SEEDS} runs per method "
               f"and E")


def compare_strata(claim: dict[str, Any], strata: dict[Any, tuple[list[float], list[float]]],
                   names: tuple[str, str]) -> dict[str, Any]:
    """`claim` with "a ahead of b within each stratum" filled in (`stratified_welch`) over
    the strata where both were run."""
    both = {k: v for k, v in strata.items() if v[0] and v[1]}
    n = [sum(len(a) for a, _ in both.values()), sum(len(b) for _, b in both.values())]
    stat = "; ".join(f"E = {k}: {fmt_seeds(a)} vs {fmt_seeds(b)}" for k, (a, b) in both.items())
    diff, t, p = stratified_welch(list(both.values()))
    _, _, p_back = stratified_welch([(b, a) for a, b in both.values()])
    if not both:
        verdict, why = "not run", f"no cell with runs of both {names[0]} and {names[1]}"
    else:
        verdict, why = judge(min(min(len(a), len(b)) for a, b in both.values()), p, p_back,
                             f"fewer than {MIN_SEEDS} runs in some cell",
                             f"difference {diff:+.3f}")
    return {**claim, "rule": STRATA_RULE, "n": n,
            "statistic": f"{names[0]} vs {names[1]}: {stat}" if stat else "-",
            "t": _finite(t), "p": _finite(p), "verdict": verdict, "why": why}


def fig6_claims(root: Path) -> list[dict[str, Any]]:
    """TAGRL ahead of OC-MAPPO and of each control at t_max 100, 200, 500 (within each E),
    its lead over OC-MAPPO growing with t_max, and the out-of-memory cell."""
    rows = read_csv(root, "fig6", "fig6_eval.csv", grid_only=True) or []
    paper = {100: "at t_max 100 TAGRL is slightly superior to OC-MAPPO",
             200: "at t_max 200 TAGRL has a more pronounced advantage",
             500: "at t_max 500 both the memory and the time advantages of TAGRL show"}
    envs = sorted({int(r["E"]) for r in rows})
    out = []
    for t_max, text in paper.items():
        for control in (m.name for m in CONTROLS):
            strata = {e: (scores(rows, "TAGRL", t_max=t_max, E=e),
                          scores(rows, control, t_max=t_max, E=e)) for e in envs}
            out.append(compare_strata(
                {"id": f"fig6.tagrl_beats_{_slug(control)}_t{t_max}", "figure": "Fig. 6",
                 "paper": text + ("" if control == "OC-MAPPO" else f" (control: {control})")},
                strata, ("TAGRL", control)))
    out.append(fig6_growth_claim(rows))
    cells = read_csv(root, "fig6", "fig6_cells.csv") or []
    wall = [r for r in cells if (r["t_max"], r["E"]) == ("500", "512")]
    statuses = {m: [r["status"] for r in wall if r["method"] == m] for m in ("TAGRL", "OC-MAPPO")}

    def how(method: str) -> str:
        runs = [r for r in wall if r["method"] == method]
        limits = sorted({f"{int(r['memory_bytes']) / 2**30:.1f} GiB ({r['memory_rule']})"
                         for r in runs if r.get("memory_bytes")})
        peaks = [float(r["peak_rss_bytes"]) / 2**30 for r in runs if r.get("peak_rss_bytes")]
        done = sum(r["status"] == "ok" for r in runs)
        return (f"{method}: {done} of {len(runs)} runs completed"
                + (f" under {' / '.join(limits)}" if limits else "")
                + (f", peak RSS {_span(peaks)} GiB" if peaks else ""))

    claim = {"id": "fig6.oc_mappo_out_of_memory_t500_e512", "figure": "Fig. 6",
             "paper": "OC-MAPPO runs out of memory at t_max 500, E = 512; TAGRL does not",
             "rule": "the cell's runs under their stated memory limit: every OC-MAPPO run out "
                     "of memory, every TAGRL run completes", "n": [len(wall)], "t": None,
             "p": None, "statistic": "; ".join(how(m) for m in statuses if statuses[m]) or "-"}
    if not statuses["TAGRL"] or not statuses["OC-MAPPO"]:
        out.append({**claim, "verdict": "not run", "why": "the cell was not in the grid"})
    else:
        ok = (all(s == "out_of_memory" for s in statuses["OC-MAPPO"])
              and all(s == "ok" for s in statuses["TAGRL"]))
        out.append({**claim, "verdict": "agrees" if ok else "disagrees",
                    "why": "from the runs' status"})
    return out


def _span(x: list[float]) -> str:
    lo, hi = f"{min(x):.2f}", f"{max(x):.2f}"
    return lo if lo == hi else f"{lo}-{hi}"


def fig6_growth_claim(rows: Rows) -> dict[str, Any]:
    """TAGRL's lead over OC-MAPPO (the difference of the cell's mean held-out returns) rising
    with t_max: the OLS slope over the cells on log2 t_max."""
    cells = sorted({(int(r["t_max"]), int(r["E"])) for r in rows})
    lead, t_maxes, fewest = [], [], []
    for t_max, e in cells:
        a, b = scores(rows, "TAGRL", t_max=t_max, E=e), scores(rows, "OC-MAPPO", t_max=t_max, E=e)
        if a and b:
            lead.append(float(np.mean(a) - np.mean(b)))
            t_maxes.append(t_max)
            fewest.append(min(len(a), len(b)))
    claim = {"id": "fig6.tagrl_lead_grows_with_t_max", "figure": "Fig. 6",
             "paper": "when the search time is longer, TAGRL is ahead of OC-MAPPO by more",
             "rule": f"OLS slope, over the grid's cells, of TAGRL's mean held-out return minus "
                     f"OC-MAPPO's on log2 t_max > 0, one-sided p < {ALPHA}, >= {MIN_SEEDS} "
                     f"runs per method and cell", "n": [len(lead)], "t": None}
    by_t: dict[int, list[float]] = {}
    for t, d in zip(t_maxes, lead, strict=True):
        by_t.setdefault(t, []).append(d)
    stat = "; ".join(f"t_max {t}: {np.mean(d):+.3f}" for t, d in by_t.items())
    if len(by_t) < 2:
        return {**claim, "statistic": stat or "-", "p": None, "verdict": "not run",
                "why": "fewer than two values of t_max with both methods"}
    p, verdict, why = slope_test(np.log2(t_maxes), lead, min(fewest),
                                 f"fewer than {MIN_SEEDS} runs in some cell")
    return {**claim, "statistic": f"mean lead by t_max: {stat}", "p": round(float(p), 6),
            "verdict": verdict, "why": why}


def fig7_claims(root: Path) -> list[dict[str, Any]]:
    """TAGRL ahead of OC-MAPPO, and of each matched control, with 2, 3 and 5 UAVs."""
    rows = read_csv(root, "fig7", "fig7_eval.csv")
    return [compare({"id": f"fig7.tagrl_beats_{_slug(control)}_n{n}", "figure": "Fig. 7",
                     "paper": f"TAGRL is robust to the number of UAVs: ahead with {n} UAVs"
                              + ("" if control == "OC-MAPPO" else f" (control: {control})")},
                    scores(rows, "TAGRL", N=n), scores(rows, control, N=n),
                    ("TAGRL", control))
            for n in (2, 3, 5) for control in (m.name for m in CONTROLS)]


def _slug(method: str) -> str:
    """A method's name as a claim id's part: OC-MAPPO-matched-samples -> oc_mappo_matched_..."""
    return method.lower().replace("-", "_")


CLAIMS: tuple[Callable[[Path], list[dict[str, Any]]], ...] = (
    fig4_claims, fig5_claims, fig6_claims, fig7_claims)


def compute(root: Path) -> list[dict[str, Any]]:
    return [c for make in CLAIMS for c in make(root)]


def table(claims: list[dict[str, Any]]) -> list[str]:
    lines = ["| claim | figure | the paper says | statistic (95% t-interval over seeds) | "
             "decision rule | verdict |", "|---|---|---|---|---|---|"]
    for c in claims:
        lines.append(f"| `{c['id']}` | {c['figure']} | {c['paper']} | {c['statistic']} | "
                     f"{c['rule']} | **{c['verdict']}** ({c['why']}) |")
    return lines


def outputs(root: Path, results_md: Path | None) -> dict[Path, str]:
    """The files the claims of root's CSVs give: claims.json, claims.md and results_md."""
    claims = compute(root)
    lines = table(claims)
    files = {root / "claims.json": json.dumps(claims, indent=1) + "\n",
             root / "claims.md": "\n".join(lines) + "\n"}
    if results_md is not None:
        page = results_md.read_text()
        if BEGIN not in page or END not in page:
            raise ValueError(f"{results_md}: no claims markers ({BEGIN} ... {END})")
        head, rest = page.split(BEGIN, 1)
        files[results_md] = head + BEGIN + "\n" + "\n".join(lines) + "\n" + END + \
            rest.split(END, 1)[1]
    return files


def write(root: Path, results_md: Path | None = None) -> list[str]:
    """Write the claims of root's CSVs; returns the markdown table's lines."""
    files = outputs(root, results_md)
    for path, text in files.items():
        path.write_text(text)
    return files[root / "claims.md"].splitlines()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tagrl.reproduce.claims",
                                     description="verdicts of the paper's claims from CSVs")
    parser.add_argument("dir", type=Path, help="a tagrl reproduce output folder")
    parser.add_argument("--results-md", type=Path, help="a page with the claims markers")
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1 if a file differs from the CSVs' claims")
    args = parser.parse_args(argv)
    try:
        files = outputs(args.dir, args.results_md)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.check:
        stale = [str(p) for p, text in files.items()
                 if not p.is_file() or p.read_text() != text]
        for path in stale:
            print(f"stale: {path} (regenerate: python -m tagrl.reproduce.claims {args.dir}"
                  + (f" --results-md {args.results_md}" if args.results_md else "") + ")",
                  file=sys.stderr)
        return 1 if stale else 0
    for path, text in files.items():
        path.write_text(text)
    print(json.dumps({str(p): "written" for p in files}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
