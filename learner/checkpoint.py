"""Atomic, checksummed learner checkpoints.

A checkpoint is ``<dir>/ckpt-<step:010d>.pt`` (``torch.save`` of the trainer's plain state
dict) plus a sidecar ``<file>.sha256`` holding the file's SHA-256 hex digest.  Both are
written to a temporary file, fsynced and moved into place with ``os.replace``; the
checkpoint first, the sidecar last, so a checkpoint without a valid sidecar is
incomplete.  Loading verifies the digest on the bytes it then parses, and parses with
``torch.load(weights_only=True)``: only tensors and plain containers/scalars are
accepted, a file carrying any other pickled object is refused.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from sag.integrity import IntegrityError, verified_bytes

log = logging.getLogger(__name__)
_NAME = re.compile(r"^ckpt-(\d{10})\.pt$")
REQUIRED_KEYS = ("model", "optimizer", "stage", "step")


class CheckpointError(Exception):
    """A checkpoint file that cannot be used; the message says why."""


@dataclass(frozen=True)
class Skipped:
    """A checkpoint :func:`load_latest` passed over.

    Attributes:
        path: the file.
        reason: why it was not used.
    """

    path: Path
    reason: str


def checkpoint_path(directory: str | os.PathLike[str], step: int) -> Path:
    """The file name of the checkpoint of ``step`` in ``directory``."""
    return Path(directory) / f"ckpt-{int(step):010d}.pt"


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save(path: str | os.PathLike[str], trainer_state: dict[str, Any]) -> Path:
    """Write ``trainer_state`` to ``path`` atomically with its SHA-256 sidecar."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(trainer_state, buf)
    data = buf.getvalue()
    _write_atomic(path, data)
    _write_atomic(Path(f"{path}.sha256"), hashlib.sha256(data).hexdigest().encode() + b"\n")
    return path


def save_step(directory: str | os.PathLike[str], trainer_state: dict[str, Any], keep_last: int = 3) -> Path:
    """Save as ``ckpt-<step>.pt`` in ``directory`` and keep only the ``keep_last`` newest."""
    if keep_last < 1:
        raise ValueError(f"keep_last must be >= 1, got {keep_last}")
    path = save(checkpoint_path(directory, int(trainer_state["step"])), trainer_state)
    for old in list_checkpoints(directory)[keep_last:]:
        old.unlink(missing_ok=True)
        Path(f"{old}.sha256").unlink(missing_ok=True)
    return path


def list_checkpoints(directory: str | os.PathLike[str]) -> list[Path]:
    """Checkpoint files in ``directory``, newest step first."""
    d = Path(directory)
    if not d.is_dir():
        return []
    found = [p for p in d.iterdir() if _NAME.match(p.name)]
    return sorted(found, key=lambda p: int(_NAME.match(p.name).group(1)), reverse=True)


def _summary(error: Exception) -> str:
    """The informative line of torch's (long, ANSI-coloured) load error."""
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", ln).strip() for ln in str(error).splitlines()]
    lines = [ln for ln in lines if ln] or [""]
    special = [ln for ln in lines if "Unsupported global" in ln or "Unsupported operand" in ln]
    return (special or lines)[0][:200]


def load(path: str | os.PathLike[str], map_location: str = "cpu") -> dict[str, Any]:
    """Verify and load one checkpoint; raise :class:`CheckpointError` saying why not."""
    try:
        data = verified_bytes(path)
    except IntegrityError as e:
        raise CheckpointError(str(e)) from None
    try:
        state = torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises UnpicklingError, RuntimeError, EOFError, ...
        raise CheckpointError(f"torch.load(weights_only=True) refused it: " f"{type(e).__name__}: {_summary(e)}") from e
    if not isinstance(state, dict):
        raise CheckpointError(f"not a state dict but a {type(state).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise CheckpointError(f"state dict lacks keys {missing}")
    return state


def find_latest(
    directory: str | os.PathLike[str], map_location: str = "cpu"
) -> tuple[dict[str, Any] | None, Path | None, list[Skipped]]:
    """The newest usable checkpoint as ``(state, path, skipped)``; ``(None, None, skipped)``
    when there is none.  Unusable files are logged and listed in ``skipped`` with why."""
    skipped: list[Skipped] = []
    for path in list_checkpoints(directory):
        try:
            return load(path, map_location), path, skipped
        except (CheckpointError, OSError) as e:
            log.warning("skipping checkpoint %s: %s", path, e)
            skipped.append(Skipped(path, str(e)))
    return None, None, skipped


def load_latest(
    directory: str | os.PathLike[str], map_location: str = "cpu"
) -> tuple[dict[str, Any] | None, Path | None]:
    """``(state, path)`` of the newest usable checkpoint, ``(None, None)`` if none
    (see :func:`find_latest` for the skipped files and reasons)."""
    state, path, _ = find_latest(directory, map_location)
    return state, path
