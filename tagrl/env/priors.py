"""The belief a world starts from when it is given rather than drawn: a map (the diffusion
world) or an ensemble of particle trajectories (the particle world), read from a file or
handed over in memory (a mission received over gRPC), checked once.

    load_map_file(path, h, w) -> float32[H, W], summing to 1 (its shape read before its data)
    checked_map(data, where, h, w) -> the same, of an array in memory
    load_ensemble(path) -> Ensemble (its sizes read from the .npz headers first)
    checked_ensemble(positions, weights, where) -> the same, of arrays in memory

Every failure is a ConfigError of one line: where (the file or the request's field), the
array, the rule.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tagrl.config import ConfigError

ENSEMBLE_MAX_BYTES = 2 << 30  # an ensemble file's positions: beyond this it is refused


@dataclass(frozen=True)
class Ensemble:
    """K particle trajectories shared by every env of the particle world."""

    positions: np.ndarray  # [K, T, 2] float32: x, y in cells, one world step apart
    weights: np.ndarray  # [K] float64, summing to 1

    @property
    def datum(self) -> tuple[float, float]:
        """The weighted mean position at the start (x, y in cells)."""
        x, y = (self.weights @ self.positions[:, 0].astype(np.float64)).tolist()
        return x, y


def load_map_file(path: str, height: int, width: int) -> np.ndarray:
    """float32[H, W] summing to 1 from an .npy map of `height` x `width` non-negative numbers,
    or a ConfigError naming the file and the rule (the shape is read before the data)."""
    where = f"env.initial_map_file: {path}"
    try:
        data = np.load(Path(path), mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as exc:
        raise ConfigError(f"{where}: not a readable .npy ({exc})") from None
    return checked_map(data, where, height, width)


def checked_map(data: object, where: str, height: int, width: int) -> np.ndarray:
    """float32[H, W] summing to 1 from `data`, an array of `height` x `width` non-negative real
    numbers (a memory map is read only once its shape passed), or a ConfigError."""
    if not isinstance(data, np.ndarray) or data.shape != (height, width):
        shape = list(getattr(data, "shape", ()))
        raise ConfigError(f"{where}: must be [height, width] = [{height}, {width}], got {shape}")
    if not np.issubdtype(data.dtype, np.number) or np.issubdtype(data.dtype, np.complexfloating):
        raise ConfigError(f"{where}: must hold real numbers, got {data.dtype}")
    tpm = np.array(data, np.float64)
    if not np.isfinite(tpm).all() or tpm.min() < 0 or tpm.sum() <= 0:
        raise ConfigError(f"{where}: must be finite, >= 0 and not all 0")
    return (tpm / tpm.sum()).astype(np.float32)


def load_ensemble(path: str) -> Ensemble:
    """The ensemble of an .npz file (`positions` [K, T, 2], optional `weights` [K]), or a
    ConfigError naming what is wrong (one line: the file, the array, the rule)."""
    where = f"env.ensemble_file: {path}"
    shape, dtype = ensemble_header(path)
    if math.prod(shape) * dtype.itemsize > ENSEMBLE_MAX_BYTES:
        raise ConfigError(f"{where}: positions {list(shape)} of {dtype} are over "
                          f"{ENSEMBLE_MAX_BYTES >> 30} GiB")
    try:
        with np.load(Path(path), allow_pickle=False) as data:
            positions = np.asarray(data["positions"])
            weights = np.asarray(data["weights"]) if "weights" in data.files else None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{where}: not a readable .npz ({exc})") from None
    return checked_ensemble(positions, weights, where)


def checked_ensemble(positions: np.ndarray, weights: np.ndarray | None, where: str
                     ) -> Ensemble:
    """The ensemble of positions [K, T, 2] (finite numbers) and weights [K] (finite, >= 0, not
    all 0; None: equal), normalised, or a ConfigError."""
    if positions.ndim != 3 or positions.shape[2] != 2 or min(positions.shape[:2]) < 1:
        raise ConfigError(f"{where}: positions must be [K, T, 2] (x, y in cells), got "
                          f"{list(positions.shape)}")
    if not np.issubdtype(positions.dtype, np.number) or not np.isfinite(positions).all():
        raise ConfigError(f"{where}: positions must be finite numbers")
    k = positions.shape[0]
    if weights is None:
        weights = np.full(k, 1.0 / k)
    else:
        if weights.shape != (k,) or not np.issubdtype(weights.dtype, np.number):
            raise ConfigError(f"{where}: weights must be [K] = [{k}] numbers, got "
                              f"{weights.dtype}{list(weights.shape)}")
        if not np.isfinite(weights).all() or weights.min() < 0 or weights.sum() <= 0:
            raise ConfigError(f"{where}: weights must be finite, >= 0 and not all 0")
        weights = weights.astype(np.float64) / weights.sum()
    return Ensemble(np.ascontiguousarray(positions, np.float32), weights)


def ensemble_header(path: str) -> tuple[tuple[int, ...], np.dtype]:
    """(shape, dtype) of an ensemble file's `positions`, read from its .npy header alone (so
    a file too large for memory is refused before it is loaded), or a ConfigError."""
    where = f"env.ensemble_file: {path}"
    try:
        with zipfile.ZipFile(path) as z, z.open("positions.npy") as f:
            version = np.lib.format.read_magic(f)
            if version == (1, 0):
                shape, _, dtype = np.lib.format.read_array_header_1_0(f)
            else:
                shape, _, dtype = np.lib.format.read_array_header_2_0(f)
    except KeyError:
        raise ConfigError(f"{where}: no `positions` array") from None
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise ConfigError(f"{where}: not a readable .npz ({exc})") from None
    return tuple(shape), np.dtype(dtype)
