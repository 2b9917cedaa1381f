"""Checkpoints of replay tables: one self-checking file per checkpoint, no pickle.

File layout (big-endian)::

    magic   8 bytes   b"SAGRPLY1"
    version uint32    FORMAT_VERSION
    length  uint64    number of body bytes
    sha256  32 bytes  of the body
    body    zstd(msgpack({"created_unix": float, "tables": {name: Table.state()}}))

numpy arrays travel as msgpack ext type 1 (``[dtype, shape, raw bytes]``); item data
stays ``bytes``. Writes are atomic: a temporary file in the same folder, fsync, then
``os.replace`` and an fsync of the folder, so a crash leaves either the old set of
checkpoints or the new one. :func:`load_latest` walks the checkpoints newest first and
skips (with the reason) any that is truncated, bit-flipped or otherwise unreadable.
"""

from __future__ import annotations

import hashlib
import os
import re
import struct
import time
from dataclasses import fields
from pathlib import Path
from typing import Any, Mapping

import msgpack
import numpy as np
import zstandard

from sag.sections.replay import ReplayConfig, TableConfig
from replay.table import Table

MAGIC = b"SAGRPLY1"
FORMAT_VERSION = 1
_HEADER = struct.Struct(">8sIQ32s")
_NDARRAY_EXT = 1
_NAME = re.compile(r"^replay-(\d{8,})\.ckpt$")


class CheckpointError(Exception):
    """A checkpoint file cannot be used; the message says why."""


def _encode(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError("object arrays cannot be checkpointed")
        arr = np.ascontiguousarray(obj)
        return msgpack.ExtType(
            _NDARRAY_EXT, msgpack.packb([arr.dtype.str, list(arr.shape), arr.tobytes()], use_bin_type=True)
        )
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot checkpoint a {type(obj).__name__}")


def _decode_ext(code: int, payload: bytes) -> Any:
    if code != _NDARRAY_EXT:
        raise CheckpointError(f"unknown msgpack ext type {code}")
    dtype, shape, raw = msgpack.unpackb(payload, raw=False)
    return np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape).copy()


def encode_checkpoint(tables: Mapping[str, Table]) -> bytes:
    """The bytes of a checkpoint of ``tables`` (header + body)."""
    states = {name: table.state() for name, table in tables.items()}
    packed = msgpack.packb({"created_unix": time.time(), "tables": states}, default=_encode, use_bin_type=True)
    body = zstandard.ZstdCompressor(level=3).compress(packed)
    header = _HEADER.pack(MAGIC, FORMAT_VERSION, len(body), hashlib.sha256(body).digest())
    return header + body


def decode_checkpoint(blob: bytes) -> dict[str, Any]:
    """Verify and decode checkpoint bytes; CheckpointError says what is wrong."""
    if len(blob) < _HEADER.size:
        raise CheckpointError(f"truncated header: {len(blob)} of {_HEADER.size} bytes")
    magic, version, length, digest = _HEADER.unpack_from(blob)
    if magic != MAGIC:
        raise CheckpointError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"unsupported version {version} (expected {FORMAT_VERSION})")
    body = blob[_HEADER.size :]
    if len(body) != length:
        raise CheckpointError(f"truncated body: {len(body)} of {length} bytes")
    if hashlib.sha256(body).digest() != digest:
        raise CheckpointError("sha256 mismatch: the body is corrupt")
    try:
        packed = zstandard.ZstdDecompressor().decompress(body)
        doc = msgpack.unpackb(packed, raw=False, ext_hook=_decode_ext, strict_map_key=False)
    except (zstandard.ZstdError, ValueError, TypeError, MemoryError, msgpack.UnpackException) as exc:
        raise CheckpointError(f"undecodable body: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("tables"), dict):
        raise CheckpointError("body holds no 'tables' mapping")
    return doc


def save_checkpoint(path: str | os.PathLike, tables: Mapping[str, Table]) -> Path:
    """Write a checkpoint of ``tables`` to ``path`` atomically; return the path.

    Each table is snapshotted under its own lock (inserts and samples of that table wait
    only for the copy, not for the compression or the disk).
    """
    path = Path(path)
    blob = encode_checkpoint(tables)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(blob)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return path


def list_checkpoints(directory: str | os.PathLike) -> list[Path]:
    """The checkpoint files of ``directory``, newest (highest sequence) first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in directory.iterdir() if (m := _NAME.match(p.name)) and p.is_file()]
    return [p for _, p in sorted(found, reverse=True)]


def write_checkpoint(directory: str | os.PathLike, tables: Mapping[str, Table], keep: int = 3) -> Path:
    """Save the next numbered checkpoint in ``directory`` and keep only the newest ``keep``."""
    if keep < 1:
        raise ValueError(f"keep must be >= 1, got {keep}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    existing = list_checkpoints(directory)
    seq = int(_NAME.match(existing[0].name).group(1)) + 1 if existing else 1
    path = save_checkpoint(directory / f"replay-{seq:08d}.ckpt", tables)
    for old in list_checkpoints(directory)[keep:]:
        old.unlink(missing_ok=True)
    return path


def _table_configs(cfg: ReplayConfig | Mapping[str, TableConfig] | None) -> dict[str, TableConfig]:
    if cfg is None:
        return {}
    if isinstance(cfg, ReplayConfig):
        return {t.name: t for t in cfg.tables}
    return dict(cfg)


def _config_from_state(state: Mapping[str, Any]) -> TableConfig:
    known = {f.name for f in fields(TableConfig)}
    return TableConfig(**{k: v for k, v in state["config"].items() if k in known})


def read_tables(
    path: str | os.PathLike, cfg: ReplayConfig | Mapping[str, TableConfig] | None = None
) -> dict[str, Table]:
    """Load every table of one checkpoint file (CheckpointError when unusable).

    A table named in ``cfg`` is rebuilt with that config (the running service's);
    any other with the config saved in the checkpoint.
    """
    try:
        blob = Path(path).read_bytes()
    except OSError as exc:
        raise CheckpointError(f"unreadable: {exc}") from exc
    doc = decode_checkpoint(blob)
    configs = _table_configs(cfg)
    tables = {}
    for name, state in doc["tables"].items():
        try:
            tcfg = configs.get(name) or _config_from_state(state)
            tables[name] = Table.from_state(tcfg, state)
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"table {name!r}: bad state: {exc!r}") from exc
    return tables


def load_latest(
    directory: str | os.PathLike, cfg: ReplayConfig | Mapping[str, TableConfig] | None = None
) -> tuple[dict[str, Table], Path | None, list[tuple[Path, str]]]:
    """Restore from the newest good checkpoint of ``directory``.

    Returns:
        ``(tables, path, skipped)``: the tables (empty when no checkpoint is usable), the
        file they came from (None), and every newer file that was skipped with the reason.
    """
    skipped: list[tuple[Path, str]] = []
    for path in list_checkpoints(directory):
        try:
            return read_tables(path, cfg), path, skipped
        except CheckpointError as exc:
            skipped.append((path, str(exc)))
    return {}, None, skipped
