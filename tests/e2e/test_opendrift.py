"""OpenDrift in: a real Leeway simulation (a person in the water, OpenDrift's fallback wind and
current, no forcing files, no network) through `tagrl mission leeway`, converted by `tagrl
mission from-opendrift` onto a mission's grid and checked against the particles' own
positions in the netCDF file, then flown by `tagrl plan`."""

from __future__ import annotations

import json
from pathlib import Path

import netCDF4
import numpy as np
import pytest
import yaml

from services.cli import main
from tagrl.env.priors import load_ensemble
from tagrl.mission import load_mission
from tagrl.mission.opendrift import fill_gaps

pytestmark = pytest.mark.slow

MISSION = {
    "name": "leeway-test", "start_time": "2026-12-22T06:00:00Z", "duration_min": 20.0,
    "area": {"origin": [52.95, 4.40], "cell_m": 200.0, "rows": 25, "cols": 27},
    "uavs": {"count": 2, "speed_mps": 10.0, "sensor_radius_m": 400.0,
             "base": [52.9505, 4.44]},
    # steps of 20 s (200 m at 10 m/s) against Leeway's 60 s outputs: two of three steps
    # are interpolated
    "belief": {"kind": "ensemble", "file": "ensemble.npz"},
}


def test_a_leeway_run_becomes_the_missions_ensemble_and_is_flown(tmp_path, capsys):
    mission_path = tmp_path / "mission.yaml"
    mission_path.write_text(yaml.safe_dump(MISSION))
    run = tmp_path / "leeway.nc"
    assert main(["mission", "leeway", "--mission", str(mission_path), "--lkp", "52.97",
                 "4.465", "--wind", "6", "2", "--current", "0.2", "0.1", "--particles",
                 "200", "--lkp-hours-before", "0.1", "--out", str(run)]) == 0
    out = tmp_path / "ensemble.npz"
    assert main(["mission", "from-opendrift", str(run), "--mission", str(mission_path),
                 "--out", str(out), "--check"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["steps"] == 60 and summary["step_s"] == 20.0

    mission = load_mission(mission_path)
    ensemble = load_ensemble(str(out))
    positions, weights = ensemble.positions, ensemble.weights
    with netCDF4.Dataset(str(run)) as d:
        lat = np.ma.filled(d["lat"][:].astype(np.float64), np.nan)
        lon = np.ma.filled(d["lon"][:].astype(np.float64), np.nan)
        times = d["time"][:]
    assert positions.shape == (200, 61, 2) and np.allclose(weights, 1 / 200)
    assert np.diff(times).tolist() == [60.0] * (len(times) - 1)
    x, y = mission.area.to_cells(fill_gaps(lat), fill_gaps(lon))
    # seen 6 minutes (6 outputs) before the mission: every third step from there is an output
    # time, where the ensemble holds the particles' own positions, projected
    assert len(times) == 27  # 6 + 20 minutes of 60 s outputs
    np.testing.assert_allclose(positions[:, ::3, 0], x[:, 6:27], atol=1e-4)
    np.testing.assert_allclose(positions[:, ::3, 1], y[:, 6:27], atol=1e-4)
    # the steps between are on the line between two outputs, a third of the way along
    np.testing.assert_allclose(positions[:, 1::3, 0], x[:, 6:26] + (x[:, 7:27] - x[:, 6:26]) / 3,
                               atol=1e-4)
    # the drift is downwind and with the current: east and a little north
    shift = positions[:, -1].mean(0) - positions[:, 0].mean(0)
    assert shift[0] > 0 and shift[1] > 0

    assert main(["plan", "--mission", str(mission_path), "--policy", "greedy",
                 "--out", str(tmp_path / "plan")]) == 0
    flown = json.loads((tmp_path / "plan" / "plan.json").read_text())
    assert 0 < flown["expected_pod"] < 1 and flown["steps"] == 60


def test_from_opendrift_refuses_what_it_cannot_read(tmp_path, capsys):
    mission_path = tmp_path / "mission.yaml"
    mission_path.write_text(yaml.safe_dump(MISSION))
    bad = tmp_path / "bad.nc"
    bad.write_text("not netCDF")
    assert main(["mission", "from-opendrift", str(bad), "--mission", str(mission_path),
                 "--out", str(tmp_path / "e.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("tagrl: error: from-opendrift: ") and "not a readable" in err[-1]
    with netCDF4.Dataset(str(tmp_path / "empty.nc"), "w") as d:
        d.createDimension("time", 2)
        d.createVariable("time", "f8", ("time",))
    assert main(["mission", "from-opendrift", str(tmp_path / "empty.nc"), "--mission",
                 str(mission_path), "--out", str(tmp_path / "e.npz")]) == 2
    assert "no `lon` variable" in capsys.readouterr().err
    assert not Path(tmp_path / "e.npz").exists()
