"""requirements.lock: the venv the tests run in is the lock exactly, pyproject's ranges admit
it, deploy/ pins the same versions, and the lock's metrics exporter names families as
services/metrics.py defines them (issue #14: an exporter older than its SDK appended `_1`)."""

from __future__ import annotations

import importlib.util
import tomllib

import pytest
import ray
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from services import metrics
from tests.support.configs import REPO

_spec = importlib.util.spec_from_file_location("lock", REPO / "scripts" / "lock.py")
lock = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(lock)


def test_the_venv_holds_exactly_the_locked_set():
    assert lock.lock_drift(lock.locked(), lock.installed()) == []


def test_drift_is_reported_by_name():
    drift = lock.lock_drift({"a": "1", "b": "2"}, {"b": "3", "c": "4", "tagrl": "0.1.0"})
    assert drift == ["missing a==1", "b: installed 3, locked 2", "not in the lock: c==4"]


def test_pyproject_ranges_admit_the_locked_versions():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    requirements = [*project["dependencies"],
                    *(r for extra in project["optional-dependencies"].values() for r in extra)]
    pins = lock.locked()
    for text in requirements:
        req = Requirement(text)
        if req.name == "tagrl":
            continue
        version = pins.get(canonicalize_name(req.name))
        assert version is not None, f"{req.name} is not in requirements.lock"
        assert req.specifier.contains(version, prereleases=True), (text, version)


def test_lock_is_compiled_from_pyproject_and_lock_in():
    header = (REPO / "requirements.lock").read_text().split("\n\n", 1)[0]
    assert "pip-compile" in header and "--extra=dev" in header
    assert "pyproject.toml scripts/lock.in" in header
    assert lock.locked()["torch"].startswith("2.13.0")
    text = (REPO / "requirements.lock").read_text()
    assert "@ file:" not in text and "\ntagrl" not in text  # no path of one machine, no self


def test_deploy_pins_the_locks_runtime_set():
    assert lock.main(["runtime-env"]) == 0  # deploy/runtime-env.yaml and rayjob.yaml current
    env = yaml.safe_load((REPO / "deploy" / "runtime-env.yaml").read_text())
    ray.runtime_env.RuntimeEnv(**env)  # Ray's own validation
    pins = dict(p.split("==") for p in env["pip"]["packages"])
    assert {"torch", "numba", "ray", "grpcio", "opentelemetry-exporter-prometheus"} <= set(pins)
    assert not {"pytest", "ruff", "hypothesis"} & set(pins)  # test tools stay off the nodes
    assert all(lock.locked()[n] == v for n, v in pins.items())


def test_the_locked_exporter_is_consistent():
    assert metrics.exporter_problem() is None


def test_the_bad_combination_of_issue_14_is_named(monkeypatch):
    versions = {metrics.EXPORTER: "0.42b0", metrics.SDK: "1.46.1"}
    monkeypatch.setattr(metrics.metadata, "version", versions.__getitem__)
    monkeypatch.setattr(metrics.metadata, "requires",
                        lambda name: ["opentelemetry-sdk~=1.21", "prometheus-client>=0.5"])
    problem = metrics.exporter_problem()
    assert "0.42b0" in problem and "1.46.1" in problem and "requirements.lock" in problem
    versions[metrics.EXPORTER] = "0.66b2"  # new enough, but not with this SDK
    monkeypatch.setattr(metrics.metadata, "requires", lambda name: ["opentelemetry-sdk~=1.45.2"])
    assert metrics.exporter_problem() is not None


@pytest.mark.parametrize("text, problems", [
    ("ray_tagrl_env_steps_1_total{group=\"0\"} 3\n",
     ["ray_tagrl_env_steps_1_total is exported, but services/metrics.py defines no such sample "
      "(defined: ray_tagrl_env_steps_total)", "ray_tagrl_buffer_bytes is defined, but not "
      "exported"]),
    ("# HELP ray_tagrl_buffer_bytes x\nray_tagrl_buffer_bytes{layout=\"tagrl\"} 1\n", []),
])
def test_exposition_problems_name_the_family(text, problems):
    assert metrics.exposition_problems(text, "ray_", {"tagrl_buffer_bytes"}) == problems


def test_ray_backend_refuses_a_bad_pair_before_starting_ray(monkeypatch):
    from services import run
    from tagrl.config import ConfigError, load_config

    monkeypatch.setattr(run, "exporter_problem", lambda: "exporter 0.42b0 with sdk 1.46.1")
    monkeypatch.setattr(run, "connect_ray", lambda *a: pytest.fail("Ray was started"))
    config = load_config("configs/smoke.yaml", ["run.metrics_port=9"])
    with pytest.raises(ConfigError, match=r"run\.metrics_port: exporter 0\.42b0"):
        run.train(config, "ray")
