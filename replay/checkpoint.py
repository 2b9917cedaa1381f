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
checkpoints or the new one. Both ways the file is a stream (one item at a time through the
compressor), so a checkpoint costs no second copy of the tables in memory. :func:`load_latest`
walks the checkpoints newest first and skips (with the reason) any that is truncated,
bit-flipped or otherwise unreadable.
"""

from __future__ import annotations

import hashlib
import io
import os
import re
import struct
import time
from dataclasses import fields
from pathlib import Path
from typing import Any, BinaryIO, Mapping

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
_CHUNK = 1 << 20  #: bytes read at a time when a checkpoint is verified and decoded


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


class _Hashed:
    """A writable file that hashes and counts what goes through it (the compressed body)."""

    def __init__(self, f: BinaryIO) -> None:
        self.f, self.sha, self.n = f, hashlib.sha256(), 0

    def write(self, b: bytes) -> int:
        self.f.write(b)
        self.sha.update(b)
        self.n += len(b)
        return len(b)

    def flush(self) -> None:
        self.f.flush()


def _pack_into(write: Any, packer: msgpack.Packer, obj: Any, depth: int) -> None:
    """Write ``obj`` as msgpack, one part at a time: a dict or list ``depth`` levels down or
    less as its header and then each entry, anything else whole. The bytes are those of
    ``packb(obj)``, but no buffer ever holds more than one item: the document (the tables'
    items, at most ``sum(max_bytes)``) is never in memory a second time."""
    if depth > 0 and type(obj) is dict:
        write(packer.pack_map_header(len(obj)))
        for k, v in obj.items():
            write(packer.pack(k))
            _pack_into(write, packer, v, depth - 1)
    elif depth > 0 and type(obj) is list:
        write(packer.pack_array_header(len(obj)))
        for v in obj:
            write(packer.pack(v))
    else:
        write(packer.pack(obj))


def write_checkpoint_file(f: BinaryIO, tables: Mapping[str, Table]) -> int:
    """Write a checkpoint of ``tables`` (header + body) to the seekable file ``f`` from its
    current position, streamed: the items are packed and compressed one at a time, so the
    transient memory is one item and the compressor's window, not the tables' size again
    (and twice more for the compressed body and the header's copy, as a single buffer costs;
    a process that keeps freed memory, as replay does, would keep all of it). Returns the
    bytes written."""
    states = {name: table.state() for name, table in tables.items()}
    start = f.tell()
    f.write(bytes(_HEADER.size))  # filled in once the body's length and digest are known
    body = _Hashed(f)
    packer = msgpack.Packer(default=_encode, use_bin_type=True)
    with zstandard.ZstdCompressor(level=3).stream_writer(body, closefd=False) as z:
        # the document, "tables", one table's state, then its lists (the items) one entry at a time
        _pack_into(z.write, packer, {"created_unix": time.time(), "tables": states}, depth=4)
    end = f.tell()
    f.seek(start)
    f.write(_HEADER.pack(MAGIC, FORMAT_VERSION, body.n, body.sha.digest()))
    f.seek(end)
    return end - start


def encode_checkpoint(tables: Mapping[str, Table]) -> bytes:
    """The bytes of a checkpoint of ``tables`` (header + body), in memory (tests, tools)."""
    buf = io.BytesIO()
    write_checkpoint_file(buf, tables)
    return buf.getvalue()


def read_checkpoint_file(f: BinaryIO, size: int) -> dict[str, Any]:
    """Verify and decode the checkpoint in the seekable file ``f`` of ``size`` bytes (from
    position 0); CheckpointError says what is wrong. The body is hashed in chunks, then
    decompressed and unpacked as a stream: no copy of the whole file or of the whole
    uncompressed document is held beside the tables it holds."""
    head = f.read(_HEADER.size)
    if len(head) < _HEADER.size:
        raise CheckpointError(f"truncated header: {len(head)} of {_HEADER.size} bytes")
    magic, version, length, digest = _HEADER.unpack(head)
    if magic != MAGIC:
        raise CheckpointError(f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != FORMAT_VERSION:
        raise CheckpointError(f"unsupported version {version} (expected {FORMAT_VERSION})")
    if size - _HEADER.size != length:
        raise CheckpointError(f"truncated body: {size - _HEADER.size} of {length} bytes")
    sha = hashlib.sha256()
    while chunk := f.read(_CHUNK):
        sha.update(chunk)
    if sha.digest() != digest:
        raise CheckpointError("sha256 mismatch: the body is corrupt")
    f.seek(_HEADER.size)
    try:
        with zstandard.ZstdDecompressor().stream_reader(f, read_size=_CHUNK, closefd=False) as z:
            unpacker = msgpack.Unpacker(z, raw=False, ext_hook=_decode_ext, strict_map_key=False, read_size=_CHUNK)
            doc = unpacker.unpack()
            try:
                unpacker.unpack()
            except msgpack.OutOfData:
                pass
            else:
                raise CheckpointError("undecodable body: data after the document")
    except (zstandard.ZstdError, ValueError, TypeError, MemoryError, msgpack.UnpackException) as exc:
        raise CheckpointError(f"undecodable body: {exc}") from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("tables"), dict):
        raise CheckpointError("body holds no 'tables' mapping")
    return doc


def decode_checkpoint(blob: bytes) -> dict[str, Any]:
    """Verify and decode checkpoint bytes; CheckpointError says what is wrong."""
    return read_checkpoint_file(io.BytesIO(blob), len(blob))


def save_checkpoint(path: str | os.PathLike, tables: Mapping[str, Table]) -> Path:
    """Write a checkpoint of ``tables`` to ``path`` atomically; return the path.

    Each table is snapshotted under its own lock (inserts and samples of that table wait
    only for the copy, not for the compression or the disk); the file is written as a stream
    (:func:`write_checkpoint_file`).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write_checkpoint_file(f, tables)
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
        with open(path, "rb") as f:
            doc = read_checkpoint_file(f, os.fstat(f.fileno()).st_size)
    except OSError as exc:
        raise CheckpointError(f"unreadable: {exc}") from exc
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
