"""Q-network weights as plain arrays and byte chunks, for the learner -> actor broadcast.

Only the online network's weights are broadcast (never the target network's).  The
learner turns ``trainer.net`` into ``{name: ndarray}`` with :func:`state_dict_to_arrays`;
floating tensors may be sent as float16 (half the bytes; Q-maps move by about 1e-3
relative, harmless for acting) and :func:`arrays_to_state_dict` turns them back into
float32 tensors.  Integer buffers (BatchNorm's ``num_batches_tracked``) keep their dtype.
:func:`pack_arrays` makes one ``.npz`` blob (no pickle) and :func:`chunk` / :func:`join`
split it into messages of bounded size, checked with a SHA-256 of the whole blob.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from sag.wire import arrays_buffer


@dataclass(frozen=True)
class Chunk:
    """One piece of a blob.

    Attributes:
        index: position of this piece, 0-based.
        count: number of pieces of the blob.
        sha256: hex digest of the whole blob.
        data: the bytes of this piece.
    """

    index: int
    count: int
    sha256: str
    data: bytes


def state_dict_to_arrays(
    module_or_state_dict: nn.Module | Mapping[str, Tensor], float_dtype: np.dtype | type = np.float32
) -> dict[str, np.ndarray]:
    """``{name: ndarray}`` on the CPU; floating tensors cast to ``float_dtype``
    (``np.float32`` or ``np.float16``), others kept as they are."""
    sd = module_or_state_dict.state_dict() if isinstance(module_or_state_dict, nn.Module) else module_or_state_dict
    dtype = np.dtype(float_dtype)
    if dtype not in (np.dtype(np.float32), np.dtype(np.float16)):
        raise ValueError(f"float_dtype must be float32 or float16, got {dtype}")
    out = {}
    for name, t in sd.items():
        arr = t.detach().cpu().numpy()
        out[name] = arr.astype(dtype) if t.is_floating_point() else arr.copy()
    return out


def encode_state(
    module_or_state_dict: nn.Module | Mapping[str, Tensor], float_dtype: np.dtype | type = np.float32
) -> bytearray:
    """The bytes of ``encode_arrays(state_dict_to_arrays(m, float_dtype), level=0)``, written
    straight from the tensors (one copy each, cast as it copies; off a GPU by ``copy_``): the
    learner's weight snapshot, ready to publish without an encode."""
    sd = module_or_state_dict.state_dict() if isinstance(module_or_state_dict, nn.Module) else module_or_state_dict
    fdt = np.dtype(float_dtype)
    if fdt not in (np.dtype(np.float32), np.dtype(np.float16)):
        raise ValueError(f"float_dtype must be float32 or float16, got {fdt}")
    names, sources, dtypes = [], [], []
    for name, t in sd.items():
        t = t.detach()
        src = t.numpy() if t.device.type == "cpu" and t.dtype in _NUMPY_DTYPES else t  # NumPy copies faster
        names.append(name)
        sources.append(src)
        dtypes.append(fdt if t.is_floating_point() else src.dtype if src is not t else _numpy_dtype(t.dtype))
    out, dst, spans = arrays_buffer([(k, d, tuple(a.shape)) for k, a, d in zip(names, sources, dtypes)])
    for i, o, n in spans:
        a, d = sources[i], dtypes[i]
        if not n:
            continue
        if a.dtype == d:  # a NumPy array of the message's dtype (a strided one is copied first)
            dst[o : o + n] = memoryview(np.ascontiguousarray(a).reshape(-1)).cast("B")
        elif isinstance(a, np.ndarray):
            np.frombuffer(dst, dtype=d, count=a.size, offset=o)[:] = a.reshape(-1)  # cast as it copies
        else:  # on a GPU, or a dtype NumPy lacks (bfloat16): torch casts and moves it
            torch.from_numpy(np.frombuffer(dst, dtype=d, count=n // d.itemsize, offset=o)).copy_(a.reshape(-1))
    return out


_NUMPY_DTYPES = {
    torch.float16,
    torch.float32,
    torch.float64,
    torch.int8,
    torch.int16,
    torch.int32,
    torch.int64,
    torch.uint8,
    torch.bool,
}


def _numpy_dtype(dtype: torch.dtype) -> np.dtype:
    """The NumPy dtype of a (non-floating) torch dtype."""
    return torch.empty(0, dtype=dtype).numpy().dtype


def load_arrays(module: nn.Module, arrays: Mapping[str, np.ndarray]) -> None:
    """Copy ``arrays`` (a whole state dict's, as :func:`state_dict_to_arrays` makes them, or
    a received version's views) into ``module``'s parameters and buffers in place: one copy
    each, float16 cast back as it copies. As strict as ``load_state_dict``: a missing or
    unexpected name or a shape that differs raises (ValueError) before anything is changed."""
    sd = module.state_dict()
    missing, unexpected = sorted(set(sd) - set(arrays)), sorted(set(arrays) - set(sd))
    if missing or unexpected:
        raise ValueError(f"load_arrays: missing {missing[:5]}, unexpected {unexpected[:5]}")
    pairs = [(t, arrays[name]) for name, t in sd.items()]
    bad = [name for (name, t), (_, a) in zip(sd.items(), pairs) if tuple(a.shape) != tuple(t.shape)]
    if bad:
        raise ValueError(f"load_arrays: shapes differ for {bad[:5]}")
    kinds = [
        name
        for (name, t), (_, a) in zip(sd.items(), pairs)
        if t.is_floating_point() != (np.asarray(a).dtype.kind == "f")
    ]
    if kinds:
        raise ValueError(f"load_arrays: float and integer arrays swapped for {kinds[:5]}")
    with torch.no_grad():
        for t, a in pairs:
            if t.device.type == "cpu" and t.dtype in _NUMPY_DTYPES:
                t.numpy()[...] = a  # the tensor's memory as an array (its storage is the parameter's)
            else:
                t.copy_(torch.from_numpy(np.array(a)))  # a GPU, or a dtype NumPy lacks


def arrays_to_state_dict(arrays: Mapping[str, np.ndarray]) -> dict[str, Tensor]:
    """Tensors for ``load_state_dict``; float16 arrays come back as float32."""
    out = {}
    for name, arr in arrays.items():
        a = np.asarray(arr)
        if a.dtype == np.float16:
            a = a.astype(np.float32)
        out[name] = torch.from_numpy(np.array(a, copy=True))
    return out


def pack_arrays(arrays: Mapping[str, np.ndarray]) -> bytes:
    """One uncompressed ``.npz`` blob of the arrays (numeric dtypes only, no pickle)."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def unpack_arrays(blob: bytes) -> dict[str, np.ndarray]:
    """Inverse of :func:`pack_arrays`; refuses object arrays (``allow_pickle=False``)."""
    with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def chunk(blob: bytes, size: int) -> list[Chunk]:
    """Split ``blob`` into pieces of at most ``size`` bytes (at least one piece)."""
    if size < 1:
        raise ValueError(f"chunk size must be >= 1, got {size}")
    digest = hashlib.sha256(blob).hexdigest()
    count = max(1, -(-len(blob) // size))
    return [Chunk(i, count, digest, blob[i * size : (i + 1) * size]) for i in range(count)]


def join(chunks: Sequence[Chunk]) -> bytes:
    """Reassemble the pieces (any order); raise ValueError if incomplete or corrupt."""
    if not chunks:
        raise ValueError("join needs at least one chunk")
    count, digest = chunks[0].count, chunks[0].sha256
    if any(c.count != count or c.sha256 != digest for c in chunks):
        raise ValueError("chunks belong to different blobs (count or sha256 differ)")
    by_index = {c.index: c.data for c in chunks}
    missing = sorted(set(range(count)) - set(by_index))
    if missing:
        raise ValueError(f"missing chunks {missing[:10]} of {count}")
    blob = b"".join(by_index[i] for i in range(count))
    if hashlib.sha256(blob).hexdigest() != digest:
        raise ValueError("sha256 mismatch after join: a chunk is corrupt")
    return blob
