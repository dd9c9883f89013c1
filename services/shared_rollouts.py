"""The learner's rollout buffers in shared memory, written in place by the actors beside it.

A fragment from an actor on another node crosses the object store: the actor serialises it
into its node's store, the learner reads it and copies it into its own [T, E, ...] buffer. An
actor on the learner's node needs neither step: the learner keeps its buffers as files under
/dev/shm, the actor maps them and its `RolloutWorker` writes its envs' slice of each step
straight into them (Sample Factory's shared buffers), returning only what ended and what it
cost. One buffer per fragment in flight: one in sync mode, two in overlap mode (the actors
fill one while the learner trains on the other).

The files are named after the learner's process (`tagrl-rollout-<pid>-<id>-<slot>`) and
removed when the collector closes; files of a learner that died without closing are removed by
the next learner started on the node.
"""

from __future__ import annotations

import os
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tagrl.config import Config
from tagrl.rl.buffer import Rollout, packed_bytes
from tagrl.rl.models import config_map_layout

SHM = Path("/dev/shm")
PREFIX = "tagrl-rollout-"


@dataclass(frozen=True)
class SharedSpec:
    """What an actor needs to map the buffers: the node they are on, one file per slot and
    the shape of the whole rollout (all E envs)."""

    node_id: str
    paths: tuple[str, ...]
    num_envs: int
    steps: int


def _layout_args(config: Config, spec: SharedSpec) -> tuple:
    return (config.env, spec.num_envs, spec.steps, config_map_layout(config),
            config.train.tpm_dtype)


def map_rollouts(config: Config, spec: SharedSpec, mode: str = "r+") -> list[Rollout]:
    """The slots' rollouts over all E envs, as views of the mapped files."""
    size = packed_bytes(*_layout_args(config, spec))
    return [Rollout.over(np.memmap(path, np.uint8, mode, shape=(size,)),
                         *_layout_args(config, spec)) for path in spec.paths]


class SharedRollouts:
    """`slots` rollouts of E envs x T steps in files under /dev/shm, created by the learner."""

    def __init__(self, config: Config, spec: SharedSpec):
        self.spec = spec
        self.rollouts = map_rollouts(config, spec, mode="w+")

    @classmethod
    def create(cls, config: Config, node_id: str, num_envs: int, steps: int,
               slots: int) -> SharedRollouts | None:
        """The buffers, or None if /dev/shm is missing or has less than twice their size
        free (it also holds Ray's object store)."""
        tag = f"{PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}"
        spec = SharedSpec(node_id, tuple(str(SHM / f"{tag}-{slot}") for slot in range(slots)),
                          num_envs, steps)
        size = packed_bytes(*_layout_args(config, spec))
        if not SHM.is_dir() or shutil.disk_usage(SHM).free < 2 * slots * size:
            return None
        _remove_stale()
        return cls(config, spec)

    def close(self) -> None:
        self.rollouts = []
        for path in self.spec.paths:
            Path(path).unlink(missing_ok=True)


def _remove_stale() -> None:
    """Remove buffers whose learner process is gone."""
    for path in SHM.glob(f"{PREFIX}*"):
        try:
            pid = int(path.name[len(PREFIX):].split("-")[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            path.unlink(missing_ok=True)
        except (ValueError, PermissionError, OSError):
            continue  # not ours to judge: another user's, or a name we did not make
