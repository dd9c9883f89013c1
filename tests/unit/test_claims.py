"""The evidence's arithmetic: t-intervals and Welch's test against plain formulas, the matched
controls' settings, and the claims' verdicts (computed from CSVs; docs/results.md's table is
the one the checked-in CSVs give)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats as sstats

from tagrl.config import load_config
from tagrl.reproduce import claims
from tagrl.reproduce.context import QUICK, Context, Scale
from tagrl.reproduce.methods import MATCHED_SAMPLES, MATCHED_UPDATES, by_names
from tagrl.rl.schedule import Schedule
from tagrl.results.stats import fmt_seeds, stratified_welch, t_ci, welch


def test_t_interval_against_the_textbook_formula():
    x = [0.866, 0.90, 0.92, 0.947, 0.93]
    mean = sum(x) / 5
    sd = math.sqrt(sum((v - mean) ** 2 for v in x) / 4)
    half = 2.776445 * sd / math.sqrt(5)  # t(0.975, 4 df), from a table
    est, lo, hi = t_ci(x)
    assert (est, lo, hi) == pytest.approx((mean, mean - half, mean + half), abs=1e-6)
    # two seeds: the interval is wide (t(0.975, 1) = 12.706), not the min-max
    est, lo, hi = t_ci([0.3, 0.5])
    assert hi - lo == pytest.approx(2 * 12.7062 * 0.1, rel=1e-4)  # sd / sqrt(2) = 0.1
    assert t_ci([]) is None and t_ci([0.4]) == (0.4, 0.4, 0.4)
    assert fmt_seeds([0.4]) == "0.400 (n=1)" and fmt_seeds([]) == "-"
    assert fmt_seeds(x).endswith("(t, n=5)")


def test_welch_against_the_welch_satterthwaite_formula():
    rng = np.random.default_rng(3)
    a, b = rng.normal(1.0, 0.3, 7), rng.normal(0.7, 0.6, 5)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    t = (a.mean() - b.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    got_t, got_p = welch(a, b)
    assert got_t == pytest.approx(t) and got_p == pytest.approx(sstats.t.sf(t, df))
    assert math.isnan(welch([1.0], [0.0, 1.0])[1])


def test_stratified_welch_against_the_plain_formula():
    rng = np.random.default_rng(5)
    strata = [(rng.normal(1.0, 0.2, 5), rng.normal(0.8, 0.4, 6)),
              (rng.normal(0.3, 0.1, 5), rng.normal(0.4, 0.1, 5))]
    diff = sum(a.mean() - b.mean() for a, b in strata) / 2
    v = [x.var(ddof=1) / x.size for pair in strata for x in pair]
    dfs = [x.size - 1 for pair in strata for x in pair]
    se = math.sqrt(sum(v)) / 2
    df = sum(v) ** 2 / sum(vi * vi / d for vi, d in zip(v, dfs, strict=True))
    got = stratified_welch(strata)
    assert got == pytest.approx((diff, diff / se, sstats.t.sf(diff / se, df)))
    # one stratum is Welch's test; a stratum with one value on a side gives no test
    assert stratified_welch(strata[:1])[1:] == pytest.approx(welch(*strata[0]))
    assert all(math.isnan(x) for x in stratified_welch([([0.1], [0.2, 0.3])]))


def test_matched_controls_match_samples_and_updates(tmp_path):
    ctx = Context(out=tmp_path, configs=Path("configs"), say=print, memory_limit=1 << 40,
                  eval_episodes=4, quick=False, paper=False,
                  methods=by_names(["TAGRL", "OC-MAPPO", MATCHED_SAMPLES.name,
                                    MATCHED_UPDATES.name]))
    runs = {r.method: r for r in ctx.runs(Scale(1, 1))}
    cfg = {m: load_config(r.config, r.settings()) for m, r in runs.items()}
    sch = {m: Schedule.of(c) for m, c in cfg.items()}
    # matched samples: TAGRL's env-steps per update (256 envs x 40 steps = 52 x 200 nearly)
    assert cfg[MATCHED_SAMPLES.name].tagrl.num_envs == 51
    assert sch[MATCHED_SAMPLES.name].env_steps_per_update == pytest.approx(
        sch["TAGRL"].env_steps_per_update, rel=0.01)
    # matched updates: OC-MAPPO's samples, G x the minibatches (TAGRL's gradient steps/sample)
    grads = {m: c.ppo.num_minibatches / sch[m].env_steps_per_update for m, c in cfg.items()}
    assert grads[MATCHED_UPDATES.name] == pytest.approx(grads["TAGRL"])
    assert grads["OC-MAPPO"] == pytest.approx(grads["TAGRL"] / 5)
    # every method keeps a checkpoint per the same number of env-steps
    every = {m: r.checkpoint_every * sch[m].env_steps_per_update for m, r in runs.items()}
    assert max(every.values()) / min(every.values()) < 1.01
    with pytest.raises(ValueError, match="--methods: PPO"):
        by_names(["PPO"])
    assert QUICK  # the tiny scenario stays defined


def write_eval(path: Path, runs: dict[str, list[float]], **cell) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["method", "seed", *cell, "return"])
        w.writeheader()
        for method, values in runs.items():
            for seed, v in enumerate(values):
                w.writerow({"method": method, "seed": seed, **cell,
                            "return": json.dumps([v, v, v])})


def test_verdicts_follow_the_decision_rule(tmp_path):
    rng = np.random.default_rng(0)
    write_eval(tmp_path / "fig4_eval.csv", {
        "TAGRL": list(0.9 + 0.02 * rng.standard_normal(5)),
        "OC-MAPPO": list(0.5 + 0.02 * rng.standard_normal(5)),  # far below: agrees
        "OC-MAPPO-matched-samples": list(1.1 + 0.02 * rng.standard_normal(5)),  # above
        "OC-MAPPO-matched-updates": list(0.9 + 0.02 * rng.standard_normal(4)),  # n = 4
    })
    got = {c["id"]: c for c in claims.compute(tmp_path)}
    c = got["fig4.tagrl_beats_oc_mappo"]  # no curves: the best training return is not run
    assert c["verdict"] == "agrees" and c["p_raw"] < 1e-6 and c["p_raw"] <= c["p_adjusted"]
    assert c["measure"] == "held-out return" and "best training return: not run" in c["why"]
    # a control above TAGRL: the paper says nothing of our controls, so no "disagrees"
    assert got["fig4.tagrl_beats_oc_mappo_matched_samples"]["verdict"] == "control ahead"
    c = got["fig4.tagrl_beats_oc_mappo_matched_updates"]
    assert c["verdict"] == "inconclusive" and c["n"] == [5, 4] and "fewer than 5" in c["why"]
    assert got["fig4.tagrl_needs_less_memory"]["verdict"] == "not run"
    assert got["fig4.tagrl_learns_faster"]["verdict"] == "not tested"
    assert got["fig7.tagrl_beats_oc_mappo_n2"]["verdict"] == "not run"
    # overlapping methods with enough seeds: inconclusive, with both p-values
    write_eval(tmp_path / "fig4_eval.csv", {"TAGRL": [0.5, 0.6, 0.7, 0.55, 0.65],
                                            "OC-MAPPO": [0.52, 0.62, 0.68, 0.57, 0.6]})
    c = {c["id"]: c for c in claims.compute(tmp_path)}["fig4.tagrl_beats_oc_mappo"]
    assert c["verdict"] == "inconclusive" and "Holm" in c["why"]


def test_holm_and_the_family_against_the_textbook_procedure():
    """Holm's step-down: the i-th smallest of m p-values times (m - i + 1), kept monotone,
    capped at 1; a test decisive alone is not decisive in a family that dilutes it."""
    p = [0.01, 0.04, 0.03, 0.005]
    assert claims.holm(p) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert claims.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])

    def row(i, p_raw):
        return {"id": str(i), "tests": [{"measure": "m", "p_raw": p_raw, "ahead": 1,
                                         "fewest": 5, "n": [5, 5], "missing": None}]}

    alone = claims.judged([row(0, 0.02)])[0]
    assert alone["verdict"] == "agrees" and alone["p_adjusted"] == pytest.approx(0.02)
    family = claims.judged([row(0, 0.02), *(row(i, 0.5) for i in range(1, 5))])
    assert family[0]["verdict"] == "inconclusive" and family[0]["p_adjusted"] == 0.1


def test_a_claim_whose_measures_decide_differently_is_measure_dependent():
    both = {"id": "x", "tests": [
        {"measure": "held-out return", "p_raw": 1e-6, "ahead": 1, "fewest": 5, "n": [5, 5],
         "missing": None},
        {"measure": "best training return", "p_raw": 0.6, "ahead": -1, "fewest": 5,
         "n": [5, 5], "missing": None}]}
    c = claims.judged([both])[0]
    assert c["verdict"] == "measure-dependent"
    assert c["why"].startswith("held-out return: agrees, p 1e-06")
    assert "best training return: inconclusive" in c["why"]


def test_fig6_compares_within_each_e_and_reads_the_wall_cell_from_every_folder(tmp_path):
    """Within-E comparisons (a level that differs by E does not hide a lead), the lead's
    growth with t_max over the cells, and the out-of-memory cell from the grid and from a
    cell run apart (fig6-wall/), whose eval rows the grid's claims do not count twice."""
    grid, wall = tmp_path / "fig6", tmp_path / "fig6-wall"
    grid.mkdir(), wall.mkdir()
    rng = np.random.default_rng(1)
    rows = []  # (method, seed, t_max, E, return): TAGRL's lead 0.05 * log2(t_max / 50)
    for t_max in (50, 100, 200, 500):
        for e, level in ((32, 0.8), (512, 0.2)):  # E's level differs by far more than a lead
            for seed in range(5):
                noise = 0.01 * rng.standard_normal(2)
                lead = 0.05 * math.log2(t_max / 50)
                rows += [("TAGRL", seed, t_max, e, level + lead + noise[0]),
                         ("OC-MAPPO", seed, t_max, e, level + noise[1])]
    with (grid / "fig6_eval.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "seed", "t_max", "E", "return"])
        w.writerows((m, s, t, e, json.dumps([r, r, r])) for m, s, t, e, r in rows)
    # the grid's runs planned their memory (no cap); fig6-wall reran seeds 0-3 under a cap
    for folder, status, seeds, rule in ((grid, "ok", range(5), "plan vs available"),
                                        (wall, "out_of_memory", range(4), "cap (RLIMIT_AS)")):
        with (folder / "fig6_cells.csv").open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["method", "seed", "t_max", "E", "status", "memory_bytes",
                        "memory_rule", "peak_rss_bytes"])
            w.writerows((m, s, 500, 512, "ok" if m == "TAGRL" else status, 2**34, rule,
                         2**31) for m in ("TAGRL", "OC-MAPPO") for s in seeds)
    with (wall / "fig6_eval.csv").open("w", newline="") as f:
        csv.writer(f).writerows([["method", "seed", "t_max", "E", "return"],
                                 ["TAGRL", 0, 500, 512, json.dumps([-9.0] * 3)]])
    got = {c["id"]: c for c in claims.judged(claims.fig6_claims(tmp_path))}
    c = got["fig6.tagrl_beats_oc_mappo_t100"]
    assert c["verdict"] == "agrees" and c["n"] == [10, 10]  # fig6-wall's -9.0 left out
    assert got["fig6.tagrl_beats_oc_mappo_matched_samples_t100"]["verdict"] == "not run"
    c = got["fig6.tagrl_lead_grows_with_t_max"]
    assert c["verdict"] == "agrees" and c["n"] == [8]
    assert "+0.050 per doubling" in c["statistic"]
    c = got["fig6.oc_mappo_out_of_memory_t500_e512"]  # each (method, seed) once: 10 runs
    assert c["verdict"] == "inconclusive" and c["n"] == [10]  # 4 capped runs: fewer than 5
    assert "OC-MAPPO: 5 runs, 4 under a cap (0 completed)" in c["statistic"]
    with (wall / "fig6_cells.csv").open("a", newline="") as f:  # a fifth capped seed
        csv.writer(f).writerows((m, 4, 500, 512, "ok" if m == "TAGRL" else "out_of_memory",
                                 2**34, "cap (RLIMIT_AS)", 2**31) for m in ("TAGRL", "OC-MAPPO"))
    c = claims.fig6_memory_claim(tmp_path)
    assert c["verdict"] == "agrees" and c["n"] == [10]


def test_fig5_at_equal_updates_compares_the_checkpoints_both_kept(tmp_path):
    """E and 2E meet where both kept a checkpoint: the update with the most runs on both
    sides (then the latest), each side's returns at it, Welch's test; fewer than 5 runs on a
    side is inconclusive, no shared update not run."""
    heldout = []  # (E, seed, update, return)
    for seed in range(5):
        d = 0.01 * seed
        heldout += [(16, seed, 160, 0.5 + d), (16, seed, 190, 0.6 + d)]
        heldout += [(32, seed, 40, 0.35 + d), (32, seed, 80, 0.4 + d), (32, seed, 160, 0.8 + d)]
        heldout += [(64, seed, 40, 0.3 + d)] + [(64, seed, 80, 0.9 + d)] * (seed < 3)
    with (tmp_path / "fig5_heldout.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["experiment", "method", "seed", "E", "update", "return"])
        w.writerows(("fig5", "TAGRL", s, e, u, r) for e, s, u, r in heldout)
    got = {c["id"]: c for c in claims.judged(
        claims.fig5_update_claims(tmp_path, [16, 32, 64, 128]))}
    c = got["fig5.more_envs_learn_better_per_update_e16_e32"]
    assert c["verdict"] == "agrees" and "update 160" in c["paper"]  # 0.80-0.84 vs 0.5
    c = got["fig5.more_envs_learn_better_per_update_e32_e64"]  # 40: all five runs of each
    assert c["n"] == [5, 5] and "update 40" in c["paper"] and c["verdict"] == "disagrees"
    assert got["fig5.more_envs_learn_better_per_update_e64_e128"]["verdict"] == "not run"


def test_the_results_page_shows_the_claims_the_checked_in_csvs_give(capsys):
    """docs/results/claims.json and docs/results.md's claims table are regenerated from the
    CSVs under docs/results/; any difference fails (regenerate with the printed command)."""
    code = claims.main(["docs/results", "--results-md", "docs/results.md", "--check"])
    assert code == 0, capsys.readouterr().err


def test_the_claims_command_reports_bad_input(tmp_path, capsys):
    page = tmp_path / "page.md"
    page.write_text("no markers\n")
    assert claims.main([str(tmp_path), "--results-md", str(page)]) == 2
    assert "no claims markers" in capsys.readouterr().err


def test_a_run_under_a_memory_cap_that_does_not_fit_is_reported_as_measured(tmp_path):
    """--memory-cap-gb: each run's process gets RLIMIT_AS; tagrl's memory preflight reads the
    cap, and a process that still fails to allocate, or is killed, reads as out of memory."""
    import subprocess
    import sys

    from tagrl.launch import _capped
    from tagrl.reproduce.runs import _out_of_memory

    probe = ("import numpy as np\nfrom tagrl.resources import available_memory_bytes\n"
             "print(available_memory_bytes() // 2**20, flush=True)\n"
             "np.ones(2**33, np.uint8)\n")  # 8 GiB: over the cap
    cap = 3 << 30
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          preexec_fn=_capped(cap))
    assert proc.returncode == 1 and int(proc.stdout.split()[0]) < 3 << 10  # MiB, under the cap
    assert _out_of_memory(proc.returncode, proc.stderr) == "allocation failed"
    assert _out_of_memory(2, "error: ... plan 9 MiB ... but 3 MiB are available") == "preflight"
    assert _out_of_memory(-9, "") == "killed (SIGKILL)"
    assert _out_of_memory(1, "RuntimeError: something else") is None


def test_fig5_says_when_one_e_carries_the_trend(tmp_path):
    """Flat returns for E = 16..64 and a jump at 128: the slope over all four is decisive,
    without E = 128 it is not, and the row names it; "fluctuates more" is not tested."""
    rng = np.random.default_rng(2)
    with (tmp_path / "fig5_eval.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "seed", "E", "return"])
        for e, level in ((16, 0.5), (32, 0.5), (64, 0.5), (128, 0.9)):
            for seed in range(5):
                v = level + 0.01 * rng.standard_normal()
                w.writerow(["TAGRL", seed, e, json.dumps([v, v, v])])
    got = {c["id"]: c for c in claims.judged(claims.fig5_claims(tmp_path))}
    c = got["fig5.more_envs_learn_better"]
    assert c["verdict"] == "agrees" and "the trend rests on E = 128" in c["why"]
    left = {x["without_E"]: x for x in c["sensitivity"]}
    assert left[128]["p_raw"] > 0.05 and left[16]["p_raw"] < 0.05
    assert got["fig5.fewer_envs_fluctuate_more"]["verdict"] == "not tested"
