"""Checkpoints: plain state_dicts, tensors and the resolved config as JSON; atomic writes.

No pickled classes (RLlib's checkpoints broke across versions that way): everything loads with
`torch.load(weights_only=True)`. Writes go to a temporary file in the same directory, are
fsynced and renamed over the target, so a crash never leaves a torn checkpoint.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import pickle
import re
import stat
import tempfile
import threading
import time
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from tagrl import __version__
from tagrl.config import Config, ConfigError, config_from_dict
from tagrl.errors import CheckpointError
from tagrl.log import LOG
from tagrl.records import read_record
from tagrl.rl.models import ActorCritic, build_model

FORMAT_VERSION = 2  # 2: partition-free collector state, trainer-level episode stats


def _to_torch(obj: Any) -> Any:
    """numpy arrays -> tensors, recursively (weights_only loading accepts tensors only)."""
    if isinstance(obj, np.ndarray):
        return torch.tensor(obj)  # a contiguous copy
    if isinstance(obj, dict):
        return {k: _to_torch(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_to_torch(v) for v in obj)
    return obj


def save_checkpoint(path: str | Path, config: Config, state: dict[str, Any]) -> str:
    """Atomically write `state` (state_dicts, counters, RNG states) and the config; returns
    the sha256 (hex) of the bytes written."""
    payload = {"format_version": FORMAT_VERSION, "tagrl_version": __version__,
               "config": json.dumps(config.to_dict()), **_to_torch(state)}
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    _write_atomic(Path(path), data)
    return hashlib.sha256(data).hexdigest()


def _write_atomic(path: Path, data: bytes) -> None:
    """Temp file in the same directory, fsync, rename over `path`, fsync the directory."""
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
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


def load_checkpoint(path: str | Path) -> tuple[Config, dict[str, Any]]:
    """(config, state) from a checkpoint written by `save_checkpoint`.

    Only torch's weights-only unpickler reads the file, so a checkpoint that holds other
    pickled objects (one that would run code when loaded) is refused, never executed."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    if not zipfile.is_zipfile(path):  # torch.save writes zip archives; a bare pickle is foreign
        raise CheckpointError(f"{path}: not a tagrl checkpoint (not a torch zip archive; "
                              "truncated, corrupt or written by another program)")
    try:
        with warnings.catch_warnings():  # torch warns about foreign pickle protocols
            warnings.simplefilter("ignore")
            payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        what = re.search(r"GLOBAL ([\w.]+)", str(exc))
        raise CheckpointError(
            f"{path}: refused: it holds pickled objects other than tensors"
            + (f" ({what.group(1)})" if what else "")
            + ", which could run code when loaded; tagrl loads checkpoints as weights only"
        ) from None
    except Exception as exc:  # torch raises several types for corrupt files
        first = str(exc).strip().splitlines()[0][:120] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable tagrl checkpoint (corrupt: {first})"
                              ) from None
    if not isinstance(payload, dict) or payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: not a tagrl checkpoint of format {FORMAT_VERSION}")
    try:
        config = config_from_dict(json.loads(payload.pop("config")))
    except (ConfigError, ValueError, TypeError) as exc:
        raise CheckpointError(f"{path}: stored config is invalid ({exc})") from None
    payload.pop("format_version")
    payload.pop("tagrl_version", None)
    return config, payload


def restore_model(config: Config, state: dict) -> ActorCritic:
    """The networks of a checkpoint's config with its weights; a mismatch is a clear error."""
    return load_weights(build_model(config, seed=0), state)


def load_weights(model: ActorCritic, state: dict) -> ActorCritic:
    """`model` with a checkpoint's weights; a mismatch is a clear error."""
    try:
        model.load_state_dict(state["model"])
    except (KeyError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[-1].strip()
        raise CheckpointError(f"checkpoint weights do not fit this tagrl's networks ({first})"
                              ) from None
    return model


LATEST = "checkpoint.pt"
HISTORY = "checkpoints"


@dataclass(frozen=True)
class Sidecar:
    """A checkpoint's `<id>.json`, as written; read back through `read_record` (types) and
    `check` (values), so that one bad file is skipped, never an error in every reader."""

    id: str  # "update-00000050"
    update: int
    env_steps: int
    size_bytes: int
    sha256: str  # hex digest of the .pt file's bytes
    config_json: str

    def check(self, stem: str) -> None:
        if self.id != stem:
            raise CheckpointError(f"its id {self.id[:40]!r} is not its file's name")
        if self.update < 0 or self.env_steps < 0 or self.size_bytes < 0:
            raise CheckpointError("a negative update, env-step count or size")
        if not _SHA256.fullmatch(self.sha256):
            raise CheckpointError("its sha256 is not 64 hexadecimal digits")


@dataclass(frozen=True)
class CheckpointInfo(Sidecar):
    """One stored checkpoint, as its sidecar describes it."""

    path: Path  # the .pt file


# a check of a loaded checkpoint (config, state): a CheckpointError for a state the run cannot
# take (`CheckpointStore.load_newest` passes it over)
Fits = Callable[[Config, dict[str, Any]], None]
ID = re.compile(r"update-[0-9]{1,18}")  # a checkpoint's id (its update, zero-padded)
_SHA256 = re.compile(r"[0-9a-f]{64}")
SIDECAR_MAX_BYTES = 1 << 20  # a sidecar is its config's JSON and a few numbers: a few KiB


def file_digest(f: Any) -> tuple[int, str]:
    """(length, sha256 hex) of an open binary file from where it stands, read in blocks."""
    digest, length = hashlib.sha256(), 0
    while block := f.read(4 << 20):
        digest.update(block)
        length += len(block)
    return length, digest.hexdigest()


def verify(info: CheckpointInfo) -> None:
    """The file's size and sha256 are those of its sidecar, or a CheckpointError."""
    try:
        with info.path.open("rb") as f:
            length, sha256 = file_digest(f)
    except OSError as exc:
        raise CheckpointError(f"{info.path}: unreadable ({exc.strerror})") from None
    if length != info.size_bytes:
        raise CheckpointError(f"{info.path}: {length} bytes, its sidecar says "
                              f"{info.size_bytes} (truncated?)")
    if sha256 != info.sha256:
        raise CheckpointError(f"{info.path}: sha256 differs from its sidecar's (corrupt)")


def _regular(path: Path) -> bool:
    """A regular file itself, not a symbolic link (to one or to anything else)."""
    try:
        return stat.S_ISREG(path.lstat().st_mode)
    except OSError:
        return False


class CheckpointStore:
    """A run's checkpoints: `checkpoints/<id>.pt`, each with a `<id>.json` sidecar (update,
    env-steps, size, sha256, config) written after the file is durable, the newest also at
    `checkpoint.pt` (a hard link, replaced atomically), the last `keep` kept.

    Readers (`tagrl serve`, the evaluation actor) list the sidecars; a sidecar is written only
    once its checkpoint is complete, so a listed checkpoint is never torn.
    """

    def __init__(self, run_dir: str | Path, keep: int = 5):
        self.run_dir = Path(run_dir)
        self.dir = self.run_dir / HISTORY
        self.keep = keep
        self.refused: dict[tuple[str, str], str] = {}  # (id, sha256) -> why
        self.bad_sidecars: dict[str, str] = {}  # file name -> why it was skipped
        self._listing: tuple[tuple[int, ...], list[CheckpointInfo]] | None = None
        self._lock = threading.Lock()

    def save(self, config: Config, state: dict[str, Any], update: int,
             env_steps: int) -> CheckpointInfo:
        self.dir.mkdir(parents=True, exist_ok=True)
        ident = f"update-{update:08d}"
        path = self.dir / f"{ident}.pt"
        sha256 = save_checkpoint(path, config, state)
        info = CheckpointInfo(ident, update, env_steps, path.stat().st_size, sha256,
                              json.dumps(config.to_dict()), path)
        sidecar = {k: v for k, v in dataclasses.asdict(info).items() if k != "path"}
        _write_atomic(self.dir / f"{ident}.json", json.dumps(sidecar).encode())
        self._point_latest(path)
        for old in self.list()[:-self.keep]:
            (self.dir / f"{old.id}.json").unlink(missing_ok=True)  # unlisted first
            old.path.unlink(missing_ok=True)
        return info

    def list(self) -> list[CheckpointInfo]:
        """Complete checkpoints, oldest first. The listing is read again only when the
        folder changed (a sidecar written, renamed or removed changes its mtime), so a
        server polling a run of thousands of checkpoints does not reread them all."""
        try:
            st = self.dir.stat()
        except OSError:
            return []
        key = (st.st_ino, st.st_mtime_ns, st.st_nlink, st.st_size)
        with self._lock:
            if self._listing is not None and self._listing[0] == key:
                return list(self._listing[1])
        out = []
        for sidecar in sorted(self.dir.glob("update-*.json")):
            info = self._read(sidecar)
            if info is not None:
                out.append(info)
        out.sort(key=lambda i: i.update)
        # a change within the same tick of the folder's clock would not move its mtime:
        # only a listing taken after that tick is kept
        if time.time_ns() - st.st_mtime_ns > 50_000_000:
            with self._lock:
                self._listing = (key, out)
        return list(out)

    def get(self, ident: str) -> CheckpointInfo | None:
        """The checkpoint `ident`, or None (unknown, or not a checkpoint id)."""
        if not ID.fullmatch(ident):
            return None
        return self._read(self.dir / f"{ident}.json")

    def latest(self) -> CheckpointInfo | None:
        """The newest checkpoint that has not been refused (`refuse`)."""
        found = [i for i in self.list() if (i.id, i.sha256) not in self.refused]
        return found[-1] if found else None

    def refuse(self, info: CheckpointInfo, why: str, say: Callable[[str], None]) -> None:
        """A reader found `info` bad (corrupt, or code in it): `latest()` passes over it from
        now on, so a bad newest checkpoint does not hide the good ones; said once."""
        if (info.id, info.sha256) not in self.refused:
            self.refused[info.id, info.sha256] = why
            say(f"checkpoint {info.id} refused ({why}); using the previous ones")

    def describe(self, path: str | Path) -> CheckpointInfo | None:
        """The history entry of a checkpoint file: itself (checkpoints/<id>.pt), or the one
        that `checkpoint.pt` is a hard link of; None for a file without a sidecar."""
        path = Path(path)
        if path.parent.resolve() == self.dir.resolve():
            return self._read(path.with_suffix(".json"))
        for info in reversed(self.list()):
            with contextlib.suppress(OSError):
                if os.path.samefile(info.path, path):
                    return info
        return None

    def discard_partial(self) -> None:
        """Remove the temp files of writes that a crash interrupted (the trainer, the only
        writer, calls this before it writes again)."""
        for tmp in [*self.dir.glob("*.tmp"), *self.run_dir.glob(f"{LATEST}.*.tmp")]:
            tmp.unlink(missing_ok=True)

    def exists(self) -> bool:
        """Whether the run has any checkpoint file (complete or not)."""
        return (self.run_dir / LATEST).is_file() or any(self.dir.glob("update-*.pt"))

    def load_newest(self, say: Callable[[str], None], fits: Fits | None = None
                    ) -> tuple[Config, dict[str, Any]]:
        """The newest checkpoint whose bytes match its sidecar (size, sha256), that loads and
        that `fits` accepts (it raises a CheckpointError for a state the run cannot take, a
        bad optimiser shape say); a newer one that is torn, corrupt, without a sidecar (its
        save never finished) or unfit is passed over with one line through `say`. A run from
        before the history (only `checkpoint.pt`) loads that file."""
        files = sorted(self.dir.glob("update-*.pt"), reverse=True)  # ids sort by update
        if not files:
            loaded = load_checkpoint(self.run_dir / LATEST)
            if fits is not None:
                fits(*loaded)
            return loaded
        problems, bad = [], []
        for path in files:
            try:
                info = self._read(path.with_suffix(".json"))
                if info is None:
                    why = self.bad_sidecars.get(f"{path.stem}.json")
                    raise CheckpointError(f"its sidecar is bad: {why}" if why else
                                          "it has no sidecar: its save did not finish")
                verify(info)
                loaded = load_checkpoint(path)
                if fits is not None:
                    fits(*loaded)
            except CheckpointError as exc:
                problems.append(f"{path.stem} ({str(exc).removeprefix(f'{path}: ')})")
                bad.append(path)
                continue
            if problems:
                say(f"checkpoint {'; '.join(problems)}: skipped, using {path.stem}")
                self._reject(bad, path)
            return loaded
        raise CheckpointError(f"{self.dir}: no usable checkpoint: {'; '.join(problems)}")

    def _reject(self, bad: list[Path], good: Path) -> None:
        """Move refused checkpoints (and sidecars) to checkpoints/rejected/, out of every
        reader's way and of the update numbers the resumed run writes again, and point
        checkpoint.pt back at the good one."""
        rejected = self.dir / "rejected"
        rejected.mkdir(exist_ok=True)
        for path in bad:
            for f in (path, path.with_suffix(".json")):
                if f.exists() or f.is_symlink():
                    os.replace(f, rejected / f.name)
        self._point_latest(good)

    def _point_latest(self, path: Path) -> None:
        """Make checkpoint.pt a hard link of `path`, atomically (a temp link renamed over it)."""
        link = self.run_dir / f".{LATEST}.link"
        link.unlink(missing_ok=True)
        os.link(path, link)
        os.replace(link, self.run_dir / LATEST)

    def _read(self, sidecar: Path) -> CheckpointInfo | None:
        """The sidecar's checkpoint: both regular files of this folder (no link that could
        point elsewhere: /etc/passwd would otherwise be listed and streamed), the sidecar of
        the right size, types and values (`Sidecar`); a bad one is skipped and said once."""
        pt = sidecar.with_suffix(".pt")
        if not (_regular(sidecar) and _regular(pt)):
            return None
        try:
            with sidecar.open("rb") as f:
                text = f.read(SIDECAR_MAX_BYTES + 1)
        except OSError:
            return None  # gone meanwhile
        try:
            if len(text) > SIDECAR_MAX_BYTES:
                raise CheckpointError(f"over {SIDECAR_MAX_BYTES >> 20} MiB")
            try:
                meta = json.loads(text)
            except (ValueError, RecursionError):
                raise CheckpointError("not JSON (or nested too deep)") from None
            info = read_record(Sidecar, meta, "its sidecar", CheckpointError)
            info.check(sidecar.stem)
        except CheckpointError as exc:
            if self.bad_sidecars.get(sidecar.name) != str(exc):
                self.bad_sidecars[sidecar.name] = str(exc)
                LOG.warning(f"checkpoint sidecar {sidecar} skipped: {exc}")
            return None
        return CheckpointInfo(**dataclasses.asdict(info), path=pt)


def load_verified(path: str | Path) -> tuple[Config, dict[str, Any]]:
    """`load_checkpoint`, after checking the file against its sidecar where it has one
    (`checkpoints/<id>.pt`, or a run's `checkpoint.pt`): every reader of a run's checkpoint
    -- `tagrl eval`, reproduce, resume, the server -- verifies it the same way."""
    path = Path(path)
    root = path.parent.parent if path.parent.name == HISTORY else path.parent
    store = CheckpointStore(root)
    info = store.describe(path) if path.is_file() else None
    if info is not None:
        verify(info)
    elif path.name == LATEST and path.is_file() and (listed := store.list()):
        # a copy of the run (its hard link lost): checkpoint.pt must be one of the listed
        with path.open("rb") as f:
            digest = file_digest(f)[1]
        if all(i.sha256 != digest for i in listed):
            raise CheckpointError(f"{path}: sha256 differs from every sidecar's in "
                                  f"{store.dir} (corrupt)")
    return load_checkpoint(path)
