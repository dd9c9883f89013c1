"""The run's checkpoint history: sidecars, the newest as checkpoint.pt, pruning, lookups."""

from __future__ import annotations

import hashlib
import json
import os

from tagrl.config import load_config
from tagrl.rl.checkpoint import CheckpointStore, load_checkpoint
from tests.support.runs import inline_trainer
from tests.support.configs import tiny

TINY = tiny("train.total_env_steps=240", "train.checkpoint_every=1",
            "train.keep_checkpoints=3")


def test_history_sidecars_latest_and_pruning(tmp_path):
    cfg = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path}"])
    summary = inline_trainer(cfg).run()
    assert summary["updates"] == 6
    store = CheckpointStore(tmp_path, keep=3)
    infos = store.list()
    assert [i.id for i in infos] == ["update-00000004", "update-00000005", "update-00000006"]
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == sorted(
        [f"{i.id}.pt" for i in infos] + [f"{i.id}.json" for i in infos])
    for info in infos:
        data = info.path.read_bytes()
        assert info.size_bytes == len(data)
        assert info.sha256 == hashlib.sha256(data).hexdigest()
        assert json.loads(info.config_json) == json.loads(json.dumps(cfg.to_dict()))
        _, state = load_checkpoint(info.path)
        assert (state["counters"]["updates"], state["counters"]["env_steps"]) == (
            info.update, info.env_steps)
    latest = store.latest()
    assert latest.id == "update-00000006"
    assert os.path.samefile(latest.path, tmp_path / "checkpoint.pt")  # one file, two names
    assert store.get("update-00000005") == infos[1]
    for bad in ["update-00000001", "nonsense", "update-../../etc/passwd", ""]:
        assert store.get(bad) is None


def test_a_sidecar_without_its_checkpoint_is_not_listed(tmp_path):
    cfg = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path}",
                                             "train.total_env_steps=80"])
    inline_trainer(cfg).run()
    store = CheckpointStore(tmp_path)
    first = store.list()[0]
    first.path.unlink()
    assert first.id not in [i.id for i in store.list()]
    (tmp_path / "checkpoints" / "update-99999999.json").write_text("{not json")
    assert store.get("update-99999999") is None
