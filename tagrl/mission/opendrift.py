"""OpenDrift in: a Leeway simulation's output (CF trajectories: lon / lat per particle and
output time, netCDF4) becomes the particle world's ensemble on a mission's grid, one world
step apart; and a small Leeway run of our own, on OpenDrift's fallback (constant) wind and
current, for a mission with no forcing files (`tagrl mission leeway`).

Both need the optional `drift` extra (OpenDrift and netCDF4, in requirements.lock).

Conversion: each particle's positions go through the mission's projection (`LocalPlane.to_cells`),
then are interpolated linearly in time at the mission's steps, start_time + k * step_s for
k = 0..max_steps. A particle that stops (stranded, or deactivated: OpenDrift writes NaN from
then on) stays where it was last seen; before its first output (seeded late) it is where it
was first seen. Steps past the output's end keep the last positions (the ensemble format's
rule), and a mission that starts before the simulation is refused.
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta, timezone
from pathlib import Path

import numpy as np

from tagrl.config import ConfigError
from tagrl.log import stderr_handler
from tagrl.mission.schema import Mission

EXTRA = "the `drift` extra (OpenDrift and netCDF4): make setup installs it from the lock"


def _netcdf4():
    try:
        import netCDF4
    except ImportError:
        raise ConfigError(f"from-opendrift: needs {EXTRA}") from None
    return netCDF4


def read_trajectories(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(seconds since 1970 float64[T], lat float64[K, T], lon float64[K, T]; NaN where a
    particle was not active) of an OpenDrift output file, or a ConfigError naming the file."""
    netCDF4 = _netcdf4()
    where = f"from-opendrift: {path}"
    try:
        with netCDF4.Dataset(str(path)) as d:
            for name in ("lon", "lat", "time"):
                if name not in d.variables:
                    raise ConfigError(f"{where}: no `{name}` variable (not an OpenDrift "
                                      "trajectory file)")
            lon = np.ma.filled(d["lon"][:].astype(np.float64), np.nan)
            lat = np.ma.filled(d["lat"][:].astype(np.float64), np.nan)
            time = d["time"]
            dates = netCDF4.num2date(time[:], time.units, getattr(time, "calendar", "standard"),
                                     only_use_cftime_datetimes=False,
                                     only_use_python_datetimes=True)
    except OSError as exc:
        raise ConfigError(f"{where}: not a readable netCDF file ({exc})") from None
    except (ValueError, AttributeError) as exc:  # no units, an unknown calendar
        raise ConfigError(f"{where}: unreadable time axis ({exc})") from None
    if lon.ndim != 2 or lon.shape != lat.shape or lon.shape[1] != len(dates):
        raise ConfigError(f"{where}: lon and lat must be [trajectory, time] of the time axis, "
                          f"got {list(lon.shape)}, {list(lat.shape)}, {len(dates)} times")
    seconds = np.array([d.replace(tzinfo=timezone.utc).timestamp() for d in dates])
    if len(seconds) > 1 and not (np.diff(seconds) > 0).all():
        raise ConfigError(f"{where}: the time axis must increase")
    return seconds, lat, lon


def fill_gaps(values: np.ndarray) -> np.ndarray:
    """[K, T] with each row's NaNs replaced by its last value before them, or (leading NaNs)
    its first value."""
    out = values.copy()
    t = out.shape[1]
    valid = ~np.isnan(out)
    last = np.where(valid, np.arange(t), -1)
    np.maximum.accumulate(last, axis=1, out=last)
    first = valid.argmax(axis=1)
    index = np.where(last >= 0, last, first[:, None])
    return np.take_along_axis(out, index, axis=1)


def ensemble_of(seconds: np.ndarray, lat: np.ndarray, lon: np.ndarray, mission: Mission,
                steps: int, step_s: float) -> np.ndarray:
    """positions float32[K, steps + 1, 2] (x, y in the mission's cells) at the mission's
    steps; particles never active are dropped (a ConfigError if none is left)."""
    seen = ~np.isnan(lat).all(axis=1) & ~np.isnan(lon).all(axis=1)
    if not seen.any():
        raise ConfigError("from-opendrift: no particle has a position")
    x, y = mission.area.to_cells(fill_gaps(lat[seen]), fill_gaps(lon[seen]))
    start = mission.start().timestamp()
    if start < seconds[0] - 1e-6:
        first = datetime.fromtimestamp(seconds[0], timezone.utc).isoformat()
        raise ConfigError(f"start_time: the mission starts before the simulation ({first})")
    at = start + step_s * np.arange(steps + 1)
    positions = np.empty((len(x), steps + 1, 2), np.float32)
    for i in range(len(x)):  # np.interp holds the last value past the end
        positions[i, :, 0] = np.interp(at, seconds, x[i])
        positions[i, :, 1] = np.interp(at, seconds, y[i])
    return positions


def share_inside(points: np.ndarray, mission: Mission) -> float:
    """The fraction of points [K, 2] (x, y in cells) inside the mission's area."""
    return float(mission.area.inside(points[:, 0], points[:, 1]).mean())


def write_ensemble(path: str | Path, positions: np.ndarray) -> None:
    """The particle world's ensemble file (equal weights: Leeway's particles are draws)."""
    np.savez_compressed(Path(path), positions=positions,
                        weights=np.full(len(positions), 1.0 / len(positions)))


def simulate_leeway(out: str | Path, lat: float, lon: float, start: datetime,
                    duration: timedelta, wind: tuple[float, float],
                    current: tuple[float, float], object_type: int = 1,
                    particles: int = 500, radius_m: float = 500.0, time_step_s: float = 60.0,
                    seed: int = 0) -> None:
    """A Leeway run (OpenDrift's model of a drifting search object) from a last known
    position, with a constant wind and current (east, north; m/s) as OpenDrift's fallback
    values and no land, written to `out` (netCDF4)."""
    try:
        from opendrift.models.leeway import Leeway
    except ImportError:
        raise ConfigError(f"mission leeway: needs {EXTRA}") from None
    if not (0 < particles <= 1 << 20 and radius_m >= 0 and time_step_s > 0
            and duration.total_seconds() > 0):
        raise ConfigError("mission leeway: --particles in [1, 2^20], --radius-m >= 0, "
                          "--time-step-s and --hours > 0")
    np.random.seed(seed)  # OpenDrift draws its seeding and leeway noise from numpy's RNG
    # its log to a handler of ours: without one it installs coloredlogs on the root logger,
    # bound to whatever stderr was then (a caller's, a test's captured one)
    model = Leeway(loglevel=50, logfile=[stderr_handler()])
    for key, value in (("x_wind", wind[0]), ("y_wind", wind[1]),
                       ("x_sea_water_velocity", current[0]),
                       ("y_sea_water_velocity", current[1])):
        model.set_config(f"environment:fallback:{key}", value)
    model.set_config("general:use_auto_landmask", False)
    model.set_config("environment:constant:land_binary_mask", 0)
    naive = start.astimezone(timezone.utc).replace(tzinfo=None)  # OpenDrift's times: UTC
    try:
        model.seed_elements(lon=lon, lat=lat, radius=radius_m, number=particles, time=naive,
                            object_type=object_type)
    except (ValueError, IndexError) as exc:
        raise ConfigError(f"mission leeway: {exc}") from None
    steps = math.ceil(duration.total_seconds() / time_step_s)
    model.run(steps=steps, time_step=time_step_s, time_step_output=time_step_s,
              outfile=str(out))
