"""The learner's shared-memory buffers: created in /dev/shm, mapped by another process with
writes visible to the learner, removed on close; files of dead learners are swept."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from services.shared_rollouts import PREFIX, SHM, SharedRollouts, _remove_stale
from tests.support.configs import tiny
from tests.support.configs import REPO

pytestmark = pytest.mark.skipif(not SHM.is_dir(), reason="no /dev/shm")


def test_another_process_writes_into_the_learners_buffers(tmp_path):
    from tagrl.config import load_config

    cfg = load_config("configs/smoke.yaml", tiny())
    shared = SharedRollouts.create(cfg, "node", num_envs=8, steps=5, slots=2)
    assert shared is not None
    try:
        child = ("import sys\nfrom tagrl.config import load_config\n"
                 "from services.shared_rollouts import SharedSpec, map_rollouts\n"
                 "from tests.support.configs import tiny\n"
                 "cfg = load_config('configs/smoke.yaml', tiny())\n"
                 f"spec = SharedSpec('node', {shared.spec.paths!r}, 8, 5)\n"
                 "part = map_rollouts(cfg, spec)[1].envs(2, 6)\n"
                 "part.rewards[:] = 3.0\npart.actions[4] = 2\n")
        subprocess.run([sys.executable, "-c", child], check=True, cwd=REPO)
        ro = shared.rollouts[1]
        assert (ro.rewards[:, 2:6] == 3.0).all() and ro.rewards.sum() == 3.0 * 5 * 4
        assert (ro.actions[4, 2:6] == 2).all() and ro.actions[:4].sum() == 0
        assert shared.rollouts[0].rewards.sum() == 0.0  # the other slot untouched
    finally:
        shared.close()
    assert not any(Path(p).exists() for p in shared.spec.paths)


def test_buffers_of_a_learner_that_died_are_removed():
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    dead = SHM / f"{PREFIX}{gone.pid}-test-0"
    alive = SHM / f"{PREFIX}{os.getpid()}-test-0"
    for path in (dead, alive):
        np.zeros(8, np.uint8).tofile(path)
    try:
        _remove_stale()
        assert not dead.exists() and alive.exists()
    finally:
        dead.unlink(missing_ok=True)
        alive.unlink(missing_ok=True)
