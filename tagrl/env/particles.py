"""Numba kernels of the particle-belief world (`env.motion: particles`): pure functions, arrays
in, arrays out.

The belief about the target is an ensemble of K particles with weights: `weights[E, K]`
float64 (summing to 1 per env), and positions that are a function of time, either
parametric per env -- `params[E, K, PARAMS]` float32: start (x0, y0), drift velocity before the jibe
(vx1, vy1), after it (vx2, vy2) and the jibe's time, in cells and steps -- or a table shared
by every env, `table[K, T, 2]` (a fixed ensemble, e.g. from OpenDrift; time clamped to T - 1).
A particle outside the area has left it: it is in no cell and no footprint.

Per step and env, in the diffusion world's order: the particles move to t + 1; then each UAV
in turn moves, detects with p = precision * sum of the weights of the particles in its
footprint (a particle is in it when its cell is: the sensor model of `kernels._in_footprint`),
earns -ln(1 - p), and the weights of those particles are multiplied by the missed-detection
probability tp and renormalised (Bayes' rule on particles). Because a particle's cell decides,
that is done on the weighted histogram of the particles: one pass over K builds it, the N
updates work on its cells, and one pass over K carries the per-cell factors back to the
weights. The histogram is the TPM that the policy and the critic see.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from tagrl.env.kernels import (_begin_step, _detected, _footprint_box, _in_footprint,
                                _move_in_place, _reward_term)

PARAMS = 7  # x0, y0, vx1, vy1, vx2, vy2, t_jibe


@njit(cache=True, inline="always")
def _position(params, table, e, k, t):
    """(x, y) of particle k of env e at step t."""
    if table.shape[0] > 0:
        s = min(t, table.shape[1] - 1)
        return float(table[k, s, 0]), float(table[k, s, 1])
    tj = float(params[e, k, 6])
    before = min(float(t), tj)
    after = max(0.0, float(t) - tj)
    return (float(params[e, k, 0]) + float(params[e, k, 2]) * before
            + float(params[e, k, 4]) * after,
            float(params[e, k, 1]) + float(params[e, k, 3]) * before
            + float(params[e, k, 5]) * after)


@njit(cache=True, inline="always")
def _cell(x, y, h, w):
    """The cell index i * W + j of a position, or -1 outside the area (or not finite)."""
    if not (0.0 <= x < w and 0.0 <= y < h):
        return -1
    return int(y) * w + int(x)


@njit(cache=True, inline="always")
def _histogram(weights, prior, params, table, e, t, cells, m, datum):
    """Pass 1: cells[e, k] at step t, m[H, W] = the weights' histogram and datum[e] = the
    prior's mean position (the forecast a search planner has: `prior` weights, untouched by
    the search); returns the total weight (inside the area or not)."""
    h, w = m.shape
    flat = m.reshape(-1)  # a flat view: cells index it without a division
    flat[:] = 0.0
    total = sx = sy = sp = 0.0
    for k in range(weights.shape[1]):
        x, y = _position(params, table, e, k, t)
        sx += prior[k] * x
        sy += prior[k] * y
        sp += prior[k]
        c = _cell(x, y, h, w)
        cells[e, k] = c
        wk = weights[e, k]
        total += wk
        if c >= 0:
            flat[c] += wk
    datum[e, 0] = sx / sp
    datum[e, 1] = sy / sp
    return total


@njit(cache=True, nogil=True)
def particle_histogram(weights, prior, params, table, t, mask, cells, tpm, datum):
    """tpm[e] (and cells[e], datum[e]) of the envs in `mask` at their step t[e], normalised
    by the total weight: the belief a reset shows."""
    for e in range(tpm.shape[0]):
        if not mask[e]:
            continue
        m = tpm[e]
        total = _histogram(weights, prior, params, table, e, t[e], cells, m, datum)
        if total > 0.0:
            m /= total


@njit(cache=True, nogil=True)
def particle_step(weights, prior, params, table, cells, tpm, datum, factor, pos, heading, speed,
                  t, controls, active, max_turn, max_accel, min_speed, max_speed, radius,
                  p_miss, precision, max_steps, reward, detect_p, terminated):
    """One step of every active env, in place (the particle world's `kernels.step_kernel`).

    weights float64[E, K], prior float64[K] (the weights before any search), cells int32[E, K]
    (written: each particle's cell after the step), tpm float32[E, H, W] (written: the
    normalised histogram after the step), datum float64[E, 2] (written: the prior's mean
    position), factor float64[H, W] scratch. Writes reward[E], detect_p[E, N] and
    terminated[E]; inactive envs are left untouched with reward 0."""
    e_count, h, w = tpm.shape
    n_uav = heading.shape[1]
    r2 = float(radius) * float(radius)
    hist = np.empty((h, w), np.float64)
    for e in range(e_count):
        if not _begin_step(e, active, reward, terminated, detect_p):
            continue
        mass = _histogram(weights, prior, params, table, e, t[e] + 1, cells, hist, datum)
        factor[:, :] = 1.0
        r = 0.0
        for u in range(n_uav):
            x, y = _move_in_place(pos, heading, speed, controls, e, u, max_turn, max_accel,
                                  min_speed, max_speed, w, h)
            i0, i1, j0, j1 = _footprint_box(x, y, radius, h, w)
            seen = 0.0
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    if _in_footprint(i, j, x, y, r2):
                        seen += hist[i, j]
            p = precision * seen / mass if mass > 0.0 else 0.0
            detect_p[e, u] = p
            r += _reward_term(p)
            for i in range(i0, i1 + 1):
                for j in range(j0, j1 + 1):
                    if _in_footprint(i, j, x, y, r2):
                        hist[i, j] *= p_miss
                        factor[i, j] *= p_miss
            mass -= (1.0 - p_miss) * seen
        scale = 1.0 / mass if mass > 0.0 else 0.0
        f = factor.reshape(-1)
        for k in range(weights.shape[1]):
            c = cells[e, k]
            weights[e, k] *= (f[c] if c >= 0 else 1.0) * scale
        m = tpm[e]
        for i in range(h):
            for j in range(w):
                m[i, j] = hist[i, j] * scale
        reward[e] = r
        t[e] += 1
        terminated[e] = t[e] >= max_steps


@njit(cache=True, nogil=True)
def particle_target_found(cells, target, pos, active, u_detect, radius, precision, width):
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
        if c >= 0:  # else it has left the area: nobody can see it
            found[e] = _detected(c // width, c % width, pos, e, u_detect, r2, precision)
    return found


@njit(cache=True, nogil=True)
def drift_params(u, centre, sigma, current, wind, leeway, out):
    """Particles of M scenarios from their uniforms, in place: out[M, K, PARAMS].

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
        for k in range(out.shape[1]):
            radius = math.sqrt(-2.0 * math.log(u[s, k, 0]))
            out[s, k, 0] = centre[s, 0] + sigma[s] * radius * math.cos(2.0 * math.pi * u[s, k, 1])
            out[s, k, 1] = centre[s, 1] + sigma[s] * radius * math.sin(2.0 * math.pi * u[s, k, 1])
            g = math.sqrt(-2.0 * math.log(u[s, k, 2]))
            n1 = g * math.cos(2.0 * math.pi * u[s, k, 3])
            n2 = g * math.sin(2.0 * math.pi * u[s, k, 3])
            down = l_down * (1.0 + noise * n1)
            cross = l_cross * (1.0 + noise * n2) * (1.0 if u[s, k, 4] < 0.5 else -1.0)
            # the crosswind direction is the wind's turned by +90 degrees
            out[s, k, 2] = current[s, 0] + down * wx - cross * wy
            out[s, k, 3] = current[s, 1] + down * wy + cross * wx
            out[s, k, 4] = current[s, 0] + down * wx + cross * wy
            out[s, k, 5] = current[s, 1] + down * wy - cross * wx
            out[s, k, 6] = -math.log(u[s, k, 5]) / rate if rate > 0.0 else 1e30  # float32 too
