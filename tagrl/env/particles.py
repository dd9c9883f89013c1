"""Numba kernels of the particle-belief world (`env.motion: particles`): pure functions, arrays
in, arrays out.

The belief about the target is an ensemble of K particles with weights: `weights[E, K]`
float64 (summing to 1 per env), and positions that are a function of time, either
parametric per env -- `params[E, PARAMS, K]` float32, one row per parameter (so that the pass
computing the cells streams each row and vectorises): start (x0, y0), drift velocity before
the jibe (vx1, vy1), after it (vx2, vy2) and the jibe's time, in cells and steps -- or, for a
fixed ensemble shared by every env (e.g. from OpenDrift), its cells precomputed once,
`table_cells[T, K]` int32 (time clamped to T - 1). A particle's cell is i * W + j, or H * W
when it is outside the area: it has left it, is in no footprint and lands in the histogram's
extra slot, which no footprint touches (so no pass branches on it).

Per step and env, in the diffusion world's order: the particles move to t + 1 (one pass over
K writes their cells); one pass builds the weighted histogram; then each UAV in turn moves,
detects with p = precision * sum of the weights of the particles in its footprint (a particle
is in it when its cell is: the sensor model of `kernels._in_footprint`), earns -ln(1 - p),
and the weights of those particles are multiplied by the missed-detection probability tp
(Bayes' rule on particles), worked on the histogram's cells; one pass carries the per-cell
factors back to the weights, renormalised. The histogram is the TPM the policy and the critic
see. The forecast's mean position (the datum) is not a pass: it is the prior's, untouched by
the search, so it is a closed-form track per env computed at reset (`datum_tracks`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tagrl.env.kernels import (_beam_decode, _beam_root, _begin_step, _detected, _footprint_box,
                                _in_footprint, _move_in_place, _move_member, _reward_term)

PARAMS = 7  # x0, y0, vx1, vy1, vx2, vy2, t_jibe


@njit(cache=True, inline="always")
def _write_cells(params, table_cells, e, t, cells, h, w):
    """cells[K] = each particle of env e's cell at step t (H * W outside the area)."""
    out = h * w
    k_count = cells.shape[0]
    if table_cells.shape[0] > 0:
        row = table_cells[min(t, table_cells.shape[0] - 1)]
        for k in range(k_count):
            cells[k] = row[k]
        return
    tt = float(t)
    wf, hf = float(w), float(h)
    for k in range(k_count):
        tj = np.float64(params[e, 6, k])
        before = min(tt, tj)
        after = max(0.0, tt - tj)
        x = (np.float64(params[e, 0, k]) + np.float64(params[e, 2, k]) * before
             + np.float64(params[e, 4, k]) * after)
        y = (np.float64(params[e, 1, k]) + np.float64(params[e, 3, k]) * before
             + np.float64(params[e, 5, k]) * after)
        inside = (x >= 0.0) & (x < wf) & (y >= 0.0) & (y < hf)
        c = np.int32(y) * np.int32(w) + np.int32(x)
        cells[k] = c if inside else out


@njit(cache=True, inline="always")
def _scatter(row_w, row_c, hist):
    """hist[0] = the weights row_w[K] summed by their cells row_c[K] (hist float64[2, H * W +
    1]; the last slot: outside the area); returns their total. Even and odd particles go to
    two histograms, then merged: two chains of adds through memory instead of one (1.3x
    here)."""
    hist[:, :] = 0.0
    even, odd = hist[0], hist[1]
    k_count = row_w.shape[0]
    for k in range(0, k_count - 1, 2):  # unsigned: no negative-index wraparound
        even[np.uint32(row_c[k])] += row_w[k]
        odd[np.uint32(row_c[k + 1])] += row_w[k + 1]
    if k_count % 2:
        even[np.uint32(row_c[k_count - 1])] += row_w[k_count - 1]
    a0 = a1 = 0.0  # two sums: not one chain of dependent adds
    n = even.shape[0]
    for c in range(0, n - 1, 2):
        even[c] += odd[c]
        even[c + 1] += odd[c + 1]
        a0 += even[c]
        a1 += even[c + 1]
    if n % 2:
        even[n - 1] += odd[n - 1]
        a0 += even[n - 1]
    return a0 + a1


@njit(cache=True, nogil=True)
def particle_histogram(weights, params, table_cells, tracks, t, mask, cells, hist, tpm, datum):
    """tpm[e] (and cells[e], datum[e]) of the envs in `mask` at their step t[e], normalised
    by the total weight: the belief a reset shows. hist float64[2, H * W + 1] scratch."""
    e_count, h, w = tpm.shape
    for e in range(e_count):
        if not mask[e]:
            continue
        _write_cells(params, table_cells, e, t[e], cells[e], h, w)
        total = _scatter(weights[e], cells[e], hist)
        scale = 1.0 / total if total > 0.0 else 0.0
        _write_tpm(hist[0], scale, tpm, e)
        _write_datum(tracks, e, t[e], datum)


@njit(cache=True, inline="always")
def _write_tpm(hist, scale, tpm, e):
    flat = tpm[e].reshape(-1)
    for c in range(flat.shape[0]):
        flat[c] = hist[c] * scale


@njit(cache=True, inline="always")
def _write_datum(tracks, e, t, datum):
    """datum[e] = the forecast's mean position at step t: tracks[E or 1, T + 1, 2]."""
    row = tracks[e if tracks.shape[0] > 1 else 0]
    s = min(t, row.shape[0] - 1)
    datum[e, 0] = row[s, 0]
    datum[e, 1] = row[s, 1]


@njit(cache=True, nogil=True)
def particle_step(weights, params, table_cells, tracks, cells, tpm, datum, hist2, factor, pos,
                  heading, speed, t, controls, active, max_turn, max_accel, min_speed,
                  max_speed, radius, p_miss, precision, max_steps, reward, detect_p, terminated):
    """One step of every active env, in place (the particle world's `kernels.step_kernel`).

    weights float64[E, K], cells int32[E, K] (written: each particle's cell after the step),
    tpm float32[E, H, W] (written: the normalised histogram after the step), datum
    float64[E, 2] (written: the forecast's mean position, from `tracks`), hist
    float64[2, H * W + 1] and factor float64[H * W + 1] scratch (factor all ones, and left
    so). Writes reward[E], detect_p[E, N] and terminated[E]; inactive envs are left untouched
    with reward 0."""
    e_count, h, w = tpm.shape
    n_uav = heading.shape[1]
    r2 = float(radius) * float(radius)
    for e in range(e_count):
        if not _begin_step(e, active, reward, terminated, detect_p):
            continue
        _write_cells(params, table_cells, e, t[e] + 1, cells[e], h, w)
        mass = _scatter(weights[e], cells[e], hist2)
        hist = hist2[0]
        r = 0.0
        for u in range(n_uav):
            x, y = _move_in_place(pos, heading, speed, controls, e, u, max_turn, max_accel,
                                  min_speed, max_speed, w, h)
            i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
            seen = 0.0
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    if _in_footprint(i, j, x, y, r2):
                        seen += hist[i * w + j]
            p = precision * seen / mass if mass > 0.0 else 0.0
            detect_p[e, u] = p
            r += _reward_term(p)
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    if _in_footprint(i, j, x, y, r2):
                        hist[i * w + j] *= p_miss
            mass -= (1.0 - p_miss) * seen
        scale = 1.0 / mass if mass > 0.0 else 0.0
        _carry_back(weights[e], weights[e], cells[e], factor, pos[e], radius, r2, p_miss, scale,
                    h, w)
        _write_tpm(hist, scale, tpm, e)
        reward[e] = r
        t[e] += 1
        terminated[e] = t[e] >= max_steps
        _write_datum(tracks, e, t[e], datum)


@njit(cache=True, inline="always")
def _carry_back(src, dst, row_c, factor, pose, radius, r2, p_miss, scale, h, w):
    """dst[K] = src[K] * tp^(the number of footprints of the UAVs at pose[N, >= 2] holding
    each particle's cell row_c[k]) * scale: the team's misses carried from the cells to the
    particles. factor float64[H * W + 1] of ones, left so."""
    for u in range(pose.shape[0]):
        x, y = float(pose[u, 0]), float(pose[u, 1])
        i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                if _in_footprint(i, j, x, y, r2):
                    factor[i * w + j] *= p_miss
    for k in range(src.shape[0]):
        dst[k] = src[k] * factor[np.uint32(row_c[k])] * scale
    for u in range(pose.shape[0]):  # back to ones: only the footprints' cells moved
        x, y = float(pose[u, 0]), float(pose[u, 1])
        i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                factor[i * w + j] = 1.0


@njit(cache=True, inline="always")
def _team_on_histogram(hist, mass, pose, speed, out_pose, out_speed, joint, k_count,
                       candidates, max_turn, max_accel, min_speed, max_speed, radius, r2,
                       p_miss, precision, h, w):
    """The team's step on a belief's histogram hist[H * W + 1] of total `mass`, hist left as
    it is: each UAV in turn moves by its digit of `joint` (base k_count), detects over its
    footprint with the earlier UAVs' misses counted in (a cell in m earlier footprints holds
    tp^m of its weight) and earns -ln(1 - p); returns (reward, the mass after the misses).
    pose[N, 3] (x, y, heading), speed[N]; writes out_pose, out_speed (as the env stores
    them: float32)."""
    r = 0.0
    code = joint
    for u in range(pose.shape[0]):
        k = code % k_count
        code //= k_count
        x, y = _move_member(pose, speed, u, k, candidates, max_turn, max_accel, min_speed,
                            max_speed, w, h, out_pose, out_speed)
        i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
        seen = 0.0
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                if _in_footprint(i, j, x, y, r2):
                    f = 1.0
                    for v_ in range(u):
                        if _in_footprint(i, j, out_pose[v_, 0], out_pose[v_, 1], r2):
                            f *= p_miss
                    seen += hist[i * w + j] * f
        p = precision * seen / mass if mass > 0.0 else 0.0
        r += _reward_term(p)
        mass -= (1.0 - p_miss) * seen
    return r, mass


@njit(cache=True, nogil=True)
def particle_plan_choices(weights, params, table_cells, t, pos, heading, speed, horizon,
                          candidates, beam, max_turn, max_accel, min_speed, max_speed, radius,
                          p_miss, precision, h, w):
    """The receding-horizon planner on the particle belief: int64[E, N] indices into
    candidates[K, 2] (turn, accel); `kernels.plan_choices` with the exact model of
    `particle_step` in place of the diffusion's. Per env, the particles' cells at the next
    horizon[e] steps (the belief's weights[E, K] at the envs' steps t[E]); each level scores
    every child of each kept plan on the plan's histogram (one pass over K per plan) and keeps
    the `beam` best, whose weights carry their misses (one pass over K per kept child)."""
    e_count, k_p = weights.shape
    n_uav = heading.shape[1]
    k_count = candidates.shape[0]
    joints = k_count**n_uav
    out = np.zeros((e_count, n_uav), np.int64)
    r2 = float(radius) * float(radius)
    depth_max = max(1, horizon.max()) if e_count else 1
    future = np.empty((depth_max, k_p), np.int32)  # the particles' cells at t + 1, t + 2, ...
    plans = np.empty((2, beam, k_p))  # this level's plans' weights, the next level's
    hist = np.zeros((2, h * w + 1))
    factor = np.ones(h * w + 1)
    poses = np.empty((2, beam, n_uav, 3))
    speeds = np.empty((2, beam, n_uav))
    score = np.empty((2, beam))
    first = np.empty((2, beam), np.int64)
    child_score = np.empty(beam * joints)
    child_mass = np.empty(beam * joints)
    child_pose = np.empty((n_uav, 3))
    child_speed = np.empty(n_uav)
    for e in range(e_count):
        depth = max(1, horizon[e])
        for d in range(depth):
            _write_cells(params, table_cells, e, t[e] + 1 + d, future[d], h, w)
        plans[0, 0] = weights[e]
        _beam_root(pos, heading, speed, e, poses, speeds, score, first)
        kept, cur = 1, 0
        for d in range(depth):
            nxt = 1 - cur
            for b in range(kept):  # score every child of every kept plan
                mass = _scatter(plans[cur, b], future[d], hist)
                for j in range(joints):
                    r, child_mass[b * joints + j] = _team_on_histogram(
                        hist[0], mass, poses[cur, b], speeds[cur, b], child_pose, child_speed,
                        j, k_count, candidates, max_turn, max_accel, min_speed, max_speed,
                        radius, r2, p_miss, precision, h, w)
                    child_score[b * joints + j] = score[cur, b] + r
            order = np.argsort(-child_score[:kept * joints], kind="mergesort")  # ties: first
            new = min(beam, kept * joints)
            for c in range(new):  # the kept children's poses and weights
                b, j = order[c] // joints, order[c] % joints
                code = j
                for u in range(n_uav):
                    _move_member(poses[cur, b], speeds[cur, b], u, code % k_count, candidates,
                                 max_turn, max_accel, min_speed, max_speed, w, h, poses[nxt, c],
                                 speeds[nxt, c])
                    code //= k_count
                m = child_mass[order[c]]
                if d + 1 < depth:  # the last level's weights are never read
                    _carry_back(plans[cur, b], plans[nxt, c], future[d], factor, poses[nxt, c],
                                radius, r2, p_miss, 1.0 / m if m > 0.0 else 0.0, h, w)
                score[nxt, c] = child_score[order[c]]
                first[nxt, c] = j if d == 0 else first[cur, b]
            kept, cur = new, nxt
        _beam_decode(first[cur, 0], k_count, out, e)
    return out


@njit(cache=True, nogil=True)
def particle_target_found(cells, target, pos, active, u_detect, radius, precision, height,
                          width):
    """bool[E]: the hidden target -- particle target[e] of each env, in its cell after the step
    (`cells`) -- is detected by a UAV whose footprint holds that cell, with probability
    `precision` (u_detect float64[E, N] uniforms)."""
    e_count = u_detect.shape[0]
    found = np.zeros(e_count, np.bool_)
    r2 = float(radius) * float(radius)
    for e in range(e_count):
        if not active[e]:
            continue
        c = cells[e, target[e]]
        if c < height * width:  # else it has left the area: nobody can see it
            found[e] = _detected(c // width, c % width, pos, e, u_detect, r2, precision)
    return found


@njit(cache=True, nogil=True)
def datum_tracks(params, prior, mask, tracks):
    """tracks[e, t] = sum_k prior[k] * position of particle k at t, t = 0..T, for the envs
    in `mask`: the forecast's mean position, in closed form. Particle k is at x0 + v1 min(t,
    tj) + v2 max(0, t - tj); grouped by the first step b = floor(tj) + 1 after its jibe, the
    sum is X0 + t (V1 - V1(b <= t)) + B(b <= t) + t V2(b <= t), with V1, V2 and B = (v1 - v2) tj
    prior-weighted sums and (b <= t) their cumulative sums over b: O(K + T) per env."""
    steps = tracks.shape[1]
    for e in range(params.shape[0]):
        if not mask[e]:
            continue
        jibed = np.zeros((steps, 6))  # per b: V1 (x, y), B (x, y), V2 (x, y)
        x0 = y0 = v1x = v1y = 0.0
        for k in range(params.shape[2]):
            p = prior[k]
            x0 += p * np.float64(params[e, 0, k])
            y0 += p * np.float64(params[e, 1, k])
            ax, ay = np.float64(params[e, 2, k]), np.float64(params[e, 3, k])
            v1x += p * ax
            v1y += p * ay
            tj = np.float64(params[e, 6, k])
            if tj < steps - 1:
                b = int(tj) + 1  # tj >= 0
                bx, by = np.float64(params[e, 4, k]), np.float64(params[e, 5, k])
                jibed[b, 0] += p * ax
                jibed[b, 1] += p * ay
                jibed[b, 2] += p * (ax - bx) * tj
                jibed[b, 3] += p * (ay - by) * tj
                jibed[b, 4] += p * bx
                jibed[b, 5] += p * by
        acc = np.zeros(6)
        for s in range(steps):
            for j in range(6):
                acc[j] += jibed[s, j]
            tt = float(s)
            tracks[e, s, 0] = x0 + tt * (v1x - acc[0]) + acc[2] + tt * acc[4]
            tracks[e, s, 1] = y0 + tt * (v1y - acc[1]) + acc[3] + tt * acc[5]


@njit(cache=True, nogil=True)
def ensemble_cells(table, weights, h, w, cells, track):
    """A fixed ensemble's table[K, T, 2] (x, y in cells) as cells[T, K] (i * W + j, H * W
    outside the area) and its weighted mean track[T, 2]: computed once, shared by every env."""
    for s in range(table.shape[1]):
        sx = sy = 0.0
        for k in range(table.shape[0]):
            x, y = np.float64(table[k, s, 0]), np.float64(table[k, s, 1])
            sx += weights[k] * x
            sy += weights[k] * y
            inside = 0.0 <= x < w and 0.0 <= y < h
            cells[s, k] = int(y) * w + int(x) if inside else h * w
        track[s, 0] = sx
        track[s, 1] = sy


@njit(cache=True, nogil=True)
def drift_params(u, centre, sigma, current, wind, leeway, out):
    """Particles of M scenarios from their uniforms, in place: out[M, PARAMS, K].

    u float64[M, K, 6] uniforms; out float32 (or float64); centre[M, 2] the last known
    position, sigma[M] its spread
    (cells); current[M, 2] and wind[M, 2] velocities (cells/step); leeway = (downwind
    coefficient, crosswind coefficient, relative noise, jibe rate per step). Each particle
    starts at centre + sigma * N(0, I) (Box-Muller on u[..., 0:2]), drifts at current +
    wind * (L_d along the wind + s L_c across it), its coefficients each times (1 + noise N(0, 1))
    (u[..., 2:4]), with the crosswind side s = +-1 (u[..., 4]) flipping once, at an
    exponential time of the jibe rate (u[..., 5]; never if the rate is 0)."""
    l_down, l_cross, noise, rate = leeway[0], leeway[1], leeway[2], leeway[3]
    for s in range(out.shape[0]):
        wx, wy = wind[s, 0], wind[s, 1]
        for k in range(out.shape[2]):
            radius = math.sqrt(-2.0 * math.log(u[s, k, 0]))
            out[s, 0, k] = centre[s, 0] + sigma[s] * radius * math.cos(2.0 * math.pi * u[s, k, 1])
            out[s, 1, k] = centre[s, 1] + sigma[s] * radius * math.sin(2.0 * math.pi * u[s, k, 1])
            g = math.sqrt(-2.0 * math.log(u[s, k, 2]))
            n1 = g * math.cos(2.0 * math.pi * u[s, k, 3])
            n2 = g * math.sin(2.0 * math.pi * u[s, k, 3])
            down = l_down * (1.0 + noise * n1)
            cross = l_cross * (1.0 + noise * n2) * (1.0 if u[s, k, 4] < 0.5 else -1.0)
            # the crosswind direction is the wind's turned by +90 degrees
            out[s, 2, k] = current[s, 0] + down * wx - cross * wy
            out[s, 3, k] = current[s, 1] + down * wy + cross * wx
            out[s, 4, k] = current[s, 0] + down * wx + cross * wy
            out[s, 5, k] = current[s, 1] + down * wy - cross * wx
            out[s, 6, k] = -math.log(u[s, k, 5]) / rate if rate > 0.0 else 1e30  # float32 too
