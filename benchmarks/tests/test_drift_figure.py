"""benchmarks/drift_figure.py: one held-out drift scenario flown by every policy, as a PNG and
a CSV of the paths, from a particle-world checkpoint; a diffusion checkpoint is one line."""

from __future__ import annotations

import csv
import subprocess
import sys

from tests.support.configs import REPO, tiny, tiny_config
from tests.support.runs import inline_trainer

DRIFT = ("env.motion=particles", "env.particles=64", "env.initial_map=gaussian",
         "env.initial_sigma=1.5", "env.wind_range=[2,4]", "train.total_env_steps=80")


def run_figure(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "benchmarks.drift_figure", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=300)


def test_every_policy_flies_the_same_scenario_into_one_figure(tmp_path):
    inline_trainer(tiny_config(tmp_path / "run", *tiny(*DRIFT))).run()
    done = run_figure("--checkpoint", str(tmp_path / "run" / "checkpoint.pt"), "--env", "1",
                      "--out", str(tmp_path / "fig"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "fig" / "drift.png").stat().st_size > 10_000
    rows = list(csv.DictReader((tmp_path / "fig" / "drift.csv").open()))
    flown = {r["policy"] for r in rows}
    assert flown == {"model", "planner", "sweep", "greedy", "expanding_square",
                     "sector", "parallel_track", "creeping_line"}
    per_policy = len(rows) // len(flown)
    assert per_policy == 11 * 2  # t = 0..10, two UAVs


def test_a_diffusion_checkpoint_is_one_line(tmp_path):
    inline_trainer(tiny_config(tmp_path / "run", *tiny("train.total_env_steps=40"))).run()
    done = run_figure("--checkpoint", str(tmp_path / "run" / "checkpoint.pt"))
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        "drift_figure: --suite: drift-held-out needs the particle world (env.motion: "
        "particles, e.g. configs/drift.yaml)"]
