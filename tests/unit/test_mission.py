"""Mission files (`tagrl.mission`): the projection against great-circle distances, one-line
errors for bad files, the env a mission builds, and `tagrl plan`'s GeoJSON, CSV and PNG
against the flight itself."""

from __future__ import annotations

import csv
import itertools
import json
import math
import re
from pathlib import Path

import geojson
import numpy as np
import pytest
import yaml

from services.cli import main
from tagrl.config import Config, ConfigError, EnvConfig
from tagrl.env import SearchVecEnv
from tagrl.mission import load_mission, mission_world
from tagrl.mission.flight import fly_mission, write_outputs
from tagrl.mission.projection import EARTH_RADIUS_M
from tagrl.mission.schema import Area
from tests.support.configs import tiny, tiny_config

MISSION = {
    "name": "test", "start_time": "2026-12-22T06:00:00+00:00", "duration_min": 3.0,
    "area": {"origin": [60.0, 5.0], "cell_m": 200.0, "rows": 13, "cols": 15},
    "uavs": {"count": 2, "speed_mps": 20.0, "sensor_radius_m": 400.0,
             "base": [60.0002, 5.02]},
    "belief": {"kind": "gaussian", "datum": [60.012, 5.03], "sigma_m": 500.0},
}


def write(tmp_path: Path, mission: dict, name: str = "m.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(mission))
    return path


def changed(section: str | None, **values) -> dict:
    m = json.loads(json.dumps(MISSION))
    (m if section is None else m[section]).update(values)
    return m


def haversine_m(lat1, lon1, lat2, lon2) -> float:
    p1, p2 = math.radians(lat1), math.radians(lat2)
    a = (math.sin((p2 - p1) / 2) ** 2
         + math.cos(p1) * math.cos(p2) * math.sin(math.radians(lon2 - lon1) / 2) ** 2)
    return 2 * EARTH_RADIUS_M * math.asin(math.sqrt(a))


def test_the_projection_inverts_and_keeps_great_circle_distances():
    area = Area(origin=(60.0, 5.0), cell_m=100.0, rows=200, cols=200)  # 20 x 20 km at 60 N
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 200, size=(50, 2))
    lat, lon = area.to_lat_lon(pts[:, 0], pts[:, 1])
    x, y = area.to_cells(lat, lon)
    np.testing.assert_allclose(np.stack([x, y], 1), pts, atol=1e-9)
    for i in range(0, 50, 2):
        planar = math.hypot(*(pts[i] - pts[i + 1])) * area.cell_m
        sphere = haversine_m(lat[i], lon[i], lat[i + 1], lon[i + 1])
        assert abs(planar - sphere) <= 1e-5 * sphere  # (d / R)^2 / 6: 3e-6 at 30 km
    # the south-west corner is the origin, north is +y, east is +x
    assert np.allclose(area.to_cells(60.0, 5.0), 0.0, atol=1e-9)
    assert area.to_cells(60.01, 5.0)[1] > 0 and area.to_cells(60.0, 5.01)[0] > 0


def test_the_projection_crosses_the_antimeridian():
    area = Area(origin=(-40.0, 179.9), cell_m=500.0, rows=30, cols=30)
    x, _ = area.to_cells(-40.0, -179.98)
    assert 20 < float(x) < 21  # 0.12 degrees east at 40 S: 10.2 km
    assert float(area.to_lat_lon(x, 0.0)[1]) == pytest.approx(-179.98)


def test_a_mission_builds_the_env_that_flies_it(tmp_path):
    m = load_mission(write(tmp_path, MISSION))
    world = EnvConfig(observe_time=True, p_miss=0.2)
    env = mission_world(m, world).env
    assert (env.height, env.width, env.num_uavs) == (13, 15, 2)
    assert env.p_miss == 0.2 and env.observe_time  # the world's sensor model and features
    assert env.sensor_radius == 2  # 400 m of 200 m cells
    assert env.max_steps == 18  # 3 min of 10 s steps (200 m at 20 m/s)
    assert m.step_s(env.speed) == 10.0
    x, y = m.area.to_cells(60.012, 5.03)
    assert env.target_position == pytest.approx((float(x), float(y)))
    assert env.initial_sigma == 2.5 and env.initial_map == "gaussian"
    # side by side one cell apart at the base, heading for the datum
    (x0, _, h0), (x1, _, _) = env.start_poses
    bx, by = m.area.to_cells(60.0002, 5.02)
    assert (x0 + x1) / 2 == pytest.approx(float(bx)) and x1 - x0 == pytest.approx(1.0)
    assert h0 == pytest.approx(math.degrees(math.atan2(y - by, x - bx)))
    SearchVecEnv(env, num_envs=1).reset()


def test_start_poses_take_compass_bearings(tmp_path):
    start = [[60.004, 5.01, 0.0], [60.004, 5.02, 90.0]]
    m = load_mission(write(tmp_path, changed("uavs", base=None, start=start)))
    env = mission_world(m, EnvConfig()).env
    assert [p[2] for p in env.start_poses] == [90.0, 0.0]  # north is +y, east is +x


def test_a_map_file_belief_is_the_map_with_its_centroid_as_datum(tmp_path):
    rng = np.random.default_rng(1)
    tpm = rng.random((13, 15))
    np.save(tmp_path / "belief.npy", tpm)
    m = load_mission(write(tmp_path, changed(None, belief={"kind": "tpm",
                                                             "file": "belief.npy"})))
    world = mission_world(m, EnvConfig())
    env = world.env
    obs = world.vec_env().reset()
    np.testing.assert_allclose(obs.tpm[0], tpm / tpm.sum(), rtol=1e-6)
    assert env.initial_map == "given" and env.initial_map_file is None  # read here, once
    with pytest.raises(ConfigError, match=r"env\.initial_map: given is a belief handed"):
        SearchVecEnv(env, num_envs=1)  # without the belief it was given
    cy, cx = np.mgrid[0:13, 0:15] + 0.5
    p = tpm / tpm.sum()
    assert env.target_position == pytest.approx(((p * cx).sum(), (p * cy).sum()))


def test_an_ensemble_belief_flies_the_particle_world(tmp_path):
    rng = np.random.default_rng(2)
    k, t = 64, 30
    start = rng.normal([7, 6], 1.0, size=(k, 2))
    positions = start[:, None] + np.arange(t)[None, :, None] * np.array([0.1, 0.05])
    np.savez(tmp_path / "ens.npz", positions=positions)
    m = load_mission(write(tmp_path, changed(None, belief={"kind": "ensemble",
                                                             "file": "ens.npz"})))
    world = mission_world(m, EnvConfig())
    env = world.env
    assert env.motion == "particles" and env.particles == k and env.ensemble_file is None
    assert env.target_position == pytest.approx(tuple(start.mean(0)))
    np.testing.assert_allclose(world.prior.positions, positions, rtol=1e-6)
    result = fly_mission(m, Config(), "greedy", None)
    assert 0.0 < result.flight.found_probability < 1.0


@pytest.mark.parametrize(("mission", "message"), [
    (changed("area", cell_m=-1.0), "area.cell_m: must be in (0, 100000]"),
    (changed("area", origin=[95.0, 5.0]), "area.origin: needs a latitude"),
    (changed("uavs", start=[[60.0, 5.0, 0.0]]), "uavs.base: give exactly one"),
    (changed("uavs", base=[61.0, 5.0]), "uavs.base: must lie in the area"),
    (changed("belief", datum=[59.0, 5.0]), "belief.datum: must lie in the area"),
    (changed("belief", kind="tpm"), "belief.file: kind tpm needs a file"),
    (changed(None, start_time="06:00"), "start_time: must be ISO 8601 with a time zone"),
    (changed(None, start_time="2026-12-22T06:00:00"), "start_time: must be ISO 8601"),
    (changed(None, duration_min=0), "duration_min: must be in (0, 1e6]"),
    (changed("area", rowz=3), "area.rowz: unknown key"),
    (changed(None, where="/etc"), "where: unknown key"),
    ({k: v for k, v in MISSION.items() if k != "uavs"}, "uavs: missing"),
    (changed("uavs", sensor_radius_m=1e6), "mission: the world cannot fly it: "
     "env.sensor_radius"),
])
def test_bad_missions_are_one_line_errors_naming_the_key(tmp_path, mission, message):
    with pytest.raises(ConfigError) as err:
        mission_world(load_mission(write(tmp_path, mission)), EnvConfig())
    assert message in str(err.value) and "\n" not in str(err.value)


def test_bad_map_files_are_one_line_errors(tmp_path):
    mission = write(tmp_path, changed(None, belief={"kind": "tpm", "file": "b.npy"}))
    for array, message in [(np.ones((3, 3)), "must be [height, width] = [13, 15]"),
                           (-np.ones((13, 15)), "must be finite, >= 0 and not all 0"),
                           (np.full((13, 15), np.nan), "must be finite")]:
        np.save(tmp_path / "b.npy", array)
        with pytest.raises(ConfigError, match=re.escape(message)):
            mission_world(load_mission(mission), EnvConfig())
    (tmp_path / "b.npy").write_text("not an array")
    with pytest.raises(ConfigError, match=r"not a readable \.npy"):
        mission_world(load_mission(mission), EnvConfig())


def test_a_map_file_needs_the_diffusion_world_and_no_loss_point_draws():
    with pytest.raises(ConfigError, match=r"env\.initial_map_file: goes with"):
        EnvConfig(initial_map="file").validate()
    with pytest.raises(ConfigError, match=r"needs env\.motion: diffusion"):
        EnvConfig(initial_map="file", initial_map_file="x.npy", motion="particles").validate()


def test_plan_writes_geojson_csv_and_png_of_the_flight(tmp_path):
    m = load_mission(write(tmp_path, MISSION))
    result = fly_mission(m, Config(), "planner", None)
    summary = write_outputs(result, tmp_path / "out")
    flight = result.flight
    steps = result.env.max_steps
    assert flight.pos.shape == (steps + 1, 2, 2) and len(flight.rewards) == steps
    collection = json.loads((tmp_path / "out" / "paths.geojson").read_text())
    parsed = geojson.loads(json.dumps(collection))
    assert parsed.is_valid, parsed.errors()
    lines = [f for f in collection["features"] if f["geometry"]["type"] == "LineString"]
    assert len(lines) == 2
    for u, line in enumerate(lines):
        lat, lon = m.area.to_lat_lon(flight.pos[:, u, 0], flight.pos[:, u, 1])
        np.testing.assert_allclose(np.asarray(line["geometry"]["coordinates"]),
                                   np.stack([lon, lat], 1), atol=1e-7)
        times = line["properties"]["times"]
        assert len(times) == steps + 1 and times[0] == "2026-12-22T06:00:00Z"
        assert times[1] == "2026-12-22T06:00:10Z"
    with (tmp_path / "out" / "pod.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == steps + 1 and float(rows[0]["pod"]) == 0.0
    pods = [float(r["pod"]) for r in rows]
    assert all(b >= a for a, b in itertools.pairwise(pods))  # misses only add up
    expected = 1 - math.exp(-flight.rewards.sum())
    assert pods[-1] == pytest.approx(expected, abs=1e-6)
    assert summary["expected_pod"] == pytest.approx(expected, abs=1e-6)
    # the team's look each step: 1 - prod(1 - p) = 1 - exp(-r) of that step's reward
    looks = flight.detection_p.astype(np.float64)
    np.testing.assert_allclose(-np.log1p(-looks).sum(1), flight.rewards, rtol=1e-5)
    png = (tmp_path / "out" / "belief.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    """A checkpoint of a tiny run (its grid is not the mission's)."""
    from tests.support.runs import inline_trainer

    out = tmp_path_factory.mktemp("run")
    inline_trainer(tiny_config(out, *tiny("train.total_env_steps=160"))).run()
    return out / "checkpoint.pt"


def test_tagrl_plan_runs_and_refuses_a_model_of_another_grid(tmp_path, capsys, small_run):
    mission = write(tmp_path, MISSION)
    assert main(["plan", "--mission", str(mission), "--policy", "sweep",
                 "--out", str(tmp_path / "out")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["policy"] == "sweep" and 0 < summary["expected_pod"] < 1
    assert main(["plan", "--mission", str(mission), "--checkpoint", str(small_run),
                 "--out", str(tmp_path / "out2")]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert err.startswith("tagrl: error: area: 13 x 15 cells (rows x cols), but the "
                          "checkpoint's networks read 8 x 8")
    assert main(["plan", "--mission", str(tmp_path / "missing.yaml"),
                 "--out", str(tmp_path / "o")]) == 2
    assert "cannot read mission" in capsys.readouterr().err
