"""tagrl.results.headline: a policy block generated from a suite's CSV, checked for staleness
like the claims, its verdict sentence computed from the paired verdicts; the committed tables
and the README's summary of them (`--tables`)."""

from __future__ import annotations

import numpy as np

from tagrl.results import headline
from tagrl.results.suite import paired_against, write_suite
from tests.support.configs import REPO


def episodes(rng, n, found_p, time_mean):
    found = rng.uniform(size=n) < found_p
    return {"found": found, "time_to_find": np.where(found, rng.normal(time_mean, 5, n), -1),
            "expected_detections": found.astype(float), "return": found.astype(float),
            "spread": rng.uniform(4, 12, n), "distance": rng.uniform(0, 60, n),
            "drift": np.zeros(n)}


def suite_csv(tmp_path, model_found=0.9):
    rng = np.random.default_rng(0)
    n = 400
    models = [episodes(np.random.default_rng(s), n, model_found, 50) for s in range(3)]
    bases = {"sweep": episodes(rng, n, 0.5, 70), "greedy": episodes(rng, n, 0.88, 52),
             "planner": episodes(rng, n, 0.9, 50)}

    def row(name, actions, seeds, ep):
        interval = [float(ep["found"].mean())] * 3
        time_ = [float(ep["time_to_find"][ep["found"]].mean())] * 3
        return {"policy": name, "actions": actions, "seeds": seeds, "episodes": n,
                "interval": "-", "mean_return": interval, "expected_detections": interval,
                "found_rate": interval, "mean_time_to_find": time_,
                "seconds_per_decision": 1e-5}

    model = row("model", "mode", 3, models[0])
    model["paired"] = {b: paired_against(models, ep) for b, ep in bases.items()}
    rows = [model, row("model", "sampled", 3, models[1])]
    rows += [row(b, "-", 1, ep) for b, ep in bases.items()]
    write_suite(rows, tmp_path, "suite")
    return tmp_path / "suite.csv"


def test_the_block_is_generated_and_checked(tmp_path, capsys):
    csv_path = suite_csv(tmp_path)
    page = tmp_path / "README.md"
    page.write_text("intro\n<!-- policy:begin (generated) -->\nold\n<!-- policy:end -->\nafter\n")
    args = [str(csv_path), "--page", str(page), "--block", "policy", "--beat", "sweep,greedy"]
    assert headline.main([*args, "--check"]) == 1  # "old" is not what the CSV gives
    assert headline.main(args) == 0
    text = page.read_text()
    assert text.startswith("intro\n<!-- policy:begin (generated) -->\n")
    assert text.endswith("<!-- policy:end -->\nafter\n") and "old" not in text
    assert "| model (3 seeds) |" in text and "| sweep |" in text
    assert text.count("| model") == 1  # the sampled-action row stays in the CSV
    assert headline.main([*args, "--check"]) == 0
    sweep = next(line for line in text.splitlines() if line.startswith("| sweep | +"))
    assert sweep.count("better") == 2  # far ahead of the sweep on both measures
    verdict = next(line for line in text.splitlines() if "on both measures" in line)
    rows = headline.read_rows(csv_path)
    greedy = rows[0]["paired"]["greedy"]
    wins = greedy["found_rate_verdict"] == greedy["time_verdict"] == "better"
    assert ("yes" in verdict) == wins  # computed from the verdicts, not typed
    assert "The gap to the planner" in text


def test_bad_inputs_are_one_line(tmp_path, capsys):
    csv_path = suite_csv(tmp_path)
    page = tmp_path / "page.md"
    page.write_text("no markers\n")
    assert headline.main([str(csv_path), "--page", str(page), "--block", "x"]) == 2
    assert capsys.readouterr().err.strip() == (
        "headline: no x markers (<!-- x:begin ... --> and <!-- x:end -->)")
    page.write_text("<!-- x:begin -->\n<!-- x:end -->\n")
    assert headline.main([str(csv_path), "--page", str(page), "--block", "x",
                          "--beat", "sector"]) == 2
    assert "--beat: sector not among the comparisons" in capsys.readouterr().err
    assert headline.main([str(tmp_path / "none.csv"), "--page", str(page), "--block", "x"]) == 2


def test_the_tables_and_their_summary_are_generated_and_checked(tmp_path, capsys):
    """--tables: each table's block in its page, one summary row each in the summary page,
    the links relative to it."""
    suite_csv(tmp_path / "runs")
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "results.md").write_text("<!-- a:begin -->\n<!-- a:end -->\n")
    (tmp_path / "README.md").write_text("# x\n<!-- summary:begin (g) -->\n<!-- summary:end -->\n")
    spec = tmp_path / "tables.yaml"
    spec.write_text("summary: README.md\ntables:\n  a:\n    config: configs/a.yaml\n"
                    "    suite_name: held-out\n    suite: runs/suite.csv\n"
                    "    beat: [sweep]\n    page: docs/results.md\n    anchor: the-a\n"
                    "    block: a\n")
    assert headline.main(["--tables", str(spec), "--check"]) == 1
    assert headline.main(["--tables", str(spec)]) == 0
    assert headline.main(["--tables", str(spec), "--check"]) == 0
    assert "| model (3 seeds) |" in (tmp_path / "docs" / "results.md").read_text()
    row = next(line for line in (tmp_path / "README.md").read_text().splitlines()
               if line.startswith("| a ("))
    assert "| sweep: yes |" in row and "[results.md](docs/results.md#the-a)" in row
    spec.write_text("tables: [1]\n")
    assert headline.main(["--tables", str(spec)]) == 2
    assert "needs `summary` (a page) and `tables`" in capsys.readouterr().err


def test_the_committed_tables_and_the_readme_summary_are_their_suites():
    """docs/results.md's search and drift blocks and README.md's summary are what the
    committed suites give (regenerate with the command the failure prints)."""
    assert headline.main(["--tables", str(REPO / "docs/results/tables.yaml"), "--check"]) == 0
