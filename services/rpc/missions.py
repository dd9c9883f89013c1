"""MissionService: missions flown step by step with the belief kept on the server
(`tagrl.mission.session.MissionSession` per session; this module is its transport, bounds and
expiry).

A session flies the checkpoint's policy that `PolicyService` serves (the same model cache).
Sessions are bounded per client address (`serve.max_missions_per_client`) and in total
(`serve.max_missions`): one past the bound is RESOURCE_EXHAUSTED. One with no call for
`serve.mission_idle_s` is dropped when the next call looks (its id is then NOT_FOUND). Ids are
128-bit secrets; every call goes through the server's token check and limits like Act. The
server never reads a file the client names: a map belief comes in the request (`belief_tpm`,
checked against the mission's rows x cols before it is decoded, and handed to the world as an
array: nothing is written to disk), and an ensemble belief is refused.
"""

from __future__ import annotations

import secrets
import threading
import time
from dataclasses import dataclass, field

import grpc
import numpy as np

from services.proto.tagrl.v1 import tagrl_pb2, tagrl_pb2_grpc
from services.rpc.limits import peer_address
from tagrl.config import ConfigError, ServeConfig, parse_yaml
from tagrl.mission.schema import Mission, mission_from
from tagrl.mission.session import MissionSession, Next

MAX_MISSION_BYTES = 1 << 16  # a mission file is a few hundred bytes


@dataclass
class _Open:
    session: MissionSession
    client: str
    checkpoint_id: str
    used: float
    lock: threading.Lock = field(default_factory=threading.Lock)


def _belief_map(msg: tagrl_pb2.Tensor, mission: Mission) -> np.ndarray:
    """The request's map, a view of its bytes: the mission's [rows, cols] little-endian
    float32, its shape and size checked before anything is decoded."""
    rows, cols = mission.area.rows, mission.area.cols
    shape = tuple(msg.shape)
    if shape != (rows, cols) or len(msg.data) != 4 * rows * cols:
        raise ValueError(f"belief_tpm: needs the area's [rows, cols] = [{rows}, {cols}] of "
                         f"little-endian float32, got shape {list(shape)} and "
                         f"{len(msg.data)} bytes")
    return np.frombuffer(msg.data, dtype="<f4").reshape(shape)


class MissionServicer(tagrl_pb2_grpc.MissionServiceServicer):
    def __init__(self, policies, serve: ServeConfig, clock=time.monotonic):
        self.policies, self.serve, self.clock = policies, serve, clock
        self._open: dict[str, _Open] = {}
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ the three calls
    def StartMission(self, request, context):
        client = peer_address(context)
        with self._lock:
            self._expire()
            mine = sum(o.client == client for o in self._open.values())
            if len(self._open) >= self.serve.max_missions:
                context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED,
                              f"missions: {len(self._open)} open, the server's bound "
                              "(serve.max_missions)")
            if mine >= self.serve.max_missions_per_client:
                context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED,
                              f"missions: this client has {mine} open, the bound per client "
                              "(serve.max_missions_per_client); end one")
            sid = secrets.token_hex(16)
            self._open[sid] = None  # held: the bounds count it while it builds
        try:
            opened = self._build(request, client, context)
        except BaseException:
            with self._lock:
                self._open.pop(sid, None)
            raise
        with self._lock:
            self._open[sid] = opened
        return self._message(sid, opened, opened.session.start())

    def Step(self, request, context):
        return self._step(request, context)

    def Fly(self, requests, context):
        for request in requests:
            yield self._step(request, context)

    def EndMission(self, request, context):
        opened = self._get(request.session_id, context)
        with self._lock:
            self._open.pop(request.session_id, None)
        return tagrl_pb2.EndMissionResponse(step=opened.session.step, pod=opened.session.pod)

    # ------------------------------------------------------------------ internals
    def _step(self, request, context) -> tagrl_pb2.MissionStep:
        opened = self._get(request.session_id, context)
        poses = np.array([[u.lat, u.lon, u.bearing_deg] for u in request.uavs], np.float64)
        if not np.isfinite(poses).all():
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "uavs: lat, lon and bearing must "
                          "be finite")
        with opened.lock:  # one step of a session at a time
            try:
                step = opened.session.report(poses.reshape(-1, 3),
                                             np.array(request.detected, bool))
            except ValueError as exc:
                context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(exc))
            opened.used = self.clock()
        return self._message(request.session_id, opened, step)

    def _build(self, request, client: str, context) -> _Open:
        policy = self.policies.policy_or_abort(request.checkpoint_id, context)
        if len(request.mission_yaml.encode()) > MAX_MISSION_BYTES:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT,
                          f"mission_yaml: at most {MAX_MISSION_BYTES >> 10} KiB")
        try:
            mission = mission_from(parse_yaml(request.mission_yaml, "mission_yaml"),
                                   "mission_yaml", where="")
            if mission.belief.kind == "ensemble":
                raise ConfigError("belief.kind: an ensemble is not taken over gRPC (its "
                                  "file is the client's); send a gaussian or a map")
            belief = None
            if mission.belief.kind == "tpm":  # the map comes in the request, not a path
                belief = _belief_map(request.belief_tpm, mission)
            session = MissionSession(mission, policy.config, policy.model, request.greedy,
                                     seed=secrets.randbits(31), belief=belief)
        except (ConfigError, ValueError) as exc:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, str(exc))
        return _Open(session, client, policy.id, self.clock())

    def _get(self, sid: str, context) -> _Open:
        with self._lock:
            self._expire()
            opened = self._open.get(sid)
        if opened is None:
            context.abort(grpc.StatusCode.NOT_FOUND,
                          "session_id: no such mission (ended, expired or never started)")
        return opened

    def _expire(self) -> None:
        """Drop the sessions idle past serve.mission_idle_s (the caller holds the lock)."""
        now = self.clock()
        for sid in [s for s, o in self._open.items()
                    if o is not None and now - o.used > self.serve.mission_idle_s]:
            del self._open[sid]

    @staticmethod
    def _message(sid: str, opened: _Open, step: Next) -> tagrl_pb2.MissionStep:
        session = opened.session
        continuous = session.env.continuous
        waypoints = [tagrl_pb2.UavPose(lat=float(a), lon=float(b), bearing_deg=float(c))
                     for a, b, c in step.waypoints]
        actions = step.actions.reshape(-1)
        return tagrl_pb2.MissionStep(
            session_id=sid, step=step.step, steps=step.steps, step_s=session.step_s,
            actions=[] if continuous else actions.astype(int).tolist(),
            controls=actions.astype(float).tolist() if continuous else [],
            waypoints=waypoints, pod=step.pod, done=step.done, found=step.found,
            checkpoint_id=opened.checkpoint_id)
