"""Joining Ray: the one rule for `tagrl train --backend ray` and `tagrl reproduce --ray`."""

from __future__ import annotations

import os

# Ray waits 30 s for a new head's GCS to publish its port, then kills it and fails; on a
# loaded 2-core machine the GCS has missed that (CI, Dec 2026). Ray's own knob; a user's
# setting wins.
GCS_PORT_WAIT = ("RAY_gcs_server_port_wait_time_s", "120")


def connect_ray(metrics_port: int = 0) -> bool:
    """Join the cluster of RAY_ADDRESS (set for a submitted job), or one that `ray start` runs
    on this machine, or else start a local instance (its metrics agent on `metrics_port` if
    given); True if this call started one (and so the run shuts it down). Token
    authentication stays as Ray sets it (on for instances that `ray.init()` starts; on for
    `ray start` with RAY_AUTH_MODE=token or a token in ~/.ray/auth_token)."""
    import ray

    if ray.is_initialized():
        return False
    if not os.environ.get("RAY_ADDRESS"):
        try:
            ray.init(address="auto", logging_level="WARNING")
            return False
        except ConnectionError:  # no cluster here: start one
            os.environ.setdefault(*GCS_PORT_WAIT)
            ray.init(logging_level="WARNING", _metrics_export_port=metrics_port or None)
            return True
    ray.init(logging_level="WARNING")
    return False
