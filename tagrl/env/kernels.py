"""Numba kernels every search world shares: pure functions, arrays in, arrays out.

Equation numbers refer to Wei et al., Drones 2024, 8, 536. Layouts: `tpm[E, H, W]` float32 (one
target probability map per env), `pos[E, N, 2]` float32 (x along columns, y along rows, in cells),
`heading[E, N]` float32 radians, `speed[E, N]` float32 cells/step. A cell (row i, col j) has its
centre at (j + 0.5, i + 0.5).

The public building blocks (`diffuse`, `footprint_mask`, `detection_probability`,
`bayes_update`, `move_uavs`) state the paper's equations one at a time; each world's fused step
(`tagrl.env.motion`) is built from the scalar helpers here in one pass per env (the map stays
in cache) and is tested to agree with them. Also here: the observation's features and the
greedy look-ahead. Randomness never happens here: callers pass uniforms drawn from their own
streams.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

P_MAX = 1.0 - 1e-6  # detection probabilities are clamped below 1: -ln(1 - p) stays finite
# Pose features per UAV: x, y, cos and sin of the heading; the speed follows in continuous mode.
POSE_FEATURES = 4

_TWO_PI = 2.0 * math.pi


# --------------------------------------------------------------------------- scalar helpers
@njit(cache=True, inline="always")
def _in_footprint(i: int, j: int, x: float, y: float, r2: float) -> bool:
    """The sensor model: cell (i, j) is seen when its centre lies within the radius."""
    dx = j + 0.5 - x
    dy = i + 0.5 - y
    return dx * dx + dy * dy <= r2


@njit(cache=True, inline="always")
def _bayes(v: float, tp: float) -> float:
    """Eq. 2: posterior of one cell after a miss, with tp the missed-detection probability."""
    return v * tp / (tp * v + (1.0 - tp) * (1.0 - v))


@njit(cache=True, inline="always")
def _reward_term(p: float) -> float:
    """One UAV's reward -ln(1 - p), p clamped below 1."""
    return -math.log(1.0 - min(p, P_MAX))


@njit(cache=True, inline="always")
def _wrap_angle(a: float) -> float:
    """Wrap to [-pi, pi)."""
    return a - _TWO_PI * math.floor((a + math.pi) / _TWO_PI)


@njit(cache=True, inline="always")
def _move(x, y, a, v, turn, accel, max_turn, max_accel, min_speed, max_speed, width, height):
    """Eq. 3, semi-implicit Euler over one step: update speed and heading, then the position.

    `turn`, `accel` are fractions in [-1, 1] of `max_turn` (rad/step) and `max_accel`
    (cells/step^2). The paper calls omega an angular acceleration but integrates it straight into
    the heading, so it acts as a turn rate; we follow the equation. UAVs stay inside the area.
    """
    v = min(max(v + accel * max_accel, min_speed), max_speed)
    a = _wrap_angle(a + turn * max_turn)
    x = min(max(x + v * math.cos(a), 0.0), width)
    y = min(max(y + v * math.sin(a), 0.0), height)
    return x, y, a, v


@njit(cache=True, inline="always")
def _move_in_place(pos, heading, speed, controls, e, u, max_turn, max_accel, min_speed, max_speed,
                   width, height):
    """`_move` on UAV u of env e, reading and writing the state arrays; returns the new
    position as stored (float32 read back, so that footprints match `footprint_mask(pos)`)."""
    x, y, a, v = _move(pos[e, u, 0], pos[e, u, 1], heading[e, u], speed[e, u], controls[e, u, 0],
                       controls[e, u, 1], max_turn, max_accel, min_speed, max_speed, width, height)
    pos[e, u, 0] = x
    pos[e, u, 1] = y
    heading[e, u] = a
    speed[e, u] = v
    return float(pos[e, u, 0]), float(pos[e, u, 1])


@njit(cache=True, inline="always")
def _footprint_box(x, y, radius, h, w):
    """Rows i0..i1 and columns j0..j1 (inclusive) that hold the footprint of a UAV at (x, y)."""
    return (max(0, math.floor(y - 0.5 - radius)), min(h - 1, math.ceil(y - 0.5 + radius)),
            max(0, math.floor(x - 0.5 - radius)), min(w - 1, math.ceil(x - 0.5 + radius)))


@njit(cache=True, inline="always")
def _footprint_sum(m, x, y, radius, r2):
    """Sum of map m[H, W] over the footprint of a UAV at (x, y)."""
    i0, i1, j0, j1 = _footprint_box(x, y, radius, m.shape[0], m.shape[1])
    acc = 0.0
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            if _in_footprint(i, j, x, y, r2):
                acc += m[i, j]
    return acc


@njit(cache=True, inline="always")
def _footprint_miss(m, x, y, radius, r2, p_miss):
    """Eq. 2 in place on the footprint of a UAV at (x, y): it looked and saw nothing."""
    i0, i1, j0, j1 = _footprint_box(x, y, radius, m.shape[0], m.shape[1])
    for i in range(i0, i1 + 1):
        for j in range(j0, j1 + 1):
            if _in_footprint(i, j, x, y, r2):
                m[i, j] = _bayes(m[i, j], p_miss)


@njit(cache=True)
def _axis_inverse_counts(n: int) -> np.ndarray:
    """float32[n]: 1 / (number of in-bounds cells among k-1, k, k+1) along one axis."""
    inv = np.empty(n, np.float32)
    for k in range(n):
        inv[k] = 1.0 / (1 + (k > 0) + (k < n - 1))
    return inv


@njit(cache=True, inline="always")
def _diffuse_one(src, dst, rows, inv_r, inv_c):
    """Eq. 1 on one map, separably: row sums into `rows`, then column sums times 1/count.

    The count of in-bounds neighbours factorises (rows x cols), which gives 1/9 inside, 1/6 on
    edges and 1/4 in corners. `dst` may be `src`: `src` is only read in the row pass.
    """
    h, w = src.shape
    for i in range(h):
        if w == 1:
            rows[i, 0] = src[i, 0]
            continue
        rows[i, 0] = src[i, 0] + src[i, 1]
        for j in range(1, w - 1):
            rows[i, j] = src[i, j - 1] + src[i, j] + src[i, j + 1]
        rows[i, w - 1] = src[i, w - 2] + src[i, w - 1]
    for i in range(h):
        s = inv_r[i]
        if h == 1:
            for j in range(w):
                dst[i, j] = rows[i, j] * (s * inv_c[j])
        elif i == 0:
            for j in range(w):
                dst[i, j] = (rows[0, j] + rows[1, j]) * (s * inv_c[j])
        elif i == h - 1:
            for j in range(w):
                dst[i, j] = (rows[i - 1, j] + rows[i, j]) * (s * inv_c[j])
        else:
            for j in range(w):
                dst[i, j] = (rows[i - 1, j] + rows[i, j] + rows[i + 1, j]) * (s * inv_c[j])


# --------------------------------------------------------------------------- public kernels
@njit(cache=True, nogil=True)
def diffuse(tpm: np.ndarray) -> np.ndarray:
    """Eq. 1: float32[E, H, W] -> new float32[E, H, W], each cell the mean of its in-bounds 3x3."""
    e_count, h, w = tpm.shape
    out = np.empty_like(tpm)
    rows = np.empty((h, w), tpm.dtype)
    inv_r = _axis_inverse_counts(h)
    inv_c = _axis_inverse_counts(w)
    for e in range(e_count):
        _diffuse_one(tpm[e], out[e], rows, inv_r, inv_c)
    return out


@njit(cache=True, nogil=True)
def footprint_mask(pos: np.ndarray, radius: int, height: int, width: int) -> np.ndarray:
    """pos float32[E, 2] -> bool[E, H, W]: cells whose centres lie within `radius` of the UAV."""
    e_count = pos.shape[0]
    out = np.zeros((e_count, height, width), np.bool_)
    r2 = float(radius) * float(radius)
    for e in range(e_count):
        x = float(pos[e, 0])
        y = float(pos[e, 1])
        for i in range(height):
            for j in range(width):
                out[e, i, j] = _in_footprint(i, j, x, y, r2)
    return out


@njit(cache=True, nogil=True)
def detection_probability(tpm: np.ndarray, footprint: np.ndarray, precision: float) -> np.ndarray:
    """Eq. 5 on the grid: float64[E], p = sum over the footprint of precision * TPM."""
    e_count, h, w = tpm.shape
    out = np.empty(e_count, np.float64)
    for e in range(e_count):
        acc = 0.0
        for i in range(h):
            for j in range(w):
                if footprint[e, i, j]:
                    acc += tpm[e, i, j]
        out[e] = precision * acc
    return out


@njit(cache=True, nogil=True)
def bayes_update(tpm: np.ndarray, footprint: np.ndarray, p_miss: float) -> np.ndarray:
    """Eq. 2 inside the footprint: TPM*tp / (tp*TPM + (1-tp)(1-TPM)); cells outside unchanged."""
    out = tpm.copy()
    e_count, h, w = tpm.shape
    for e in range(e_count):
        for i in range(h):
            for j in range(w):
                if footprint[e, i, j]:
                    out[e, i, j] = _bayes(tpm[e, i, j], p_miss)
    return out


@njit(cache=True, nogil=True)
def move_uavs(pos, heading, speed, controls, max_turn, max_accel, min_speed, max_speed,
              width, height):
    """Eq. 3 for every UAV: controls float32[E, N, 2] = (turn, accel) in [-1, 1].

    Returns new (pos[E, N, 2], heading[E, N], speed[E, N]).
    """
    pos_out = pos.copy()
    heading_out = heading.copy()
    speed_out = speed.copy()
    e_count, n_uav = heading.shape
    for e in range(e_count):
        for u in range(n_uav):
            _move_in_place(pos_out, heading_out, speed_out, controls, e, u, max_turn, max_accel,
                           min_speed, max_speed, width, height)
    return pos_out, heading_out, speed_out


@njit(cache=True, inline="always")
def _begin_step(e, active, reward, terminated, detect_p):
    """Env e's step outputs zeroed; whether it steps (inactive envs are left untouched)."""
    reward[e] = 0.0
    terminated[e] = False
    if not active[e]:
        for u in range(detect_p.shape[1]):
            detect_p[e, u] = 0.0
        return False
    return True


@njit(cache=True, nogil=True)
def greedy_choices(tpm, pos, heading, speed, candidates, max_turn, max_accel, min_speed,
                   max_speed, radius, p_miss):
    """The greedy one-step look-ahead: int64[E, N] indices into candidates[K, 2] (turn, accel).

    Per env, the map as the next step will see it (diffused, Eq. 1); then for each UAV in the
    env's order, the candidate whose next pose (Eq. 3) covers the most probability (Eq. 5; the
    first of equals), and that footprint's miss (Eq. 2) applied before the next UAV chooses, so
    the UAVs do not all go for the same cells. Reads the state, writes nothing else.
    """
    e_count, h, w = tpm.shape
    n_uav = heading.shape[1]
    out = np.zeros((e_count, n_uav), np.int64)
    m = np.empty((h, w), tpm.dtype)
    rows = np.empty((h, w), tpm.dtype)
    inv_r = _axis_inverse_counts(h)
    inv_c = _axis_inverse_counts(w)
    r2 = float(radius) * float(radius)
    for e in range(e_count):
        _diffuse_one(tpm[e], m, rows, inv_r, inv_c)
        for u in range(n_uav):
            best, best_sum, best_x, best_y = 0, -1.0, 0.0, 0.0
            for k in range(candidates.shape[0]):
                x, y, _, _ = _move(pos[e, u, 0], pos[e, u, 1], heading[e, u], speed[e, u],
                                   candidates[k, 0], candidates[k, 1], max_turn, max_accel,
                                   min_speed, max_speed, w, h)
                x = float(np.float32(x))  # as the env stores it
                y = float(np.float32(y))
                covered = _footprint_sum(m, x, y, radius, r2)
                if covered > best_sum:
                    best, best_sum, best_x, best_y = k, covered, x, y
            out[e, u] = best
            _footprint_miss(m, best_x, best_y, radius, r2, p_miss)
    return out


@njit(cache=True, inline="always")
def _move_member(pose, speed, u, k, candidates, max_turn, max_accel, min_speed, max_speed, w, h,
                 out_pose, out_speed):
    """UAV u of a plan's team (pose[N, 3] x, y, heading; speed[N]) moved by candidate k,
    written to out_pose[u], out_speed[u] as the env stores it (float32); returns (x, y)."""
    x, y, a, v = _move(pose[u, 0], pose[u, 1], pose[u, 2], speed[u], candidates[k, 0],
                       candidates[k, 1], max_turn, max_accel, min_speed, max_speed, w, h)
    x, y = float(np.float32(x)), float(np.float32(y))
    out_pose[u, 0], out_pose[u, 1], out_pose[u, 2] = x, y, float(np.float32(a))
    out_speed[u] = float(np.float32(v))
    return x, y


@njit(cache=True, nogil=True)
def target_detected(cells, pos, active, u_detect, radius, precision, width):
    """bool[E]: the hidden target of each active env, in cell cells[e] (i * W + j; -1: out of
    the area, where nobody sees it), detected by a UAV whose footprint holds that cell, each
    with probability `precision` (u_detect float64[E, N] uniforms: below it)."""
    e_count = u_detect.shape[0]
    found = np.zeros(e_count, np.bool_)
    r2 = float(radius) * float(radius)
    for e in range(e_count):
        if not active[e] or cells[e] < 0:
            continue
        i, j = cells[e] // width, cells[e] % width
        for u in range(u_detect.shape[1]):
            seen = _in_footprint(i, j, float(pos[e, u, 0]), float(pos[e, u, 1]), r2)
            if seen and u_detect[e, u] < precision:
                found[e] = True
    return found


@njit(cache=True, nogil=True)
def write_features(pos, heading, speed, t, width, height, min_speed, max_speed, max_steps,
                   include_speed, observe_time, agent_vec, state_vec):
    """Pose/id/time features in [-1, 1], written into agent_vec[E, N, Da] and state_vec[E, Ds].

    Per UAV pose: 2x/W - 1, 2y/H - 1, cos(heading), sin(heading) and, if include_speed, the speed
    scaled to [-1, 1]. state_vec = all poses [+ remaining-time fraction]; agent_vec[e, n] =
    all poses, one-hot id of n [+ remaining-time fraction]. The TPM is not copied: agents and
    the critic share the env's map.
    """
    e_count, n_uav = heading.shape
    per = POSE_FEATURES + 1 if include_speed else POSE_FEATURES
    speed_span = max_speed - min_speed
    for e in range(e_count):
        for u in range(n_uav):
            b = u * per
            state_vec[e, b + 0] = 2.0 * pos[e, u, 0] / width - 1.0
            state_vec[e, b + 1] = 2.0 * pos[e, u, 1] / height - 1.0
            state_vec[e, b + 2] = math.cos(heading[e, u])
            state_vec[e, b + 3] = math.sin(heading[e, u])
            if include_speed:
                state_vec[e, b + 4] = (
                    2.0 * (speed[e, u] - min_speed) / speed_span - 1.0 if speed_span > 0 else 0.0
                )
        n_pose = n_uav * per
        remaining = 1.0 - t[e] / max_steps
        if observe_time:
            state_vec[e, n_pose] = remaining
        for n in range(n_uav):
            for k in range(n_pose):
                agent_vec[e, n, k] = state_vec[e, k]
            for k in range(n_uav):
                agent_vec[e, n, n_pose + k] = 1.0 if k == n else 0.0
            if observe_time:
                agent_vec[e, n, n_pose + n_uav] = remaining
