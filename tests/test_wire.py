"""The wire format: round trips, and malformed input rejected with WireError (never a crash)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sag import wire
from sag.types import Action, State, Transition
from sag.wire import (
    Heartbeat,
    PriorityUpdate,
    SampleRequest,
    TransitionMsg,
    WireError,
    decode,
    encode,
    msg_to_transition,
    transition_to_msg,
)


def make_state(rng: np.random.Generator, size: int = 32) -> State:
    return State(
        color=rng.integers(0, 255, (size, size, 3), dtype=np.uint8),
        depth=rng.random((size, size)).astype(np.float32) * 0.1,
        mask=(rng.random((size, size)) > 0.5).astype(np.uint8),
        cluttered=(rng.random((size, size)) > 0.8).astype(np.uint8),
        labels=rng.integers(0, 5, (size, size)).astype(np.int16),
        centers=rng.random((4, 2)).astype(np.float32),
    )


def make_transition(seed: int = 0) -> Transition:
    rng = np.random.default_rng(seed)
    return Transition(
        state=make_state(rng),
        action=Action("push", 3, 4, 5),
        reward=0.5,
        next_state=make_state(rng),
        done=False,
        stage=1,
        weight_version=7,
        actor_id="a-1",
        episode=2,
        step=3,
    )


def test_transition_round_trip_keeps_every_field():
    t = make_transition()
    back = msg_to_transition(decode(encode(transition_to_msg(t)), TransitionMsg))
    assert back.action == t.action and back.reward == t.reward and back.actor_id == "a-1"
    assert np.array_equal(back.state.color, t.state.color)
    assert np.array_equal(back.next_state.labels, t.next_state.labels)
    # depth travels as float16: 1e-4 m is far below the 2 mm heightmap cell
    assert np.abs(back.state.depth.astype(np.float32) - t.state.depth).max() < 1e-4


def test_the_demonstration_flag_travels_and_must_be_a_bool():
    """Transition.demo (the learner's, like next_q: not in the header) round-trips, a body
    without it decodes as False, and a 1 or "true" in its place is refused."""
    import dataclasses

    t = dataclasses.replace(make_transition(), demo=True)
    body, header = wire.encode_transition(transition_to_msg(t, seq=5))
    back = wire.check_transition(body, "push", header=wire.parse_transition_header(header))
    assert back.demo is True
    assert msg_to_transition(decode(encode(transition_to_msg(make_transition())), TransitionMsg)).demo is False
    for bad in (1, "true"):
        m = dataclasses.replace(transition_to_msg(t), demo=bad)
        with pytest.raises(WireError) as err:
            wire.check_transition(encode(m), "push")
        assert err.value.reason == "bad_type"


def test_priority_update_and_compression_round_trip():
    up = PriorityUpdate(table="push", keys=np.arange(5, dtype=np.int64), priorities=np.ones(5, np.float32))
    for compress in (False, True):
        back = decode(encode(up, compress=compress), PriorityUpdate)
        assert np.array_equal(back.keys, up.keys)


def _envelope(kind: str, body) -> bytes:
    return wire.MAGIC + b"M" + msgpack.packb({"v": wire.SCHEMA_VERSION, "kind": kind, "body": body})


@pytest.mark.parametrize(
    "data,reason",
    [
        (b"", "bad_frame"),
        (b"XX" + b"M" + b"abc", "bad_frame"),
        (wire.MAGIC + b"Q" + b"abc", "bad_frame"),
        (wire.MAGIC + b"Z" + b"not zstd", "bad_compression"),
        (wire.MAGIC + b"M" + b"\xc1", "bad_msgpack"),
        (wire.MAGIC + b"M" + msgpack.packb({"v": 99, "kind": "Heartbeat", "body": {}}), "bad_version"),
        # equal to 1 in Python, but no schema version (the fuzz tests found 1.0 accepted)
        (wire.MAGIC + b"M" + msgpack.packb({"v": 1.0, "kind": "Heartbeat", "body": {}}), "bad_version"),
        (wire.MAGIC + b"M" + msgpack.packb({"v": True, "kind": "Heartbeat", "body": {}}), "bad_version"),
        (_envelope("Pickle", {}), "unknown_kind"),
        (_envelope("SampleRequest", {"table": "push"}), "missing_field"),
        (_envelope("SampleRequest", {"table": "push", "n": "32"}), "bad_type"),
        (_envelope("SampleRequest", {"table": "push", "n": 3, "evil": 1}), "unknown_field"),
        (_envelope("SampleRequest", {"table": "push", "n": 3, "timeout_s": float("nan")}), "not_finite"),
        (
            _envelope(
                "PriorityUpdate",
                {
                    "table": "p",
                    "keys": {"nd": "int64", "shape": [10], "data": b"\0" * 8},
                    "priorities": {"nd": "float32", "shape": [1], "data": b"\0" * 4},
                },
            ),
            "bad_shape",
        ),
        (
            _envelope(
                "PriorityUpdate",
                {
                    "table": "p",
                    "keys": {"nd": "object", "shape": [1], "data": b"\0" * 8},
                    "priorities": {"nd": "float32", "shape": [1], "data": b"\0" * 4},
                },
            ),
            "bad_dtype",
        ),
        (
            _envelope(
                "PriorityUpdate",
                {
                    "table": "p",
                    "keys": {"nd": "float32", "shape": [1], "data": b"\0" * 4},
                    "priorities": {"nd": "float32", "shape": [1], "data": b"\0" * 4},
                },
            ),
            "bad_dtype",
        ),
        (
            _envelope(
                "PriorityUpdate",
                {
                    "table": "p",
                    "keys": {"nd": "int64", "shape": [2**40], "data": b""},
                    "priorities": {"nd": "float32", "shape": [1], "data": b"\0" * 4},
                },
            ),
            "too_large",
        ),
        (
            _envelope(
                "PriorityUpdate",
                {
                    "table": "p",
                    "keys": {"nd": "int64", "shape": [1], "data": b"\0" * 8},
                    "priorities": {"nd": "float32", "shape": [1], "data": np.array([np.inf], np.float32).tobytes()},
                },
            ),
            "not_finite",
        ),
    ],
)
def test_malformed_messages_are_rejected_with_a_reason(data, reason):
    with pytest.raises(WireError) as err:
        decode(data)
    assert err.value.reason == reason


def test_wrong_kind_is_rejected():
    with pytest.raises(WireError) as err:
        decode(encode(SampleRequest(table="push", n=1)), TransitionMsg)
    assert err.value.reason == "wrong_kind"


def test_corrupted_state_blob_is_rejected_on_unpack():
    m = transition_to_msg(make_transition())
    m.states.blob = m.states.blob[: len(m.states.blob) // 2]
    with pytest.raises(WireError):
        msg_to_transition(decode(encode(m), TransitionMsg))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048))
def test_random_bytes_never_crash(data):
    try:
        decode(data)
    except WireError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_mutated_real_messages_are_rejected_or_decoded(data):
    blob = bytearray(encode(transition_to_msg(make_transition())))
    n = data.draw(st.integers(1, 8))
    for _ in range(n):
        i = data.draw(st.integers(0, len(blob) - 1))
        blob[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(1, len(blob)))
    try:
        m = decode(bytes(blob[:cut]))
        if isinstance(m, TransitionMsg):
            msg_to_transition(m)
    except WireError:
        pass


json_like = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**64 - 1)
    | st.floats()
    | st.text(max_size=8)
    | st.binary(max_size=16),
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4),
    max_leaves=20,
)


@settings(max_examples=300, deadline=None)
@given(kind=st.sampled_from(sorted(wire.KINDS)), body=json_like)
def test_well_framed_garbage_bodies_raise_wire_error(kind, body):
    try:
        decode(_envelope(kind, body))
    except WireError:
        pass


def test_heartbeat_counters_must_be_scalars():
    ok = decode(encode(Heartbeat(role="actor", instance="1", time=1.0, counters={"steps": 3.0})))
    assert ok.counters == {"steps": 3.0}
    with pytest.raises(WireError):
        decode(_envelope("Heartbeat", {"role": "a", "instance": "1", "time": 1.0, "counters": {"x": [1]}}))


# ---------------------------------------------------------------- named arrays (weights)
def _arrays() -> dict[str, np.ndarray]:
    return {
        "w": np.arange(5, dtype=np.float32),
        "n": np.array(3, dtype=np.int64),
        "h": np.ones((2, 3), np.float16),
        "empty": np.zeros((0, 4), np.float32),
        "t": np.arange(12.0).reshape(3, 4).T,
        "b": np.array([[1, 2]], np.uint8),
    }


@pytest.mark.parametrize("level", [0, 1])
def test_arrays_round_trip_with_dtypes_shapes_and_0d(level):
    a = _arrays()
    for _ in range(2):  # the second decode goes through the cached layout
        out = wire.decode_arrays(wire.encode_arrays(a, level=level))
        assert list(out) == list(a)
        for k in a:
            assert out[k].dtype == a[k].dtype and out[k].shape == a[k].shape
            np.testing.assert_array_equal(out[k], a[k])


def _packed(index, data: bytes) -> bytes:
    return msgpack.packb({"index": index, "data": data}, use_bin_type=True)


@pytest.mark.parametrize(
    "index,reason",
    [
        ([["w", "float32", [4], 8]], "bad_shape"),  # runs past the buffer
        ([["w", "float32", [2], 2]], "bad_shape"),  # misaligned offset
        ([["w", "float32", [2], -8]], "bad_shape"),  # negative offset
        ([["w", "object", [2], 0]], "bad_dtype"),
        ([["w", "float32", [2, -1], 0]], "bad_shape"),
        ([["w", "float32", [2], 0], ["w", "float32", [2], 8]], "bad_array"),  # a name twice
        ([["w", "float32", [1 << 20, 1 << 20], 0]], "too_large"),
        ([["w", "float32"]], "bad_array"),
    ],
)
def test_arrays_hostile_index_is_refused(index, reason):
    with pytest.raises(WireError) as e:
        wire.decode_arrays(_packed(index, bytes(16)))
    assert e.value.reason == reason


def test_arrays_nan_and_short_buffer_refused_even_with_a_cached_layout():
    a = {"w": np.ones(4, np.float32), "v": np.ones(3, np.float32)}
    blob = wire.encode_arrays(a, level=0)
    wire.decode_arrays(blob)  # caches this layout
    bad = dict(a, v=np.array([1, np.inf, 2], np.float32))
    with pytest.raises(WireError) as e:
        wire.decode_arrays(wire.encode_arrays(bad, level=0))
    assert e.value.reason == "not_finite"
    index = msgpack.unpackb(blob)["index"]
    with pytest.raises(WireError) as e:
        wire.decode_arrays(_packed(index, bytes(8)))  # same index, buffer too short
    assert e.value.reason == "bad_shape"
    with pytest.raises(WireError):
        wire.decode_arrays(b"\x28\xb5\x2f\xfd garbage")
    with pytest.raises(WireError):
        wire.decode_arrays(msgpack.packb({"w": 1}))


def test_arrays_cached_layout_reads_each_versions_own_data_and_a_changed_index_is_parsed():
    a = {"w": np.arange(6, dtype=np.float32).reshape(2, 3), "n": np.array(1, np.int64)}
    wire.decode_arrays(wire.encode_arrays(a, level=0))  # caches this network's layout
    b = {"w": -np.arange(6, dtype=np.float32).reshape(2, 3), "n": np.array(7, np.int64)}
    out = wire.decode_arrays(wire.encode_arrays(b, level=0))  # same bytes before the data
    np.testing.assert_array_equal(out["w"], b["w"])
    assert out["n"] == 7 and out["n"].shape == ()
    # the same sizes under other names and shapes: the index bytes differ, so it is parsed
    c = {"x": np.arange(6, dtype=np.float32).reshape(3, 2), "m": np.array(2, np.int64)}
    out = wire.decode_arrays(wire.encode_arrays(c, level=0))
    assert set(out) == {"x", "m"} and out["x"].shape == (3, 2)
    np.testing.assert_array_equal(out["x"], c["x"])


def test_arrays_read_without_copying_the_data_and_any_other_msgpack_layout_still_decodes():
    a = _arrays()
    blob = bytes(wire.encode_arrays(a, level=0))
    out = wire.decode_arrays(blob)
    assert out["w"].base is not None and not out["w"].flags.writeable  # a view of the message
    obj = msgpack.unpackb(blob)
    other = msgpack.packb({"data": obj["data"], "index": obj["index"]}, use_bin_type=True)  # data first
    np.testing.assert_array_equal(wire.decode_arrays(other)["t"], a["t"])
    with pytest.raises(WireError) as e:
        wire.decode_arrays(blob[:-3])  # the bin 32 header claims 3 bytes more than the buffer holds
    assert e.value.reason in ("bad_shape", "bad_msgpack")


def test_arrays_big_index_and_foreign_byte_order():
    many = {f"layer{i:05d}.weight": np.full(2, i, np.float32) for i in range(3000)}  # index > 64 KiB
    out = wire.decode_arrays(bytes(wire.encode_arrays(many, level=0)))
    assert len(out) == 3000 and out["layer02999.weight"][1] == 2999
    big_endian = np.arange(4, dtype=">f4")
    out = wire.decode_arrays(wire.encode_arrays({"b": big_endian}, level=0))
    np.testing.assert_array_equal(out["b"], np.arange(4, dtype=np.float32))


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_arrays_random_corruption_raises_wire_error_only(data):
    blob = bytearray(wire.encode_arrays(_arrays(), level=data.draw(st.sampled_from([0, 1]))))
    for _ in range(data.draw(st.integers(1, 4))):
        blob[data.draw(st.integers(0, len(blob) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(1, len(blob)))
    try:
        wire.decode_arrays(bytes(blob[:cut]))
    except WireError:
        pass


def test_a_zstd_frame_that_declares_a_huge_size_is_refused_before_allocating():
    # found by the corruption fuzzer: a header claiming ~2.3e18 bytes raised MemoryError
    forged = b"(\xb5/\xfd\xf0\x03\x00U\x05\x00bH "
    with pytest.raises(WireError) as e:
        wire.decode_arrays(forged)
    assert e.value.reason == "too_large"
    with pytest.raises(WireError) as e:
        wire.decode(wire.MAGIC + b"Z" + forged)
    assert e.value.reason == "too_large"
