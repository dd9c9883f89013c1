"""The receding-horizon planner: one beam search over the team's joint actions, on the exact
model of whichever world the belief lives in (`tagrl.env.motion`).

    beam_choices(model, pos, heading, speed, horizon, candidates, beam, max_turn, max_accel,
                 min_speed, max_speed, h, w) -> int64[E, N] indices into candidates

Per env, a beam search over the team's joint actions (K^N per step) for horizon[e] steps: each
level expands every kept plan by every joint action -- the belief moved one step, each UAV in
turn moving (Eq. 3), looking (Eq. 5) and missing (Eq. 2) -- and keeps the `beam` plans of
highest summed reward; the first joint action of the best one is taken. With beam >=
K^(N (depth - 1)) nothing is pruned and this is exhaustive search.

The search is written once; what a plan's belief is and how it moves is the world's. `model`
is a world's namedtuple of live arrays (`DiffusionModel`, `ParticleModel`), and each world
registers the five operations below for its type (`implements`: numba's `overload`, typed on
the model), so numba compiles one copy of the search per world with the world's code inlined
(no call through a pointer, and the compiled code caches like any other kernel).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable

import numpy as np
from numba import njit, types
from numba.extending import overload

from tagrl.env.kernels import _move_member


# The operations in the search's innermost loop, inlined into it by numba (the others are
# calls: inlining them too costs seconds of compilation and gains nothing measurable).
INLINED = ("plan_score", "plan_prepare")


def implements(operation: Callable, model_class: type) -> Callable[[Callable], Callable]:
    """A decorator: the function is `operation` (one of the five below) for a model of
    `model_class` inside compiled code. Its arguments are the operation's, by name."""
    def register(impl: Callable) -> Callable:
        def typed(*args):
            model = args[0]
            if isinstance(model, types.BaseNamedTuple) and model.instance_class is model_class:
                return impl
            return None
        typed.__signature__ = inspect.signature(impl)  # numba matches it against impl's
        inline = "always" if operation.__name__ in INLINED else "never"
        overload(operation, inline=inline)(typed)
        return impl
    return register


# ----------------------------------------------------------------- a world's model operations
def plan_work(model, beam, joints, depth, n_uav):
    """The search's scratch arrays (a tuple), allocated once per call: `beam` plans per level
    for a depth of at most `depth` steps."""
    raise NotImplementedError(f"plan_work: no world registered for {type(model).__name__}")


def plan_root(model, work, e, depth):
    """Plan 0 of the first level: env e's belief as it is (and what `depth` steps need)."""
    raise NotImplementedError(f"plan_root: no world registered for {type(model).__name__}")


def plan_prepare(model, work, cur, b, d):
    """Kept plan b of level d (buffer `cur`) made ready to score its children: its belief one
    step on. Returns the belief's mass there (what `plan_score` divides by)."""
    raise NotImplementedError(f"plan_prepare: no world registered for {type(model).__name__}")


def plan_score(model, work, b, d, mass, pose):
    """(reward, mass after the misses) of the team at pose[N, 3] (x, y, heading, after the
    move) looking at plan b's prepared belief: each UAV in turn detects with the earlier ones'
    misses counted in. Leaves the prepared belief as it was."""
    raise NotImplementedError(f"plan_score: no world registered for {type(model).__name__}")


def plan_keep(model, work, cur, b, nxt, c, d, pose, mass):
    """Child c of the next level (buffer `nxt`): plan b's prepared belief after the misses of
    the team at pose[N, 3], `mass` the mass `plan_score` left (never called for the last
    level, whose beliefs nobody reads)."""
    raise NotImplementedError(f"plan_keep: no world registered for {type(model).__name__}")


# ------------------------------------------------------------------------------ the search
@njit(cache=True, inline="always")
def _move_team(pose, speed, joint, k_count, candidates, max_turn, max_accel, min_speed,
               max_speed, w, h, out_pose, out_speed):
    """Every UAV of a plan's team (pose[N, 3], speed[N]) moved by its digit of `joint` (base
    k_count), written to out_pose, out_speed as the env stores them (float32)."""
    code = joint
    for u in range(pose.shape[0]):
        _move_member(pose, speed, u, code % k_count, candidates, max_turn, max_accel,
                     min_speed, max_speed, w, h, out_pose, out_speed)
        code //= k_count


@njit(cache=True, nogil=True)
def beam_choices(model, pos, heading, speed, horizon, candidates, beam, max_turn, max_accel,
                 min_speed, max_speed, h, w):
    """int64[E, N]: each env's first joint action of the best plan (module docstring), as
    indices into candidates[K, 2] (turn, accel). pos[E, N, 2], heading[E, N], speed[E, N] the
    team as the env stores it; horizon[E] the steps to plan (the episode's left, at most the
    planner's depth); h, w the area's rows and columns."""
    e_count, n_uav = heading.shape
    k_count = candidates.shape[0]
    joints = k_count**n_uav
    out = np.zeros((e_count, n_uav), np.int64)
    depth_max = max(1, horizon.max()) if e_count else 1
    work = plan_work(model, beam, joints, depth_max, n_uav)
    poses = np.empty((2, beam, n_uav, 3))  # this level's plans' teams, the next level's
    speeds = np.empty((2, beam, n_uav))
    score = np.empty((2, beam))
    first = np.empty((2, beam), np.int64)  # each plan's first joint action
    child_score = np.empty(beam * joints)
    child_mass = np.empty(beam * joints)
    child_pose = np.empty((n_uav, 3))
    child_speed = np.empty(n_uav)
    for e in range(e_count):
        depth = max(1, horizon[e])
        plan_root(model, work, e, depth)
        for u in range(n_uav):  # the root: the team as it is, score 0
            poses[0, 0, u, 0] = pos[e, u, 0]
            poses[0, 0, u, 1] = pos[e, u, 1]
            poses[0, 0, u, 2] = heading[e, u]
            speeds[0, 0, u] = speed[e, u]
        score[0, 0] = 0.0
        first[0, 0] = 0
        kept, cur = 1, 0
        for d in range(depth):
            nxt = 1 - cur
            for b in range(kept):  # score every child of every kept plan
                mass = plan_prepare(model, work, cur, b, d)
                for j in range(joints):
                    _move_team(poses[cur, b], speeds[cur, b], j, k_count, candidates, max_turn,
                               max_accel, min_speed, max_speed, w, h, child_pose, child_speed)
                    r, child_mass[b * joints + j] = plan_score(model, work, b, d, mass,
                                                               child_pose)
                    child_score[b * joints + j] = score[cur, b] + r
            order = np.argsort(-child_score[:kept * joints], kind="mergesort")  # ties: first
            new = min(beam, kept * joints)
            for c in range(new):  # the kept children's teams and beliefs
                b, j = order[c] // joints, order[c] % joints
                _move_team(poses[cur, b], speeds[cur, b], j, k_count, candidates, max_turn,
                           max_accel, min_speed, max_speed, w, h, poses[nxt, c], speeds[nxt, c])
                if d + 1 < depth:
                    plan_keep(model, work, cur, b, nxt, c, d, poses[nxt, c],
                              child_mass[order[c]])
                score[nxt, c] = child_score[order[c]]
                first[nxt, c] = j if d == 0 else first[cur, b]
            kept, cur = new, nxt
        code = first[cur, 0]
        for u in range(n_uav):
            out[e, u] = code % k_count
            code //= k_count
    return out
