"""benchmarks.env_throughput's planner table: the floor it divides by, and a run of it."""

import sys

from benchmarks import env_throughput


def test_the_planners_floor_counts_one_diffusion_per_kept_plan_and_level():
    assert env_throughput.planner_diffusions(4, 16, 9) == 1 + 9 + 16 + 16
    assert env_throughput.planner_diffusions(3, 81, 9) == 1 + 9 + 81  # nothing pruned
    assert env_throughput.planner_diffusions(1, 16, 9) == 1


def test_the_planner_table_prints_a_row_per_grid_and_e(monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["env_throughput", "--envs", "2", "--grids", "9",
                                      "--particles", "--planner", "--seconds", "0.01"])
    env_throughput.main()
    out = capsys.readouterr().out
    assert "a decision diffuses 42 maps" in out
    assert [line.split("|")[1:3] for line in out.splitlines() if line.startswith("| 2 | 9x9")] \
        == [[" 2 ", " 9x9 "]] * 2  # the env's table and the planner's
