"""benchmarks/grpc_latency.py: each round's gRPC / in-process ratios and the medians over
rounds, on hand-made rounds (the benchmark itself is run by hand: docs/grpc.md)."""

from __future__ import annotations

import pytest

from benchmarks.grpc_latency import median_run, ratios


def one_round(act_ms: float, step_ms: float, fly_ms: float, local_ms: float) -> dict:
    act = {"p50_ms": act_ms, "p99_ms": 2 * act_ms, "obs_per_s": 1e3 / act_ms,
           "inproc_p50_ms": 0.5, "inproc_obs_per_s": 2e3}
    mission = {"p50_ms": step_ms, "fly_p50_ms": fly_ms, "inproc_p50_ms": local_ms}
    return {"1": act, "256": act, "mission": {"1": mission, "256": mission},
            "download": {"mb_per_s": 300.0, "size_mb": 6.7}}


def test_each_ratio_is_taken_within_its_round_and_figures_are_medians():
    runs = [one_round(2.0, 3.0, 2.0, 1.0), one_round(3.0, 4.0, 3.0, 2.0),
            one_round(4.0, 9.0, 4.0, 3.0)]
    r = ratios(runs)
    assert r["Act, batch 1"] == [4.0, 6.0, 8.0]
    assert r["Step, 1 session"] == [3.0, 2.0, 3.0]
    assert r["Fly, 256 sessions"] == pytest.approx([2.0, 1.5, 4 / 3])
    med = median_run(runs)
    assert med["mission"]["1"] == {"p50_ms": 4.0, "fly_p50_ms": 3.0, "inproc_p50_ms": 2.0}
    assert med["1"]["p50_ms"] == 3.0 and med["download"]["size_mb"] == 6.7
