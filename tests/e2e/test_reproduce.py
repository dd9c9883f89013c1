"""`tagrl reproduce`: every experiment at a tiny budget (--quick) writes its CSV, PNG and
summary; statistics against plain references."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from services import cli
from tagrl.config import load_config
from tagrl.reproduce.context import QUICK
from tagrl.reproduce.methods import ALL
from tagrl.reproduce.result import read_result
from tagrl.results.stats import band, bootstrap_ci, time_to_reach
from tagrl.resources import planned_memory
from tests.support.net import free_port
from tests.support.ray_nodes import start_ray

pytestmark = pytest.mark.slow  # `tagrl train` processes per run

PNG = b"\x89PNG\r\n\x1a\n"
# --quick runs stop at 600 env-steps (the time budget is only a backstop), so what they keep
# does not depend on the machine's speed
BUDGET = ("--quick", "--budget-s", "60", "--budget-env-steps", "600")
METHODS = [m.name for m in ALL]


def rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def reproduce(out: Path, *args: str) -> dict:
    """An experiment at BUDGET."""
    assert cli.main(["reproduce", *args, *BUDGET, "--out", str(out)]) == 0
    return out


def check_figure(path: Path) -> None:
    data = path.read_bytes()
    assert data.startswith(PNG) and len(data) > 5000, path


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    return tmp_path_factory.mktemp("reproduce")


def test_fig4_curves_table_evaluations_and_the_rllib_peer(out, capsys):
    d = reproduce(out / "fig4", "fig4")
    err = capsys.readouterr().err
    assert "[tagrl] [fig4 1/4] tagrl-seed0: training for 60 s or 600 env-steps" in err
    curves = rows(d / "fig4_curves.csv")
    assert {r["method"] for r in curves} == set(METHODS)  # TAGRL, OC-MAPPO and the controls
    assert {"wall_s", "env_steps", "return", "seed", "update"} <= set(curves[0])
    table = {r["method"]: r for r in rows(d / "fig4_table.csv")}
    assert set(table) == {*METHODS, "RLlib PPO"}
    buffers = {m: int(table[m]["buffer_bytes"]) for m in METHODS}
    assert buffers["OC-MAPPO"] == buffers["OC-MAPPO-matched-updates"] > buffers["TAGRL"]
    # E/G envs for whole episodes hold about what E envs for T/G steps hold
    assert buffers["OC-MAPPO-matched-samples"] == pytest.approx(buffers["TAGRL"], rel=0.25)
    heldout = rows(d / "fig4_heldout.csv")  # every kept checkpoint, scored held-out
    for m in METHODS:
        mine = [r for r in heldout if r["method"] == m]
        assert len(mine) >= 2 and all(0 <= float(r["found_rate"]) <= 1 for r in mine)
        assert all(float(r["env_steps"]) > 0 and r["wall_s"] for r in mine)
    assert len(rows(d / "fig4_rllib_curve.csv")) >= 1
    assert {r["policy"] for r in rows(d / "fig4_baselines.csv")} == {"random", "sweep",
                                                                        "greedy"}
    evals = rows(d / "fig4_eval.csv")
    assert {(r["method"], r["seed"]) for r in evals} == {(m, "0") for m in METHODS}
    assert all(0 <= json.loads(r["found_rate"])[0] <= 1 for r in evals)
    check_figure(d / "fig4.png")
    summary = (d / "fig4.md").read_text()
    assert "![fig4](fig4.png)" in summary and "time to 90% sweep" in summary
    assert "--quick" in summary and "paper: 30 (Sec. 5)" in summary
    assert "not stated in the paper; --paper uses 300 s" in summary  # Fig. 4's budget
    claims = {c["id"]: c for c in json.loads((d / "claims.json").read_text())}
    assert claims["fig4.tagrl_beats_oc_mappo_matched_samples"]["verdict"] == "inconclusive"
    assert claims["fig4.tagrl_beats_oc_mappo_matched_samples"]["n"] == [1, 1]
    assert claims["fig4.tagrl_needs_less_memory"]["verdict"] in ("agrees", "disagrees")
    assert "## Claims" in summary


def test_fig5_and_fig7(out):
    for name, curve_file, *methods in [("fig5", "fig5_curves.csv"),  # one method, E varies
                                       ("fig7", "fig7_cells.csv", "--methods", "TAGRL,OC-MAPPO")]:
        d = reproduce(out / name, name, *methods)
        assert rows(d / curve_file) and rows(d / f"{name}_eval.csv")
        check_figure(d / f"{name}.png")
        assert (d / f"{name}.md").read_text().startswith("# Fig.")


def test_fig6_reports_a_run_that_would_not_fit_as_out_of_memory(out):
    plan = {g: planned_memory(load_config("configs/paper.yaml", [
        *QUICK, "env.max_steps=20", "tagrl.num_envs=8", f"tagrl.num_groups={g}"]))["total_bytes"]
        for g in (5, 1)}
    limit = (plan[5] + plan[1]) / 2 / 2**30  # TAGRL fits, OC-MAPPO does not
    d = reproduce(out / "fig6", "fig6", "--memory-gb", repr(limit))
    cells = {r["method"]: r for r in rows(d / "fig6_cells.csv")}
    assert cells["TAGRL"]["status"] == "ok" and cells["OC-MAPPO"]["status"] == "out_of_memory"
    assert cells["OC-MAPPO-matched-samples"]["status"] == "ok"  # E/G envs: TAGRL's memory
    assert int(cells["OC-MAPPO"]["planned_bytes"]) == plan[1]
    never_started = d / "runs" / "oc-mappo-t_max20-E8-seed0" / "metrics.jsonl"
    assert not never_started.exists()
    check_figure(d / "fig6.png")
    summary = (d / "fig6.md").read_text()
    assert "out of memory" in summary and "| 500 | 512 |" in summary  # the paper's grid


def test_bad_arguments_exit_2(capsys, tmp_path):
    assert cli.main(["reproduce", "fig4", "--budget-s", "0", "--out", str(tmp_path)]) == 2
    assert cli.main(["reproduce", "fig4", "--budget-env-steps", "-1", "--out",
                     str(tmp_path)]) == 2
    assert cli.main(["reproduce", "fig4", "--configs", str(tmp_path)]) == 2
    assert "--configs" in capsys.readouterr().err
    assert cli.main(["reproduce", "fig6", "--quick", "--grid", "N=2", "--out",
                     str(tmp_path)]) == 2
    assert "--grid: N is not a coordinate" in capsys.readouterr().err
    assert cli.main(["reproduce", "fig4", "--methods", "PPO", "--out", str(tmp_path)]) == 2
    assert cli.main(["reproduce", "fig4", "--ray-cpus", "0", "--out", str(tmp_path)]) == 2


def test_statistics_against_plain_references():
    rng = np.random.default_rng(1)
    x = rng.normal(2.0, 1.0, 200)
    est, lo, hi = bootstrap_ci(x)
    assert est == pytest.approx(x.mean()) and lo < est < hi
    half = 1.96 * x.std() / np.sqrt(len(x))  # the normal approximation
    assert hi - lo == pytest.approx(2 * half, rel=0.2)
    assert bootstrap_ci([]) is None and bootstrap_ci([3.0]) == (3.0, 3.0, 3.0)
    assert time_to_reach([1, 2, 3], [0.1, None, 0.9], 0.5) == 3.0
    assert time_to_reach([1, 2], [0.1, 0.2], 0.5) is None
    mean, lo, hi = band([([0, 2], [1.0, 3.0]), ([0, 1], [3.0, 5.0])], np.array([0, 1, 1.5, 2, 3]))
    # step functions, NaN past a curve's end: at 1.5 only the first curve is left
    np.testing.assert_allclose(mean[:4], [2.0, 3.0, 1.0, 3.0])
    assert np.isnan(mean[4])
    np.testing.assert_allclose([lo[0], hi[0]], [1.0, 3.0])  # mean -/+ the std of (1, 3)


def test_trajectory_whose_run_is_assembled_like_tagrl_train(tmp_path):
    """The trajectory figure, GIF and CSV; and a run of `tagrl reproduce` is a `tagrl train`
    through the one run assembly: given `--set run.metrics_port=P` it serves its metrics on P
    (scraped here while it trains)."""
    import subprocess
    import sys
    import time
    import urllib.request

    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "reproduce", "trajectory", *BUDGET, "--out",
         str(tmp_path), "--set", f"run.metrics_port={port}"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    scraped = ""
    try:
        deadline = time.monotonic() + 120
        while "tagrl_env_steps_total" not in scraped and proc.poll() is None:
            assert time.monotonic() < deadline, "no metrics from the run"
            try:
                scraped = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics",
                                                 timeout=2).read().decode()
            except OSError:
                time.sleep(0.05)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert 'tagrl_env_steps_total{group="0"}' in scraped and "trajectory" in out
    check_figure(tmp_path / "trajectory.png")
    assert (tmp_path / "trajectory.gif").read_bytes().startswith(b"GIF8")
    points = rows(tmp_path / "trajectory.csv")
    assert {int(p["t"]) for p in points} == set(range(21))  # t_max 20 in --quick


def test_ray_runs_two_runs_at_once_into_one_folder_and_resumes(tmp_path, capsys):
    """--ray: each run is a Ray task (here two at once on a local instance, 1 CPU each); the
    results land in the one output folder, and a second call reuses them instead of
    training again."""
    import ray

    start_ray(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    try:
        d = reproduce(tmp_path, "fig5", "--ray", "--ray-cpus", "1")  # Fig. 5's two E at once
        ends = [read_result(d / "runs" / f"tagrl-E{e}-seed0") for e in (8, 16)]
        assert min(r.trained for r in ends) > max(r.started for r in ends)  # overlap
        assert {r["E"] for r in rows(d / "fig5_eval.csv")} == {"8", "16"}
        capsys.readouterr()
        reproduce(tmp_path, "fig5", "--ray")
        assert capsys.readouterr().err.count("done before, reusing") == 2
        assert ray.is_initialized()  # joined the running instance, left it running
    finally:
        ray.shutdown()
