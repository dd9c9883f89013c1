"""`tagrl plan`: fly a mission (`tagrl.mission`) with a trained policy, a baseline or the
planner, and write what a search coordinator loads: the flight paths as GeoJSON, the
cumulative probability of detection over time as CSV, and a PNG of the belief with the paths.

    OUT/paths.geojson  a FeatureCollection (RFC 7946: lon, lat): one LineString per UAV with
                       its `times` (ISO 8601, one per vertex), and the datum as a Point
    OUT/pod.csv        step, time, elapsed_s, detection_p (the team's look that step),
                       pod (1 - exp(-R) so far: the chance the search has found the target)
    OUT/belief.png     the belief at the start, the paths over it (km east / north of the
                       area's south-west corner)
    OUT/plan.json      what was flown and the expected probability of detection at the end

The world is the checkpoint's (or the config's) with the mission's area, team, length and
belief (`tagrl.mission.world`): the belief diffuses or drifts as that world assumes, and each look
that misses updates it (Eq. 5). No target is simulated: the POD is the expectation.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tagrl.config import Config, ConfigError, EnvConfig
from tagrl.evaluate import POLICIES, Flight, fly, make_policy
from tagrl.mission.schema import Mission
from tagrl.mission.world import mission_world

PLAN_POLICIES = ("model", *POLICIES)


@dataclass(frozen=True)
class FlownMission:
    """A mission flown: its world, its flight and the clock."""

    mission: Mission
    policy: str
    env: EnvConfig  # the world the mission was flown in
    flight: Flight
    step_s: float


def fly_mission(mission: Mission, config: Config, policy: str, state: dict | None,
                progress: Any = None) -> FlownMission:
    """Fly `mission` in `config`'s world with `policy` ("model": `state`'s networks, mode
    actions; or a baseline by name). A model flies only a mission of its networks' shape
    (area rows x cols and UAV count); a ConfigError says what differs, before the mission's
    belief is read."""
    if policy not in PLAN_POLICIES:
        raise ConfigError(f"--policy: {policy!r} is not one of {', '.join(PLAN_POLICIES)}")
    if policy == "model":
        if state is None:
            raise ConfigError("--policy model: needs --checkpoint")
        check_fits(config.env, mission)
    world = mission_world(mission, config.env)
    cfg = dataclasses.replace(config, env=world.env)
    flight = fly(world.vec_env(), make_policy(cfg, policy, 1, state, greedy=True),
                 progress=progress)
    return FlownMission(mission, policy, world.env, flight, mission.step_s(world.env.speed))


def check_fits(trained: EnvConfig, mission: Mission) -> None:
    """A ConfigError unless a policy trained in world `trained` can fly `mission`: its
    networks read a map of the training's rows x cols and poses of its UAVs."""
    rows, cols = mission.area.rows, mission.area.cols
    if (trained.height, trained.width) != (rows, cols):
        raise ConfigError(
            f"area: {rows} x {cols} cells (rows x cols), but the checkpoint's "
            f"networks read {trained.height} x {trained.width}: choose area.rows, area.cols "
            "and area.cell_m to match, or fly a baseline")
    if trained.num_uavs != mission.uavs.count:
        raise ConfigError(f"uavs.count: {mission.uavs.count}, but the checkpoint's policy "
                          f"flies {trained.num_uavs} UAVs")


def write_outputs(result: FlownMission, out: Path) -> dict[str, Any]:
    """OUT/paths.geojson, pod.csv, belief.png and plan.json; returns plan.json's content."""
    out.mkdir(parents=True, exist_ok=True)
    mission, flight = result.mission, result.flight
    steps = len(flight.rewards)
    times = [t.isoformat().replace("+00:00", "Z") for t in mission.times(steps, result.step_s)]
    (out / "paths.geojson").write_text(json.dumps(geojson(result, times)))
    pod = flight.cumulative_found()
    with (out / "pod.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["step", "time", "elapsed_s", "detection_p", "pod"])
        looks = np.concatenate([[0.0], flight.detection_p.sum(axis=1)])
        for t in range(steps + 1):
            writer.writerow([t, times[t], f"{t * result.step_s:.1f}", f"{looks[t]:.6g}",
                             f"{pod[t]:.6f}"])
    belief_png(result, out / "belief.png")
    summary = {"mission": mission.name, "policy": result.policy, "steps": steps,
               "step_s": round(result.step_s, 3), "start": times[0], "end": times[-1],
               "sensor_radius_cells": result.env.sensor_radius, "uavs": result.env.num_uavs,
               "expected_pod": round(float(pod[-1]), 6),
               "files": ["paths.geojson", "pod.csv", "belief.png"]}
    (out / "plan.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def geojson(result: FlownMission, times: list[str]) -> dict[str, Any]:
    """The FeatureCollection of the UAVs' paths ([lon, lat], 7 decimals: about 1 cm) and the
    datum."""
    area, pos = result.mission.area, result.flight.pos
    features = []
    for u in range(pos.shape[1]):
        lat, lon = area.to_lat_lon(pos[:, u, 0], pos[:, u, 1])
        features.append({
            "type": "Feature",
            "geometry": {"type": "LineString",
                         "coordinates": [[round(float(a), 7), round(float(b), 7)]
                                         for a, b in zip(lon, lat, strict=True)]},
            "properties": {"uav": u, "policy": result.policy, "times": times}})
    lat, lon = area.to_lat_lon(*result.env.target_xy)
    features.append({"type": "Feature",
                     "geometry": {"type": "Point",
                                  "coordinates": [round(float(lon), 7), round(float(lat), 7)]},
                     "properties": {"name": "datum", "time": times[0]}})
    return {"type": "FeatureCollection", "features": features}


def belief_png(result: FlownMission, path: Path) -> None:
    """The belief at the start (probability per cell) and the paths over it, in km."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    area, flight = result.mission.area, result.flight
    km = area.cell_m / 1000.0
    h, w = flight.tpm.shape[1:]
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    image = ax.imshow(flight.tpm[0], origin="lower", extent=(0, w * km, 0, h * km),
                      cmap="viridis")
    fig.colorbar(image, ax=ax, label="target probability per cell", fraction=0.046)
    for u in range(flight.pos.shape[1]):
        x, y = flight.pos[:, u, 0] * km, flight.pos[:, u, 1] * km
        ax.plot(x, y, lw=1.3, color=("white", "tab:red", "tab:orange", "tab:cyan")[u % 4],
                label=f"UAV {u}")
        ax.plot(x[0], y[0], "o", color="white", ms=4)
    dx, dy = result.env.target_xy
    ax.plot(dx * km, dy * km, "x", color="red", ms=8, label="datum")
    ax.set_xlim(0, w * km)
    ax.set_ylim(0, h * km)
    ax.set_xlabel("km east of the area's south-west corner")
    ax.set_ylabel("km north")
    ax.legend(loc="upper right", fontsize=8)
    minutes = len(flight.rewards) * result.step_s / 60.0
    ax.set_title(f"{result.mission.name}: {result.policy}, expected POD "
                 f"{flight.found_probability:.3f} after {minutes:.0f} min", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def progress_printer(say: Any) -> Any:
    """`fly`'s progress: a line at every tenth of the mission."""
    def progress(t: int, total: int, pod: float) -> None:
        if t == total or t % max(1, math.ceil(total / 10)) == 0:
            say(f"plan: step {t}/{total}, POD so far {pod:.3f}")
    return progress
