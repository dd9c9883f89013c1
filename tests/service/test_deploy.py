"""deploy/: the KubeRay manifests against KubeRay v1.7.0's own CRD schemas (vendored in
tests/data/kuberay), the cluster-launcher config against the schema Ray ships, and every
version, entrypoint, config path and port against the code."""

from __future__ import annotations

import functools
import importlib.util
import json
import re
import shlex
import sys
from pathlib import Path

import jsonschema
import pytest
import ray
import yaml
from tests.support.configs import REPO

DEPLOY = REPO / "deploy"
CRDS = REPO / "tests" / "data" / "kuberay"
IMAGE = f"rayproject/ray:{ray.__version__}-py{sys.version_info.major}{sys.version_info.minor}-cpu"


@functools.cache  # the CRDs are large: parse each once (with libyaml where there is one)
def crd_schema(name: str, version: str = "v1") -> dict:
    crd = yaml.load((CRDS / name).read_text(), Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    (v,) = [v for v in crd["spec"]["versions"] if v["name"] == version]
    return v["schema"]["openAPIV3Schema"]


def unknown_fields(value, schema: dict, path: str = "") -> list[str]:
    """Fields the schema does not declare (an API server prunes them, or refuses them with
    strict field validation): jsonschema alone accepts them, as CRD schemas leave
    additionalProperties open."""
    if schema.get("x-kubernetes-preserve-unknown-fields"):
        return []
    out = []
    if isinstance(value, dict) and "properties" in schema:
        for key, item in value.items():
            if key not in schema["properties"]:
                out.append(f"{path}.{key}")
            else:
                out += unknown_fields(item, schema["properties"][key], f"{path}.{key}")
    elif isinstance(value, dict) and isinstance(schema.get("additionalProperties"), dict):
        for key, item in value.items():
            out += unknown_fields(item, schema["additionalProperties"], f"{path}.{key}")
    elif isinstance(value, list) and "items" in schema:
        for i, item in enumerate(value):
            out += unknown_fields(item, schema["items"], f"{path}[{i}]")
    return out


def validate(manifest: dict, crd: str) -> None:
    schema = crd_schema(crd)
    jsonschema.Draft7Validator(schema).validate(manifest)
    assert unknown_fields(manifest, schema) == []


def load(name: str) -> dict:
    return yaml.safe_load((DEPLOY / "kuberay" / name).read_text())


def pod_specs(cluster_spec: dict) -> list[dict]:
    groups = [cluster_spec["headGroupSpec"], *cluster_spec["workerGroupSpecs"]]
    return [g["template"] for g in groups]


def check_cluster_spec(spec: dict) -> None:
    assert spec["rayVersion"] == ray.__version__
    assert spec["authOptions"]["mode"] == "token"
    for template in pod_specs(spec):
        (container,) = template["spec"]["containers"]
        assert container["image"] == IMAGE  # the Ray and Python versions the tests ran
        ports = {p["name"]: p["containerPort"] for p in container["ports"]}
        assert ports["metrics"] == 8080
        assert container["resources"]["requests"]["cpu"]
    for group in [spec["headGroupSpec"], *spec["workerGroupSpecs"]]:
        assert group["rayStartParams"]["metrics-export-port"] == "8080"


def check_entrypoint(entrypoint: str) -> None:
    """`python -m services.train_job --config X ...`: the module exists, X is a config of
    the repository that loads with the given overrides."""
    from tagrl.config import load_config

    args = shlex.split(entrypoint)
    assert args[:3] == ["python", "-m", "services.train_job"]
    assert importlib.util.find_spec(args[2]) is not None
    config = REPO / args[args.index("--config") + 1]
    overrides = [args[i + 1] for i, a in enumerate(args) if a == "--set"]
    assert config.is_file()
    load_config(config, overrides)


def test_rayjob_is_a_valid_kuberay_rayjob():
    job = load("rayjob.yaml")
    validate(job, "ray.io_rayjobs.yaml")
    assert (job["apiVersion"], job["kind"]) == ("ray.io/v1", "RayJob")
    spec = job["spec"]
    assert spec["shutdownAfterJobFinishes"] is True
    check_entrypoint(spec["entrypoint"])
    check_cluster_spec(spec["rayClusterSpec"])
    env = ray.runtime_env.RuntimeEnv(**yaml.safe_load(spec["runtimeEnvYAML"]))  # Ray's check
    assert re.fullmatch(r"(https|s3|gs)://.+\.zip", env["working_dir"])
    pinned = ray.runtime_env.RuntimeEnv(**yaml.safe_load((DEPLOY / "runtime-env.yaml")
                                                        .read_text()))
    assert env["pip"] == pinned["pip"]  # requirements.lock's runtime set (tests/e2e/test_lock.py)
    workers = spec["rayClusterSpec"]["workerGroupSpecs"][0]
    from tagrl.config import load_config

    assert workers["replicas"] == load_config(REPO / "configs" / "paper.yaml").tagrl.num_groups


def test_raycluster_is_a_valid_kuberay_raycluster():
    cluster = load("raycluster.yaml")
    validate(cluster, "ray.io_rayclusters.yaml")
    assert (cluster["apiVersion"], cluster["kind"]) == ("ray.io/v1", "RayCluster")
    check_cluster_spec(cluster["spec"])
    # The submit command in its comment is the repository's entrypoint.
    text = (DEPLOY / "kuberay" / "raycluster.yaml").read_text()
    command = re.search(r"-- \\\n#\s+(python -m services\.train_job .+)", text).group(1)
    check_entrypoint(command)


def test_podmonitor_selects_the_ray_pods_and_renames_like_prometheus_yml():
    monitor = load("podmonitor.yaml")
    assert (monitor["apiVersion"], monitor["kind"]) == ("monitoring.coreos.com/v1", "PodMonitor")
    wanted = monitor["spec"]["selector"]["matchLabels"]
    kuberay_adds = {"ray.io/is-ray-node": "yes"}  # KubeRay's label on every Ray pod
    for name, key in [("raycluster.yaml", "spec"), ("rayjob.yaml", "spec")]:
        spec = load(name)[key]
        spec = spec.get("rayClusterSpec", spec)
        for template in pod_specs(spec):
            labels = {**template["metadata"]["labels"], **kuberay_adds}
            assert wanted.items() <= labels.items(), name
    (endpoint,) = monitor["spec"]["podMetricsEndpoints"]
    assert endpoint["port"] == "metrics"
    prom = yaml.safe_load((DEPLOY / "prometheus" / "prometheus.yml").read_text())
    ray_job = next(j for j in prom["scrape_configs"] if j["job_name"] == "ray")
    (rename,) = ray_job["metric_relabel_configs"]
    (relabel,) = endpoint["metricRelabelings"]
    assert (relabel["regex"], relabel["replacement"]) == (rename["regex"], rename["replacement"])


def test_cluster_launcher_config_passes_rays_schema():
    from ray.autoscaler._private.util import prepare_config, validate_config

    config = yaml.safe_load((DEPLOY / "cluster.yaml").read_text())
    schema = json.loads((Path(ray.__file__).parent / "autoscaler" / "ray-schema.json")
                        .read_text())
    jsonschema.validate(config, schema)
    validate_config(prepare_config(config))  # what `ray up` checks
    assert config["provider"]["type"] == "local"
    starts = config["head_start_ray_commands"] + config["worker_start_ray_commands"]
    assert all("RAY_AUTH_MODE=token" in c for c in starts if "ray start" in c)
    assert "~/.ray/auth_token" in config["file_mounts"]
    # Every node installs exactly requirements.lock, mounted from the repository.
    (remote,) = [k for k, v in config["file_mounts"].items() if v == "requirements.lock"]
    setup = " ".join(config["setup_commands"])
    assert f"pip install -q -r {remote}" in setup and f"-c {remote} pip setuptools" in setup


@pytest.mark.parametrize("crd", ["ray.io_rayjobs.yaml", "ray.io_rayclusters.yaml"])
def test_schema_check_catches_mistakes(crd):
    """The validation is not vacuous: a misspelt field and a wrong type are caught."""
    manifest = load("rayjob.yaml" if "jobs" in crd else "raycluster.yaml")
    spec = manifest["spec"].get("rayClusterSpec", manifest["spec"])
    spec["headGroupSpec"]["rayStartParam"] = {}
    assert unknown_fields(manifest, crd_schema(crd))
    del spec["headGroupSpec"]["rayStartParam"]
    spec["workerGroupSpecs"][0]["replicas"] = "five"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft7Validator(crd_schema(crd)).validate(manifest)
