"""A search mission's file: what a search planner writes (YAML, validated like the config: one
line naming the key). Its area is a grid on the local plane (`tagrl.mission.projection`); the
world that flies it is `tagrl.mission.world`'s.

    area:    {origin: [lat, lon] of the south-west corner, cell_m, rows, cols}
    uavs:    {count, speed_mps, sensor_radius_m, base: [lat, lon] | start: [[lat, lon, bearing]]}
    start_time: ISO 8601 with a zone;  duration_min: the mission's length
    belief:  {kind: gaussian, datum: [lat, lon], sigma_m} | {kind: tpm, file: .npy [rows, cols]}
             | {kind: ensemble, file: .npz (the particle world's ensemble, positions in cells)}

Headings in the file are compass bearings (0 north, 90 east); the world's are degrees from +x
(east) towards +y (north). A UAV flies `env.speed` cells per step (the world's, 1 by default),
so one step lasts cell_m * speed / speed_mps seconds.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any, Literal

from tagrl.config import ConfigError, build_section, fail, read_yaml
from tagrl.mission.projection import EARTH_RADIUS_M, LocalPlane

MAX_CELLS = 1 << 22  # rows x cols: the world holds a few maps of this many float32 cells per env


def _check_lat_lon(key: str, point: tuple[float, ...]) -> None:
    if not (-90.0 < point[0] < 90.0 and -180.0 <= point[1] <= 180.0):
        fail(key, "needs a latitude in (-90, 90) and a longitude in [-180, 180]", point[:2])


@dataclass(frozen=True)
class Area(LocalPlane):
    """The searched area: a grid of rows x cols cells of cell_m metres on the local plane
    (its fields and projection: `LocalPlane`)."""

    def validate(self) -> None:
        _check_lat_lon("area.origin", self.origin)
        if not 0.0 < self.cell_m <= 1e5:
            fail("area.cell_m", "must be in (0, 100000] metres", self.cell_m)
        if self.rows < 1 or self.cols < 1 or self.rows * self.cols > MAX_CELLS:
            fail("area.rows", f"rows and cols must be >= 1, rows x cols at most {MAX_CELLS:,}",
                  (self.rows, self.cols))
        if math.hypot(self.rows, self.cols) * self.cell_m > 1e6:
            fail("area.cell_m", "the area's diagonal must be at most 1,000 km (a local "
                  "plane)", (self.rows, self.cols, self.cell_m))
        top = self.origin[0] + math.degrees(self.rows * self.cell_m / EARTH_RADIUS_M)
        if top >= 90.0:
            fail("area.rows", "the area reaches past the pole", self.rows)


@dataclass(frozen=True)
class Uavs:
    """The team: how many, how fast, what they see, where they start."""

    count: int
    """Number of UAVs."""
    speed_mps: float
    """Cruise speed, metres per second."""
    sensor_radius_m: float
    """The sensor footprint's radius, metres (rounded to whole cells, at least 1)."""
    base: tuple[float, float] | None = None
    """(latitude, longitude) the UAVs take off from, side by side one cell apart (west to
    east), heading for the belief's datum; or `start`."""
    start: tuple[tuple[float, float, float], ...] | None = None
    """One (latitude, longitude, bearing in degrees) per UAV."""

    def validate(self) -> None:
        if not 1 <= self.count <= 1024:
            fail("uavs.count", "must be in [1, 1024]", self.count)
        if not 0.0 < self.speed_mps <= 1000.0:
            fail("uavs.speed_mps", "must be in (0, 1000]", self.speed_mps)
        if not self.sensor_radius_m > 0.0:
            fail("uavs.sensor_radius_m", "must be > 0", self.sensor_radius_m)
        if (self.base is None) == (self.start is None):
            fail("uavs.base", "give exactly one of uavs.base and uavs.start",
                  (self.base, self.start))
        if self.base is not None:
            _check_lat_lon("uavs.base", self.base)
        if self.start is not None:
            if len(self.start) != self.count:
                fail("uavs.start", f"needs one [lat, lon, bearing] per UAV ({self.count})",
                      self.start)
            for i, pose in enumerate(self.start):
                _check_lat_lon(f"uavs.start[{i}]", pose)


@dataclass(frozen=True)
class Belief:
    """Where the target may be at the mission's start."""

    kind: Literal["gaussian", "tpm", "ensemble"]
    """gaussian: a datum and a spread; tpm: a map file; ensemble: drifting particles (the
    particle world)."""
    datum: tuple[float, float] | None = None
    """gaussian: (latitude, longitude) of the last known position."""
    sigma_m: float | None = None
    """gaussian: the spread's standard deviation, metres."""
    file: str | None = None
    """tpm: an .npy of float[rows, cols] (row 0 the southern edge); ensemble: an .npz of
    `positions` [K, T, 2] (x, y in the area's cells, one step apart) and optional `weights`
    [K]. Relative to the mission file."""

    def validate(self) -> None:
        if self.kind == "gaussian":
            if self.datum is None or self.sigma_m is None:
                fail("belief", "kind gaussian needs datum and sigma_m",
                      (self.datum, self.sigma_m))
            _check_lat_lon("belief.datum", self.datum)
            if not self.sigma_m > 0.0:
                fail("belief.sigma_m", "must be > 0", self.sigma_m)
            if self.file is not None:
                fail("belief.file", "kind gaussian reads no file", self.file)
        else:
            if self.file is None:
                fail("belief.file", f"kind {self.kind} needs a file", self.file)
            if self.datum is not None or self.sigma_m is not None:
                fail("belief.datum", f"kind {self.kind} takes its datum from its file",
                      self.datum)


@dataclass(frozen=True)
class Mission:
    """A mission file, validated; relative file names resolved against `where`."""

    area: Area
    uavs: Uavs
    belief: Belief
    start_time: str
    """ISO 8601 with a time zone, e.g. 2026-12-22T06:00:00Z."""
    duration_min: float
    """The mission's length, minutes (rounded to whole steps)."""
    name: str = "mission"
    """A label for the outputs."""
    where: str = "."
    """The directory relative files are read from (the mission file's)."""

    def validate(self) -> None:
        self.area.validate()
        self.uavs.validate()
        self.belief.validate()
        self.start()
        if not 0.0 < self.duration_min <= 1e6:
            fail("duration_min", "must be in (0, 1e6] minutes", self.duration_min)

    def start(self) -> datetime:
        """The start time, timezone-aware."""
        try:
            t = datetime.fromisoformat(self.start_time)
        except ValueError:
            t = None
        if t is None or t.tzinfo is None:
            fail("start_time", "must be ISO 8601 with a time zone, e.g. 2026-12-22T06:00:00Z",
                  self.start_time)
        return t

    def file(self) -> Path:
        """The belief's file, resolved."""
        return Path(self.where) / self.belief.file

    def step_s(self, speed_cells: float) -> float:
        """Seconds per world step when a UAV flies `speed_cells` cells per step."""
        return self.area.cell_m * speed_cells / self.uavs.speed_mps

    def steps(self, speed_cells: float) -> int:
        """The mission's length in world steps (at least 1) at `speed_cells` cells per step."""
        return max(1, round(self.duration_min * 60.0 / self.step_s(speed_cells)))

    def times(self, steps: int, step_s: float) -> list[datetime]:
        """The time of each step 0..steps."""
        t0 = self.start()
        return [t0 + timedelta(seconds=k * step_s) for k in range(steps + 1)]


def load_mission(path: str | Path) -> Mission:
    """A mission file, validated (one ConfigError line naming the key or the file)."""
    return mission_from(read_yaml(path, "mission"), str(path), str(Path(path).parent))


def mission_from(data: Any, what: str, where: str) -> Mission:
    """A mission from its parsed YAML `data` (`what` names it in errors), its relative files
    read from `where`."""
    if not isinstance(data, dict):
        raise ConfigError(f"{what}: a mission is a mapping (area, uavs, belief, start_time, "
                          f"duration_min), got {type(data).__name__}")
    mission = build_section(Mission, data, "", exclude=frozenset({"where"}))
    mission = dataclasses.replace(mission, where=where)
    mission.validate()
    return mission
