"""A mission flown by real UAVs, step by step (the gRPC MissionService's state, no transport):
the world's belief, the policy and the clock of one mission.

The client flies the actions it was given, then reports where its UAVs are and whether one
saw the target. A report with no detection is a step of the world at the reported poses
(`SearchVecEnv.step_at`: the belief's motion, then each look's Bayes update, Eq. 5); a
detection ends the search (the belief has no further use; a false-alarm model is out of
scope). The answer is the next actions and the waypoints they lead to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tagrl.config import Config
from tagrl.env.priors import Ensemble
from tagrl.mission.flight import check_fits
from tagrl.mission.schema import Mission
from tagrl.mission.world import mission_world
from tagrl.rl.models import ActorCritic
from tagrl.rl.rollout import ModelPolicy


@dataclass(frozen=True)
class Next:
    """What a session answers after a start or a step."""

    step: int  # steps flown so far
    steps: int  # the mission's length
    actions: np.ndarray  # [N] int (discrete) or [N, 2] float (continuous); empty when done
    waypoints: np.ndarray  # [N, 3]: lat, lon, bearing (degrees) one step on; empty when done
    pod: float  # 1 - exp(-R) so far
    done: bool
    found: bool


class MissionSession:
    """One mission in `config`'s world (a checkpoint's), flown by its networks `model`
    (mode actions with `greedy`, else samples from a stream of `seed`); `belief` the mission's
    map or ensemble when it came in memory (else its file is read)."""

    def __init__(self, mission: Mission, config: Config, model: ActorCritic, greedy: bool,
                 seed: int = 0, belief: np.ndarray | Ensemble | None = None):
        check_fits(config.env, mission)  # before the belief is read or built
        world = mission_world(mission, config.env, belief)
        self.mission, self.step_s = mission, mission.step_s(world.env.speed)
        self.env = world.vec_env()
        self.policy = ModelPolicy(model, seed=seed, greedy=greedy)
        self.steps = world.env.max_steps
        self.step = 0
        self.ret = 0.0
        self.found = self.done = False
        self.actions = self.policy.act(self.env.reset())

    def start(self) -> Next:
        return self._next()

    @property
    def pod(self) -> float:
        """1 - exp(-R): the chance that the search so far has found the target."""
        return 1.0 - math.exp(-self.ret)

    def report(self, poses: np.ndarray, detected: np.ndarray) -> Next:
        """After a step: poses float[N, 3] (lat, lon, bearing in degrees) and detected
        bool[N]; a ValueError for a session that is done or a pose off the area."""
        if self.done:
            raise ValueError("session: the mission is done (its end or a detection)")
        n = self.env.num_agents
        if poses.shape != (n, 3) or detected.shape not in ((n,), (0,)):
            raise ValueError(f"uavs: needs {n} poses and 0 or {n} detections, got "
                             f"{len(poses)} and {len(detected)}")
        area = self.mission.area
        x, y = area.to_cells(poses[:, 0], poses[:, 1])
        # 1e-6 cells of slack: a waypoint on the edge, after the round trip through lat/lon
        if not area.inside(x, y, slack=1e-6).all():
            raise ValueError("uavs: every pose must lie in the mission's area")
        x, y = np.clip(x, 0.0, area.cols), np.clip(y, 0.0, area.rows)
        if detected.any():
            self.found = self.done = True
            return self._next()
        heading = np.radians(90.0 - poses[:, 2])
        obs, reward, terminated, _ = self.env.step_at(np.stack([x, y], -1)[None],
                                                      heading[None])
        self.ret += float(reward[0])
        self.step += 1
        self.done = bool(terminated[0])
        if not self.done:
            self.actions = self.policy.act(obs)
        return self._next()

    def _next(self) -> Next:
        if self.done:
            empty = np.zeros((0,))
            return Next(self.step, self.steps, empty, empty, self.pod, True, self.found)
        pos, heading = self.env.next_poses(self.actions)
        lat, lon = self.mission.area.to_lat_lon(pos[0, :, 0], pos[0, :, 1])
        bearing = (90.0 - np.degrees(heading[0])) % 360.0
        return Next(self.step, self.steps, np.asarray(self.actions[0]),
                    np.stack([lat, lon, bearing], -1), self.pod, False, False)
