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


def state_dict_to_arrays(module_or_state_dict: nn.Module | Mapping[str, Tensor],
                         float_dtype: np.dtype | type = np.float32) -> dict[str, np.ndarray]:
    """``{name: ndarray}`` on the CPU; floating tensors cast to ``float_dtype``
    (``np.float32`` or ``np.float16``), others kept as they are."""
    sd = module_or_state_dict.state_dict() if isinstance(module_or_state_dict, nn.Module) \
        else module_or_state_dict
    dtype = np.dtype(float_dtype)
    if dtype not in (np.dtype(np.float32), np.dtype(np.float16)):
        raise ValueError(f"float_dtype must be float32 or float16, got {dtype}")
    out = {}
    for name, t in sd.items():
        arr = t.detach().cpu().numpy()
        out[name] = arr.astype(dtype) if t.is_floating_point() else arr.copy()
    return out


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
    return [Chunk(i, count, digest, blob[i * size:(i + 1) * size]) for i in range(count)]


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
