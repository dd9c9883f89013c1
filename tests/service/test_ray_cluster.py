"""The Ray backend as users run it: `tagrl train --backend ray` starting its own Ray, and a real
head node with `ray job submit` (token authentication on); two raylets with SPREAD placement
are local_ray/test_two_nodes.py's, beside the lost node. Every Ray process a test starts is
stopped by that test (by PID, or by Ray's own shutdown)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from tests.support.commands import last_json, tagrl_main
from tests.support.configs import cli_sets, REPO, tiny
from tests.support.net import free_ports

pytestmark = pytest.mark.slow  # Ray heads, job submission and CLI runs

BIN = Path(sys.executable).parent
TINY = tiny("tagrl.num_envs=10", "ppo.num_minibatches=2", "train.total_env_steps=100")


def test_local_mode_cli_trains_stops_on_ctrl_c_and_eval_loads_the_checkpoint(tmp_path, capsys):
    """`tagrl train --backend ray` starts a local Ray of its own and trains; SIGINT to the whole
    process group, as a terminal's Ctrl-C sends it (Ray's processes included): the update
    finishes, the checkpoint is written, Ray shuts down, exit 0; `tagrl eval` loads it."""
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.cli", "train", "--backend", "ray",
         "--config", "configs/smoke.yaml",
         *cli_sets(*TINY, f"run.out_dir={out}", "train.total_env_steps=100000000",
                   "train.log_every_s=0.01")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
        start_new_session=True)
    seen = []
    try:
        for line in proc.stderr:  # wait until updates are running
            seen.append(line)
            if "[tagrl] update" in line:
                break
        os.killpg(proc.pid, signal.SIGINT)
        stdout, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 0, "".join(seen)
    assert any("[tagrl] ray: started a local instance" in x for x in seen)
    assert any("[tagrl] training" in x for x in seen)
    summary = last_json(stdout)
    assert (summary["backend"], summary["workers"], summary["mode"]) == ("ray", 2, "sync")
    assert summary["stopped"] == "interrupt" and summary["policy_lag_max"] == 0
    from tagrl.rl.checkpoint import load_checkpoint

    _, state = load_checkpoint(out / "checkpoint.pt")
    assert state["counters"]["updates"] == summary["updates"] >= 1
    ev = tagrl_main(capsys, "eval", "--checkpoint", str(out / "checkpoint.pt"), "--episodes",
                    "4", "--num-envs", "4")
    assert ev.returncode == 0, ev.stderr
    assert json.loads(ev.stdout)["update"] == summary["updates"]


@pytest.fixture
def head_node():
    """`ray start --head --block` on loopback with token authentication and a private HOME
    (where `ray get-auth-token --generate` puts the token); stopped by its PID."""
    root = Path(tempfile.mkdtemp(prefix="tagrl-ray-", dir="/tmp"))  # short: Ray's socket paths
    home = root / "home"
    home.mkdir()
    env = {**os.environ, "HOME": str(home), "PATH": f"{BIN}:{os.environ['PATH']}",
           "RAY_AUTH_MODE": "token"}
    env.pop("RAY_ADDRESS", None)
    subprocess.run([str(BIN / "ray"), "get-auth-token", "--generate"], env=env, check=True,
                   capture_output=True)
    gcs, dashboard, client, agent = free_ports(4)
    log = open(root / "head.log", "w")
    head = subprocess.Popen(
        [str(BIN / "ray"), "start", "--head", "--block", "--temp-dir", str(root / "ray"),
         "--node-ip-address", "127.0.0.1", "--port", str(gcs),
         "--dashboard-host", "127.0.0.1", "--dashboard-port", str(dashboard),
         "--ray-client-server-port", str(client),
         "--dashboard-agent-listen-port", str(agent), "--num-cpus", "2",
         "--disable-usage-stats"], env=env, stdout=log, stderr=subprocess.STDOUT)
    address = f"http://127.0.0.1:{dashboard}"
    try:
        deadline = time.monotonic() + 120
        while True:  # up once the dashboard answers (401 without a token)
            try:
                urllib.request.urlopen(f"{address}/api/version", timeout=2)
                break
            except urllib.error.HTTPError:
                break
            except OSError:
                assert head.poll() is None, (root / "head.log").read_text()
                assert time.monotonic() < deadline, "head node did not come up"
                time.sleep(1)
        yield address, env, root
    finally:
        head.send_signal(signal.SIGTERM)
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            head.kill()
            head.wait()
        log.close()
        shutil.rmtree(root, ignore_errors=True)


def ray_cli(env: dict, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "ray"), *args], env=env, capture_output=True, text=True,
                          cwd=REPO, timeout=timeout)


def test_job_submit_to_a_head_node(head_node):
    address, env, root = head_node
    without_token = {k: v for k, v in env.items() if k != "RAY_AUTH_MODE"}
    refused = ray_cli(without_token, "job", "list", "--address", address)
    assert refused.returncode != 0 and "authentication token" in refused.stdout + refused.stderr
    out = root / "run"
    job = "tagrl-smoke-test"
    submit = ray_cli(env, "job", "submit", "--address", address, "--working-dir", ".",
                     "--submission-id", job, "--no-wait", "--",
                     "python", "-m", "services.train_job", "--config", "configs/smoke.yaml",
                     *cli_sets(*TINY, f"run.out_dir={out}"))
    assert submit.returncode == 0, submit.stdout + submit.stderr
    deadline = time.monotonic() + 300
    while True:  # the CLI says "Job '...' succeeded" (or failed, stopped) once it has ended
        status = ray_cli(env, "job", "status", "--address", address, job).stdout.lower()
        if any(f"' {word}" in status for word in ("succeeded", "failed", "stopped")):
            break
        assert time.monotonic() < deadline, status
        time.sleep(2)
    logs = ray_cli(env, "job", "logs", "--address", address, job).stdout
    assert f"job '{job}' succeeded" in status, logs
    assert "[tagrl] ray: connected to a cluster" in logs
    summary = last_json(logs)
    assert summary["backend"] == "ray" and summary["updates"] == 2
    assert Path(summary["checkpoint"]) == out / "checkpoint.pt" and Path(summary["checkpoint"]
                                                                          ).is_file()
