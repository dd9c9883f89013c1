"""The IAMSAR search patterns: their geometry (legs, turns, spacing), drift compensation, and
each flown in both worlds through `tagrl.evaluate` beside the other baselines."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tagrl.config import Config, EnvConfig
from tagrl.evaluate import POLICIES, evaluate_on, evaluation_env, make_policy
from tagrl.patterns import (PATTERNS, expanding_square, lanes, layout, rotate, sector,
                            spacing)


def legs(points: np.ndarray) -> np.ndarray:
    return np.diff(points, axis=0)


def test_the_expanding_square_grows_by_one_spacing_every_two_legs_turning_90():
    pts = expanding_square(2.0, 8)
    lengths = np.hypot(*legs(pts).T)
    np.testing.assert_allclose(lengths, [2, 2, 4, 4, 6, 6, 8, 8])
    headings = np.degrees(np.arctan2(legs(pts)[:, 1], legs(pts)[:, 0]))
    turns = (np.diff(headings) + 180) % 360 - 180
    np.testing.assert_allclose(turns, 90.0)
    assert tuple(pts[0]) == (0.0, 0.0)
    # each loop of four legs lies one spacing outside the one before: the track spacing is S
    np.testing.assert_allclose(np.abs(pts[5:9]).max() - np.abs(pts[1:5]).max(), 2.0)


def test_the_sector_search_has_radial_legs_60_degrees_apart_through_the_datum():
    pts = sector(5.0)
    assert len(pts) == 10 and np.allclose(pts[[0, 3, 6, 9]], 0.0)
    radial = [pts[1], pts[2], pts[4], pts[5], pts[7], pts[8]]  # the legs' far ends
    angles = sorted(math.degrees(math.atan2(y, x)) % 360 for x, y in radial)
    np.testing.assert_allclose(angles, [0, 60, 120, 180, 240, 300], atol=1e-9)
    np.testing.assert_allclose(np.hypot(*np.array(radial).T), 5.0)
    cross = np.hypot(*(pts[2] - pts[1]))
    np.testing.assert_allclose(cross, 5.0)  # an equilateral triangle: the 120° turns


@pytest.mark.parametrize("along", [True, False])
def test_lanes_are_one_spacing_apart_and_cover_the_box(along):
    pts = lanes(2.0, 12.0, 8.0, along)
    axis = 1 if along else 0  # the coordinate that steps from leg to leg
    steps = np.unique(np.round(pts[:, axis], 9))
    np.testing.assert_allclose(np.diff(steps), 2.0)
    span = 8.0 if along else 12.0
    assert steps[0] - 1.0 == pytest.approx(-span / 2) and steps[-1] + 1.0 <= span / 2 + 1e-9
    ends = pts[:, 1 - axis]
    assert set(np.round(np.abs(ends), 9)) == {(12.0 if along else 8.0) / 2}


def test_several_uavs_fly_rotated_copies_or_split_the_area():
    cfg = EnvConfig(num_uavs=2, sensor_radius=2)
    sq = layout("expanding_square", cfg, 3.0)
    np.testing.assert_allclose(sq[1], rotate(sq[0], math.radians(45.0)))
    vs = layout("sector", cfg, 3.0)
    np.testing.assert_allclose(vs[1], rotate(vs[0], math.radians(30.0)))
    for name, axis in (("parallel_track", 1), ("creeping_line", 0)):
        a, b = layout(name, cfg, 6.0)
        assert a[:, axis].max() <= b[:, axis].min() + 1e-9  # one band each, side by side
    assert spacing(cfg) == 4.0
    with pytest.raises(ValueError, match="is not one of"):
        layout("zigzag", cfg, 1.0)


def drift_config(**extra) -> Config:
    env = EnvConfig(height=33, width=33, num_uavs=2, max_steps=60, motion="particles",
                    particles=512, initial_map="gaussian", initial_sigma=2.0,
                    current_range=(0.15, 0.15), wind_range=(0.0, 0.0), start_mode="base",
                    true_target=True, **extra)
    return Config(env=env)


def test_the_datum_drifts_with_the_forecast_and_patterns_follow_it():
    """A current of 0.15 cells/step and no wind: the forecast's datum moves 0.15 a step in
    the current's direction, and an expanding square flown around it stays near it."""
    cfg = drift_config()
    env = evaluation_env(cfg, 4)
    obs = env.reset()
    start = obs.datum.copy()
    policy = make_policy(cfg, "expanding_square", 4)
    for _ in range(40):
        obs, *_ = env.step(policy.act(obs))
    moved = np.hypot(*(obs.datum - start).T)
    np.testing.assert_allclose(moved, 40 * 0.15, rtol=0.05)
    pos = obs.state[:, :4].reshape(4, 1, 4)[:, 0, :2]  # UAV 0: (2x/W - 1, 2y/H - 1)
    xy = (pos + 1) * 33 / 2
    assert (np.hypot(*(xy - obs.datum).T) < 20).all()


@pytest.mark.parametrize("name", PATTERNS)
def test_every_pattern_flies_in_both_worlds(name):
    assert name in POLICIES
    for cfg in (drift_config(), Config(env=EnvConfig(height=21, width=21, max_steps=40,
                                                     true_target=True))):
        out = evaluate_on(evaluation_env(cfg, 8), make_policy(cfg, name, 8), 8)
        assert out["episodes"] == 8 and 0.0 <= out["found_rate"] <= 1.0


def test_the_pattern_is_laid_out_along_the_drift():
    """With a current and no wind the datum drifts one way; the parallel track's legs, laid
    out at the second step, run along that drift (the creeping line's across it)."""
    cfg = drift_config()
    for name, along in (("parallel_track", True), ("creeping_line", False)):
        env = evaluation_env(cfg, 4)
        obs = env.reset()
        policy = make_policy(cfg, name, 4)
        for _ in range(3):
            obs, *_ = env.step(policy.act(obs))
        drift = obs.datum - policy.start
        drift /= np.hypot(*drift.T)[:, None]
        leg = policy.tours[:, 0, 1] - policy.tours[:, 0, 0]  # UAV 0's first leg
        leg /= np.hypot(*leg.T)[:, None]
        cos = np.abs((drift * leg).sum(axis=1))
        np.testing.assert_allclose(cos, 1.0 if along else 0.0, atol=1e-6)
