"""RunDir: which directories a run may use, the metrics log cut back on resume, config changes
a resume may make, and write failures as one RunError naming the last good checkpoint."""

from __future__ import annotations

import json
import os

import pytest

from tagrl.config import ConfigError, config_difference
from tagrl.errors import RunError
from tagrl.run_dir import METRICS, RunDir
from tests.support.configs import tiny, tiny_config


def test_a_new_run_needs_a_directory_without_a_run(tmp_path):
    cfg = tiny_config(tmp_path / "run", *tiny())
    RunDir(cfg).claim(resume=False)  # missing: fine
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / METRICS).write_text("")
    with pytest.raises(ConfigError, match="already holds a run"):
        RunDir(cfg).claim(resume=False)
    with pytest.raises(ConfigError, match="no checkpoint to resume; the run stopped before"):
        RunDir(cfg).claim(resume=True)


def test_start_writes_the_config_and_cuts_the_log_back(tmp_path):
    cfg = tiny_config(tmp_path, *tiny())
    records = [json.dumps({"update": u}) + "\n" for u in range(1, 6)]
    (tmp_path / METRICS).write_text("".join(records) + '{"update": 6, "ret')  # torn last line
    RunDir(cfg).start(cfg, updates=3)
    assert (tmp_path / METRICS).read_text() == "".join(records[:3])
    assert json.loads((tmp_path / "config.json").read_text()) == json.loads(
        json.dumps(cfg.to_dict()))
    RunDir(cfg).start(cfg, updates=3)  # nothing to cut: unchanged
    assert (tmp_path / METRICS).read_text() == "".join(records[:3])


def test_only_resumable_keys_may_differ():
    a = tiny_config("x", *tiny()).to_dict()
    b = tiny_config("y", *tiny("train.total_env_steps=5", "ray.placement_strategy=SPREAD"))
    assert config_difference(a, b.to_dict()) is None
    c = tiny_config("x", *tiny("ppo.clip=0.3"))
    assert config_difference(a, c.to_dict()) == "ppo.clip"


def test_a_full_disk_is_a_run_error(tmp_path):
    cfg = tiny_config(tmp_path, *tiny())
    run_dir = RunDir(cfg)
    run_dir.start(cfg, updates=0)
    os.symlink("/dev/full", tmp_path / METRICS)  # every write: ENOSPC
    with run_dir.metrics_log() as write, pytest.raises(RunError) as err:
        write({"update": 7})
    assert str(err.value) == (f"run.out_dir: writing {METRICS} of update 7 failed (No space "
                              "left on device); no checkpoint was written yet; free space and "
                              "continue with --resume")


def test_one_training_at_a_time_holds_the_folder(tmp_path):
    """The folder lock: a second RunDir on the same folder is refused while the first holds
    it (naming the holder), free again once released; a directory this created is removed
    again when opening fails."""
    cfg = tiny_config(tmp_path / "run", *tiny())
    said: list[str] = []
    first = RunDir(cfg)
    first.open(cfg, False, said.append, checkpoint_bytes=1)
    with pytest.raises(ConfigError, match=rf"is in use by another training \(pid {os.getpid()} "):
        RunDir(cfg).open(cfg, False, said.append, checkpoint_bytes=1)
    first.close()
    first.close()  # again: nothing
    assert not (tmp_path / "run" / ".lock").exists()
    second = RunDir(cfg)
    second.open(cfg, False, said.append, checkpoint_bytes=1)
    second.close()
    assert said == []
    fresh = tiny_config(tmp_path / "fresh", *tiny())
    with pytest.raises(ConfigError, match="no checkpoint to resume"):
        RunDir(fresh).open(fresh, True, said.append, checkpoint_bytes=1)
    assert not (tmp_path / "fresh").exists()  # created for the lock, removed: nothing written


def test_a_lock_left_by_a_crash_is_taken_over_and_said(tmp_path):
    cfg = tiny_config(tmp_path / "run", *tiny())
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / ".lock").write_text("pid 99999999 on elsewhere since 2026-01-01 00:00:00")
    said: list[str] = []
    run_dir = RunDir(cfg)
    run_dir.open(cfg, False, said.append, checkpoint_bytes=1)
    run_dir.close()
    assert len(said) == 1 and "pid 99999999 on elsewhere" in said[0] and "crash" in said[0]


def test_another_runs_config_json_is_not_overwritten(tmp_path):
    cfg = tiny_config(tmp_path / "run", *tiny())
    (tmp_path / "run").mkdir()
    other = tiny_config(tmp_path / "run", *tiny("train.seed=7"))
    (tmp_path / "run" / "config.json").write_text(json.dumps(other.to_dict()))
    with pytest.raises(ConfigError, match=r"holds another run's config.json \(it differs in "
                                          r"train.seed\)"):
        RunDir(cfg).claim(resume=False, config=cfg)
    RunDir(other).claim(resume=False, config=other)  # its own: a start that never got going


def test_run_out_dir_names_the_os_cannot_take_are_refused():
    from tagrl.config import RunConfig

    for bad, says in (("runs/a\0b", "NUL byte"), ("runs/" + "a" * 300, "255 bytes")):
        with pytest.raises(ConfigError, match=says):
            RunConfig(out_dir=bad).validate()
