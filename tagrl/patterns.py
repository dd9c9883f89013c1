"""The IAMSAR manual's search patterns as baselines: expanding square, sector search, parallel
track and creeping line, flown by every UAV of an env.

Each pattern is a list of waypoints relative to the datum, laid out once per episode in the
frame of the forecast's drift (x along it; +x where the datum does not move) and flown
*drift-compensated*, as the manual prescribes: the waypoint is the datum at the current step
(`SearchObs.datum`, the forecast's mean target position) plus its offset, so the whole pattern
moves with the drifting object. Track spacing S is the sensor's sweep width, 2 ·
`sensor_radius` (the lawnmower sweep's lane spacing). Several UAVs fly rotated copies
(expanding square: 90°/N apart, sector search: 60°/N apart, the manual's second-unit
offsets) or split the area (parallel track and creeping line: one band each). The pattern's
extent is set from the belief's spread at the start (`extent`); the expanding square and
the sector search are flown until the episode ends, repeating.
"""

from __future__ import annotations

import math

import numpy as np

from tagrl.baselines import TourPolicy, map_centre
from tagrl.config import EnvConfig
from tagrl.env import SearchObs

PATTERNS = ("expanding_square", "sector", "parallel_track", "creeping_line")


def spacing(config: EnvConfig) -> float:
    """The track spacing S: the footprint's sweep width."""
    return 2.0 * float(config.sensor_radius)


def extent(config: EnvConfig, sigma: float) -> float:
    """Half-size of the area a pattern covers around the datum: two standard deviations of
    the belief at the start, at least one and a half track spacings."""
    return max(2.0 * sigma, 1.5 * spacing(config))


def expanding_square(s: float, legs: int) -> np.ndarray:
    """[legs + 1, 2]: from the datum, legs of S, S, 2S, 2S, 3S, ... each turning 90° (left,
    +y from +x)."""
    pts, x, y = [(0.0, 0.0)], 0.0, 0.0
    dirs = ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))
    for k in range(legs):
        length = s * (k // 2 + 1)
        dx, dy = dirs[k % 4]
        x, y = x + dx * length, y + dy * length
        pts.append((x, y))
    return np.asarray(pts)


def sector(radius: float) -> np.ndarray:
    """[10, 2]: the manual's sector search, three 120° sectors from the datum: out along a
    bearing, across (a 120° turn), back through the datum, the next leg 120° on -- nine legs
    that end at the datum."""
    pts = [(0.0, 0.0)]
    for k in range(3):  # out along 120 k degrees, across to 120 k + 60, back: radial legs
        for a in (math.radians(120.0 * k), math.radians(120.0 * k + 60.0)):  # 60° apart
            pts.append((radius * math.cos(a), radius * math.sin(a)))
        pts.append((0.0, 0.0))
    return np.asarray(pts)


def lanes(s: float, length: float, width: float, along: bool) -> np.ndarray:
    """[2 K, 2]: a boustrophedon over a box of `length` along x and `width` along y centred
    on the datum, legs `s` apart: along x (parallel track) or along y (creeping line)."""
    if along:
        ys = np.arange(-width / 2 + s / 2, width / 2, s) if width > s else np.array([0.0])
        pts = []
        for k, y in enumerate(ys):
            xs = (-length / 2, length / 2) if k % 2 == 0 else (length / 2, -length / 2)
            pts += [(xs[0], y), (xs[1], y)]
        return np.asarray(pts)
    xs = np.arange(-length / 2 + s / 2, length / 2, s) if length > s else np.array([0.0])
    pts = []
    for k, x in enumerate(xs):
        ys = (-width / 2, width / 2) if k % 2 == 0 else (width / 2, -width / 2)
        pts += [(x, ys[0]), (x, ys[1])]
    return np.asarray(pts)


def rotate(points: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return points @ np.array([[c, s], [-s, c]])


def layout(name: str, config: EnvConfig, sigma: float) -> list[np.ndarray]:
    """Each UAV's waypoints [K, 2] of pattern `name`, relative to the datum, x along the
    drift."""
    n, s, half = config.num_uavs, spacing(config), extent(config, sigma)
    if name == "expanding_square":
        legs = 4 * max(1, math.ceil(2.0 * half / s))  # out to the extent, then again
        return [rotate(expanding_square(s, legs), math.radians(90.0 * u / n)) for u in range(n)]
    if name == "sector":
        return [rotate(sector(half), math.radians(60.0 * u / n)) for u in range(n)]
    if name in ("parallel_track", "creeping_line"):
        along = name == "parallel_track"
        # N bands across the legs' direction: y-bands for the parallel track, x-bands
        # (consecutive stretches of the creep) for the creeping line
        band = 2.0 * half / n
        out = []
        for u in range(n):
            centre = -half + band * (u + 0.5)
            if along:
                out.append(lanes(s, 2.0 * half, band, True) + np.array([0.0, centre]))
            else:
                out.append(lanes(s, band, 2.0 * half, False) + np.array([centre, 0.0]))
        return out
    raise ValueError(f"pattern: {name!r} is not one of {', '.join(PATTERNS)}")


class PatternPolicy(TourPolicy):
    """Every UAV flies pattern `name` around the moving datum (`SearchObs.datum`): its tours
    are offsets from the datum, laid out in the drift's frame at the episode's second step."""

    def __init__(self, config: EnvConfig, num_envs: int, name: str):
        layout(name, config, 1.0)  # the name checked
        super().__init__(config, num_envs)
        self.name = name
        self.sigma = np.zeros(num_envs)
        self.start = np.zeros((num_envs, 2))  # the datum at the episode's start
        self.laid = np.zeros(num_envs, bool)  # the pattern is laid out (from step 1)
        self.fresh = np.ones(num_envs, bool)

    def act(self, obs: SearchObs) -> np.ndarray:
        datum = obs.datum
        new = self.fresh.copy()
        n = self.config.num_uavs
        for e in np.flatnonzero(new):  # a new episode: the belief's spread, the datum first
            self.sigma[e] = map_centre(obs.tpm[e])[1]
            self.start[e] = datum[e]
            self.laid[e] = False
            self.index[e] = 0
            self._store(np.asarray([e]), [np.zeros((1, 2))] * n)
        self.fresh[:] = False
        for e in np.flatnonzero(~self.laid & ~new):  # a step on: the drift shows
            drift = datum[e] - self.start[e]
            angle = math.atan2(drift[1], drift[0]) if np.hypot(*drift) > 1e-9 else 0.0
            self._store(np.asarray([e]), [rotate(p, angle) for p in
                                          layout(self.name, self.config, self.sigma[e])])
            self.laid[e] = True
        return self._steer(obs, origin=datum)

    def episode_end(self, done: np.ndarray) -> None:
        self.fresh |= done


# `tagrl eval --policy NAME`, beside the baselines (`tagrl.evaluate.POLICIES`)
PATTERN_POLICIES = {name: (lambda config, num_envs, name=name: PatternPolicy(config, num_envs,
                                                                              name))
                    for name in PATTERNS}
