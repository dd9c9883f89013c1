"""benchmarks/search_ablations.py: the held-out curve over the checkpoints runs kept, and its
argument checks."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import pytest

from benchmarks import search_ablations
from benchmarks.search_ablations import curve
from tests.support.configs import REPO, tiny, tiny_config
from tests.support.runs import inline_trainer


def test_curve_scores_every_update_all_seeds_kept(tmp_path):
    finals = []
    for seed in (0, 1):
        cfg = tiny_config(tmp_path / f"seed{seed}", *tiny(
            f"train.seed={seed}", "train.total_env_steps=160", "train.checkpoint_every=1",
            "train.keep_checkpoints=2"))
        inline_trainer(cfg).run()
        finals.append(tmp_path / f"seed{seed}" / "checkpoint.pt")
    for part in ("pt", "json"):  # seed 1 no longer keeps update 4
        (tmp_path / "seed1" / "checkpoints" / f"update-00000004.{part}").unlink()

    table = curve(tmp_path, {"tiny": finals}, episodes=8)
    rows = list(csv.DictReader((tmp_path / "curve.csv").open()))
    assert [r["update"] for r in rows] == ["3"]  # the one update both seeds kept
    assert rows[0]["seeds"] == "2" and rows[0]["env_steps"] == "120"  # 3 x 8 envs x 5 steps
    mean, low, high = json.loads(rows[0]["found_rate"])
    assert low <= mean <= high and 0.0 <= mean <= 1.0
    assert "| tiny | 3 | 120 | 2 |" in table.read_text()


def test_bad_arguments_exit_with_one_line():
    """As a command (the first), and in this process: sys.exit with the one line."""
    done = subprocess.run([sys.executable, "-m", "benchmarks.search_ablations", "--jobs", "0"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1 and done.stderr.strip() == "--jobs: must be >= 1, got 0"
    for args, says in ((["--variants", "base,nope"], "--variants: unknown ['nope']"),
                       (["--budget-s", "-1"], "--budget-s: must be >= 0, got -1")):
        with pytest.raises(SystemExit) as stop:
            search_ablations.main(args)
        assert says in str(stop.value.code) and "\n" not in str(stop.value.code)
