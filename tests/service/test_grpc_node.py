"""A second-language client: examples/node/mission_client.mjs (@grpc/grpc-js, pinned by its
package-lock.json) flies a mission against a real server on 127.0.0.1 and gets, step for step,
the POD the Python client gets on the same mission."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest

from services.proto.tagrl.v1 import tagrl_pb2
from services.rpc.client import TagrlClient
from tests.service.test_grpc_missions import TEXT, poses_of, run_dir, serving  # noqa: F401
from tests.support.configs import REPO

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("node") is None or shutil.which("npm") is None,
                                 reason="needs Node.js and npm (the second-language client)")]
NODE = REPO / "examples" / "node"


@pytest.fixture(scope="module")
def node_client() -> None:
    if not (NODE / "node_modules" / "@grpc" / "grpc-js").is_dir():
        done = subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--prefix", str(NODE)],
                              capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr[-2000:]


def test_the_node_client_flies_a_mission_as_the_python_client_does(run_dir, node_client,  # noqa: F811
                                                                    tmp_path):
    mission = tmp_path / "mission.yaml"
    mission.write_text(TEXT)
    srv = serving(run_dir)
    try:
        node = subprocess.run(["node", str(NODE / "mission_client.mjs"), srv.address,
                               str(mission)], capture_output=True, text=True, timeout=120)
        assert node.returncode == 0, node.stderr
        flown = json.loads(node.stdout.strip().splitlines()[-1])
        with TagrlClient(srv.address) as client:
            step = client.missions.StartMission(tagrl_pb2.StartMissionRequest(
                mission_yaml=TEXT, greedy=True), timeout=30)
            pods = [step.pod]
            while not step.done:
                step = client.missions.Step(tagrl_pb2.StepRequest(
                    session_id=step.session_id, uavs=poses_of(step)), timeout=30)
                pods.append(step.pod)
        assert flown["steps"] == 6 and flown["pods"] == pods and not flown["found"]
        assert flown["pod"] == pods[-1]
    finally:
        srv.stop(grace_s=1.0)
