"""The one launcher of trainings (`tagrl.launch`) and the typed records read back across the
process boundary (`tagrl.summary.Summary`, reproduce's `RunResult`): a real `tagrl train`
child, its summary.json checked on read, and a clear error naming the field of a bad or old
file."""

from __future__ import annotations

import json

import pytest

from tagrl.launch import SUMMARY, launch_train, read_summary
from tagrl.reproduce.result import RESULT, ResultError, RunResult, read_result, write_result
from tagrl.summary import Summary, SummaryError
from tests.support.runs import inline_trainer
from tests.support.configs import TINY, tiny_config


@pytest.fixture(scope="module")
def summary(tmp_path_factory) -> dict:
    """The JSON summary of a tiny inline run."""
    config = tiny_config(tmp_path_factory.mktemp("run"), "train.total_env_steps=16")
    return inline_trainer(config).run()


def test_a_runs_summary_is_typed_and_round_trips(summary):
    typed = Summary.from_dict(json.loads(json.dumps(summary)))
    assert typed.to_dict() == summary
    assert (typed.backend, typed.updates, typed.learner, typed.evaluations) == ("inline", 1,
                                                                              None, None)
    assert "learner" not in typed.to_dict()  # optional fields only where set
    ray_like = Summary.from_dict({**summary, "learner": "driver", "evaluations": 3})
    assert (ray_like.learner, ray_like.evaluations) == ("driver", 3)


@pytest.mark.parametrize("change, message", [
    (lambda d: d.pop("updates"), r"summary: no field 'updates' \(an older or foreign file\?\)"),
    (lambda d: d.update(updates="2"), r"summary: field 'updates' is '2', not int"),
    (lambda d: d.update(env_steps=True), r"field 'env_steps' is True"),
    (lambda d: d.update(best_return="x"), r"field 'best_return' is 'x', not float \| None"),
    (lambda d: d.update(seconds_per_update={"update": "slow"}), r"field 'seconds_per_update'"),
    (lambda d: d.update(color="blue"), r"summary: unknown field 'color'"),
])
def test_a_bad_summary_names_its_field(summary, change, message):
    bad = json.loads(json.dumps(summary))
    change(bad)
    with pytest.raises(SummaryError, match=message):
        Summary.from_dict(bad)


def test_a_summary_file_that_is_not_json_or_not_an_object(tmp_path):
    (tmp_path / SUMMARY).write_text("[1, 2]\n")
    with pytest.raises(SummaryError, match=r"summary\.json: not a JSON object"):
        read_summary(tmp_path)
    (tmp_path / SUMMARY).write_text("{torn")
    with pytest.raises(SummaryError, match="not JSON"):
        read_summary(tmp_path)
    assert read_summary(tmp_path / "none") is None


def _result(summary: dict, change: dict | None = None) -> dict:
    return {"name": "tagrl-seed0", "status": "ok", "planned_bytes": 1, "started": 1.0,
            "ended": 2.0, "memory_bytes": 2, "memory_rule": "plan vs available",
            "trained": 1.5, "summary": summary, "curve": [{"update": 1}], "heldout": [],
            "eval": {"episodes": 4, "return": [0.5, 0.4, 0.6]}, **(change or {})}


def test_a_run_result_round_trips_with_its_summary_typed(summary, tmp_path):
    result = RunResult.from_dict(_result(summary))
    assert isinstance(result.summary, Summary) and result.summary.updates == 1
    write_result(tmp_path, result)
    assert read_result(tmp_path) == result
    oom = RunResult(name="x", status="out_of_memory", planned_bytes=9, started=1.0, ended=1.0,
                    memory_bytes=2, memory_rule="plan vs available", oom="planned")
    write_result(tmp_path, oom)
    assert read_result(tmp_path) == oom and not oom.ok
    assert read_result(tmp_path / "none") is None


@pytest.mark.parametrize("change, message", [
    ({"status": "done"}, r"status 'done' is not one of"),
    ({"summary": None}, r"an ok result without its summary"),
    ({"planned_bytes": "9"}, r"field 'planned_bytes' is '9', not int"),
    ({"curve": {"update": 1}}, r"field 'curve' is .*, not a list"),
    ({"score": 1.0}, r"unknown field 'score'"),
])
def test_a_bad_run_result_names_its_field(summary, tmp_path, change, message):
    (tmp_path / RESULT).write_text(json.dumps(_result(summary, change)))
    with pytest.raises(ResultError, match=message):
        read_result(tmp_path)


def test_a_run_result_with_a_bad_summary_or_torn_names_it(summary, tmp_path):
    bad = _result({**summary, "updates": 1.5})
    (tmp_path / RESULT).write_text(json.dumps(bad))
    with pytest.raises(ResultError, match=r"result\.json: field 'summary': field 'updates'"):
        read_result(tmp_path)
    (tmp_path / RESULT).write_text('{"name": ')
    with pytest.raises(ResultError, match="not JSON"):
        read_result(tmp_path)
    del bad["memory_rule"]
    with pytest.raises(ResultError, match="no field 'memory_rule'"):
        RunResult.from_dict(bad)


@pytest.mark.slow  # a tagrl train child
def test_launch_train_runs_tagrl_train_and_keeps_its_summary(tmp_path):
    out = tmp_path / "run"
    done = launch_train("configs/smoke.yaml", [*TINY, "train.total_env_steps=16"], out)
    assert done.returncode == 0 and done.summary is not None
    assert done.summary.updates == 1 and done.summary.checkpoint == str(out / "checkpoint.pt")
    assert read_summary(out) == done.summary
    again = launch_train("configs/smoke.yaml", [*TINY, "train.total_env_steps=16"], out)
    assert again.returncode == 2 and again.summary is None  # the folder holds a run
    assert again.last_line().startswith("tagrl: error: run.out_dir:")
    assert read_summary(out) == done.summary  # the first run's summary stands
