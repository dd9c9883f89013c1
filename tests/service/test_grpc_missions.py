"""MissionService for real (a server on 127.0.0.1, a checkpoint trained here): a mission
flown by reporting the waypoints it answers keeps exactly the belief of the env flown
in-process; a detection ends it; sessions are bounded per client and in total and expire;
bad input is INVALID_ARGUMENT naming the field; the token guards it like Act."""

from __future__ import annotations

import time
from pathlib import Path

import grpc
import numpy as np
import pytest
import yaml

from services.proto.tagrl.v1 import tagrl_pb2
from services.rpc.client import TagrlClient, follow, tensor
from services.rpc.server import CheckpointServer
from tagrl.config import ServeConfig
from tagrl.mission import mission_from, mission_world
from tagrl.rl.checkpoint import load_verified, restore_model
from tagrl.rl.rollout import ModelPolicy
from tests.support.configs import tiny, tiny_config

pytestmark = pytest.mark.slow  # gRPC servers

MISSION = {
    "name": "rpc", "start_time": "2026-12-22T06:00:00Z", "duration_min": 1.0,
    "area": {"origin": [54.0, 7.0], "cell_m": 100.0, "rows": 12, "cols": 10},
    "uavs": {"count": 2, "speed_mps": 10.0, "sensor_radius_m": 200.0, "base": [54.0001, 7.007]},
    "belief": {"kind": "gaussian", "datum": [54.006, 7.008], "sigma_m": 200.0},
}
TEXT = yaml.safe_dump(MISSION)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    from tests.support.runs import inline_trainer

    out = tmp_path_factory.mktemp("missions") / "run"
    inline_trainer(tiny_config(out, *tiny("env.height=12", "env.width=10",
                                   "train.total_env_steps=160"))).run()
    return out


def serving(run_dir: Path, **serve) -> CheckpointServer:
    return CheckpointServer(run_dir, ServeConfig(address="127.0.0.1:0", **serve)).start()


@pytest.fixture(scope="module")
def server(run_dir):
    srv = serving(run_dir, max_missions=3, max_missions_per_client=2)
    yield srv
    srv.stop(grace_s=1.0)


def poses_of(step: tagrl_pb2.MissionStep) -> list[tagrl_pb2.UavPose]:
    return list(follow(step).uavs)


def test_a_mission_flown_by_its_waypoints_keeps_the_in_process_belief(server, run_dir):
    config, state = load_verified(run_dir / "checkpoint.pt")
    env = mission_world(mission_from(MISSION, "m", "."), config.env).vec_env()
    policy = ModelPolicy(restore_model(config, state), greedy=True)
    obs = env.reset()
    pod_local = 0.0
    with TagrlClient(server.address) as client:
        step = client.missions.StartMission(tagrl_pb2.StartMissionRequest(
            mission_yaml=TEXT, greedy=True), timeout=30)
        assert step.steps == env.config.max_steps == 6 and step.step_s == 10.0
        while not step.done:
            actions = policy.act(obs)
            assert list(step.actions) == actions[0].tolist()
            obs, reward, _, _ = env.step(actions)
            pod_local = 1.0 - (1.0 - pod_local) * np.exp(-float(reward[0]))
            step = client.missions.Step(tagrl_pb2.StepRequest(
                session_id=step.session_id, uavs=poses_of(step)), timeout=30)
            assert step.pod == pytest.approx(pod_local, abs=1e-6)
        assert step.step == 6 and not step.found and not step.waypoints
        end = client.missions.EndMission(tagrl_pb2.EndMissionRequest(
            session_id=step.session_id), timeout=30)
        assert end.step == 6 and end.pod == pytest.approx(pod_local, abs=1e-6)


def test_a_session_flies_tagrl_plans_paths(server, run_dir):
    """The waypoints a session answers, flown, are `tagrl plan`'s paths for the same mission
    and checkpoint (mode actions)."""
    from tagrl.mission.flight import fly_mission

    config, state = load_verified(run_dir / "checkpoint.pt")
    mission = mission_from(MISSION, "m", ".")
    flight = fly_mission(mission, config, "model", state).flight
    with TagrlClient(server.address) as client:
        step = client.missions.StartMission(tagrl_pb2.StartMissionRequest(
            mission_yaml=TEXT, greedy=True), timeout=30)
        path = []
        while not step.done:
            path.append([mission.area.to_cells(w.lat, w.lon) for w in step.waypoints])
            step = client.missions.Step(tagrl_pb2.StepRequest(
                session_id=step.session_id, uavs=poses_of(step)), timeout=30)
        client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=step.session_id))
    np.testing.assert_allclose(np.asarray(path, np.float64), flight.pos[1:], atol=1e-4)
    assert step.pod == pytest.approx(flight.found_probability, abs=1e-6)


def test_fly_streams_the_steps_of_two_sessions_as_step_answers_them(server):
    import queue

    with TagrlClient(server.address) as client:
        start = tagrl_pb2.StartMissionRequest(mission_yaml=TEXT, greedy=True)
        unary = client.missions.StartMission(start, timeout=30)
        pods = [unary.pod]
        while not unary.done:
            unary = client.missions.Step(tagrl_pb2.StepRequest(
                session_id=unary.session_id, uavs=poses_of(unary)), timeout=30)
            pods.append(unary.pod)
        client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=unary.session_id))
        last = [client.missions.StartMission(start, timeout=30) for _ in range(2)]
        requests: queue.Queue = queue.Queue()
        answers = client.missions.Fly(iter(requests.get, None), timeout=60)
        streamed = [[s.pod] for s in last]
        while not all(s.done for s in last):
            for i, s in enumerate(last):
                if not s.done:
                    requests.put(tagrl_pb2.StepRequest(session_id=s.session_id,
                                                       uavs=poses_of(s)))
                    last[i] = next(answers)
                    assert last[i].session_id == s.session_id
                    streamed[i].append(last[i].pod)
        requests.put(None)
        assert streamed == [pods, pods]
        for s in last:
            client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=s.session_id))


def test_a_detection_ends_the_search(server):
    with TagrlClient(server.address) as client:
        step = client.missions.StartMission(tagrl_pb2.StartMissionRequest(mission_yaml=TEXT),
                                            timeout=30)
        done = client.missions.Step(tagrl_pb2.StepRequest(
            session_id=step.session_id, uavs=poses_of(step), detected=[False, True]),
            timeout=30)
        assert done.done and done.found and done.step == 0
        with pytest.raises(grpc.RpcError) as err:
            client.missions.Step(tagrl_pb2.StepRequest(session_id=step.session_id,
                                                       uavs=poses_of(step)), timeout=30)
        assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "the mission is done" in err.value.details()
        client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=step.session_id))


def test_sessions_are_bounded_per_client_and_unknown_ids_are_not_found(server):
    with TagrlClient(server.address) as client:
        start = tagrl_pb2.StartMissionRequest(mission_yaml=TEXT)
        ids = [client.missions.StartMission(start, timeout=30).session_id for _ in range(2)]
        with pytest.raises(grpc.RpcError) as err:
            client.missions.StartMission(start, timeout=30)
        assert err.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "max_missions_per_client" in err.value.details()
        for sid in ids:
            client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=sid))
        with pytest.raises(grpc.RpcError) as err:
            client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=ids[0]))
        assert err.value.code() == grpc.StatusCode.NOT_FOUND
        client.missions.EndMission(tagrl_pb2.EndMissionRequest(
            session_id=client.missions.StartMission(start, timeout=30).session_id))


def test_idle_sessions_expire(run_dir):
    srv = serving(run_dir, mission_idle_s=0.3)
    try:
        with TagrlClient(srv.address) as client:
            step = client.missions.StartMission(
                tagrl_pb2.StartMissionRequest(mission_yaml=TEXT), timeout=30)
            time.sleep(0.6)
            with pytest.raises(grpc.RpcError) as err:
                client.missions.Step(tagrl_pb2.StepRequest(session_id=step.session_id,
                                                           uavs=poses_of(step)), timeout=30)
            assert err.value.code() == grpc.StatusCode.NOT_FOUND
    finally:
        srv.stop(grace_s=1.0)


def test_a_map_belief_comes_in_the_request(server):
    tpm = np.random.default_rng(0).random((12, 10)).astype(np.float32)
    text = yaml.safe_dump({**MISSION, "belief": {"kind": "tpm", "file": "/etc/passwd"}})
    with TagrlClient(server.address) as client:
        step = client.missions.StartMission(tagrl_pb2.StartMissionRequest(
            mission_yaml=text, belief_tpm=tensor(tpm)), timeout=30)
        assert step.steps == 6 and len(step.waypoints) == 2
        client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=step.session_id))


@pytest.mark.parametrize(("mission", "extra", "message"), [
    ("area: [1", {}, "mission_yaml: invalid YAML"),
    (yaml.safe_dump({**MISSION, "area": {**MISSION["area"], "rows": 13}}), {},
     "area: 13 x 10 cells"),
    (yaml.safe_dump({**MISSION, "duration_min": -1}), {}, "duration_min: must be in"),
    (yaml.safe_dump({**MISSION, "belief": {"kind": "ensemble", "file": "e.npz"}}), {},
     "belief.kind: an ensemble is not taken over gRPC"),
    (yaml.safe_dump({**MISSION, "belief": {"kind": "tpm", "file": "x"}}), {},
     "belief_tpm: needs the area's [rows, cols] = [12, 10]"),
    (yaml.safe_dump({**MISSION, "belief": {"kind": "tpm", "file": "x"}}),
     {"belief_tpm": tensor(np.ones((3, 3)))}, "belief_tpm: needs the area's [rows, cols]"),
    (yaml.safe_dump({**MISSION, "belief": {"kind": "tpm", "file": "x"}}),
     {"belief_tpm": tensor(-np.ones((12, 10)))}, "belief_tpm: must be finite, >= 0"),
])
def test_bad_missions_are_invalid_argument_naming_the_field(server, mission, extra, message):
    with TagrlClient(server.address) as client, pytest.raises(grpc.RpcError) as err:
        client.missions.StartMission(tagrl_pb2.StartMissionRequest(mission_yaml=mission,
                                                                   **extra), timeout=30)
    assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert message in err.value.details()


def test_bad_steps_are_invalid_argument(server):
    with TagrlClient(server.address) as client:
        step = client.missions.StartMission(tagrl_pb2.StartMissionRequest(mission_yaml=TEXT),
                                            timeout=30)
        far = [tagrl_pb2.UavPose(lat=10.0, lon=7.0, bearing_deg=0.0)] * 2
        nan = [tagrl_pb2.UavPose(lat=float("nan"), lon=7.0, bearing_deg=0.0)] * 2
        for uavs, message in [(far, "every pose must lie in the mission's area"),
                              (poses_of(step)[:1], "needs 2 poses"),
                              (nan, "must be finite")]:
            with pytest.raises(grpc.RpcError) as err:
                client.missions.Step(tagrl_pb2.StepRequest(session_id=step.session_id,
                                                           uavs=uavs), timeout=30)
            assert err.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert message in err.value.details()
        client.missions.EndMission(tagrl_pb2.EndMissionRequest(session_id=step.session_id))


def test_the_token_guards_missions(run_dir, tmp_path):
    token = tmp_path / "token"
    token.write_text("s3cret\n")
    srv = serving(run_dir, token_file=str(token))
    try:
        with TagrlClient(srv.address) as anonymous, pytest.raises(grpc.RpcError) as err:
            anonymous.missions.StartMission(tagrl_pb2.StartMissionRequest(mission_yaml=TEXT),
                                            timeout=30)
        assert err.value.code() == grpc.StatusCode.UNAUTHENTICATED
        with TagrlClient(srv.address, token="s3cret") as client:
            step = client.missions.StartMission(
                tagrl_pb2.StartMissionRequest(mission_yaml=TEXT), metadata=client.metadata,
                timeout=30)
            assert step.steps == 6
    finally:
        srv.stop(grace_s=1.0)
