"""`tagrl.results.compare`: two policies paired from committed episodes.csv files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagrl.results.suite import read_episodes, write_episodes
from tagrl.results import compare
from tagrl.results.headline import read_rows
from tests.support.configs import REPO

SEARCH = REPO / "docs/results/search/steps-5seeds-2048"


def test_against_a_baseline_it_gives_the_committed_table_exactly():
    """From episodes.csv alone, the suite table's paired cells (overall and every stratum)
    come back to the last digit: the committed per-episode data is enough to recompute it."""
    episodes = read_episodes(SEARCH / "episodes.csv")
    model = compare.runs_of(episodes, "model: base", "mode", "episodes.csv")
    committed = next(r for r in read_rows(SEARCH / "ablations.csv") if r["actions"] == "mode")
    for baseline in ("sweep", "greedy"):
        rows = compare.compare(model, compare.runs_of(episodes, baseline, "mode", ""),
                               ["spread", "distance"])
        want = [committed["paired"][baseline]] + [
            st["paired"][baseline] for key in ("spread", "distance")
            for st in committed["strata"][key]]
        assert len(rows) == len(want) == 7
        for row, cell in zip(rows, want, strict=True):
            for measure in ("found_rate", "mean_time_to_find"):
                np.testing.assert_allclose(row["paired"][measure]["crossed"],
                                           cell[measure]["crossed"], rtol=1e-5)


def _write(tmp_path: Path, name: str, shift: float, episodes: int = 300,
           spread_seed: int = 0) -> Path:
    """Three seeds of a policy on a suite: which episodes are found and how fast is mostly the
    episode's (as with trained seeds), a little each seed's; `shift` steps slower."""
    drawn = np.random.default_rng(spread_seed)
    spread, distance = drawn.uniform(4, 12, episodes), drawn.uniform(8, 70, episodes)
    hard, when = drawn.uniform(size=episodes), drawn.normal(60, 10, episodes)
    rng = np.random.default_rng(len(name))
    runs = {}
    for seed in range(3):
        found = (hard < 0.8) ^ (rng.uniform(size=episodes) < 0.02)
        runs[("model: base", "mode", seed)] = {
            "found": found,
            "time_to_find": np.where(found, (when + shift + rng.normal(0, 1, episodes)).round(),
                                     -1),
            "expected_detections": found * 0.9, "return": found * 0.9, "spread": spread,
            "distance": distance, "drift": np.zeros(episodes)}
    return write_episodes(runs, tmp_path / f"{name}.csv")


def test_a_policy_against_itself_is_unchanged(tmp_path, capsys):
    path = _write(tmp_path, "a", 0.0)
    compare.main([str(path), str(path), "--out", str(tmp_path / "t.md")])
    out = capsys.readouterr().out
    assert "Overall: unchanged" in out
    assert "| all | - | 300 | +0.000 [" in out
    assert (tmp_path / "t.md").read_text() == out


def test_a_slower_policy_is_worse_on_time(tmp_path, capsys):
    compare.main([str(_write(tmp_path, "slow", 6.0)), str(_write(tmp_path, "b", 0.0)),
                  "--by", ""])
    out = capsys.readouterr().out
    assert "slow.csv` (3 seeds) minus model: base of `" in out
    assert "time to find worse" in out


@pytest.mark.parametrize(("make_b", "args", "message"), [
    (lambda t: _write(t, "b", 0.0, episodes=200), [], "are not the same episodes"),
    (lambda t: _write(t, "b", 0.0, spread_seed=1), [], "are not the same episodes"),
    (lambda t: _write(t, "b", 0.0), ["--b-policy", "model: wide"], "has no runs of 'model: wide'"),
    (lambda t: t / "missing.csv", [], "cannot read the episodes"),
])
def test_bad_inputs_are_one_line(tmp_path, make_b, args, message):
    with pytest.raises(SystemExit) as err:
        compare.main([str(_write(tmp_path, "a", 0.0)), str(make_b(tmp_path)), *args])
    assert message in str(err.value) and "\n" not in str(err.value)
