"""Checkpoints: plain state_dicts, tensors and the resolved config as JSON; atomic writes.

No pickled classes (RLlib's checkpoints broke across versions that way): everything loads with
`torch.load(weights_only=True)`. Writes go to a temporary file in the same directory, are
fsynced and renamed over the target, so a crash never leaves a torn checkpoint.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tagrl import __version__
from tagrl.config import Config, ConfigError, config_from_dict
from tagrl.rl.models import ActorCritic, build_model

FORMAT_VERSION = 2  # 2: partition-free collector state, trainer-level episode stats


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable or of another format."""


def _to_torch(obj: Any) -> Any:
    """numpy arrays -> tensors, recursively (weights_only loading accepts tensors only)."""
    if isinstance(obj, np.ndarray):
        return torch.tensor(obj)  # a contiguous copy
    if isinstance(obj, dict):
        return {k: _to_torch(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_to_torch(v) for v in obj)
    return obj


def save_checkpoint(path: str | Path, config: Config, state: dict[str, Any]) -> Path:
    """Atomically write `state` (state_dicts, counters, RNG states) and the config."""
    path = Path(path)
    payload = {"format_version": FORMAT_VERSION, "tagrl_version": __version__,
               "config": json.dumps(config.to_dict()), **_to_torch(state)}
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def load_checkpoint(path: str | Path) -> tuple[Config, dict[str, Any]]:
    """(config, state) from a checkpoint written by `save_checkpoint`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt or foreign files
        raise CheckpointError(f"{path}: not a readable tagrl checkpoint ({exc})") from None
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: not a tagrl checkpoint of format {FORMAT_VERSION}")
    try:
        config = config_from_dict(json.loads(payload.pop("config")))
    except ConfigError as exc:
        raise CheckpointError(f"{path}: stored config is invalid ({exc})") from None
    payload.pop("format_version")
    payload.pop("tagrl_version", None)
    return config, payload


def restore_model(config: Config, state: dict) -> ActorCritic:
    """The networks of a checkpoint's config with its weights; a mismatch is a clear error."""
    model = build_model(config, seed=0)
    try:
        model.load_state_dict(state["model"])
    except (KeyError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[-1].strip()
        raise CheckpointError(f"checkpoint weights do not fit this tagrl's networks ({first})"
                              ) from None
    return model
