"""The wire format: msgpack messages with a schema version, no pickle.

Every message is ``MAGIC + codec byte + body`` where the body is a msgpack map
``{"v": SCHEMA_VERSION, "kind": <name>, "body": {...}}``, zstd-compressed when
the codec byte is ``b"Z"``.  Numpy arrays travel as ``{"nd": dtype, "shape":
[...], "data": bytes}``.  One dataclass per kind of message (the contracts of
:mod:`sag.types` plus the service messages below); :func:`decode` rebuilds it
and validates everything on the way:

* a known schema version and kind, and only the fields the class declares;
* field types from the class's type hints (int, float, str, bool, bytes,
  arrays, nested messages, lists, str->scalar dicts, optionals);
* arrays: a dtype whitelist, ``prod(shape) * itemsize == len(data)``, a cap on
  elements, and the per-field dtype/ndim rules in :data:`ARRAY_RULES`;
* floats (scalars and float arrays) must be finite;
* size caps on the whole message, on decompressed bytes, strings and lists.

Every failure raises :class:`WireError` with a short ``reason`` that roles use
as the ``reason`` label of ``sag_bad_messages_total``.

Transitions are special in one way: their heightmaps are packed into one
zstd blob (:class:`PackedStates`) so that the replay service can validate and
store a transition without decompressing it; the learner unpacks it
(:func:`unpack_states`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Sequence

import msgpack
import numpy as np
import zstandard

from sag.sections.env import EnvConfig
from sag.types import Action, FramePair, State, Transition

SCHEMA_VERSION = 1
MAGIC = b"SG"
MAX_MESSAGE_BYTES = 256 * 1024 * 1024
MAX_DECOMPRESSED_BYTES = 512 * 1024 * 1024
#: zstd's own default limit for decompression (2^27 bytes); the encoders here use far less
MAX_ZSTD_WINDOW = 1 << 27
MAX_ARRAY_ELEMENTS = 64 * 1024 * 1024
MAX_STR = 4096
MAX_LIST = 1_000_000
DTYPES = frozenset({"uint8", "int8", "int16", "uint16", "int32", "int64", "float16", "float32", "float64", "bool"})
_ZC = zstandard.ZstdCompressor(level=3)


class WireError(ValueError):
    """A message that cannot be accepted. ``reason`` is a short metric label."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


# ---------------------------------------------------------------- service messages
@dataclass
class PackedStates:
    """A transition's s_t and s_t+1, packed and compressed once by the actor.

    Attributes:
        blob: zstd-compressed msgpack of both states' arrays (see :func:`pack_states`).
        raw_bytes: size of the uncompressed arrays (for the replay's accounting).
    """

    blob: bytes
    raw_bytes: int


@dataclass
class TransitionMsg:
    """A transition on the wire: everything but the heightmaps in the clear."""

    action: Action
    reward: float
    done: bool
    stage: int
    weight_version: int
    actor_id: str
    episode: int
    step: int
    states: PackedStates
    priority: float | None = None
    #: max Q(s') over the stage's heads as the acting network saw it (Transition.next_q)
    next_q: float | None = None
    #: the actor's transition number (:func:`make_seq`: its process's start and counter; 0 = not
    #: numbered): replay drops one it already has and counts jumps as lost (``sag_replay_lost_items_total``)
    seq: int = 0
    #: the scripted heuristic chose the action (Transition.demo)
    demo: bool = False


@dataclass
class SampleRequest:
    """Ask replay for a batch. ``table`` is a table name (``push``, ``grasp``)."""

    table: str
    n: int
    timeout_s: float = 1.0


@dataclass
class SampledItem:
    """One sampled item: Reverb's SampleInfo plus the item's bytes."""

    key: int
    probability: float
    priority: float
    times_sampled: int
    weight: float
    data: bytes


@dataclass
class SampleBatch:
    """A batch answered by replay, or ``ready=False`` with the reason."""

    table: str
    ready: bool
    reason: str
    table_size: int
    items: list[SampledItem] = field(default_factory=list)
    #: in the header of :func:`encode_sample_batch`: each item's length (their bytes follow it)
    sizes: list[int] = field(default_factory=list)


@dataclass
class PriorityUpdate:
    """New priorities (|TD error|) for sampled keys of one table; with ``remove`` the keys'
    items are removed instead (the learner cannot train on them; ``priorities`` is ignored)."""

    table: str
    keys: np.ndarray
    priorities: np.ndarray
    remove: bool = False


@dataclass
class WeightsAnnouncement:
    """A new weight version exists.

    The version's bytes (``sag.wire.encode_arrays``) are ``num_chunks`` pieces of
    ``chunk_bytes`` (the last one shorter).  Weights up to ``sag.variables.INLINE_BYTES`` ride
    with the announcement (one publish delivers them to every actor), which then lists one
    CRC-32 per piece in ``crc32``; larger ones are pushed right after it and served to
    queries as chunk frames (``sag.variables.chunk_frame``), each holding its own CRC-32, and
    ``crc32`` is empty.
    """

    version: int
    stage: int
    learner_step: int
    nbytes: int
    num_chunks: int
    chunk_bytes: int
    crc32: list[int]
    data: bytes = b""


@dataclass
class Heartbeat:
    """A role's periodic sign of life with a few counters."""

    role: str
    instance: str
    time: float
    counters: dict[str, float] = field(default_factory=dict)


@dataclass
class FlowControl:
    """Replay's admission state, published on ``replay/flow`` on every change and every second.

    ``paused[table]`` is True while that table's rate limiter refuses inserts (the learner is
    behind): actors hold their next transition for that table until it turns False, so the
    backpressure happens in the actors, never in Zenoh's receive threads.
    """

    time: float
    paused: dict[str, bool] = field(default_factory=dict)
    #: this replay process (a new value: replay restarted, and actors resend what it has not
    #: acknowledged)
    incarnation: int = 0
    #: per actor id, the highest ``seq`` that replay's newest checkpoint holds: the actor may
    #: forget its transitions up to there (:class:`sag.replay_client.TransitionWriter`)
    checkpointed: dict[str, int] = field(default_factory=dict)


#: a transition's ``seq`` is ``incarnation << SEQ_COUNTER_BITS | n``: the writer's start time in
#: ms and its counter n = 1, 2, ... (4 M per process); a restarted actor's seqs are all higher
SEQ_COUNTER_BITS = 22


def make_seq(incarnation: int, n: int) -> int:
    return (int(incarnation) << SEQ_COUNTER_BITS) | int(n)


def split_seq(seq: int) -> tuple[int, int]:
    """``(incarnation, n)`` of a ``seq``."""
    return int(seq) >> SEQ_COUNTER_BITS, int(seq) & ((1 << SEQ_COUNTER_BITS) - 1)


def check_flow_control(fc: "FlowControl") -> None:
    """WireError unless ``paused`` maps table names to bools and ``checkpointed`` actor ids to
    seqs (exact types: ``"false"`` is no flag, ``1.0`` no seq)."""
    if not all(type(k) is str and type(v) is bool for k, v in fc.paused.items()):
        raise WireError("bad_type", "flow control: paused must map table names to true/false")
    if type(fc.incarnation) is not int or fc.incarnation < 0:
        raise WireError("bad_type", "flow control: incarnation must be an int >= 0")
    if type(fc.checkpointed) is not dict or not all(
        type(k) is str and type(v) is int and 0 <= v < 1 << 63 for k, v in fc.checkpointed.items()
    ):
        raise WireError("bad_type", "flow control: checkpointed must map actor ids to seqs (ints >= 0)")


KINDS: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        TransitionMsg,
        SampleRequest,
        SampleBatch,
        PriorityUpdate,
        WeightsAnnouncement,
        FramePair,
        Heartbeat,
        FlowControl,
        State,
        Action,
        PackedStates,
        SampledItem,
    )
}

#: per (class name, field): (allowed dtypes, ndim or None)
ARRAY_RULES: dict[tuple[str, str], tuple[frozenset[str], int | None]] = {
    ("State", "color"): (frozenset({"uint8"}), 3),
    ("State", "depth"): (frozenset({"float16", "float32"}), 2),
    ("State", "mask"): (frozenset({"uint8", "bool"}), 2),
    ("State", "cluttered"): (frozenset({"uint8", "bool"}), 2),
    ("State", "labels"): (frozenset({"int16", "int32", "uint8"}), 2),
    ("State", "centers"): (frozenset({"float32", "float64"}), 2),
    ("PriorityUpdate", "keys"): (frozenset({"int64"}), 1),
    ("PriorityUpdate", "priorities"): (frozenset({"float32", "float64"}), 1),
    ("FramePair", "rgb_before"): (frozenset({"uint8"}), 3),
    ("FramePair", "rgb_after"): (frozenset({"uint8"}), 3),
    ("FramePair", "depth_before"): (frozenset({"float16", "float32"}), 2),
    ("FramePair", "depth_after"): (frozenset({"float16", "float32"}), 2),
    ("FramePair", "gt_seg_before"): (frozenset({"int32", "int16"}), 2),
    ("FramePair", "gt_seg_after"): (frozenset({"int32", "int16"}), 2),
    ("FramePair", "gt_ids"): (frozenset({"int32", "int64"}), 1),
    ("FramePair", "gt_poses_before"): (frozenset({"float32", "float64"}), 2),
    ("FramePair", "gt_poses_after"): (frozenset({"float32", "float64"}), 2),
    ("FramePair", "action_px"): (frozenset({"float32", "float64"}), 1),
    ("FramePair", "intrinsics"): (frozenset({"float32", "float64"}), 2),
    ("FramePair", "cam_pose"): (frozenset({"float32", "float64"}), 2),
}


# ---------------------------------------------------------------- encoding
def _enc(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        arr = np.ascontiguousarray(value)
        return {"nd": arr.dtype.name, "shape": list(arr.shape), "data": arr.tobytes()}
    if dataclasses.is_dataclass(value):
        return {f.name: _enc(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [_enc(v) for v in value]
    if isinstance(value, dict):
        return {k: _enc(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def encode(msg: Any, compress: bool = False) -> bytes:
    """Serialise one message (an instance of a class in :data:`KINDS`)."""
    kind = type(msg).__name__
    if kind not in KINDS:
        raise TypeError(f"{kind} is not a wire message")
    body = msgpack.packb({"v": SCHEMA_VERSION, "kind": kind, "body": _enc(msg)}, use_bin_type=True)
    if compress:
        return MAGIC + b"Z" + _ZC.compress(body)
    return MAGIC + b"M" + body


# ---------------------------------------------------------------- decoding
def _check_dtype(dtype: Any, where: str) -> None:
    if not isinstance(dtype, str) or dtype not in DTYPES:
        raise WireError("bad_dtype", f"{where}: dtype {dtype!r} not allowed")


def _check_shape(shape: Any, where: str) -> None:
    if (
        not isinstance(shape, list)
        or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s for s in shape)
        or len(shape) > 8
    ):
        raise WireError("bad_shape", f"{where}: shape {shape!r}")


def _element_count(shape: list[int], where: str) -> int:
    count = math.prod(shape)
    if count > MAX_ARRAY_ELEMENTS:
        raise WireError("too_large", f"{where}: {count} elements")
    return count


def _dec_array(obj: Any, where: str, rule: tuple[frozenset[str], int | None] | None) -> np.ndarray:
    if not isinstance(obj, dict) or set(obj) != {"nd", "shape", "data"}:
        raise WireError("bad_array", f"{where}: not an array record")
    dtype, shape, data = obj["nd"], obj["shape"], obj["data"]
    _check_dtype(dtype, where)
    if rule is not None and dtype not in rule[0]:
        raise WireError("bad_dtype", f"{where}: dtype {dtype} not one of {sorted(rule[0])}")
    _check_shape(shape, where)
    if rule is not None and rule[1] is not None and len(shape) != rule[1]:
        raise WireError("bad_shape", f"{where}: expected {rule[1]} dimensions, got {len(shape)}")
    if not isinstance(data, bytes):
        raise WireError("bad_array", f"{where}: data is not bytes")
    count = _element_count(shape, where)
    itemsize = np.dtype(dtype).itemsize
    if count * itemsize != len(data):
        raise WireError("bad_shape", f"{where}: shape {shape} needs {count * itemsize} bytes, got {len(data)}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape)
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise WireError("not_finite", f"{where}: array holds NaN or infinity")
    return arr


def _dec_scalar(tp: Any, obj: Any, where: str) -> Any:
    if tp is bool and isinstance(obj, bool):
        return obj
    if tp is int and isinstance(obj, int) and not isinstance(obj, bool):
        return obj
    if tp is float and isinstance(obj, (int, float)) and not isinstance(obj, bool):
        if not math.isfinite(obj):
            raise WireError("not_finite", f"{where}: {obj}")
        return float(obj)
    if tp is str and isinstance(obj, str):
        if len(obj) > MAX_STR:
            raise WireError("too_large", f"{where}: string of {len(obj)} characters")
        return obj
    if tp is bytes and isinstance(obj, bytes):
        return obj
    if tp is Any and isinstance(obj, (bool, int, float, str)):
        return _dec_scalar(type(obj), obj, where)
    raise WireError("bad_type", f"{where}: expected {getattr(tp, '__name__', tp)}, got {type(obj).__name__}")


@functools.lru_cache(maxsize=None)
def _shape_of(tp: Any) -> tuple[Any, tuple[Any, ...]]:
    """``(get_origin(tp), get_args(tp))``, computed once per type."""
    return typing.get_origin(tp), typing.get_args(tp)


@functools.lru_cache(maxsize=None)
def _schema(cls: type) -> tuple[frozenset[str], tuple[tuple[str, Any, bool], ...]]:
    """``(field names, ((name, type hint, required), ...))`` of a message class, computed once."""
    hints = typing.get_type_hints(cls)
    fs = dataclasses.fields(cls)
    return (
        frozenset(f.name for f in fs),
        tuple(
            (f.name, hints[f.name], f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
            for f in fs
        ),
    )


def _dec(tp: Any, obj: Any, where: str, owner: str) -> Any:
    origin, args = _shape_of(tp)
    if origin in (typing.Union, types.UnionType):
        if obj is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _dec(inner, obj, where, owner)
    if tp is np.ndarray:
        return _dec_array(obj, where, ARRAY_RULES.get((owner, where.rsplit(".", 1)[-1])))
    if origin is list:
        if not isinstance(obj, list) or len(obj) > MAX_LIST:
            raise WireError("bad_type", f"{where}: expected a list")
        return [_dec(args[0], v, f"{where}[{i}]", owner) for i, v in enumerate(obj)]
    if origin is dict:
        if not isinstance(obj, dict) or len(obj) > 1024:
            raise WireError("bad_type", f"{where}: expected a mapping")
        return {_dec_scalar(str, k, where): _dec_scalar(Any, v, f"{where}.{k}") for k, v in obj.items()}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _dec_dataclass(tp, obj, where)
    return _dec_scalar(tp, obj, where)


def _dec_dataclass(cls: type, obj: Any, where: str) -> Any:
    if not isinstance(obj, dict):
        raise WireError("bad_type", f"{where}: expected a {cls.__name__} record")
    names, fields_ = _schema(cls)
    if not names.issuperset(obj):
        extra = set(obj) - names
        raise WireError("unknown_field", f"{where}: unknown field {sorted(map(str, extra))[0]}")
    kwargs = {}
    for name, hint, required in fields_:
        if name not in obj:
            if required:
                raise WireError("missing_field", f"{where}.{name} is missing")
            continue
        kwargs[name] = _dec(hint, obj[name], f"{where}.{name}" if where else name, cls.__name__)
    return cls(**kwargs)


def _unframe(data: bytes) -> bytes | memoryview:
    """The message body after the 3-byte frame (a view, not a copy, for uncompressed bodies)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise WireError("bad_frame", "payload is not bytes")
    try:
        view = memoryview(data).cast("B") if isinstance(data, memoryview) else memoryview(data)
    except TypeError as exc:  # a non-contiguous view
        raise WireError("bad_frame", f"payload is not contiguous bytes: {exc}") from None
    if view.nbytes > MAX_MESSAGE_BYTES:
        raise WireError("too_large", f"message of {view.nbytes} bytes")
    if view.nbytes < 3 or view[:2] != MAGIC:
        raise WireError("bad_frame", "missing magic bytes")
    codec, body = bytes(view[2:3]), view[3:]
    if codec == b"M":
        return body
    if codec == b"Z":
        return _decompress(body)
    raise WireError("bad_frame", f"unknown codec {codec!r}")


def _decompress(body: bytes) -> bytes:
    """zstd-decompress at most MAX_DECOMPRESSED_BYTES; a frame header that declares more (or
    a window beyond zstd's default limit) is refused before anything is allocated."""
    try:
        params = zstandard.get_frame_parameters(body)
    except zstandard.ZstdError as exc:
        raise WireError("bad_compression", str(exc)) from None
    declared = params.content_size
    if (
        declared != zstandard.CONTENTSIZE_UNKNOWN
        and declared > MAX_DECOMPRESSED_BYTES
        or params.window_size > MAX_ZSTD_WINDOW
    ):
        raise WireError("too_large", f"zstd frame declares {declared} bytes, window {params.window_size}")
    try:
        return zstandard.ZstdDecompressor(max_window_size=MAX_ZSTD_WINDOW).decompress(
            body, max_output_size=MAX_DECOMPRESSED_BYTES
        )
    except zstandard.ZstdError as exc:
        raise WireError("bad_compression", str(exc)) from None
    except MemoryError:
        raise WireError("too_large", "zstd frame does not fit in memory") from None


def decode(data: bytes, expect: type | tuple[type, ...] | None = None) -> Any:
    """Parse and validate one message; raise :class:`WireError` on anything wrong."""
    body = _unframe(data)
    try:
        top = msgpack.unpackb(
            body,
            raw=False,
            strict_map_key=True,
            max_bin_len=MAX_MESSAGE_BYTES,
            max_str_len=MAX_MESSAGE_BYTES,
            max_array_len=MAX_LIST,
            max_map_len=MAX_LIST,
        )
    except Exception as exc:  # msgpack raises several unrelated types
        raise WireError("bad_msgpack", f"{type(exc).__name__}: {exc}") from None
    if not isinstance(top, dict) or set(top) != {"v", "kind", "body"}:
        raise WireError("bad_envelope", "expected {v, kind, body}")
    if type(top["v"]) is not int or top["v"] != SCHEMA_VERSION:  # 1.0 and True are no version
        raise WireError("bad_version", f"schema version {top['v']!r}, this build reads {SCHEMA_VERSION}")
    cls = KINDS.get(top["kind"]) if isinstance(top["kind"], str) else None
    if cls is None:
        raise WireError("unknown_kind", f"kind {top['kind']!r}")
    if expect is not None and not issubclass(cls, expect):
        raise WireError("wrong_kind", f"got {cls.__name__} where {expect} was expected")
    try:
        return _dec_dataclass(cls, top["body"], "")
    except WireError:
        raise
    except (TypeError, ValueError, RecursionError) as exc:
        raise WireError("bad_body", f"{type(exc).__name__}: {exc}") from None


# ---------------------------------------------------------------- transitions
def pack_states(state: State, next_state: State, level: int = 3) -> PackedStates:
    """Compress both states once. Depth travels as float16 (0.1 mm near 0.1 m)."""
    raw = msgpack.packb({"s": _enc(_compact(state)), "s2": _enc(_compact(next_state))}, use_bin_type=True)
    return PackedStates(blob=zstandard.ZstdCompressor(level=level).compress(raw), raw_bytes=len(raw))


def _compact(state: State) -> State:
    return dataclasses.replace(
        state,
        depth=state.depth.astype(np.float16),
        mask=state.mask.astype(np.uint8),
        cluttered=state.cluttered.astype(np.uint8),
        labels=state.labels.astype(np.int16),
        centers=state.centers.astype(np.float32),
    )


def unpack_states(packed: PackedStates) -> tuple[State, State]:
    """Decompress and validate a transition's two states."""
    raw = _decompress(packed.blob)
    try:
        obj = msgpack.unpackb(raw, raw=False, max_bin_len=MAX_MESSAGE_BYTES)
    except Exception as exc:
        raise WireError("bad_msgpack", f"states: {exc}") from None
    if not isinstance(obj, dict) or set(obj) != {"s", "s2"}:
        raise WireError("bad_body", "states: expected {s, s2}")
    s, s2 = _dec_dataclass(State, obj["s"], "s"), _dec_dataclass(State, obj["s2"], "s2")
    for st in (s, s2):
        hw = st.color.shape[:2]
        if st.color.shape[2] != 3 or any(a.shape != hw for a in (st.depth, st.mask, st.cluttered, st.labels)):
            raise WireError("bad_shape", "states: heightmaps of different sizes")
    return s, s2


def transition_to_msg(t: Transition, seq: int = 0) -> TransitionMsg:
    return TransitionMsg(
        action=t.action,
        reward=float(t.reward),
        done=bool(t.done),
        stage=int(t.stage),
        weight_version=int(t.weight_version),
        actor_id=t.actor_id,
        episode=int(t.episode),
        step=int(t.step),
        states=pack_states(t.state, t.next_state),
        priority=t.priority,
        next_q=None if t.next_q is None else float(t.next_q),
        seq=int(seq),
        demo=bool(t.demo),
    )


def msg_to_transition(m: TransitionMsg) -> Transition:
    s, s2 = unpack_states(m.states)
    return Transition(
        state=s,
        action=m.action,
        reward=m.reward,
        next_state=s2,
        done=m.done,
        stage=m.stage,
        weight_version=m.weight_version,
        actor_id=m.actor_id,
        episode=m.episode,
        step=m.step,
        priority=m.priority,
        next_q=m.next_q,
        demo=m.demo,
    )


#: the reward table's range: the lowest and highest reward any case pays (a lost object -1.0,
#: a grasp 1.5; tests/test_rewards.py checks every case of actors/sim/rewards.py lies within)
REWARD_RANGE = (-1.0, 1.5)


@dataclass(frozen=True)
class ActionLimits:
    """What an action may index: ``num_rotations`` orientations of a ``heightmap_size`` square
    heightmap. Each role takes it from the configuration it runs with (:meth:`from_env`)."""

    num_rotations: int
    heightmap_size: int

    @classmethod
    def from_env(cls, env) -> "ActionLimits":
        """From an :class:`~sag.sections.env.EnvConfig`."""
        return cls(int(env.num_rotations), int(env.heightmap_size))


@functools.lru_cache(maxsize=1)
def default_limits() -> ActionLimits:
    """The limits of the default :class:`~sag.sections.env.EnvConfig`."""
    return ActionLimits.from_env(EnvConfig())


def validate_transition_header(m: TransitionMsg, limits: ActionLimits | None = None) -> None:
    """Semantic checks replay applies before storing (beyond the types)."""
    a = m.action
    if not (
        type(a.rotation) is type(a.row) is type(a.col) is type(m.stage) is type(m.seq) is int
        and type(m.done) is type(m.demo) is bool
        and type(m.reward) in (float, int)
    ):
        raise WireError("bad_type", "transition: an int or bool field has the wrong type")
    if not math.isfinite(m.reward) or (m.next_q is not None and not math.isfinite(m.next_q)):
        raise WireError("not_finite", "transition: reward or next_q is NaN or infinite")
    _check_ranges(
        a.primitive, a.rotation, a.row, a.col, m.stage, m.priority, m.seq, m.reward, limits or default_limits()
    )


def _same(x: Any, y: Any) -> bool:
    """Equal, and a bool only where the other is one, None only where the other is."""
    return x == y and (type(x) is bool) == (type(y) is bool) and (x is None) == (y is None)


def check_transition_body(data: bytes, h: "TransitionHeader") -> None:
    """WireError unless ``data`` is a TransitionMsg whose fields say what its header ``h`` says
    (replay stores by the header and the learner trains on the body: they may not disagree).

    The body's msgpack is parsed (C speed) but no dataclass is built and its heightmaps stay
    compressed: ~10x cheaper than :func:`decode`; the learner decodes and checks the rest
    (types, shapes) when it samples the item (:func:`check_sampled_transition`)."""
    try:
        top = msgpack.unpackb(
            _unframe(data),
            raw=False,
            strict_map_key=True,
            max_bin_len=MAX_MESSAGE_BYTES,
            max_str_len=MAX_MESSAGE_BYTES,
            max_array_len=MAX_LIST,
            max_map_len=MAX_LIST,
        )
    except WireError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types
        raise WireError("bad_msgpack", f"{type(exc).__name__}: {exc}") from None
    body = top.get("body") if isinstance(top, dict) and top.get("kind") == "TransitionMsg" else None
    action = body.get("action") if isinstance(body, dict) else None
    if not isinstance(action, dict) or top.get("v") != SCHEMA_VERSION or type(top.get("v")) is not int:
        raise WireError("header_mismatch", "the transition's body is not a TransitionMsg of this schema")
    values = [action.get(n) for n in HEADER_ACTION_FIELDS] + [body.get(n) for n in HEADER_MSG_FIELDS]
    if not all(_same(v, w) for v, w in zip(values, list(h)[:-1])):
        raise WireError("header_mismatch", "the transition's body and its header disagree")


def _check_ranges(
    primitive: str,
    rotation: int,
    row: int,
    col: int,
    stage: int,
    priority: float | None,
    seq: int,
    reward: float,
    limits: ActionLimits,
) -> None:
    """The value checks shared by a decoded transition and a transition header."""
    if primitive not in ("push", "grasp"):
        raise WireError("bad_value", f"action.primitive {primitive[:40]!r}")
    size = limits.heightmap_size
    if not (0 <= rotation < limits.num_rotations and 0 <= row < size and 0 <= col < size):
        raise WireError(
            "bad_value",
            f"action out of range: rotation {rotation} of {limits.num_rotations}, "
            f"row {row}, col {col} of a {size} x {size} heightmap",
        )
    if not REWARD_RANGE[0] <= reward <= REWARD_RANGE[1]:
        raise WireError("bad_value", f"reward {reward} outside the reward table's {REWARD_RANGE}")
    if stage not in (1, 2, 3):
        raise WireError("bad_value", f"stage {stage}")
    if priority is not None and priority < 0:
        raise WireError("bad_value", f"priority {priority}")
    if seq < 0:
        raise WireError("bad_value", f"seq {seq}")


# ---------------------------------------------------------------- transition headers
#: version of the header list below (its first element)
TRANSITION_HEADER_V = 1
#: a header is a few dozen bytes; anything longer is not one
MAX_HEADER_BYTES = 1024


#: the header's fields, derived from the message (declared once, in Action and TransitionMsg):
#: the action's, then every field of TransitionMsg but the action, the heightmaps, next_q and
#: demo (the learner's), then the body's length
HEADER_ACTION_FIELDS = ("primitive", "rotation", "row", "col")
HEADER_MSG_FIELDS = tuple(
    f.name for f in dataclasses.fields(TransitionMsg) if f.name not in ("action", "states", "next_q", "demo")
)
TransitionHeader = NamedTuple(
    "TransitionHeader", [*((n, Any) for n in HEADER_ACTION_FIELDS + HEADER_MSG_FIELDS), ("nbytes", int)]
)
TransitionHeader.__doc__ = """What replay files a transition by: travels as the Zenoh attachment of the
message (:func:`encode_transition`), so that replay stores the body without decoding it; the learner
decodes and checks it when it samples the item (:func:`check_sampled_transition`;
:func:`check_transition_body` is the cheaper check of a body against its header, not used by replay:
it costs ~50 us per 100 KB item). Fields: :data:`HEADER_ACTION_FIELDS`, :data:`HEADER_MSG_FIELDS`,
``nbytes``."""


def header_values(m: TransitionMsg) -> list:
    """The header's fields of ``m`` (without ``nbytes``), as plain Python values."""
    values = [getattr(m.action, n) for n in HEADER_ACTION_FIELDS] + [getattr(m, n) for n in HEADER_MSG_FIELDS]
    return [v.item() if isinstance(v, np.generic) else v for v in values]


def encode_transition(m: TransitionMsg) -> tuple[bytes, bytes]:
    """``(body, header)``: the encoded message and its header (publish the header as the
    attachment)."""
    body = encode(m)
    return body, msgpack.packb([TRANSITION_HEADER_V, *header_values(m), len(body)])


def parse_transition_header(data: bytes, limits: ActionLimits | None = None) -> TransitionHeader:
    """Parse and check a header (types, ranges, the checks of :func:`validate_transition_header`);
    WireError on anything wrong."""
    if len(data) > MAX_HEADER_BYTES:
        raise WireError("too_large", f"transition header of {len(data)} bytes (at most {MAX_HEADER_BYTES})")
    try:
        v = msgpack.unpackb(
            data, raw=False, max_str_len=MAX_STR, max_bin_len=0, max_array_len=32, max_map_len=0, max_ext_len=0
        )
    except Exception as exc:
        raise WireError("bad_msgpack", f"transition header: {type(exc).__name__}: {exc}") from None
    if type(v) is not list or not v or v[0] != TRANSITION_HEADER_V:
        got = v[0] if type(v) is list and v else type(v).__name__
        raise WireError(
            "bad_version", f"transition header version {str(got)[:40]}, this build reads " f"{TRANSITION_HEADER_V}"
        )
    if len(v) != len(TransitionHeader._fields) + 1:
        raise WireError(
            "bad_body", f"transition header has {len(v) - 1} fields, " f"expected {len(TransitionHeader._fields)}"
        )
    h = TransitionHeader(*v[1:])
    if not (
        type(h.rotation)
        is type(h.row)
        is type(h.col)
        is type(h.stage)
        is type(h.weight_version)
        is type(h.episode)
        is type(h.step)
        is type(h.seq)
        is type(h.nbytes)
        is int  # bool is no int here
        and type(h.primitive) is str
        and type(h.actor_id) is str
        and type(h.done) is bool
        and type(h.reward) in (float, int)
        and (h.priority is None or type(h.priority) in (float, int))
    ):
        raise WireError("bad_type", "transition header: a field has the wrong type")
    if not math.isfinite(h.reward) or (h.priority is not None and not math.isfinite(h.priority)):
        raise WireError("not_finite", "transition header: reward or priority is NaN or infinite")
    _check_ranges(
        h.primitive, h.rotation, h.row, h.col, h.stage, h.priority, h.seq, h.reward, limits or default_limits()
    )
    if not 0 < h.nbytes <= MAX_MESSAGE_BYTES:
        raise WireError("bad_value", f"nbytes {h.nbytes}")
    return h


def check_sampled_transition(m: TransitionMsg, table: str, limits: ActionLimits | None = None) -> None:
    """The learner's check of a sampled body: what replay checked of its header, and that it
    belongs to the table it came from (replay placed it by the header alone)."""
    validate_transition_header(m, limits)
    if m.action.primitive != table:
        raise WireError("header_mismatch", f"a {m.action.primitive} transition sampled from table {table!r}")


def check_transition(
    data: bytes, table: str = "", limits: ActionLimits | None = None, header: "TransitionHeader | None" = None
) -> Transition:
    """The whole check of an encoded transition, as replay applies it before storing and the
    learner after sampling: decoded and decompressed, its fields' types and values
    (:func:`validate_transition_header`), its table (``table``: the primitive), with ``header`` the
    agreement of body and header, with ``limits`` both states' heightmaps ``size x size`` (colour
    ``size x size x 3``) and at most one centre per label; raises WireError, returns the
    :class:`Transition`."""
    return check_transition_msg(decode(data, TransitionMsg), table, limits, header)


def check_transition_msg(
    m: TransitionMsg, table: str = "", limits: ActionLimits | None = None, header: "TransitionHeader | None" = None
) -> Transition:
    """:func:`check_transition` of a message already decoded."""
    if header is not None and not all(_same(v, w) for v, w in zip(header_values(m), list(header)[:-1])):
        raise WireError("header_mismatch", "the transition's body and its header disagree")
    if table:
        check_sampled_transition(m, table, limits)
    else:
        validate_transition_header(m, limits)
    t = msg_to_transition(m)
    if limits is not None:
        size = limits.heightmap_size
        for s in (t.state, t.next_state):
            if s.depth.shape != (size, size) or s.color.shape != (size, size, 3):
                raise WireError(
                    "bad_shape", f"heightmaps {s.depth.shape} / {s.color.shape}, this run's are {size} x {size}"
                )
            if s.centers.ndim != 2 or s.centers.shape[1] != 2 or not np.isfinite(s.centers).all():
                raise WireError("bad_shape", f"centers of shape {s.centers.shape}, expected (n, 2) and finite")
    return t


# ---------------------------------------------------------------- sample batches
#: the first bytes of a framed batch (not a message: its third byte is no codec letter)
SAMPLE_BATCH_MAGIC = b"SGSB"


def encode_sample_batch(batch: SampleBatch) -> bytes:
    """A batch as one buffer: magic, the header's length (4 bytes, little-endian), the header
    (the batch with empty item data and the items' lengths in ``sizes``), then the items' bytes
    back to back, so that :func:`decode_sample_batch` takes them as views, not copies."""
    datas = [i.data for i in batch.items]
    head = _batch_head(batch)
    return b"".join([SAMPLE_BATCH_MAGIC, len(head).to_bytes(4, "little"), head, *datas])


def _batch_head(batch: SampleBatch) -> bytes:
    """The encoded batch with empty item data and the items' lengths in ``sizes``."""
    return encode(
        dataclasses.replace(
            batch,
            items=[dataclasses.replace(i, data=b"") for i in batch.items],
            sizes=[len(i.data) for i in batch.items],
        )
    )


#: the first bytes of the first part of a batch sent in parts, and of each other part
SAMPLE_PARTS_MAGIC, SAMPLE_PART_MAGIC = b"SGSM", b"SGSC"
#: the most parts one batch may come in (a reply of 32 x 600 KB in parts of 2 MiB takes 10)
MAX_SAMPLE_PARTS = 1024


def encode_sample_batch_parts(batch: SampleBatch, part_bytes: int) -> list[bytes]:
    """A batch as whole items in parts of about ``part_bytes`` (each holds at least one item):
    one reply per part lets a big batch stream through the router, which stores and forwards
    each reply whole.  The first part: magic, the header's length, the header (as in
    :func:`encode_sample_batch`), the number of parts (4 bytes each, little-endian), then its
    items' bytes; every other part: magic, its index, its items' bytes.  One part is the
    single frame of :func:`encode_sample_batch` (so is any batch when ``part_bytes`` <= 0)."""
    if part_bytes <= 0:
        return [encode_sample_batch(batch)]
    datas = [i.data for i in batch.items]
    groups: list[list] = [[]]
    size = 0
    # parts of at least total / MAX_SAMPLE_PARTS bytes, so that no batch needs more parts than a
    # client accepts
    part_bytes = max(part_bytes, -(-sum(len(d) for d in datas) // MAX_SAMPLE_PARTS))
    for d in datas:
        if groups[-1] and len(d) and size + len(d) > part_bytes:  # (an empty item joins the part)
            groups.append([])
            size = 0
        groups[-1].append(d)
        size += len(d)
    if len(groups) == 1:
        return [encode_sample_batch(batch)]
    head = _batch_head(batch)
    first = b"".join(
        [SAMPLE_PARTS_MAGIC, len(head).to_bytes(4, "little"), head, len(groups).to_bytes(4, "little"), *groups[0]]
    )
    return [first] + [b"".join([SAMPLE_PART_MAGIC, i.to_bytes(4, "little"), *g]) for i, g in enumerate(groups) if i]


def decode_sample_batch_parts(parts: Sequence[bytes]) -> SampleBatch:
    """Inverse of :func:`encode_sample_batch_parts`, the parts in any order (one part: as
    :func:`decode_sample_batch`); each item's ``data`` is a view into its part.  A missing,
    repeated or extra part, or an item cut across two, is a WireError."""
    if len(parts) == 1 and bytes(memoryview(parts[0])[:4]) != SAMPLE_PARTS_MAGIC:
        return decode_sample_batch(parts[0])
    views = [memoryview(p) for p in parts]
    firsts = [v for v in views if bytes(v[:4]) == SAMPLE_PARTS_MAGIC]
    if len(firsts) != 1 or len(views) > MAX_SAMPLE_PARTS:
        raise WireError("bad_shape", f"sample batch: {len(firsts)} first parts among {len(views)}")
    first = firsts[0]
    n = int.from_bytes(first[4:8], "little") if len(first) >= 8 else -1
    if not 0 < n <= len(first) - 12:
        raise WireError("bad_shape", f"sample batch: header of {n} bytes in a {len(first)}-byte first part")
    batch = decode(first[8 : 8 + n], SampleBatch)
    k = int.from_bytes(first[8 + n : 12 + n], "little")
    if not 0 < k == len(views):
        raise WireError("bad_shape", f"sample batch: {len(views)} parts of a batch in {k}")
    ordered: list[memoryview | None] = [first[12 + n :]] + [None] * (k - 1)
    for v in views:
        if v is first:
            continue
        i = int.from_bytes(v[4:8], "little") if len(v) >= 8 and bytes(v[:4]) == SAMPLE_PART_MAGIC else 0
        if not 0 < i < k or ordered[i] is not None:
            raise WireError("bad_shape", f"sample batch: part {i} of {k} unexpected ({len(views)} parts)")
        ordered[i] = v[8:]
    sizes = batch.sizes
    if len(sizes) != len(batch.items) or any(s < 0 for s in sizes):
        raise WireError("bad_shape", f"sample batch: {len(batch.items)} items, {len(sizes)} sizes")
    part, pos = 0, 0
    for item, size in zip(batch.items, sizes):
        while part < k - 1 and pos == len(ordered[part]) and size:  # type: ignore[arg-type]
            part, pos = part + 1, 0
        if pos + size > len(ordered[part]):  # type: ignore[arg-type]
            raise WireError("bad_shape", f"sample batch: an item of {size} bytes runs past part {part}")
        item.data = ordered[part][pos : pos + size]  # type: ignore[index]
        pos += size
    if part != k - 1 or pos != len(ordered[part]):  # type: ignore[arg-type]
        raise WireError("bad_shape", f"sample batch: bytes left after the items (part {part} of {k})")
    return batch


def decode_sample_batch(data: bytes) -> SampleBatch:
    """Inverse of :func:`encode_sample_batch` (a plain SampleBatch message is decoded too);
    each item's ``data`` is a memoryview into ``data``."""
    view = memoryview(data)
    if bytes(view[:4]) != SAMPLE_BATCH_MAGIC:
        return decode(data, SampleBatch)
    n = int.from_bytes(view[4:8], "little") if len(view) >= 8 else -1
    if not 0 < n <= len(view) - 8:
        raise WireError("bad_shape", f"sample batch: header of {n} bytes in a {len(view)}-byte buffer")
    batch = decode(view[8 : 8 + n], SampleBatch)
    sizes = batch.sizes
    if len(sizes) != len(batch.items) or any(s < 0 for s in sizes) or 8 + n + sum(sizes) != len(view):
        raise WireError(
            "bad_shape",
            f"sample batch: {len(batch.items)} items, {len(sizes)} sizes summing to "
            f"{sum(sizes)}, {len(view) - 8 - n} bytes after the header",
        )
    pos = 8 + n
    for item, size in zip(batch.items, sizes):
        item.data = view[pos : pos + size]
        pos += size
    return batch


# ---------------------------------------------------------------- named arrays (weights)
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_ALIGN = 8


def encode_arrays(arrays: dict[str, np.ndarray], level: int = 1) -> bytes | bytearray:
    """Serialise a flat {name: array} mapping (a state dict) as one packed buffer.

    The msgpack body is ``{"index": [[name, dtype, shape, offset], ...], "data": bytes}``:
    every array lies in ``data`` at an 8-byte-aligned offset, floating-point arrays first
    and grouped by dtype, so :func:`decode_arrays` checks finiteness in one call per dtype
    and returns zero-copy views.  ``level`` > 0 compresses with zstd at that level
    (``level=0``: not compressed; network weights barely compress, so the weight broadcast
    skips the cost). :func:`sag.weights.encode_state` writes the same bytes from a network's
    tensors without the arrays in between.
    """
    items = [
        (k, a if a.flags.c_contiguous and a.dtype.isnative else np.array(a, dtype=a.dtype.newbyteorder("="), order="C"))
        for k, a in ((k, np.asarray(v)) for k, v in arrays.items())
    ]  # (ascontiguousarray makes 0-d 1-d)
    out, dst, spans = arrays_buffer([(k, a.dtype, a.shape) for k, a in items])
    for i, o, n in spans:
        dst[o : o + n] = memoryview(items[i][1].reshape(-1)).cast("B")
    return zstandard.ZstdCompressor(level=level).compress(out) if level > 0 else out


def arrays_buffer(specs: list[tuple[str, np.dtype, tuple]]) -> tuple[bytearray, memoryview, list[tuple[int, int, int]]]:
    """A message of :func:`encode_arrays`'s layout for arrays of ``specs`` ``[(name, dtype,
    shape)]`` with its index written and its data not: ``(message, view of its data, spans)``,
    where span ``(i, offset, nbytes)`` is where array ``i`` goes in the data. The layout of the
    last network is kept: a later version of it costs no index."""
    global _last_encode
    signature = [(k, np.dtype(d).str, tuple(shape)) for k, d, shape in specs]
    cached = _last_encode  # one read: another thread may encode another network
    if cached is not None and cached[0] == signature:
        _, head, spans, total = cached  # the same network as last time: the same layout
    else:
        dtypes = [np.dtype(d) for _, d, _ in specs]
        sizes = [dt.itemsize * math.prod(shape) for dt, (_, _, shape) in zip(dtypes, specs)]
        order = sorted(range(len(specs)), key=lambda i: (dtypes[i].kind != "f", dtypes[i].name))
        offsets, off = [0] * len(specs), 0
        for i in order:
            offsets[i] = off
            off += -(-sizes[i] // _ALIGN) * _ALIGN
        index = [[k, dtypes[i].name, list(shape), offsets[i]] for i, (k, _, shape) in enumerate(specs)]
        spans = [(i, offsets[i], sizes[i]) for i in order]
        total = off
        if total >= 2**32:
            raise ValueError(f"encode_arrays: {total} bytes of arrays do not fit one message (4 GiB at most)")
        # msgpack {"index": [...], "data": <bin 32>} written by hand, so the arrays are copied
        # once, straight into the message (msgpack.unpackb reads it as any other map)
        head = (
            b"\x82"
            + msgpack.packb("index")
            + msgpack.packb(index, use_bin_type=True)
            + msgpack.packb("data")
            + b"\xc6"
            + total.to_bytes(4, "big")
        )
        _last_encode = (signature, head, spans, total)
    out = bytearray(len(head) + total)
    out[: len(head)] = head
    return out, memoryview(out)[len(head) :], spans


def decode_arrays(blob: bytes) -> dict[str, np.ndarray]:
    """Inverse of :func:`encode_arrays` (compressed or not), validating every array:
    names, dtypes, shapes, bounds of each array in the buffer, finite floats.

    Every weight version of one network begins with the same bytes (the index and the data's
    length): when a buffer begins as the last one did, the index is neither parsed nor checked
    again, only compared, and the arrays are slices of one view per dtype."""
    return check_arrays(blob).views()


class ArrayViews(Mapping):
    """The arrays of a message :func:`check_arrays` has checked: ``{name: view}`` (read-only
    over ``bytes``; over a client's mapping they are writable, and nothing should write them),
    the views made on first access (an actor that copies a version into its network walks
    the arrays once, not once to make views and again to copy them)."""

    def __init__(self, data: memoryview, entries: list[tuple]) -> None:
        self._data, self._entries = data, entries
        self._views: dict[str, np.ndarray] | None = None

    def views(self) -> dict[str, np.ndarray]:
        """Every array, as a dict of views into the message."""
        if self._views is None:
            bases = {
                dtype: np.frombuffer(self._data, dtype=dtype, count=len(self._data) // np.dtype(dtype).itemsize)
                for dtype in {e[1] for e in self._entries}
            }
            out = {}
            for name, dtype, count, offset, shape in self._entries:
                base = bases[dtype]
                start = offset // base.itemsize  # offsets are multiples of the item size (_layout)
                out[name] = base[start : start + count].reshape(shape)
            self._views = out
        return self._views

    def __getitem__(self, name: str) -> np.ndarray:
        return self.views()[name]

    def __iter__(self) -> Iterator[str]:
        return (e[0] for e in self._entries)

    def __len__(self) -> int:
        return len(self._entries)


def check_arrays(blob: bytes) -> ArrayViews:
    """:func:`decode_arrays`'s checks (WireError on any failure), its arrays made on demand."""
    global _last_layout
    raw = _decompress(blob) if bytes(blob[:4]) == ZSTD_MAGIC else blob
    cached = _last_layout  # one read: another thread may decode another network
    view = memoryview(raw).cast("B")
    if cached is not None and len(view) == len(cached[0]) + cached[1][2] and bytes(view[: len(cached[0])]) == cached[0]:
        prefix, layout = cached
        data = view[len(prefix) :]
    else:
        prefix, layout, data = b"", None, None
        obj = _split_arrays(view)
        if obj is None:  # not laid out as encode_arrays writes it: parse the whole map
            try:
                obj = msgpack.unpackb(
                    raw, raw=False, max_bin_len=MAX_DECOMPRESSED_BYTES, max_array_len=MAX_LIST, max_map_len=MAX_LIST
                )
            except Exception as exc:
                raise WireError("bad_msgpack", f"arrays: {exc}") from None
        else:
            prefix = bytes(view[: len(view) - len(obj["data"])])
        if (
            not isinstance(obj, dict)
            or set(obj) != {"index", "data"}
            or not isinstance(obj["index"], list)
            or not isinstance(obj["data"], (bytes, memoryview))
        ):
            raise WireError("bad_body", "arrays: expected {index: [...], data: bytes}")
        data = obj["data"]
        layout = _layout(obj["index"], len(data))
        if layout[2] > len(data):
            raise WireError("bad_shape", f"arrays: the index needs {layout[2]} bytes, the buffer holds {len(data)}")
        layout = (layout[0], layout[1], len(data))
    for dtype, a, n in layout[1]:  # one isfinite per contiguous run of floats (padding is zeros)
        if not np.isfinite(np.frombuffer(data, dtype=dtype, count=n, offset=a)).all():
            raise WireError("not_finite", f"arrays: {dtype} data hold NaN or infinity")
    if prefix:
        _last_layout = (prefix, layout)
    return ArrayViews(data, layout[0])


_ARRAYS_HEAD = b"\x82\xa5index"


def _split_arrays(raw: bytes | bytearray | memoryview) -> dict[str, Any] | None:
    """``{"index": [...], "data": memoryview}`` without copying the data, for a buffer that
    begins as :func:`encode_arrays` writes it (the index first, then the data as bin 32);
    None for any other layout (then the caller parses the whole map)."""
    view = memoryview(raw).cast("B")
    if view[: len(_ARRAYS_HEAD)] != _ARRAYS_HEAD:
        return None
    unp = msgpack.Unpacker(
        raw=False,
        max_bin_len=MAX_DECOMPRESSED_BYTES,
        max_array_len=MAX_LIST,
        max_map_len=MAX_LIST,
        max_buffer_size=len(view),
    )
    # the index is small: feed it a piece at a time rather than the whole buffer (a copy)
    pos, step = len(_ARRAYS_HEAD), 1 << 16
    got: list[Any] = []  # the index, then the key "data": kept across the feeds
    while True:
        unp.feed(view[pos : pos + step])
        pos += step
        try:
            while len(got) < 2:
                got.append(unp.unpack())
            index, key = got
            break
        except msgpack.OutOfData:
            if pos >= len(view):
                raise WireError("bad_msgpack", "arrays: the buffer ends inside the index") from None
            continue
        except Exception as exc:
            raise WireError("bad_msgpack", f"arrays: {exc}") from None
    at = len(_ARRAYS_HEAD) + unp.tell()
    if key != "data" or bytes(view[at : at + 1]) != b"\xc6" or len(view) < at + 5:
        return None
    n = int.from_bytes(view[at + 1 : at + 5], "big")
    if len(view) != at + 5 + n:
        raise WireError("bad_shape", f"arrays: the data claims {n} bytes, the buffer holds {len(view) - at - 5}")
    return {"index": index, "data": view[at + 5 :]}


#: the bytes before the data of the last buffer :func:`decode_arrays` validated (the index and
#: the data's length) and its layout ``(entries, float runs, data bytes)``: every weight version
#: of one network begins with the same bytes, so its index is checked once
_last_layout: tuple[bytes, tuple] | None = None
#: (signature, the bytes before the data, spans, data bytes) of the last network
#: :func:`encode_arrays` laid out
_last_encode: tuple[list, bytes, list, int] | None = None


def _layout(index: list, nbytes: int) -> tuple[list[tuple], list[tuple[str, int, int]], int]:
    """Validate an arrays index: ``([(name, dtype, count, offset, shape)], float runs
    [(dtype, offset, count)], bytes needed)``."""
    entries, names, end = [], set(), 0
    runs: dict[str, list[tuple[int, int]]] = {}
    for entry in index:
        if not (isinstance(entry, list) and len(entry) == 4 and isinstance(entry[0], str)):
            raise WireError("bad_array", f"arrays: bad index entry {str(entry)[:80]}")
        name, dtype, shape, offset = entry
        if name in names:
            raise WireError("bad_array", f"arrays: {name} twice")
        names.add(name)
        _check_dtype(dtype, name)
        _check_shape(shape, name)
        count, itemsize = _element_count(shape, name), np.dtype(dtype).itemsize
        if (
            not isinstance(offset, int)
            or isinstance(offset, bool)
            or offset < 0
            or offset % itemsize
            or offset + count * itemsize > nbytes
        ):
            raise WireError(
                "bad_shape", f"{name}: {count} x {dtype} at offset {offset!r} " f"outside the {nbytes}-byte buffer"
            )
        end = max(end, offset + count * itemsize)
        entries.append((name, dtype, count, offset, tuple(shape)))
        if np.dtype(dtype).kind == "f" and count:
            runs.setdefault(dtype, []).append((offset, offset + count * itemsize))
    float_runs = []
    for dtype, spans in runs.items():
        spans.sort()
        merged = [list(spans[0])]
        for a, b in spans[1:]:
            if a - merged[-1][1] < _ALIGN:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        float_runs += [(dtype, a, (b - a) // np.dtype(dtype).itemsize) for a, b in merged]
    return entries, float_runs, end
