"""Faults injected for real, without Ray: corrupt, torn and malicious checkpoints, a SIGKILL
during a checkpoint write, NaN/inf in updates, unwritable and full run directories (real tmpfs
mounts), plans that do not fit in memory, and bad input of every kind (exit 2, one line,
nothing written)."""

from __future__ import annotations

import contextlib
import copy
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from services import cli as services_cli
from services.proto.tagrl.v1 import tagrl_pb2
from tagrl.config import ConfigError, load_config
from tagrl.errors import RunError
from tagrl.resources import check_memory, planned_memory
from tagrl.rl.buffer import Rollout
from tagrl.rl.checkpoint import CheckpointStore, load_checkpoint
from tagrl.rl.collector import InlineCollector
from tagrl.rl.models import config_map_layout
from tagrl.rl.schedule import Schedule
from tests.support.runs import inline_trainer
from tests.support.commands import last_json, one_line, strip_timing, tagrl_cli, tagrl_main
from tests.support.configs import cli_sets, REPO, tiny
from tests.support.files import plant_malicious, rewrite_sidecar


TINY = tiny("ppo.num_minibatches=2", "train.total_env_steps=160", "train.checkpoint_every=1")


def sets(out_dir: Path, *extra: str) -> list[str]:
    return cli_sets(*TINY, f"run.out_dir={out_dir}", *extra)


def metrics_log(run: Path) -> list[dict]:
    return strip_timing((run / "metrics.jsonl").read_text().splitlines())


# ----------------------------------------------------------------------- corrupt checkpoints
def corrupt(run: Path, how: str) -> None:
    newest = run / "checkpoints" / "update-00000004.pt"
    data = bytearray(newest.read_bytes())
    if how == "truncated":
        newest.write_bytes(data[: len(data) // 2])
    elif how == "flipped":
        data[len(data) // 3] ^= 0xFF
        data[len(data) // 2] ^= 0x55
        newest.write_bytes(data)
    elif how == "wrong_hash":
        sidecar = newest.with_suffix(".json")
        meta = json.loads(sidecar.read_text())
        sidecar.write_text(json.dumps({**meta, "sha256": "0" * 64}))
    elif how == "no_sidecar":  # the save was killed between the file and its sidecar
        newest.with_suffix(".json").unlink()
    elif how == "bad_sidecar":  # a sidecar of the wrong types
        sidecar = newest.with_suffix(".json")
        sidecar.write_text(json.dumps({**json.loads(sidecar.read_text()), "update": "4"}))
    elif how == "bad_optimiser":  # loads, but its Adam moments do not fit the networks
        state = torch.load(newest, weights_only=True)
        moments = [s for s in _dicts(state) if "exp_avg" in s]
        moments[0]["exp_avg"] = torch.zeros(3, 1)
        torch.save(state, newest)
        rewrite_sidecar(newest)


def _dicts(tree):
    """Every dict in a nested state."""
    if isinstance(tree, dict):
        yield tree
        for v in tree.values():
            yield from _dicts(v)
    elif isinstance(tree, list | tuple):
        for v in tree:
            yield from _dicts(v)


def tiny_run(out_dir: Path, *extra: str):
    return load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={out_dir}", *extra])


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """A 4-update run (a checkpoint after each update) and an uninterrupted 6-update one."""
    root = tmp_path_factory.mktemp("runs")
    inline_trainer(tiny_run(root / "four")).run()
    inline_trainer(tiny_run(root / "six", "train.total_env_steps=240")).run()
    return {"four": root / "four", "six": root / "six"}


@pytest.mark.parametrize("how", ["truncated", "flipped", "wrong_hash", "no_sidecar",
                                 "bad_sidecar", "bad_optimiser"])
def test_a_corrupt_newest_checkpoint_falls_back_to_the_previous(tmp_path, runs, how, caplog):
    run = tmp_path / "r"
    shutil.copytree(runs["four"], run)
    corrupt(run, how)
    summary = inline_trainer(tiny_run(run, "train.total_env_steps=240"), resume=True).run()
    fallback = [x for x in caplog.messages if "skipped, using" in x]
    assert len(fallback) == 1 and "update-00000004" in fallback[0], caplog.text
    assert fallback[0].endswith("skipped, using update-00000003")
    assert (summary["updates"], summary["env_steps"]) == (6, 240)  # 3 kept + 3 new
    # the resumed run is the uninterrupted one, record for record
    assert metrics_log(run) == metrics_log(runs["six"])


def test_no_usable_checkpoint_is_one_line_and_exit_2(tmp_path, runs, capsys):
    run = tmp_path / "r"
    shutil.copytree(runs["four"], run)
    for old in ["update-00000001", "update-00000002", "update-00000003"]:
        (run / "checkpoints" / f"{old}.pt").unlink()
    corrupt(run, "flipped")
    resumed = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml", "--resume",
                         *sets(run))
    assert resumed.returncode == 2
    assert "no usable checkpoint" in one_line(resumed.stderr)


@pytest.mark.slow  # two `tagrl train` processes
def test_a_second_training_on_a_folder_in_use_exits_2_and_touches_nothing(tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen([sys.executable, "-m", "services.cli", "train", "--config",
                              "configs/smoke.yaml", *sets(out, "train.total_env_steps=100000000",
                                                          "train.time_budget_s=120")],
                             cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (out / "metrics.jsonl").exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        second = tagrl_cli("train", "--config", "configs/smoke.yaml",
                           *sets(out, "train.seed=1"), timeout=120)
        assert second.returncode == 2, second.stderr
        assert f"is in use by another training (pid {first.pid} " in one_line(second.stderr)
        first.send_signal(signal.SIGINT)  # a stop at the next update, not the budget's end
        assert first.wait(timeout=120) == 0
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert json.loads((out / "config.json").read_text())["train"]["seed"] == 0
    assert not (out / ".lock").exists()  # released on exit
    resumed = tagrl_cli("train", "--config", "configs/smoke.yaml", "--resume",
                        *sets(out, "train.total_env_steps=100000000", "train.time_budget_s=1"))
    assert resumed.returncode == 0, resumed.stderr


# ----------------------------------------------------------------------- malicious pickles
@pytest.mark.slow  # starts a `tagrl serve` process
def test_a_malicious_pickle_is_refused_by_eval_resume_and_serve(tmp_path, runs, caplog,
                                                               capsys):
    run, marker = tmp_path / "r", tmp_path / "pwned"
    shutil.copytree(runs["four"], run)
    evil = plant_malicious(run, marker)

    ev = tagrl_main(capsys, "eval", "--checkpoint", str(evil), "--episodes", "2",
                    "--num-envs", "2")
    line = one_line(ev.stderr)
    assert ev.returncode == 2 and "refused" in line and "posix.system" in line
    assert "weights_only=False" not in ev.stderr

    caplog.clear()
    resumed = inline_trainer(tiny_run(run, "train.total_env_steps=200"), resume=True).run()
    refusal = [x for x in caplog.messages if "update-00000009" in x]
    assert len(refusal) == 1 and "refused" in refusal[0] and "using update-00000004" in refusal[0]
    assert "weights_only=False" not in caplog.text
    assert resumed["updates"] == 5
    assert (run / "checkpoints" / "rejected" / "update-00000009.pt").is_file()  # set aside

    evil = plant_malicious(run, marker, update=99)  # the newest again, for the server
    from services.rpc.client import client_for
    from tagrl.config import ServeConfig

    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "serve", "--checkpoint-dir",
                             str(run), "--address", "127.0.0.1:0"], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        address = _served_address(proc)
        import grpc

        client = client_for(address, ServeConfig())
        tpm = np.full((1, 8, 8), 1 / 64, np.float32)
        poses = np.zeros((1, 2, 4), np.float32)
        for _ in range(2):  # the bad newest is passed over (logged once) for the good one
            _, served = client.act(tpm, poses, remaining_fraction=0.5)
            assert served == "update-00000005"
        with pytest.raises(grpc.RpcError) as err:  # asked for by name: refused
            client.act(tpm, poses, checkpoint_id="update-00000099", remaining_fraction=0.5)
        assert err.value.code() == grpc.StatusCode.DATA_LOSS
        assert "refused" in err.value.details()
        assert next(client.watch()).id == "update-00000005"
        client.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=30)
    assert len([x for x in stderr.splitlines() if "refused" in x]) == 1, stderr
    assert not marker.exists()


def test_every_reader_verifies_a_checkpoint_against_its_sidecar(tmp_path, runs, capsys):
    """Bytes flipped inside checkpoint.pt (its sidecar in place): `tagrl eval` refuses it as
    the server and resume do; the server streams no byte of it and serves the previous one."""
    from services.rpc.client import client_for
    from services.rpc.server import CheckpointServer
    from tagrl.config import ServeConfig

    run = tmp_path / "r"
    shutil.copytree(runs["four"], run)
    corrupt(run, "flipped")  # checkpoints/update-00000004.pt
    flipped = run / "checkpoints" / "update-00000004.pt"
    latest = run / "checkpoint.pt"  # a copy here (copytree keeps no hard links): flip it too
    latest.write_bytes(flipped.read_bytes())
    for path, says in [(flipped, "sha256 differs from its sidecar's"),
                       (latest, "sha256 differs from every sidecar's")]:
        assert services_cli.main(["eval", "--checkpoint", str(path), "--episodes", "2",
                                  "--num-envs", "2"]) == 2, path
        assert says in one_line(capsys.readouterr().err)
    server = CheckpointServer(run, ServeConfig()).start()
    try:
        client = client_for(server.address, ServeConfig())
        path, info = client.download(dest_dir=tmp_path / "got")  # the newest good one
        assert info.id == "update-00000003" and load_checkpoint(path)
        import grpc

        chunks = client.checkpoints.GetCheckpoint(
            tagrl_pb2.GetCheckpointRequest(id="update-00000004"))
        with pytest.raises(grpc.RpcError) as err:
            next(chunks)  # refused before the first chunk
        assert err.value.code() == grpc.StatusCode.DATA_LOSS
        client.close()
    finally:
        server.stop()


def test_links_in_the_checkpoint_folder_are_not_served(tmp_path, runs):
    """A sidecar and a .pt that are symbolic links (to /etc/passwd, say) are not listed."""
    from tagrl.rl.checkpoint import CheckpointStore

    run = tmp_path / "r"
    shutil.copytree(runs["four"], run)
    history = run / "checkpoints"
    sidecar = json.loads((history / "update-00000004.json").read_text())
    (history / "update-00000099.json").write_text(json.dumps({**sidecar, "id": "update-00000099",
                                                               "update": 99}))
    os.symlink("/etc/passwd", history / "update-00000099.pt")
    os.symlink(history / "update-00000004.json", history / "update-00000098.json")
    os.symlink(history / "update-00000004.pt", history / "update-00000098.pt")
    store = CheckpointStore(run)
    assert [i.id for i in store.list()] == [f"update-0000000{u}" for u in (1, 2, 3, 4)]
    assert store.get("update-00000099") is None and store.latest().id == "update-00000004"


def _served_address(proc: subprocess.Popen) -> str:
    for line in proc.stderr:
        if "serving the checkpoints" in line:
            return line.rsplit(" on ", 1)[1].split()[0]
    raise AssertionError("tagrl serve did not start")


# ----------------------------------------------------------------------- SIGKILL mid-write
@pytest.mark.slow  # starts `tagrl` processes
def test_sigkill_during_checkpoint_writes_then_resume_is_exact(tmp_path):
    """A real SIGKILL of `tagrl train` while it writes a checkpoint (a temp file is open in
    checkpoints/), repeatedly; each --resume continues from the last complete checkpoint, and
    the end result is that of an uninterrupted run, record for record and weight for weight."""
    big = ["tagrl.num_envs=64", "env.height=32", "env.width=32", "train.total_env_steps=6400",
           "train.log_every_s=100"]
    run, straight = tmp_path / "killed", tmp_path / "straight"
    history = run / "checkpoints"
    hits, attempts = 0, 0
    # the same command every time, as a retried job runs it: --auto-resume
    command = [sys.executable, "-m", "services.cli", "train", "--config", "configs/smoke.yaml",
               "--auto-resume", *sets(run, *big)]
    while attempts < 8 and hits < 2:
        attempts += 1
        proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120
        mid_write = False
        while time.monotonic() < deadline and proc.poll() is None:
            names = os.listdir(history) if history.is_dir() else []
            if any(n.endswith(".tmp") for n in names) and any(n.endswith(".json")
                                                                for n in names):
                proc.kill()  # SIGKILL while the temp file of a checkpoint is being written
                mid_write = True
                break
        proc.wait(timeout=60)
        if proc.returncode == 0:
            break  # finished before a write was caught
        hits += mid_write
    assert hits >= 1, f"no checkpoint write caught in {attempts} runs"
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert tagrl_cli("train", "--config", "configs/smoke.yaml",
               *sets(straight, *big)).returncode == 0
    assert metrics_log(run) == metrics_log(straight)
    _, a = load_checkpoint(run / "checkpoint.pt")
    _, b = load_checkpoint(straight / "checkpoint.pt")
    assert a["counters"]["updates"] == b["counters"]["updates"] == 20
    for key, value in b["model"].items():
        torch.testing.assert_close(a["model"][key], value, rtol=0, atol=0, msg=key)
    assert not list(history.glob("*.tmp"))  # a killed writer's temp files are cleaned up
    assert all(p.with_suffix(".json").is_file() for p in history.glob("update-*.pt"))


# ----------------------------------------------------------------------- NaN / inf
class PoisonedCollector(InlineCollector):
    """The real inline collector, with NaN or inf written into chosen fragments."""

    def __init__(self, config, schedule, seed, poison: dict[int, str]):
        super().__init__(config, schedule, seed)
        self.poison, self.calls = poison, 0

    def collect(self, model, version, last=False):
        fragment = super().collect(model, version, last)
        self.calls += 1
        where = self.poison.get(self.calls)
        if where == "rewards":
            fragment.rollout.rewards[2, 1] = np.nan
        elif where == "observations":
            fragment.rollout.maps[0, 0].flat[5] = np.inf
        elif where == "values":
            fragment.rollout.old_values[1, 3] = np.nan
        return fragment


class Snapshots:
    """A TrainObserver keeping the weights and optimiser state after every update."""

    def __init__(self):
        self.after: list[tuple[dict, dict]] = []

    def on_start(self, trainer):
        self.after.append(self._take(trainer))

    def on_update(self, trainer, record, fragment, collect_s, learn_s):
        self.after.append(self._take(trainer))

    def on_end(self, trainer, summary):
        pass

    @staticmethod
    def _take(trainer):
        return ({k: v.clone() for k, v in trainer.model.state_dict().items()},
                copy.deepcopy(trainer.learner.state_dict()))


def same_state(a, b) -> bool:
    def moments(state):
        return [t for s in state[1]["actor_opt"]["state"].values() for t in s.values()]

    weights = all(torch.equal(a[0][k], b[0][k]) for k in a[0])
    ma, mb = moments(a), moments(b)
    same_moments = len(ma) == len(mb) and all(map(torch.equal, ma, mb))
    return weights and same_moments and a[1]["rng"] == b[1]["rng"]


def test_non_finite_updates_are_skipped_with_the_state_kept(tmp_path, caplog):
    cfg = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path}",
                                             "train.total_env_steps=240"])
    poison = {2: "rewards", 4: "observations", 5: "values"}
    seen = Snapshots()
    def poisoned(c, plan, s):
        return PoisonedCollector(c, plan.schedule, s, poison)

    summary = inline_trainer(cfg, make_collector=poisoned, observers=[seen]).run()
    assert summary["skipped_updates"] == 3 and summary["updates"] == 6
    records = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["update"] for r in records if r["skipped"]] == [2, 4, 5]
    for update in [2, 4, 5]:  # weights, Adam moments, minibatch RNG as before the update
        assert same_state(seen.after[update], seen.after[update - 1])
    for update in [1, 3, 6]:
        assert not same_state(seen.after[update], seen.after[update - 1])
    assert all(torch.isfinite(v).all() for v in seen.after[-1][0].values())
    assert sum("skipped" in x for x in caplog.messages) == 1  # logged once


class NanGradientDuring(Snapshots):
    """Makes every gradient of one critic weight NaN during update `update` (a real backward
    hook on the real model)."""

    def __init__(self, update: int):
        super().__init__()
        self.update, self.hook = update, None

    def on_start(self, trainer):
        super().on_start(trainer)
        self._arm(trainer, 0)

    def on_update(self, trainer, record, fragment, collect_s, learn_s):
        super().on_update(trainer, record, fragment, collect_s, learn_s)
        self._arm(trainer, record["update"])

    def _arm(self, trainer, done: int):
        if self.hook is not None:
            self.hook.remove()
            self.hook = None
        if done + 1 == self.update:
            param = next(trainer.model.critic.parameters())
            self.hook = param.register_hook(lambda grad: grad * float("nan"))


def test_a_non_finite_gradient_is_skipped(tmp_path):
    cfg = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={tmp_path}"])
    seen = NanGradientDuring(update=2)
    summary = inline_trainer(cfg, observers=[seen]).run()
    assert summary["skipped_updates"] == 1
    records = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert records[1]["skipped"] == "non-finite loss or gradient in epoch 1, minibatch 1"
    assert [r["skipped"] for r in records[2:]] == [None, None]
    assert same_state(seen.after[2], seen.after[1])


def test_too_many_skipped_updates_in_a_row_stop_with_the_last_good_weights(tmp_path):
    out = tmp_path / "r"
    cfg = load_config("configs/smoke.yaml", [*TINY, f"run.out_dir={out}",
                                             "train.total_env_steps=800",
                                             "train.max_skipped_updates=2"])
    poison = {k: "rewards" for k in range(3, 20)}  # updates 3, 4, ... all poisoned
    with pytest.raises(RunError, match=r"2 updates in a row skipped \(train\.max_skipped_updates"):
        inline_trainer(cfg, make_collector=lambda c, plan, s: PoisonedCollector(
            c, plan.schedule, s, poison)).run()
    _, state = load_checkpoint(out / "checkpoint.pt")  # written at the stop
    assert state["counters"]["updates"] == 4 and state["counters"]["skipped_updates"] == 2
    _, good = load_checkpoint(out / "checkpoints" / "update-00000002.pt")
    for key, value in good["model"].items():  # the weights of the last good update
        torch.testing.assert_close(state["model"][key], value, rtol=0, atol=0)


# ----------------------------------------------------------------------- disks
@contextlib.contextmanager
def tmpfs(path: Path, size: str, read_only: bool = False):
    """A real size-limited (or read-only) filesystem at `path`; skips where mount is denied."""
    path.mkdir(parents=True, exist_ok=True)
    options = f"size={size}" + (",ro" if read_only else "")
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def test_a_read_only_run_dir_is_a_clear_error_before_training(tmp_path, capsys):
    with tmpfs(tmp_path / "ro", "1m", read_only=True) as ro:
        run = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml", *sets(ro / "run"))
        assert run.returncode == 2
        assert "run.out_dir" in one_line(run.stderr) and "not writable" in run.stderr
        assert not (ro / "run").exists()


def test_a_nearly_full_run_dir_is_a_clear_error_before_training(tmp_path, capsys):
    with tmpfs(tmp_path / "small", "64k") as small:
        run = tagrl_main(capsys, "train", "--config", "configs/smoke.yaml",
                         *sets(small / "run", "tagrl.num_envs=64", "env.height=32",
                               "env.width=32"))
        assert run.returncode == 2
        assert "MiB free" in one_line(run.stderr) and "run.out_dir" in run.stderr
        assert os.listdir(small) == []


@pytest.mark.slow  # starts `tagrl` processes
def test_a_disk_that_fills_during_training_stops_cleanly_and_resumes(tmp_path):
    big = ["tagrl.num_envs=64", "env.height=32", "env.width=32",
           "train.total_env_steps=100000000", "train.keep_checkpoints=1"]
    with tmpfs(tmp_path / "disk", "16m") as disk:
        run = disk / "run"
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "train", "--config", "configs/smoke.yaml",
             *sets(run, *big)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True)
        deadline = time.monotonic() + 120
        while CheckpointStore(run).latest() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        with (disk / "filler").open("wb") as filler:  # another process fills the disk
            with contextlib.suppress(OSError):
                while True:
                    filler.write(b"\0" * 65536)
                    filler.flush()
        _, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 1, stderr
        error = stderr.strip().splitlines()[-1]
        assert error.startswith("tagrl: error: run.out_dir: writing") and "No space left" in error
        assert "is the last good checkpoint" in error and "--resume" in error
        last = CheckpointStore(run).latest()
        load_checkpoint(last.path)  # intact
        assert f"{last.id} (update {last.update})" in error
        (disk / "filler").unlink()
        resumed = tagrl_cli("train", "--config", "configs/smoke.yaml", "--resume",
                      *sets(run, *big[:-2], f"train.total_env_steps={(last.update + 2) * 320}",
                            "train.keep_checkpoints=1"))
        assert resumed.returncode == 0, resumed.stderr
        assert last_json(resumed.stdout)["updates"] == last.update + 2
        updates = [r["update"] for r in metrics_log(run)]
        assert updates == list(range(1, last.update + 3))


# ----------------------------------------------------------------------- memory
@pytest.mark.slow  # starts `tagrl` processes
def test_a_plan_that_does_not_fit_in_memory_names_the_settings(tmp_path):
    out = tmp_path / "never"
    t0 = time.perf_counter()
    run = tagrl_cli("train", "--config", "configs/paper.yaml",
              "--set", "tagrl.num_envs=4096", "--set", "env.max_steps=2000",
              "--set", "tagrl.num_groups=1", "--set", f"run.out_dir={out}")
    assert run.returncode == 2 and time.perf_counter() - t0 < 60
    line = one_line(run.stderr)
    for key in ["tagrl.num_envs", "env.max_steps", "tagrl.num_groups", "train.tpm_dtype"]:
        assert key in line
    assert not out.exists()


def test_a_huge_grid_is_planned_not_allocated():
    cfg = load_config("configs/smoke.yaml", ["env.height=60000", "env.width=60000"])
    with pytest.raises(ConfigError, match=r"plan [\d,]+ MiB .* lower tagrl.num_envs"):
        check_memory(cfg, planned_memory(cfg), available=2**34)


def test_planned_memory_is_what_the_buffer_allocates():
    cfg = load_config("configs/paper.yaml")
    plan = planned_memory(cfg)
    small = load_config("configs/paper.yaml", ["tagrl.num_envs=16"])
    trainer_buffer = InlineCollector(small, Schedule.of(small), seed=0).buffer_bytes
    assert plan["buffer_bytes"] == trainer_buffer * 16  # 256 envs = 16 x 16
    assert plan["warm_start_bytes"] == 0
    assert plan["total_bytes"] == (plan["process_bytes"] + plan["buffer_bytes"]
                                   + plan["network_bytes"] + plan["update_bytes"])
    warm = planned_memory(load_config("configs/paper.yaml", ["warm_start.planner_episodes=16"]))
    episodes = Rollout.allocate(small.env, 16, small.env.max_steps, config_map_layout(small))
    assert warm["warm_start_bytes"] > episodes.nbytes  # the episodes and their envs' maps
    assert warm["total_bytes"] == plan["total_bytes"] + warm["warm_start_bytes"]
    with pytest.raises(ConfigError, match=r"plan \d[\d,]* MiB .* 100 MiB are available"):
        check_memory(cfg, plan, available=100 * 2**20)
    assert check_memory(cfg, plan, available=2**40) == plan


@pytest.mark.slow  # starts `tagrl` processes
@pytest.mark.parametrize("config, sets", [
    ("configs/oc_mappo.yaml", []),  # G = 1: no warm-up, one long fragment
    ("configs/paper.yaml", ["env.max_steps=500", "tagrl.num_envs=512"]),  # the paper's OOM cell
])
def test_the_plan_is_within_a_quarter_of_the_measured_peak(tmp_path, config, sets):
    """The preflight's plan (runtime, envs, buffer, one update chunk) against the peak RSS of
    a real one-update `tagrl train` (benchmarks/memory.py --plan runs more, small to t_max
    4096). Configs whose buffer is most of the peak: RSS also counts the libraries' file
    pages, which differ by up to about 0.4 GB with the page cache (a fresh install's)."""
    # one epoch: an update's memory is one chunk's, however many times its epochs go over it
    sets = [*sets, "train.total_env_steps=1", "train.time_budget_s=0", "ppo.epochs=1",
            f"run.out_dir={tmp_path / 'run'}"]
    run = tagrl_cli("train", "--config", config, *(a for s in sets for a in ("--set", s)))
    assert run.returncode == 0, run.stderr
    peak = last_json(run.stdout)["peak_rss_bytes"]
    plan = planned_memory(load_config(config, sets))["total_bytes"]
    assert abs(plan - peak) <= 0.25 * peak, (plan / 2**20, peak / 2**20)


# ----------------------------------------------------------------------- bad input
@pytest.mark.slow  # starts `tagrl` processes
@pytest.mark.parametrize(
    ("config_text", "extra", "message"),
    [
        (None, ["env.nope=1"], "env.nope: unknown key"),
        (None, ["env.height=abc"], "env.height"),
        (None, ["tagrl.num_groups=16"], "tagrl.num_groups"),  # more groups than envs (8)
        (None, ["tagrl.num_envs=64", "tagrl.num_groups=20"], "tagrl.num_groups"),  # > t_max 10
        (None, ["env.height=0"], "env.height"),
        ("env: {height: [\n", [], "invalid YAML"),
        ("- 1\n- 2\n", [], "top level must be a mapping"),
        ("just a string\n", [], "must be a mapping"),
        (None, ["ray.cpus_per_worker=64"], "ray.cpus_per_worker"),  # more CPUs than Ray has
        # issue #37: counts, widths and values that used to allocate, overflow or trace back
        (None, ["tagrl.num_envs=100000000"], "tagrl.num_envs: must be in [1, 4,194,304]"),
        # the most envs there may be, on a 64 x 64 grid: planned (half a TB), refused
        (None, ["tagrl.num_envs=4194304", "env.height=64", "env.width=64"],
         "tagrl.num_envs: 4194304 envs"),
        (None, ["ppo.hidden=20000"], "ppo.hidden: networks of width 20000"),
        (None, ["ppo.conv_channels=[60000,60000]"], "conv channels [60000, 60000]"),
        (None, ["ppo.conv_channels=[100000,100000]"], "ppo.conv_channels: must be"),
        (None, ["ppo.local_view=100001"], "ppo.local_view: must be at most"),
        (None, ["ppo.num_minibatches=1000000"], "ppo.num_minibatches: must be at most"),
        (None, ["train.seed=-1"], "train.seed"),
        (None, ["env.speed=1e308"], "env.speed"),
        (None, ["env.action_mode=continuous", "env.max_speed=1e308"], "env.max_speed"),
        (None, ["env.action_mode=continuous", "env.max_accel=1e308"], "env.max_accel"),
        (None, ["run.out_dir=/tmp/" + "a" * 300], "run.out_dir: must be a path"),
        (None, ["run.out_dir=/tmp/a\x00b"], "unacceptable character"),  # refused as YAML
    ],
)
def test_bad_configs_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, config_text,
                                                            extra, message):
    config = REPO / "configs/smoke.yaml"
    if config_text is not None:
        config = tmp_path / "bad.yaml"
        config.write_text(config_text)
    out = tmp_path / "never"
    argv = ["train", "--config", str(config), *sets(out, *extra)]
    if extra and extra[0].startswith("ray."):  # a real `tagrl train --backend ray` process
        run = tagrl_cli(*argv, "--backend", "ray")
        code, stderr = run.returncode, run.stderr
    else:  # the same entry point, in this process
        code = services_cli.main(argv)
        stderr = capsys.readouterr().err
    assert code == 2, stderr
    line = [x for x in stderr.splitlines() if x.startswith("tagrl: error:")]
    assert len(line) == 1 and message in line[0], stderr
    assert not out.exists()


@pytest.mark.parametrize("argv", [["train"], ["eval", "--episodes", "x"], ["fly"], [],
                                  ["train", "--config", "configs/smoke.yaml", "--resume=1"]])
def test_cli_misuse_prints_usage_and_exits_2(argv, capsys):
    with pytest.raises(SystemExit) as exited:
        services_cli.main(argv)
    assert exited.value.code == 2 and capsys.readouterr().err.startswith("usage: tagrl")
