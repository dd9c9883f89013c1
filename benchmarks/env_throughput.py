"""Env-steps/s of `SearchVecEnv.step` beside a vectorised numpy step, a naive per-cell loop and
the memory-bandwidth bound (copying the maps once), single-threaded, random actions.

    python -m benchmarks.env_throughput [--envs 1 64 256 1024] [--grids 32 64 128] [--seconds 0.3]
                                        [--particles 1024 4096] [--planner]

Every implementation is checked against tagrl on one step before it is timed. A second table
times the particle world (`env.motion: particles`, drift scenarios, K particles per env)
beside the diffusion world on the same E and grid. Ratios are measured in the same run, on
the same machine; absolute numbers vary between machines. `--planner` adds the receding-horizon
planner (`tagrl eval --policy planner`, the warm start's teacher) beside the env's step: what
one decision costs in env-steps, against the maps it diffuses, its floor (where the env's
step is mostly per-call overhead, small E, the ratio can fall below 1).
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Iterable

os.environ.setdefault("NUMBA_NUM_THREADS", "1")  # one thread, before numba is imported

import numpy as np
from numba import njit

from harness.reference import diffuse_ref
from tagrl.baselines import PlannerPolicy
from tagrl.config import EnvConfig
from tagrl.env import SearchVecEnv
from tagrl.env.motion.particles import PARAMS


class NumpyStep:
    """The same step as `diffusion.step_kernel`, written with whole-array numpy operations."""

    def __init__(self, env: SearchVecEnv):
        cfg = env.config
        h, w = cfg.height, cfg.width
        self.env = env
        ones = np.pad(np.ones((h, w)), 1)
        count = sum(ones[di:di + h, dj:dj + w] for di in range(3) for dj in range(3))
        self.inv_count = (1.0 / count).astype(np.float32)
        self.cx = (np.arange(w, dtype=np.float32) + 0.5)[None, None, :]
        self.cy = (np.arange(h, dtype=np.float32) + 0.5)[None, :, None]

    def step(self, tpm, pos, heading, speed, controls):
        env, cfg = self.env, self.env.config
        h, w = cfg.height, cfg.width
        p = np.pad(tpm, ((0, 0), (1, 1), (1, 1)))
        rows = p[:, :, :-2] + p[:, :, 1:-1] + p[:, :, 2:]
        tpm = (rows[:, :-2] + rows[:, 1:-1] + rows[:, 2:]) * self.inv_count
        kin = env._kinematics
        speed = np.clip(speed + controls[..., 1] * kin.max_accel, kin.min_speed, kin.max_speed)
        heading = heading + controls[..., 0] * kin.max_turn
        heading = heading - 2 * np.pi * np.floor((heading + np.pi) / (2 * np.pi))
        x = np.clip(pos[..., 0] + speed * np.cos(heading), 0, w)
        y = np.clip(pos[..., 1] + speed * np.sin(heading), 0, h)
        reward = np.zeros(tpm.shape[0])
        r2 = float(cfg.sensor_radius) ** 2
        tp = cfg.p_miss
        for u in range(pos.shape[1]):
            fp = (self.cx - x[:, u, None, None]) ** 2 + (self.cy - y[:, u, None, None]) ** 2 <= r2
            det = cfg.detection_precision * np.where(fp, tpm, 0).sum(axis=(1, 2), dtype=np.float64)
            reward -= np.log(1 - np.minimum(det, 1 - 1e-6))
            tpm = np.where(fp, tpm * tp / (tp * tpm + (1 - tp) * (1 - tpm)), tpm)
        return tpm.astype(np.float32), np.stack([x, y], -1), heading, speed, reward


naive_diffuse = njit(cache=True)(diffuse_ref)  # the tests' reference of Eq. 1, compiled


@njit(cache=True)
def naive_step(tpm, pos, heading, speed, controls, max_turn, min_speed, max_speed, max_accel,
               radius, p_miss, precision):
    """Per-cell loops: nine bounds-checked loads per cell, footprints scanned over the grid."""
    e_count, h, w = tpm.shape
    reward = np.zeros(e_count)
    for e in range(e_count):
        tpm[e] = naive_diffuse(tpm[e:e + 1])[0]
        for u in range(pos.shape[1]):
            v = min(max(speed[e, u] + controls[e, u, 1] * max_accel, min_speed), max_speed)
            a = heading[e, u] + controls[e, u, 0] * max_turn
            a = a - 2 * math.pi * math.floor((a + math.pi) / (2 * math.pi))
            x = min(max(pos[e, u, 0] + v * math.cos(a), 0.0), w)
            y = min(max(pos[e, u, 1] + v * math.sin(a), 0.0), h)
            pos[e, u, 0], pos[e, u, 1], heading[e, u], speed[e, u] = x, y, a, v
            p = 0.0
            for i in range(h):
                for j in range(w):
                    if (j + 0.5 - x) ** 2 + (i + 0.5 - y) ** 2 <= radius * radius:
                        p += precision * tpm[e, i, j]
            reward[e] += -math.log(1 - min(p, 1 - 1e-6))
            for i in range(h):
                for j in range(w):
                    if (j + 0.5 - x) ** 2 + (i + 0.5 - y) ** 2 <= radius * radius:
                        v0 = tpm[e, i, j]
                        tpm[e, i, j] = v0 * p_miss / (p_miss * v0 + (1 - p_miss) * (1 - v0))
    return reward


def steps_per_second(fn, num_envs: int, seconds: float) -> float:
    fn()  # warm-up (and JIT compilation)
    calls, t0 = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= seconds and calls >= 3:
            return calls * num_envs / elapsed


def bench(num_envs: int, grid: int, seconds: float) -> dict[str, float]:
    cfg = EnvConfig(height=grid, width=grid, num_uavs=2, max_steps=200, sensor_radius=3)
    env = SearchVecEnv(cfg, num_envs=num_envs, seed=0)
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 3, (64, num_envs, 2))
    for k in range(20):  # spread the mass a little before checking and timing
        env.step(actions[k])
    ref = NumpyStep(env)
    controls = np.take(np.array([[0, 0], [1, 0], [-1, 0]], np.float32), actions[0], axis=0)
    state = [env.tpm.copy(), env.pos.copy(), env.heading.copy(), env.speed.copy()]
    naive_state = [a.copy() for a in state]
    np_out = ref.step(*state, controls)
    kin = env._kinematics
    naive_reward = naive_step(*naive_state, controls, kin.max_turn, kin.min_speed,
                              kin.max_speed, kin.max_accel, cfg.sensor_radius, cfg.p_miss,
                              cfg.detection_precision)
    _, reward, _, _ = env.step(actions[0])
    np.testing.assert_allclose(np_out[0], env.tpm, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(np_out[4], reward, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(naive_state[0], env.tpm, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(naive_reward, reward, rtol=1e-4, atol=1e-6)

    k = iter(range(10**9))
    results = {
        "tagrl": steps_per_second(lambda: env.step(actions[next(k) % 64]), num_envs, seconds),
        "numpy": steps_per_second(lambda: ref.step(*state, controls), num_envs, seconds),
    }
    results["naive"] = steps_per_second(
        lambda: naive_step(*naive_state, controls, kin.max_turn, kin.min_speed,
                           kin.max_speed, kin.max_accel, cfg.sensor_radius, cfg.p_miss,
                           cfg.detection_precision),
        num_envs, seconds,
    )
    dst = np.empty_like(env.tpm)
    results["copy"] = steps_per_second(lambda: np.copyto(dst, env.tpm), num_envs, seconds)
    return results


def particle_step_bytes(grid: int, k: int) -> int:
    """Bytes that one env's particle step must move through memory at the least (the state of
    E envs is far larger than the caches): its drift parameters read (`motion.particles.PARAMS`
    float32 rows of K), its weights read and written (float64), its cells written and read
    back (int32), and its TPM written (float32)."""
    return k * (4 * PARAMS + 2 * 8 + 2 * 4) + 4 * grid * grid


def copy_bandwidth(seconds: float, mib: int = 512) -> float:
    """Bytes/s that one thread moves copying an array far larger than the caches (read and
    write counted), the same measure as the step's `particle_step_bytes`."""
    src = np.ones(mib << 18, np.float32)
    dst = np.empty_like(src)
    rate = steps_per_second(lambda: np.copyto(dst, src), 1, seconds)
    return rate * 2 * src.nbytes


def bench_particles(num_envs: int, grid: int, k: int, seconds: float) -> dict[str, float]:
    """env-steps/s of the diffusion world and of the particle world (drift scenarios over
    the whole area, K particles per env), the same E, grid and random actions."""
    common = dict(height=grid, width=grid, num_uavs=2, max_steps=200, sensor_radius=3,
                  initial_map="gaussian", sigma_range=(2.0, grid / 8),
                  target_region=(grid / 8, grid / 8, grid * 7 / 8, grid * 7 / 8))
    out = {}
    actions = np.random.default_rng(0).integers(0, 3, (64, num_envs, 2))
    for name, extra in (("diffusion", {}), ("particles", {"motion": "particles",
                                                          "particles": k})):
        env = SearchVecEnv(EnvConfig(**common, **extra), num_envs=num_envs, seed=0)
        env.reset()
        step = iter(range(10**9))
        out[name] = steps_per_second(lambda env=env, step=step: env.step(actions[next(step) % 64]),
                                     num_envs, seconds)
    return out


def planner_diffusions(depth: int, beam: int, joints: int) -> int:
    """Maps one decision of `planner.beam_choices` diffuses at a full horizon: one per kept
    plan and level (1, then up to `beam` of the kept plans' `joints` children each)."""
    kept, total = 1, 0
    for _ in range(depth):
        total += kept
        kept = min(beam, kept * joints)
    return total


def bench_planner(num_envs: int, grid: int, seconds: float) -> dict[str, float]:
    """Decisions/s of the planner (its default depth and beam, every decision at the full
    horizon) and env-steps/s of the env it plans for, the same E, grid and maps."""
    cfg = EnvConfig(height=grid, width=grid, num_uavs=2, max_steps=200, sensor_radius=3,
                    initial_map="gaussian", initial_sigma=grid / 8)
    env = SearchVecEnv(cfg, num_envs=num_envs, seed=0)
    obs = env.reset()
    actions = np.random.default_rng(0).integers(0, 3, (64, num_envs, 2))
    for k in range(20):  # spread the mass a little, as in `bench`
        obs, *_ = env.step(actions[k])
    planner = PlannerPolicy(cfg, num_envs)

    def decide() -> None:
        planner.act(obs)
        planner.t[:] = 0  # the full horizon every time

    step = iter(range(10**9))
    return {"planner": steps_per_second(decide, num_envs, seconds),
            "env": steps_per_second(lambda: env.step(actions[next(step) % 64]), num_envs,
                                    seconds)}


def table(header: list[str], rows: Iterable[list[object]]) -> None:
    """A markdown table, each row printed as it is measured."""
    print("| " + " | ".join(header) + " |")
    print("|" + "---:|" * len(header))
    for row in rows:
        print("| " + " | ".join(map(str, row)) + " |", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 64, 256, 1024])
    parser.add_argument("--grids", type=int, nargs="+", default=[32, 64, 128])
    parser.add_argument("--seconds", type=float, default=0.3, help="timing per cell")
    parser.add_argument("--particles", type=int, nargs="*", default=[1024, 4096],
                        help="K of the particle-world table (none: no such table)")
    parser.add_argument("--planner", action="store_true",
                        help="a table of the planner's decisions beside the env's step")
    args = parser.parse_args()
    cells = [(grid, e) for grid in args.grids for e in args.envs]
    print("env-steps/s, one thread, 2 UAVs, sensor radius 3, random discrete actions")
    table(["E", "grid", "tagrl", "numpy", "naive loop", "copy bound", "tagrl/numpy",
           "tagrl/naive", "tagrl/copy"],
          ([e, f"{grid}x{grid}", f"{r['tagrl']:,.0f}", f"{r['numpy']:,.0f}",
            f"{r['naive']:,.0f}", f"{r['copy']:,.0f}", f"{r['tagrl'] / r['numpy']:.1f}x",
            f"{r['tagrl'] / r['naive']:.1f}x", f"{r['tagrl'] / r['copy']:.2f}"]
           for grid, e in cells for r in [bench(e, grid, args.seconds)]))
    if args.particles:
        print("\nthe particle world beside the diffusion world (drift scenarios, whole steps "
              "with auto-reset)")
        bandwidth = copy_bandwidth(max(args.seconds, 0.5))
        print(f"(copy bandwidth, one thread: {bandwidth / 1e9:.1f} GB/s; bytes: "
              "`particle_step_bytes`, what an env's step moves at the least; bound: the "
              "particle world's rate if it moved them at the copy bandwidth)")
        table(["E", "grid", "K", "diffusion", "particles", "particles / diffusion",
               "bytes / env-step", "GB/s", "bound / diffusion"],
              ([e, f"{grid}x{grid}", f"{k:,}", f"{r['diffusion']:,.0f}",
                f"{r['particles']:,.0f}", f"{r['particles'] / r['diffusion']:.2f}", f"{b:,}",
                f"{r['particles'] * b / 1e9:.1f}", f"{bandwidth / b / r['diffusion']:.2f}"]
               for grid, e in cells for k in args.particles
               for r, b in [(bench_particles(e, grid, k, args.seconds),
                             particle_step_bytes(grid, k))]))
    if args.planner:
        d, b = PlannerPolicy.DEPTH, PlannerPolicy.BEAM
        floor = planner_diffusions(d, b, 3**2)
        print(f"\nthe planner (depth {d}, beam {b}, 2 UAVs: 9 joint actions) beside the env's "
              f"step; a decision diffuses {floor} maps, a step one: its floor in env-steps")
        table(["E", "grid", "decisions/s", "env-steps/s", "env-steps per decision",
               "per decision / its floor"],
              ([e, f"{grid}x{grid}", f"{r['planner']:,.0f}", f"{r['env']:,.0f}",
                f"{r['env'] / r['planner']:,.0f}", f"{r['env'] / r['planner'] / floor:.2f}"]
               for grid, e in cells for r in [bench_planner(e, grid, args.seconds)]))

if __name__ == "__main__":
    main()
