"""Maps with mass on edges and corners, rewritten sidecars and a checkpoint that would run code."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import torch

from tagrl.rl.checkpoint import CheckpointStore


def random_maps(h: int, w: int, e: int = 3, seed: int = 0) -> np.ndarray:
    """E maps: random values plus extra mass in the four corners and on every edge."""
    rng = np.random.default_rng(seed)
    tpm = rng.random((e, h, w)).astype(np.float32) * 0.1
    tpm[:, 0, 0] = tpm[:, -1, -1] = tpm[:, 0, -1] = tpm[:, -1, 0] = 0.9
    tpm[:, 0, :] += 0.05
    tpm[:, :, -1] += 0.05
    return np.clip(tpm, 0.0, 1.0)


def rewrite_sidecar(path: Path) -> None:
    """Make `path`'s sidecar describe the file as it is now (an attacker who can write the
    directory can do this too)."""
    sidecar = path.with_suffix(".json")
    meta = json.loads(sidecar.read_text())
    data = path.read_bytes()
    meta.update(size_bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
    sidecar.write_text(json.dumps(meta))


class RunsCode:
    """Unpickling this runs a shell command (what an attacker's checkpoint would do)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def plant_malicious(run: Path, marker: Path, update: int = 9) -> Path:
    """A torch.save file that would run code, as the run's newest checkpoint with a sidecar
    whose size and hash match it, and as checkpoint.pt."""
    good = CheckpointStore(run).latest()
    evil = run / "checkpoints" / f"update-{update:08d}.pt"
    torch.save({"format_version": 2, "config": good.config_json, "model": RunsCode(marker)},
               evil)
    sidecar = json.loads(good.path.with_suffix(".json").read_text())
    evil.with_suffix(".json").write_text(json.dumps({**sidecar, "id": evil.stem,
                                                     "update": update}))
    rewrite_sidecar(evil)
    (run / "checkpoint.pt").unlink()
    os.link(evil, run / "checkpoint.pt")
    return evil
