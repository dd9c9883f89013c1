"""Metrics end to end: a real `tagrl train` (inline exporter, and local Ray mode with the
evaluation actor) scraped by a real Prometheus server (Debian's package) on loopback; the
exported text passes `promtool check metrics`, the deploy config `promtool check config`, and
every query of the Grafana dashboard returns data. Each test stops what it started by PID."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse
import urllib.request
from pathlib import Path

import pytest
import yaml

from services.metrics import METRICS, exposition_problems
from tests.support.configs import REPO
from tests.support.net import free_port

DASHBOARD = REPO / "deploy" / "grafana" / "tagrl.json"
PROM_CONFIG = REPO / "deploy" / "prometheus" / "prometheus.yml"
pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("prometheus") is None,
                                 reason="needs Debian's prometheus package (.ci/run installs it)")]
EVAL_FAMILIES = {name for name in METRICS if name.startswith("tagrl_eval_")}
# Ray refuses zero increments: these counters have no series until something is restarted or
# skipped (the dashboard's `or vector(0)`); prometheus_client exports them from 0.
ZERO_COUNTERS = {"tagrl_actor_restarts_total", "tagrl_skipped_updates_total"}
# exported only by data-parallel learners (ray.num_learners > 1); these runs have one
GROUP_FAMILIES = {"tagrl_allreduce_seconds_total"}
# Ray exports every 2 s here (10 s by default), so its agent drops a gauge not set for 4 s:
# a scrape LATE_S after the first finds only gauges that are kept set (RaySink re-sets them).
RAY_EXPORT_MS, LATE_S = 2000, 12  # 3x the agent's 4 s drop window


def dashboard_queries() -> list[str]:
    panels = json.loads(DASHBOARD.read_text())["panels"]
    return [t["expr"] for p in panels for t in p["targets"]]


def get(url: str, timeout: float = 5) -> str:
    return urllib.request.urlopen(url, timeout=timeout).read().decode()


RAY_LABELS = re.compile(r'(Component|NodeAddress|SessionName|Version|WorkerId)="[^"]*",?')


def tagrl_families(text: str) -> str:
    """The exposition text of the metric families whose names hold `tagrl_` (Ray's agent
    exports Ray's own families beside ours), without the camelCase labels that Ray adds to
    every application metric (promtool asks for snake_case; they are not ours to rename)."""
    out, keep = [], False
    for line in text.splitlines():
        if line.startswith("# HELP"):
            keep = "tagrl_" in line.split()[2]
        if keep:
            out.append(RAY_LABELS.sub("", line))
    return "\n".join(out) + "\n"


def promtool_metrics(text: str) -> subprocess.CompletedProcess:
    return subprocess.run(["promtool", "check", "metrics"], input=text, capture_output=True,
                          text=True)


class Prometheus:
    """`prometheus` on 127.0.0.1 with a temporary storage dir, ended by its PID."""

    def __init__(self, root: Path, config: dict):
        root.mkdir(parents=True, exist_ok=True)
        (root / "prometheus.yml").write_text(yaml.safe_dump(config))
        self.url = f"http://127.0.0.1:{free_port()}"
        self.log = open(root / "prometheus.log", "w")
        self.proc = subprocess.Popen(
            ["prometheus", f"--config.file={root / 'prometheus.yml'}",
             f"--storage.tsdb.path={root / 'data'}",
             f"--web.listen-address={self.url.removeprefix('http://')}"],
            stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60
        while True:
            try:
                get(f"{self.url}/-/ready")
                break
            except OSError:
                assert self.proc.poll() is None, (root / "prometheus.log").read_text()
                assert time.monotonic() < deadline, "prometheus did not become ready"
                time.sleep(0.5)

    def query(self, expr: str) -> list:
        url = f"{self.url}/api/v1/query?" + urllib.parse.urlencode({"query": expr})
        body = json.loads(get(url))
        assert body["status"] == "success", body
        return body["data"]["result"]

    def wait_for(self, queries: list[str], timeout: float) -> dict[str, list]:
        """Poll until every query returns data; returns the last results."""
        deadline = time.monotonic() + timeout
        while True:
            results = {q: self.query(q) for q in queries}
            empty = [q for q, r in results.items() if not r]
            if not empty:
                return results
            assert time.monotonic() < deadline, f"no data for {empty}"
            time.sleep(1)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self.log.close()


def scrape_config(**jobs: dict) -> dict:
    """deploy/prometheus/prometheus.yml with a 1 s interval and its jobs pointed at this test."""
    config = yaml.safe_load(PROM_CONFIG.read_text())
    config["global"] = {"scrape_interval": "1s", "evaluation_interval": "1s"}
    by_name = {job["job_name"]: job for job in config["scrape_configs"]}
    for name, change in jobs.items():
        by_name[name].update(change)
    config["scrape_configs"] = [by_name[name] for name in jobs]
    return config


class Run:
    """`tagrl train` in a subprocess whose stderr a thread drains (a full pipe would stall it)."""

    def __init__(self, args: list[str], env: dict | None = None):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "train", "--config", "configs/smoke.yaml",
             "--set", "train.total_env_steps=100000000", "--set", "train.time_budget_s=300",
             "--set", "train.log_every_s=1", *args],
            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def wait_line(self, text: str, timeout: float = 120) -> str:
        deadline = time.monotonic() + timeout
        while True:
            found = [x for x in self.lines if text in x]
            if found:
                return found[0]
            assert self.proc.poll() is None, "".join(self.lines)
            assert time.monotonic() < deadline, f"no {text!r} from the run"
            time.sleep(0.2)

    def stop(self) -> dict:
        """SIGINT: the run finishes its update, checkpoints and prints its summary."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        stdout = self.proc.stdout.read()
        self.proc.wait(timeout=120)
        self._reader.join(timeout=10)
        assert self.proc.returncode == 0, "".join(self.lines)
        return json.loads(stdout.strip().splitlines()[-1])


def test_deploy_config_passes_promtool():
    run = subprocess.run(["promtool", "check", "config", str(PROM_CONFIG)], capture_output=True,
                         text=True)
    assert run.returncode == 0, run.stdout + run.stderr


def test_inline_exporter_scraped_by_prometheus(tmp_path):
    port = free_port()
    run = Run(["--set", f"run.out_dir={tmp_path / 'run'}", "--set", f"run.metrics_port={port}"])
    prometheus = None
    try:
        line = run.wait_line("[tagrl] metrics:")
        assert f"http://127.0.0.1:{port}/metrics" in line
        run.wait_line("[tagrl] update")
        text = get(f"http://127.0.0.1:{port}/metrics")
        problems = exposition_problems(text, "", set(METRICS) - EVAL_FAMILIES - GROUP_FAMILIES)
        assert not problems, "\n".join(problems)
        lint = promtool_metrics(text)
        assert lint.returncode == 0 and not lint.stdout.strip(), lint.stdout + lint.stderr
        prometheus = Prometheus(tmp_path / "prom", scrape_config(
            **{"tagrl-inline": {"static_configs": [{"targets": [f"127.0.0.1:{port}"]}]}}))
        queries = [q for q in dashboard_queries() if "tagrl_eval_" not in q]  # Ray only
        prometheus.wait_for(queries, timeout=90)
        # The rate has data from the first two scrapes, but it is 0 while both fall within one
        # update (seconds long on a busy machine): wait for a scrape after an update.
        rate = "sum(rate(tagrl_env_steps_total[1m]))"
        deadline = time.monotonic() + 90
        while float(prometheus.query(rate)[0]["value"][1]) <= 0:
            assert time.monotonic() < deadline, f"{rate} stayed 0 for 90 s"
            time.sleep(1)
        assert prometheus.query("tagrl_env_steps_total")[0]["metric"]["job"] == "tagrl-inline"
    finally:
        if prometheus is not None:
            prometheus.stop()
        summary = run.stop()
    assert summary["stopped"] == "interrupt"


def test_local_ray_metrics_found_through_service_discovery(tmp_path):
    """Local Ray mode: Prometheus finds the metrics agent through the service-discovery file
    Ray writes (its hosts rewritten to loopback so the test stays on 127.0.0.1), every
    dashboard query, evaluation ones included, returns data, and a minute later the agent
    still exports every family under its defined name (nothing renamed, nothing expired)."""
    ray_tmp = Path(tempfile.mkdtemp(prefix="tagrl-", dir="/tmp"))  # short: Ray's socket paths
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["RAY_TMPDIR"] = str(ray_tmp)
    env["RAY_metrics_report_interval_ms"] = str(RAY_EXPORT_MS)
    run = Run(["--backend", "ray", "--set", f"run.out_dir={tmp_path / 'run'}",
               "--set", f"run.metrics_port={port}", "--set", "ray.eval_every_updates=5",
               "--set", "ray.eval_episodes=8", "--set", "train.checkpoint_every=5"], env=env)
    prometheus = None
    try:
        run.wait_line("[tagrl] update")
        discovery = ray_tmp / "ray" / "prom_metrics_service_discovery.json"
        targets = json.loads(discovery.read_text())[0]["targets"]
        assert any(t.endswith(f":{port}") for t in targets), targets
        loopback = [{"source_labels": ["__address__"], "regex": "[^:]+:([0-9]+)",
                     "target_label": "__address__", "replacement": "127.0.0.1:$1"}]
        prometheus = Prometheus(tmp_path / "prom", scrape_config(
            ray={"file_sd_configs": [{"files": [str(discovery)]}],
                 "relabel_configs": loopback}))
        results = prometheus.wait_for(dashboard_queries(), timeout=150)
        first_data = time.monotonic()
        assert float(results["max(tagrl_policy_version)"][0]["value"][1]) >= 1
        roles = {r["metric"]["role"] for r in results["sum by (role) (tagrl_rss_bytes)"]}
        assert roles == {"learner", "rollout", "eval"}
        groups = {r["metric"]["group"] for r in
                  results["sum by (group) (rate(tagrl_env_steps_total[1m]))"]}
        assert groups == {"0", "1", "2", "3", "4"}
        time.sleep(max(0.0, first_data + LATE_S - time.monotonic()))
        text = get(f"http://127.0.0.1:{port}/metrics")
        problems = exposition_problems(text, "ray_", set(METRICS) - ZERO_COUNTERS - GROUP_FAMILIES)
        assert not problems, "\n".join(problems)
        lint = promtool_metrics(tagrl_families(text))
        assert lint.returncode == 0 and not lint.stdout.strip(), lint.stdout + lint.stderr
    finally:
        if prometheus is not None:
            prometheus.stop()
        summary = run.stop()
        shutil.rmtree(ray_tmp, ignore_errors=True)
    assert summary["backend"] == "ray" and summary["evaluations"] >= 1
