"""Calling an actor with a deadline: the one rule for rollout actors and learners alike.

    get_within(ref, timeout_s, what) -> the result, or `ActorLost` saying why

An actor that died (`RayActorError`: killed, out of memory, its node gone) or returned nothing
within the deadline is lost; what follows is the caller's decision (the collector replaces a
rollout actor, the learner group ends the run). An error raised inside the actor is a bug, not
a fault, and comes through as Ray's `RayTaskError`.
"""

from __future__ import annotations

from typing import Any

import ray

from tagrl.errors import first_line


class ActorLost(Exception):
    """An actor died or did not answer in time; the message says which, during what."""


def get_within(ref: ray.ObjectRef, timeout_s: float, what: str) -> Any:
    """`ray.get(ref)` within `timeout_s`, or `ActorLost`."""
    try:
        return ray.get(ref, timeout=timeout_s)
    except ray.exceptions.GetTimeoutError:
        raise ActorLost(f"returned nothing for {timeout_s:g} s during {what} "
                        "(ray.fragment_timeout_s)") from None
    except ray.exceptions.RayActorError as exc:
        raise ActorLost(f"died during {what} ({first_line(exc)})") from None
