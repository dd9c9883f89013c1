"""The particle-belief world (`env.motion: particles`) against plain-Python references: the
drift model, the step (move, detect over the particles in each footprint, Bayes on the
weights, renormalise) on odd grids with particles on edges, in corners and outside the area,
the hidden target, fixed ensembles and their bad files; and the diffusion world unchanged."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from harness.reference import footprint_ref, move_ref
from tagrl.config import ConfigError, EnvConfig
from tagrl.env import SearchVecEnv
from tagrl.env.motion import particles
from tagrl.env.priors import load_ensemble


def drift_ref(u, centre, sigma, current, wind, leeway):
    """`particles.drift_params` for one scenario, one particle at a time."""
    down0, cross0, noise, rate = leeway
    out = []
    for row in u:
        r = math.sqrt(-2 * math.log(row[0]))
        x0 = centre[0] + sigma * r * math.cos(2 * math.pi * row[1])
        y0 = centre[1] + sigma * r * math.sin(2 * math.pi * row[1])
        g = math.sqrt(-2 * math.log(row[2]))
        down = down0 * (1 + noise * g * math.cos(2 * math.pi * row[3]))
        side = 1.0 if row[4] < 0.5 else -1.0
        cross = cross0 * (1 + noise * g * math.sin(2 * math.pi * row[3])) * side
        along = np.array(wind) * down
        across = np.array([-wind[1], wind[0]]) * cross  # the wind turned by +90 degrees
        v1 = np.array(current) + along + across
        v2 = np.array(current) + along - across
        t_jibe = -math.log(row[5]) / rate if rate > 0 else 1e30
        out.append([x0, y0, *v1, *v2, t_jibe])
    return np.array(out)


def position_ref(p, t):
    p = [float(v) for v in p]  # float32 parameters, float64 arithmetic (as the kernel does)
    before, after = min(t, p[6]), max(0.0, t - p[6])
    return p[0] + p[2] * before + p[4] * after, p[1] + p[3] * before + p[5] * after


def step_ref(weights, xy, uavs, controls, *, h, w, radius, p_miss, precision, max_turn,
             max_accel, min_speed, max_speed):
    """One env's step on explicit particles: xy [K, 2] their positions after the move."""
    weights = np.array(weights, np.float64)
    cells = [(int(y), int(x)) if 0 <= x < w and 0 <= y < h else None for x, y in xy]
    reward, ps, out = 0.0, [], []
    for (x, y, a, v), (turn, accel) in zip(uavs, controls, strict=True):
        x, y, a, v = move_ref(x, y, a, v, turn, accel, max_turn, max_accel, min_speed,
                              max_speed, w, h)
        fp = footprint_ref(x, y, radius, h, w)
        inside = np.array([c is not None and bool(fp[c]) for c in cells])
        p = precision * weights[inside].sum() / weights.sum()
        reward += -math.log(1 - min(p, 1 - 1e-6))
        weights[inside] *= p_miss
        weights /= weights.sum()
        ps.append(p)
        out.append([x, y, a, v])
    tpm = np.zeros((h, w))
    for c, wk in zip(cells, weights, strict=True):
        if c is not None:
            tpm[c] += wk
    return weights, tpm, out, reward, ps


def test_drift_params_match_the_reference():
    rng = np.random.default_rng(0)
    m, k = 3, 50
    u = rng.uniform(1e-9, 1, (m, k, 6))
    centre = rng.uniform(0, 9, (m, 2))
    sigma = rng.uniform(0, 3, m)
    current = rng.normal(0, 0.1, (m, 2))
    wind = rng.normal(0, 3, (m, 2))
    leeway = np.array([0.03, 0.01, 0.25, 0.02])
    out = np.empty((m, particles.PARAMS, k), np.float32)  # as the env holds them
    particles.drift_params(u, centre, sigma, current, wind, leeway, out)
    for s in range(m):
        np.testing.assert_allclose(out[s].T, drift_ref(u[s], centre[s], sigma[s], current[s],
                                                     wind[s], leeway), rtol=1e-6, atol=1e-6)
    still = np.empty((1, particles.PARAMS, k), np.float32)
    particles.drift_params(u[:1], centre[:1], np.zeros(1), np.zeros((1, 2)), np.zeros((1, 2)),
                           np.array([0.03, 0.01, 0.25, 0.0]), still)
    assert np.allclose(still[0, :2].T, centre[0]) and np.all(still[0, 2:6] == 0)
    assert np.all(still[0, 6] == np.float32(1e30))  # no jibe at rate 0


@pytest.mark.parametrize("h, w, radius", [(7, 9, 2), (5, 5, 1), (11, 6, 3)])
def test_the_step_matches_the_reference_on_odd_grids(h, w, radius):
    """Particles on edges, in corners, exactly on cell borders and outside the area, one env
    stepping and one held (inactive), two UAVs."""
    rng = np.random.default_rng(h * w)
    e, k, n = 2, 40, 2
    params = np.zeros((e, k, particles.PARAMS))
    params[:, :, 0] = rng.uniform(-1, w + 1, (e, k))
    params[:, :, 1] = rng.uniform(-1, h + 1, (e, k))
    params[:, :4, 0:2] = [[0.0, 0.0], [w - 1e-3, h - 1e-3], [w, 0.5], [0.5, h - 0.5]]
    params[:, :, 2:6] = rng.normal(0, 0.4, (e, k, 4))
    params[:, :, 6] = rng.uniform(0, 2, (e, k))
    params = np.ascontiguousarray(params.transpose(0, 2, 1), np.float32)  # as the env holds
    # them: [E, PARAMS, K]
    weights = rng.uniform(0.1, 1, (e, k))
    weights /= weights.sum(1, keepdims=True)
    pos = np.array([[[w / 2, h / 2], [1.0, 1.0]]] * e, np.float32)
    heading = np.array([[0.3, 1.2]] * e, np.float32)
    speed = np.ones((e, n), np.float32)
    controls = np.array([[[0.5, 0.0], [-1.0, 0.0]]] * e, np.float32)
    t = np.array([1, 1], np.int32)
    active = np.array([True, False])
    kw = dict(max_turn=0.5, max_accel=0.0, min_speed=1.0, max_speed=1.0)
    expected = step_ref(weights[0], [position_ref(p, 2) for p in params[0].T],
                        [[*pos[0, u], heading[0, u], speed[0, u]] for u in range(n)],
                        controls[0], h=h, w=w, radius=radius, p_miss=0.2, precision=0.8, **kw)
    before = weights.copy()
    tpm = np.zeros((e, h, w), np.float32)
    cells = np.zeros((e, k), np.int32)
    reward, detect_p = np.zeros(e, np.float32), np.zeros((e, n), np.float32)
    terminated = np.zeros(e, np.bool_)
    datum = np.zeros((e, 2))
    tracks = np.zeros((e, 4, 2))
    particles.datum_tracks(params, np.full(k, 1 / k), np.ones(e, bool), tracks)
    factor = np.ones(h * w + 1)
    particles.particle_step(weights, params, np.zeros((0, 0), np.int32), tracks, cells, tpm,
                            datum, np.empty((2, h * w + 1)), factor, pos, heading, speed, t,
                            controls, active,
                            kw["max_turn"], kw["max_accel"], kw["min_speed"], kw["max_speed"],
                            radius, 0.2, 0.8, 3, reward, detect_p, terminated)
    want_w, want_tpm, want_uavs, want_r, want_p = expected
    np.testing.assert_allclose(weights[0], want_w, rtol=1e-12)
    np.testing.assert_allclose(tpm[0], want_tpm, atol=1e-6)
    np.testing.assert_allclose(pos[0], np.array(want_uavs)[:, :2], atol=1e-5)
    np.testing.assert_allclose(reward[0], want_r, rtol=1e-5)
    np.testing.assert_allclose(detect_p[0], want_p, rtol=1e-5)
    assert t.tolist() == [2, 1] and not terminated.any()
    np.testing.assert_array_equal(weights[1], before[1])  # inactive: untouched
    assert reward[1] == 0 and tpm[1].sum() == 0
    assert 0 < tpm[0].sum() <= 1 + 1e-6  # particles outside the area are in no cell
    np.testing.assert_allclose(datum[0], np.mean([position_ref(p, 2) for p in params[0].T], 0))
    assert (factor == 1).all()  # the scratch is left as it was found


def test_the_forecast_track_is_the_prior_mean_at_every_step():
    """`datum_tracks`' closed form against the mean of the particles' positions, with jibes
    before, at, between and after the steps, and a prior that is not uniform."""
    rng = np.random.default_rng(1)
    k, steps = 60, 9
    params = np.zeros((1, particles.PARAMS, k))
    params[0, :2] = rng.uniform(0, 20, (2, k))
    params[0, 2:6] = rng.normal(0, 0.5, (4, k))
    params[0, 6] = np.concatenate([rng.uniform(0, steps + 2, k - 4), [0.0, 3.0, 8.0, 1e30]])
    params = params.astype(np.float32)
    prior = rng.uniform(0.1, 1, k)
    prior /= prior.sum()
    tracks = np.zeros((1, steps, 2))
    particles.datum_tracks(params, prior, np.ones(1, bool), tracks)
    for t in range(steps):
        want = sum(pk * np.array(position_ref(p, t)) for pk, p in zip(prior, params[0].T,
                                                                      strict=True))
        np.testing.assert_allclose(tracks[0, t], want, rtol=1e-9, atol=1e-9)


def test_a_fixed_ensemble_moves_along_its_table_and_the_target_is_one_particle(tmp_path):
    """Two particles: one that stays under the UAV, one that leaves the area; the hidden
    target (the first) is found, the map's mass follows the table."""
    positions = np.array([[[4.5, 4.5]] * 6, [[4.5 + s, 8.5] for s in range(6)]], np.float32)
    path = tmp_path / "ens.npz"
    np.savez(path, positions=positions, weights=np.array([3.0, 1.0]))
    cfg = EnvConfig(height=9, width=9, num_uavs=1, max_steps=5, motion="particles",
                    ensemble_file=str(path), start_poses=((4.5, 4.5, 0.0),), speed=0.0,
                    min_speed=0.0, sensor_radius=1, true_target=True, p_miss=0.5)
    env = SearchVecEnv(cfg, num_envs=8, seed=3)
    obs = env.reset()
    assert obs.tpm[0, 4, 4] == pytest.approx(0.75) and obs.tpm[0, 8, 4] == pytest.approx(0.25)
    targets = env.motion.target.copy()
    obs, *_ = env.step(np.zeros((8, 1), np.int64))  # a miss under the UAV: 0.375 against 0.25
    assert obs.tpm[0, 4, 4] == pytest.approx(0.6) and obs.tpm[0, 8, 5] == pytest.approx(0.4)
    for _ in range(4):
        obs, _, done, info = env.step(np.zeros((8, 1), np.int64))
    assert done.all()
    found = info.target_found
    assert not found[targets == 1].any()  # never under the UAV, then out of the area
    assert found[targets == 0].mean() > 0.5  # under it every step, seen with probability 0.5


@pytest.mark.parametrize("content, message", [
    ({"positions": np.zeros((4, 3))}, "positions must be \\[K, T, 2\\]"),
    ({"positions": np.full((4, 3, 2), np.nan)}, "finite"),
    ({"positions": np.zeros((4, 3, 2)), "weights": -np.ones(4)}, "weights must be finite, >= 0"),
    ({"positions": np.zeros((4, 3, 2)), "weights": np.ones(3)}, "weights must be \\[K\\]"),
    ({"other": np.zeros(3)}, "no `positions` array"),
])
def test_bad_ensemble_files_are_one_line(tmp_path, content, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **content)
    with pytest.raises(ConfigError, match=message):
        load_ensemble(str(path))
    (tmp_path / "torn.npz").write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(ConfigError, match=r"not a readable \.npz"):
        load_ensemble(str(tmp_path / "torn.npz"))


def test_an_ensemble_too_large_is_refused_from_its_header(tmp_path, monkeypatch):
    from tagrl.env import priors

    path = tmp_path / "big.npz"
    np.savez(path, positions=np.zeros((1000, 10, 2), np.float32))
    monkeypatch.setattr(priors, "ENSEMBLE_MAX_BYTES", 1000)
    with pytest.raises(ConfigError, match="positions \\[1000, 10, 2\\] of float32 are over"):
        load_ensemble(str(path))


def test_the_drift_world_draws_per_env_and_resumes_exactly():
    cfg = EnvConfig(height=17, width=15, num_uavs=2, max_steps=12, motion="particles",
                    particles=256, initial_map="gaussian", target_region=(4, 4, 11, 13),
                    sigma_range=(1, 3), wind_range=(2, 6), true_target=True,
                    start_mode="base")
    env = SearchVecEnv(cfg, num_envs=4, seed=1)
    env.reset()
    assert not np.allclose(env.tpm[0], env.tpm[1])  # each env its own scenario
    rng = np.random.default_rng(0)
    for _ in range(5):
        env.step(rng.integers(0, 3, (4, 2)))
    state = env.state_dict()
    other = SearchVecEnv(cfg, num_envs=4, seed=1)
    other.reset()
    other.load_state_dict(state)
    np.testing.assert_array_equal(other.tpm, env.tpm)
    actions = rng.integers(0, 3, (20, 4, 2))
    for a in actions:
        one = env.step(a)
        two = other.step(a)
        np.testing.assert_array_equal(one[0].tpm, two[0].tpm)
        np.testing.assert_array_equal(one[1], two[1])
    assert (env.tpm.sum(axis=(1, 2)) <= 1 + 1e-5).all()


def test_the_diffusion_world_is_unchanged():
    """A hash of 30 steps of the diffusion world on a fixed seed (scenario distribution, true
    target), computed before the particle world existed: the same bits today."""
    cfg = EnvConfig(height=13, width=11, num_uavs=2, max_steps=20, initial_map="gaussian",
                    target_region=(2, 2, 9, 11), sigma_range=(1, 3), true_target=True,
                    start_mode="base")
    env = SearchVecEnv(cfg, num_envs=3, seed=5)
    digest = hashlib.sha256(env.reset().tpm.tobytes())
    rng = np.random.default_rng(5)
    for _ in range(30):
        obs, reward, _, info = env.step(rng.integers(0, 3, (3, 2)))
        for a in (obs.tpm, obs.agent, obs.state, reward, info.detection_p, info.target_found):
            digest.update(np.ascontiguousarray(a).tobytes())
    assert digest.hexdigest() == DIFFUSION_HASH


DIFFUSION_HASH = "57e52c346ff133eceda934cca7f414661d2dd2f700a317e02d56009d88fe492d"  # at 5550b96


def test_the_particle_planner_is_exact_search_of_the_belief():
    """With a beam that prunes nothing (depth 2, beam 9 = 3^2), the planner's first joint
    action leads to the highest two-step reward that the env itself pays: every one of the 81
    action pairs flown on copies of the env (state_dict), drifting particles and the miss
    updates included."""
    from tagrl.baselines import PlannerPolicy

    cfg = EnvConfig(height=11, width=9, num_uavs=2, max_steps=30, motion="particles",
                    particles=300, initial_map="gaussian", target_position=(4.5, 5.0),
                    initial_sigma=1.5, wind_range=(3, 6), current_range=(0.1, 0.3),
                    start_poses=((3.0, 4.0, 0.0), (6.0, 6.0, 180.0)), sensor_radius=1,
                    p_miss=0.3)
    env = SearchVecEnv(cfg, num_envs=1, seed=4)
    env.reset()
    env.step(np.array([[1, 2]]))
    obs = env.obs
    planner = PlannerPolicy(cfg, 1, depth=2, beam=9)
    planner.t[:] = env.step_count
    choice = planner.act(obs)
    state = env.state_dict()
    best: dict[tuple[int, int], float] = {}
    for j1 in range(9):
        for j2 in range(9):
            copy = SearchVecEnv(cfg, num_envs=1, seed=4)
            copy.reset()
            copy.load_state_dict(state)
            total = 0.0
            for j in (j1, j2):
                _, reward, _, _ = copy.step(np.array([[j % 3, j // 3]]))
                total += float(reward[0])
            first = (j1 % 3, j1 // 3)
            best[first] = max(best.get(first, -1.0), total)
    top, second = sorted(best.values())[-2:][::-1]
    assert top - second > 1e-3  # the belief is under the UAVs: one choice is best
    assert best[tuple(int(c) for c in choice[0])] == pytest.approx(top, rel=1e-5)
