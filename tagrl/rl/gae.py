"""Generalised advantage estimation over a fragment, with termination and truncation apart.

For a fragment of T steps (arrays `[T, E, ...]`, time-major):

    delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t
    A_t     = delta_t + gamma * lam * (1 - done_t) * A_{t+1},   done = terminated | truncated,

with A_T = 0 after the fragment's last step. `next_values[t]` is V(s_{t+1}) of the true next
state (before any auto-reset), so a step that ends by truncation -- every fragment's last step,
in TAGRL -- bootstraps from the critic, while a terminated one does not: the paper's Eq. 22 for
running episodes and Eq. 23, Adv(T) = r(T) - V(T), at termination. Cutting the recursion at
every done keeps episodes that end and restart inside a fragment apart. Returns are
A_t + values_t (the lambda-return), the critic's target.
"""

from __future__ import annotations

import numpy as np


def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """All inputs `[T, E, ...]` of one shape -> (advantages, returns), float32 of that shape."""
    shape = rewards.shape
    for name, a in [("values", values), ("next_values", next_values),
                    ("terminated", terminated), ("truncated", truncated)]:
        if a.shape != shape:
            raise ValueError(f"compute_gae: {name} has shape {a.shape}, rewards {shape}")
    not_term = 1.0 - terminated.astype(np.float32)
    not_done = 1.0 - (terminated | truncated).astype(np.float32)
    deltas = rewards + gamma * not_term * next_values - values
    advantages = np.zeros(shape, np.float32)
    running = np.zeros(shape[1:], np.float32)
    for t in range(shape[0] - 1, -1, -1):
        running = deltas[t] + gamma * lam * not_done[t] * running
        advantages[t] = running
    return advantages, (advantages + values).astype(np.float32)
