"""The paper's claims as functions of the CSVs `tagrl reproduce` writes, each with its statistic,
its decision rule and a computed verdict.

    python -m tagrl.reproduce.claims DIR [--results-md docs/results.md] [--check]

reads DIR's CSVs (DIR/<file>, else every DIR/<experiment>*/<file>), writes DIR/claims.json and
DIR/claims.md and, with --results-md, puts the table between the claims markers of that page;
--check writes nothing and exits 1 if any of them differs from what the CSVs give.

The rule, once for every row (RULE): each claim is tested on two measures where the data have
both -- a run's final policy's mean return on the held-out hidden-target episodes
(`<experiment>_eval.csv`: the same episodes for every method) and the paper's own measure,
its best training return -- by a two-sided test (Welch's over the seeds, a stratified Welch,
or an OLS slope); every test of the reproduction is one family, whose p-values are corrected by
Holm's method, and a test decides at p_adjusted < ALPHA with at least MIN_SEEDS runs on each
side (else "inconclusive", with the reason). The words say what happened: a claim of the paper
"agrees" or "disagrees"; a row about our matched controls, of which the paper says nothing,
"TAGRL ahead" or "control ahead"; a claim whose measures disagree is "measure-dependent"; a
claim the data do not test is "not tested"; missing runs "not run".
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
from tagrl.results.blocks import updated
from tagrl.results.stats import fmt_seeds, stratified_welch, welch
from tagrl.results.verdicts import decide

ALPHA = 0.05
MIN_SEEDS = 5
RULE = (f"two-sided, p < {ALPHA} after Holm's correction over every test of the "
        f"reproduction, >= {MIN_SEEDS} runs per side")
HELD_OUT, BEST = "held-out return", "best training return"
WELCH = "Welch t-test over the runs"
STRATA = "stratified Welch t-test over the grid's E (the mean of the per-E differences)"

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


def best_returns(root: Path, experiment: str, method: str, **cell: Any) -> list[float]:
    """The best training return (the paper's measure) of each seed of `method` in `cell`:
    the `best_return` of `<experiment>_cells.csv` (the experiment's own grid), else the best
    of each run's training curve (`<experiment>_curves.csv`, the return logged per update)."""
    def match(r: dict[str, Any]) -> bool:
        return r["method"] == method and all(str(r.get(k)) == str(v) for k, v in cell.items())

    cells = read_csv(root, experiment, f"{experiment}_cells.csv", grid_only=True)
    if cells and "best_return" in cells[0]:
        return [float(r["best_return"]) for r in cells if match(r) and r["best_return"]]
    best: dict[str, float] = {}
    for r in read_csv(root, experiment, f"{experiment}_curves.csv", grid_only=True) or []:
        if match(r) and r["return"]:
            best[r["seed"]] = max(best.get(r["seed"], -math.inf), float(r["return"]))
    return list(best.values())


def welch_test(measure: str, a: list[float], b: list[float], names: tuple[str, str]
               ) -> dict[str, Any]:
    """The two-sided Welch test of mean(a) against mean(b) on `measure`."""
    t, p = welch(a, b)
    _, p_back = welch(b, a)
    return {"measure": measure, "test": WELCH, "n": [len(a), len(b)],
            "statistic": f"{names[0]} {fmt_seeds(a)} vs {names[1]} {fmt_seeds(b)}",
            "t": _finite(t), "p_raw": _two_sided(p, p_back), "ahead": _sign(t),
            "fewest": min(len(a), len(b)), "missing": _missing(a, b, names)}


def compare(claim: dict[str, Any], tests: list[dict[str, Any]]) -> dict[str, Any]:
    """`claim` with its tests (the first is the headline measure's), not yet judged."""
    measures = " and ".join(t["measure"] for t in tests)
    return {**claim, "rule": f"{tests[0]['test']} on the {measures}; {RULE}",
            "statistic": tests[0]["statistic"], "n": tests[0]["n"], "t": tests[0]["t"],
            "tests": tests}


def _two_sided(p: float, p_back: float) -> float | None:
    return None if math.isnan(p) else round(min(1.0, 2.0 * min(p, p_back)), 8)


def _sign(t: float) -> int:
    return 0 if math.isnan(t) or t == 0 else (1 if t > 0 else -1)


def _missing(a: list[float], b: list[float], names: tuple[str, str]) -> str | None:
    return None if a and b else f"no runs of {names[0] if not a else names[1]}"


def slope_test(measure: str, x: Any, y: Any, fewest: int, statistic: str) -> dict[str, Any]:
    """The two-sided test that the OLS slope of y on x (a log2) is not 0, on `measure`."""
    from scipy import stats

    fit = stats.linregress(x, y)
    return {"measure": measure, "test": "OLS slope", "n": [len(y)], "statistic": statistic,
            "t": None, "p_raw": round(float(fit.pvalue), 8), "ahead": _sign(fit.slope),
            "fewest": fewest, "missing": None, "slope": round(float(fit.slope), 6)}


def holm(p: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values of a family, in the input's order."""
    order = sorted(range(len(p)), key=lambda i: p[i])
    out, running = [0.0] * len(p), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (len(p) - rank) * p[i]))
        out[i] = running
    return out


WORDS = {"paper": ("agrees", "disagrees"), "control": ("TAGRL ahead", "control ahead")}


def judged(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The rows with verdicts: every test with enough runs is one family, Holm-corrected;
    each test decides by RULE; a row's verdict is its tests' if they agree, else
    "measure-dependent". Rows without tests keep the verdict they came with."""
    family = [t for r in rows for t in r.get("tests", ())
              if t["p_raw"] is not None and t["fewest"] >= MIN_SEEDS and not t["missing"]]
    for t, adjusted in zip(family, holm([t["p_raw"] for t in family]), strict=True):
        t["p_adjusted"] = round(adjusted, 8)
    out = []
    for row in rows:
        tests = row.get("tests")
        if not tests:
            out.append(row)
            continue
        words = WORDS[row.get("kind", "paper")]
        for t in tests:
            t.setdefault("p_adjusted", None)
            t["verdict"], t["why"] = _decide(t, words)
        ran = [t for t in tests if t["verdict"] != "not run"] or tests  # a measure not kept
        verdicts = list(dict.fromkeys(t["verdict"] for t in ran))
        first = tests[0]
        verdict = verdicts[0] if len(verdicts) == 1 else "measure-dependent"
        why = "; ".join(f"{t['measure']}: {t['verdict']}, {t['why']}" if len(tests) > 1
                        else t["why"] for t in tests)
        out.append({**row, "measure": first["measure"], "p_raw": first["p_raw"],
                    "p_adjusted": first["p_adjusted"], "verdict": verdict,
                    "why": why + row.get("note", "")})
    return out


def _decide(t: dict[str, Any], words: tuple[str, str]) -> tuple[str, str]:
    if t["missing"]:
        return "not run", t["missing"]
    if t["p_raw"] is None:
        return "inconclusive", "no spread to test"
    p = f"p {t['p_raw']:.3g}"
    if t["fewest"] < MIN_SEEDS:
        return "inconclusive", f"{p}, n = {'/'.join(map(str, t['n']))}: fewer than {MIN_SEEDS}"
    p += f", Holm {t['p_adjusted']:.3g}"
    return decide(t["ahead"], t["p_adjusted"] < ALPHA, words=words), p


def _finite(x: float) -> float | None:
    return None if math.isnan(x) else round(x, 6)


# ----------------------------------------------------------------------- the claims
def _control_claim(claim: dict[str, Any], control: str) -> dict[str, Any]:
    """A claim against OC-MAPPO as is, or the same comparison against one of our matched
    controls, about which the paper says nothing."""
    if control == "OC-MAPPO":
        return {**claim, "kind": "paper"}
    return {**claim, "kind": "control",
            "paper": f"(our control, no claim of the paper) TAGRL vs {control}: "
                     + claim["paper"]}


def _both(root: Path, experiment: str, rows: Rows | None, a: str, b: str, **cell: Any
          ) -> list[dict[str, Any]]:
    """Welch tests of method a against b in `cell` on the held-out return and on the best
    training return."""
    return [welch_test(HELD_OUT, scores(rows, a, **cell), scores(rows, b, **cell), (a, b)),
            welch_test(BEST, best_returns(root, experiment, a, **cell),
                       best_returns(root, experiment, b, **cell), (a, b))]


def fig4_claims(root: Path) -> list[dict[str, Any]]:
    rows = read_csv(root, "fig4", "fig4_eval.csv")
    out = []
    for control in (m.name for m in CONTROLS):
        claim = _control_claim({"id": f"fig4.tagrl_beats_{_slug(control)}", "figure": "Fig. 4",
                                "paper": "TAGRL reaches a higher reward than OC-MAPPO with "
                                         "the same 256 envs"}, control)
        out.append(compare(claim, _both(root, "fig4", rows, "TAGRL", control)))
    out.append({"id": "fig4.tagrl_learns_faster", "figure": "Fig. 4", "kind": "paper",
                "paper": "TAGRL learns faster than OC-MAPPO", "rule": "-", "n": [],
                "t": None, "statistic": "-", "verdict": "not tested",
                "why": "no test of the curves' speed (fig4.png; the time to 90% of the sweep "
                       "is in fig4.md, censored where a run never reached it)"})
    table = read_csv(root, "fig4", "fig4_table.csv") or []
    mem = {r["method"]: r for r in table if r.get("buffer_bytes")}
    claim = {"id": "fig4.tagrl_needs_less_memory", "figure": "Fig. 4", "kind": "paper",
             "paper": "TAGRL stores one-fifth of the interaction data (G = 5) and needs "
                      "significantly less memory",
             "rule": "TAGRL's rollout buffer <= 1/5 of OC-MAPPO's (+5%) and its mean peak "
                     "RSS below OC-MAPPO's", "n": [1, 1], "t": None}
    if "TAGRL" in mem and "OC-MAPPO" in mem:
        buf = int(mem["TAGRL"]["buffer_bytes"]) / int(mem["OC-MAPPO"]["buffer_bytes"])
        rss = float(mem["TAGRL"]["peak_rss_bytes"]) / float(mem["OC-MAPPO"]["peak_rss_bytes"])
        ok = buf <= 1.05 / 5 and rss < 1
        out.append({**claim, "statistic": f"buffer ratio {buf:.3f}, peak RSS ratio {rss:.3f}",
                    "verdict": "agrees" if ok else "disagrees",
                    "why": "deterministic buffer plan; peak RSS (CPU, this machine) measured "
                           "per run"})
    else:
        out.append({**claim, "statistic": "-", "verdict": "not run",
                    "why": "no fig4_table.csv"})
    return out


def fig5_claims(root: Path) -> list[dict[str, Any]]:
    rows = read_csv(root, "fig5", "fig5_eval.csv") or []
    claim = {"id": "fig5.more_envs_learn_better", "figure": "Fig. 5", "kind": "paper",
             "paper": "with fewer parallel envs the curve reaches a lower reward"}
    envs = sorted({int(r["E"]) for r in rows})
    per_e = [sum(int(r["E"]) == e for r in rows) for e in envs]
    stat = "; ".join(f"E = {e}: {fmt_seeds(scores(rows, 'TAGRL', E=e))}" for e in envs)
    fluctuates = {"id": "fig5.fewer_envs_fluctuate_more", "figure": "Fig. 5", "kind": "paper",
                  "paper": "with fewer parallel envs the curve fluctuates more", "rule": "-",
                  "n": per_e, "t": None, "statistic": "-", "verdict": "not tested",
                  "why": "no test of the curves' fluctuation (fig5.png)"}
    if len(envs) < 2:
        return [{**claim, "rule": RULE, "n": per_e, "t": None, "statistic": stat or "-",
                 "verdict": "not run", "why": "fewer than two values of E"}, fluctuates]
    best = {e: best_returns(root, "fig5", "TAGRL", E=e) for e in envs}
    tests = [_slope_on_e(HELD_OUT, {e: scores(rows, "TAGRL", E=e) for e in envs}, stat),
             _slope_on_e(BEST, best, "; ".join(f"E = {e}: {fmt_seeds(v)}"
                                               for e, v in best.items()))]
    leave_out = []
    for e in envs:  # the trend without each E: does one E carry it?
        rest = {k: scores(rows, "TAGRL", E=k) for k in envs if k != e}
        if len(rest) >= 2:
            t = _slope_on_e(HELD_OUT, rest, "")
            leave_out.append({"without_E": e, "slope": t["slope"], "p_raw": t["p_raw"]})
    row = compare({**claim, "sensitivity": leave_out}, tests)
    carried = [x["without_E"] for x in leave_out
               if x["p_raw"] >= ALPHA or _sign(x["slope"]) != tests[0]["ahead"]]
    row["note"] = ("; held-out return without one E: "
                   + ", ".join(f"without {x['without_E']} slope {x['slope']:+.3f} "
                               f"(p {x['p_raw']:.2g})" for x in leave_out)
                   + (f" -- the trend rests on E = {', '.join(map(str, carried))}"
                      if carried and tests[0]["p_raw"] < ALPHA else ""))
    return [row, fluctuates, *fig5_update_claims(root, envs)]


def _slope_on_e(measure: str, by_e: dict[int, list[float]], statistic: str) -> dict[str, Any]:
    """The OLS slope of the runs' values on log2 E (the paper's direction: positive)."""
    if sum(bool(v) for v in by_e.values()) < 2:
        return {"measure": measure, "test": "OLS slope", "n": [len(v) for v in by_e.values()],
                "statistic": "-", "t": None, "p_raw": None, "ahead": 0, "fewest": 0,
                "missing": "fewer than two values of E with runs", "slope": 0.0}
    x = np.log2([e for e, v in by_e.items() for _ in v])
    y = [y for v in by_e.values() for y in v]
    t = slope_test(measure, x, y, min((len(v) for v in by_e.values()), default=0), statistic)
    t["statistic"] = f"{statistic} (slope {t['slope']:+.3f} per doubling)" if statistic else ""
    return t


def fig5_update_claims(root: Path, envs: list[int]) -> list[dict[str, Any]]:
    """Fig. 5 at equal update counts: for each E and the next E of the grid, the held-out
    return of the checkpoints kept at one update by runs of both (a run keeps one per
    102,400 env-steps, so E and 2E meet where the smaller has taken twice the env-steps; of
    such updates the one with the most runs on both sides, then the latest), the larger E
    ahead by Welch's test over those runs. One measure: the training return at an update is
    not kept."""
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
                 "figure": "Fig. 5", "kind": "paper",
                 "paper": "with fewer parallel envs the curve reaches a lower reward (at the "
                          f"same update: {big} against {small} envs"
                          + ("" if u is None else f", update {u}") + ")"}
        if u is None:
            out.append({**claim, "rule": RULE, "n": [0, 0], "statistic": "-",
                        "t": None, "verdict": "not run",
                        "why": "no update at which runs of both kept a checkpoint"})
            continue
        out.append(compare(claim, [welch_test(HELD_OUT, at(big, u), at(small, u),
                                              (f"E = {big}", f"E = {small}"))]))
    return out


def strata_test(measure: str, strata: dict[Any, tuple[list[float], list[float]]],
                names: tuple[str, str]) -> dict[str, Any]:
    """The two-sided stratified Welch test of a against b over the strata where both ran."""
    both = {k: v for k, v in strata.items() if v[0] and v[1]}
    n = [sum(len(a) for a, _ in both.values()), sum(len(b) for _, b in both.values())]
    stat = "; ".join(f"E = {k}: {fmt_seeds(a)} vs {fmt_seeds(b)}" for k, (a, b) in both.items())
    diff, t, p = stratified_welch(list(both.values()))
    _, _, p_back = stratified_welch([(b, a) for a, b in both.values()])
    return {"measure": measure, "test": STRATA, "n": n,
            "statistic": (f"{names[0]} vs {names[1]}: {stat} (difference {diff:+.3f})"
                          if stat else "-"),
            "t": _finite(t), "p_raw": _two_sided(p, p_back), "ahead": _sign(t),
            "fewest": min((min(len(a), len(b)) for a, b in both.values()), default=0),
            "missing": None if both else f"no cell with runs of both {names[0]} and "
                                         f"{names[1]}"}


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
            held = {e: (scores(rows, "TAGRL", t_max=t_max, E=e),
                        scores(rows, control, t_max=t_max, E=e)) for e in envs}
            best = {e: (best_returns(root, "fig6", "TAGRL", t_max=t_max, E=e),
                        best_returns(root, "fig6", control, t_max=t_max, E=e)) for e in envs}
            claim = _control_claim({"id": f"fig6.tagrl_beats_{_slug(control)}_t{t_max}",
                                    "figure": "Fig. 6", "paper": text}, control)
            out.append(compare(claim, [strata_test(HELD_OUT, held, ("TAGRL", control)),
                                       strata_test(BEST, best, ("TAGRL", control))]))
    out.append(fig6_growth_claim(root, rows))
    out.append(fig6_memory_claim(root))
    return out


def fig6_memory_claim(root: Path) -> dict[str, Any]:
    """The out-of-memory cell (t_max 500, E 512) from every folder that ran it, each run
    (method, seed) once, decided only by runs under a memory cap (RLIMIT_AS): a run that
    merely planned its memory against what was available could not run out. What is measured
    is this machine's CPU memory, not the paper's GPU memory."""
    cells = read_csv(root, "fig6", "fig6_cells.csv") or []
    runs: dict[tuple[str, str], dict[str, Any]] = {}
    for r in cells:
        if (r["t_max"], r["E"]) == ("500", "512"):
            key = (r["method"], r["seed"])
            capped = r.get("memory_rule", "").startswith("cap")
            if key not in runs or capped:  # a capped rerun of a seed replaces its first run
                runs[key] = r
    wall = list(runs.values())

    def how(method: str) -> str:
        mine = [r for r in wall if r["method"] == method]
        capped = [r for r in mine if r.get("memory_rule", "").startswith("cap")]
        peaks = [float(r["peak_rss_bytes"]) / 2**30 for r in mine if r.get("peak_rss_bytes")]
        return (f"{method}: {len(mine)} runs, {len(capped)} under a cap"
                + (f" ({sum(r['status'] == 'ok' for r in capped)} completed)" if capped else "")
                + (f", peak RSS {_span(peaks)} GiB" if peaks else ""))

    claim = {"id": "fig6.oc_mappo_out_of_memory_t500_e512", "figure": "Fig. 6", "kind": "paper",
             "paper": "OC-MAPPO runs out of memory at t_max 500, E = 512; TAGRL does not",
             "rule": f"the cell's runs under a memory cap (CPU, this machine), each run once: "
                     f"every OC-MAPPO run out of memory and every TAGRL run completes, >= "
                     f"{MIN_SEEDS} capped runs per method", "n": [len(wall)], "t": None,
             "statistic": "; ".join(how(m) for m in ("TAGRL", "OC-MAPPO")
                                    if any(r["method"] == m for r in wall)) or "-"}
    capped = {m: [r["status"] for r in wall if r["method"] == m
                  and r.get("memory_rule", "").startswith("cap")] for m in ("TAGRL", "OC-MAPPO")}
    if not any(r["method"] == "OC-MAPPO" for r in wall):
        return {**claim, "verdict": "not run", "why": "the cell was not in the grid"}
    if min(len(v) for v in capped.values()) < MIN_SEEDS:
        return {**claim, "verdict": "inconclusive",
                "why": f"fewer than {MIN_SEEDS} runs per method under a memory cap; the others "
                       "planned their memory against what was available and could not run out"}
    ok = (all(s == "out_of_memory" for s in capped["OC-MAPPO"])
          and all(s == "ok" for s in capped["TAGRL"]))
    return {**claim, "verdict": "agrees" if ok else "disagrees",
            "why": "from the capped runs' status"}


def _span(x: list[float]) -> str:
    lo, hi = f"{min(x):.2f}", f"{max(x):.2f}"
    return lo if lo == hi else f"{lo}-{hi}"


def fig6_growth_claim(root: Path, rows: Rows) -> dict[str, Any]:
    """TAGRL's lead over OC-MAPPO (the difference of the cell's mean returns) rising with
    t_max: the OLS slope over the cells on log2 t_max, on both measures."""
    cells = sorted({(int(r["t_max"]), int(r["E"])) for r in rows})
    claim = {"id": "fig6.tagrl_lead_grows_with_t_max", "figure": "Fig. 6", "kind": "paper",
             "paper": "when the search time is longer, TAGRL is ahead of OC-MAPPO by more"}
    tests = []
    for measure, get in ((HELD_OUT, lambda m, **c: scores(rows, m, **c)),
                         (BEST, lambda m, **c: best_returns(root, "fig6", m, **c))):
        lead, t_maxes, fewest = [], [], []
        for t_max, e in cells:
            a, b = get("TAGRL", t_max=t_max, E=e), get("OC-MAPPO", t_max=t_max, E=e)
            if a and b:
                lead.append(float(np.mean(a) - np.mean(b)))
                t_maxes.append(t_max)
                fewest.append(min(len(a), len(b)))
        by_t: dict[int, list[float]] = {}
        for t, d in zip(t_maxes, lead, strict=True):
            by_t.setdefault(t, []).append(d)
        stat = "; ".join(f"t_max {t}: {np.mean(d):+.3f}" for t, d in by_t.items())
        if len(by_t) < 2:
            if not tests:  # the headline measure: no claim without it
                return {**claim, "rule": RULE, "n": [len(lead)], "t": None,
                        "statistic": stat or "-", "verdict": "not run",
                        "why": "fewer than two values of t_max with both methods"}
            tests.append({"measure": measure, "test": "OLS slope", "n": [len(lead)],
                          "statistic": "-", "t": None, "p_raw": None, "ahead": 0,
                          "fewest": 0, "missing": "fewer than two values of t_max"})
            continue
        t = slope_test(measure, np.log2(t_maxes), lead, min(fewest),
                       f"mean lead by t_max: {stat}")
        t["statistic"] += f" (slope {t['slope']:+.3f} per doubling)"
        tests.append(t)
    return compare(claim, tests)


def fig7_claims(root: Path) -> list[dict[str, Any]]:
    """TAGRL ahead of OC-MAPPO, and of each matched control, with 2, 3 and 5 UAVs."""
    rows = read_csv(root, "fig7", "fig7_eval.csv")
    return [compare(_control_claim({"id": f"fig7.tagrl_beats_{_slug(control)}_n{n}",
                                    "figure": "Fig. 7",
                                    "paper": f"TAGRL is robust to the number of UAVs: ahead "
                                             f"with {n} UAVs"}, control),
                    _both(root, "fig7", rows, "TAGRL", control, N=n))
            for n in (2, 3, 5) for control in (m.name for m in CONTROLS)]


def _slug(method: str) -> str:
    """A method's name as a claim id's part: OC-MAPPO-matched-samples -> oc_mappo_matched_..."""
    return method.lower().replace("-", "_")


CLAIMS: tuple[Callable[[Path], list[dict[str, Any]]], ...] = (
    fig4_claims, fig5_claims, fig6_claims, fig7_claims)


def compute(root: Path) -> list[dict[str, Any]]:
    """Every claim of root's CSVs, judged as one family (`judged`)."""
    return judged([c for make in CLAIMS for c in make(root)])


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
        try:
            files[results_md] = updated(results_md.read_text(), "claims", lines)
        except ValueError as exc:
            raise ValueError(f"{results_md}: {exc}") from None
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
