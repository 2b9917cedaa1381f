"""Fuzz every handler that takes bytes from the network (not only ``decode``).

Each handler gets random bytes, truncated real messages, wrong schema versions,
wrong dtypes, shapes claiming more data than sent, huge declared sizes, NaN/inf,
and wrong or missing keys.  Every such input must be rejected, counted in
``sag_bad_messages_total{reason}`` of the role's Metrics registry, and the handler
must not raise (query handlers raise only BusError, which the bus turns into an
error reply).  The atheris harness in ``fuzz/fuzz_wire.py`` drives the same
handlers with coverage guidance (``pip install .[fuzz]``).
"""

from __future__ import annotations

import zlib
from pathlib import Path

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from sag import wire
from sag.bus import BusError, Message
from sag.metrics import Metrics
from sag.types import Action, FramePair, State, Transition
from sag.wire import FlowControl, PriorityUpdate, SampleRequest, WeightsAnnouncement, encode, transition_to_msg

SETTINGS = settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck))


# ---------------------------------------------------------------- fakes and real messages
class FakeBus:
    """Just enough of :class:`sag.bus.Bus` to build the servers without a router."""

    run_id = "fuzz"

    def key(self, name: str, **parts: str) -> str:
        return f"sag/fuzz/{name}/" + "/".join(parts.values())

    def subscribe(self, key, handler, queue_size=256, batch=0, on_start=None):
        if on_start is not None:  # as Bus's subscription thread does before its first sample
            on_start()
        return None

    def serve(self, key, handler, workers=1, queue_size=64):
        return None

    def publisher(self, key, reliable=True):
        return lambda data, attachment=None: None

    def request(self, key, payload=None, params=None, timeout=None):
        raise BusError("no router in this test")

    def request_many(self, key, params_list, payload=None, timeout=None):
        raise BusError("no router in this test")


def _state(rng: np.random.Generator, n: int = 8) -> State:
    return State(
        color=rng.integers(0, 255, (n, n, 3), dtype=np.uint8),
        depth=rng.random((n, n)).astype(np.float32) * 0.1,
        mask=np.ones((n, n), np.uint8),
        cluttered=np.zeros((n, n), np.uint8),
        labels=np.zeros((n, n), np.int16),
        centers=np.zeros((2, 2), np.float32),
    )


def transition_bytes() -> bytes:
    rng = np.random.default_rng(0)
    t = Transition(
        state=_state(rng),
        action=Action("push", 1, 2, 3),
        reward=0.5,
        next_state=_state(rng),
        done=False,
        stage=1,
        weight_version=1,
        actor_id="a",
        episode=0,
        step=0,
    )
    return encode(transition_to_msg(t, seq=1))


def frame_pair() -> FramePair:
    h, w = 12, 16
    z = np.zeros
    return FramePair(
        frame_id="a-0-0",
        actor_id="a",
        episode=0,
        step=0,
        action=Action("push", 1, 2, 3),
        success=False,
        rgb_before=z((h, w, 3), np.uint8),
        rgb_after=z((h, w, 3), np.uint8),
        depth_before=z((h, w), np.float32),
        depth_after=z((h, w), np.float32),
        density=0.1,
        mean_dist=0.1,
        var_dist=0.1,
        border_occupancy=0.0,
        action_px=z(2, np.float32),
        intrinsics=np.eye(3, dtype=np.float32),
        cam_pose=np.eye(4, dtype=np.float32),
        gt_ids=np.arange(2, dtype=np.int32),
        gt_poses_before=z((2, 7), np.float32),
        gt_poses_after=z((2, 7), np.float32),
        gt_seg_before=z((h, w), np.int32),
        gt_seg_after=z((h, w), np.int32),
    )


REAL = {
    "transition": transition_bytes(),
    "sample": encode(SampleRequest(table="push", n=2, timeout_s=0.0)),
    "priorities": encode(
        PriorityUpdate(table="push", keys=np.arange(3, dtype=np.int64), priorities=np.ones(3, np.float32))
    ),
    "announce": encode(
        WeightsAnnouncement(version=1, stage=1, learner_step=0, nbytes=1, num_chunks=1, chunk_bytes=1, crc32=[0])
    ),
    "framepair": encode(frame_pair(), compress=True),
    "flow": encode(FlowControl(time=1.0, paused={"push": True, "grasp": False})),
}


def _top(data: bytes) -> dict:
    body = data[3:]
    if data[2:3] == b"Z":
        import zstandard

        body = zstandard.ZstdDecompressor().decompress(body)
    return msgpack.unpackb(body, raw=False)


def _pack(top: dict) -> bytes:
    return wire.MAGIC + b"M" + msgpack.packb(top, use_bin_type=True)


def _arrays(obj, path=()):
    """Paths of every array record in a decoded envelope body."""
    if isinstance(obj, dict):
        if set(obj) == {"nd", "shape", "data"}:
            yield path
            return
        for k, v in obj.items():
            yield from _arrays(v, path + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _arrays(v, path + (i,))


def _floats(obj, path=()):
    if isinstance(obj, dict) and set(obj) != {"nd", "shape", "data"}:
        for k, v in obj.items():
            yield from _floats(v, path + (k,))
    elif isinstance(obj, float):
        yield path


def _get(obj, path):
    for p in path:
        obj = obj[p]
    return obj


def _set(obj, path, value):
    _get(obj, path[:-1])[path[-1]] = value


@st.composite
def hostile(draw, name: str) -> bytes:
    """One malformed variant of the real message ``name``."""
    real = REAL[name]
    top = _top(real)
    kind = draw(
        st.sampled_from(
            [
                "random",
                "truncated",
                "version",
                "dtype",
                "short_data",
                "huge_shape",
                "not_finite",
                "extra_key",
                "missing_key",
                "non_str_key",
                "wrong_kind",
                "wrong_type",
            ]
        )
    )
    if kind == "random":
        return draw(
            st.one_of(
                st.binary(max_size=300),
                st.binary(max_size=200).map(lambda b: b"SGM" + b),
                st.binary(max_size=200).map(lambda b: b"SGZ" + b),
            )
        )
    if kind == "truncated":
        plain = _pack(top)
        return plain[: draw(st.integers(0, len(plain) - 1))]
    if kind == "version":
        top["v"] = draw(
            st.one_of(
                st.integers(-(2**63), 2**64 - 1).filter(lambda v: v != wire.SCHEMA_VERSION),
                st.text(max_size=4),
                st.none(),
                st.floats(allow_nan=True),
            )
        )
        return _pack(top)
    if kind == "wrong_kind":
        top["kind"] = draw(st.sampled_from(["Pickle", "Heartbeat" if name != "heartbeat" else "State", 7, None]))
        return _pack(top)
    if kind == "extra_key":
        top["body"][draw(st.sampled_from(["__reduce__", "evil", "x"]))] = 1
        return _pack(top)
    if kind == "missing_key":
        required = [
            k
            for k in top["body"]
            if k
            not in (
                "priority",
                "meta",
                "timeout_s",
                "seq",
                "items",
                "data",
                "paused",
                "next_q",
                "demo",
                "incarnation",
                "checkpointed",
                "remove",
            )
        ]  # optional fields
        del top["body"][draw(st.sampled_from(required))]
        return _pack(top)
    if kind == "non_str_key":
        top["body"][draw(st.integers(0, 9))] = 1
        return _pack(top)
    if kind == "wrong_type":
        field = draw(st.sampled_from(sorted(top["body"])))
        # (a float where the real value is None, as next_q, would be a valid value: text there)
        top["body"][field] = draw(
            st.sampled_from(
                [
                    [1, 2],
                    {"a": [1]},
                    b"\x00" * 3,
                    -1.5 if not isinstance(top["body"][field], (float, type(None))) else "text",
                ]
            )
        )
        if top["body"][field] == _top(real)["body"][field]:
            top["body"][field] = [[[]]]
        return _pack(top)
    arrays = list(_arrays(top["body"]))
    floats = list(_floats(top["body"]))
    if kind == "not_finite" and (floats or arrays):
        bad = draw(st.sampled_from([float("nan"), float("inf"), float("-inf")]))
        float_arrays = [p for p in arrays if _get(top["body"], p)["nd"].startswith("float")]
        if floats and (not float_arrays or draw(st.booleans())):
            _set(top["body"], draw(st.sampled_from(floats)), bad)
        elif float_arrays:
            rec = _get(top["body"], draw(st.sampled_from(float_arrays)))
            arr = np.frombuffer(rec["data"], dtype=rec["nd"]).copy().reshape(-1)
            if arr.size == 0:
                return b"SGM\xc1"
            arr[draw(st.integers(0, arr.size - 1))] = bad
            rec["data"] = arr.tobytes()
        return _pack(top)
    if not arrays:  # a message without arrays: fall back to a wrong type for a field
        top["body"][sorted(top["body"])[0]] = [[[]]]
        return _pack(top)
    rec = _get(top["body"], draw(st.sampled_from(arrays)))
    if kind == "dtype":
        rec["nd"] = draw(st.sampled_from(["object", "complex128", "<U4", "V8", "float128", "int8", "datetime64"]))
        if rec["nd"] == "int8":  # allowed globally, never by the per-field rules
            rec["shape"] = [len(rec["data"])] + [1] * (len(rec["shape"]) - 1)
    elif kind == "short_data":
        rec["shape"] = [s * 2 + 1 for s in rec["shape"]] or [1]
    else:  # huge_shape: sizes far beyond anything the data or the caps allow
        rec["shape"] = [2 ** draw(st.integers(20, 62))] * max(1, len(rec["shape"]))
    return _pack(top)


def bad_count(m: Metrics) -> float:
    return sum(
        s.value
        for fam in m.registry.collect()
        if fam.name == "sag_bad_messages"
        for s in fam.samples
        if s.name == "sag_bad_messages_total"
    )


# ---------------------------------------------------------------- replay
@pytest.fixture(scope="module")
def replay():
    from sag.sections.replay import ReplayConfig, TableConfig
    from replay.server import ReplayMetrics, ReplayServer

    m = Metrics("replay")
    cfg = ReplayConfig(
        tables=(TableConfig(name="push", min_size_to_sample=1), TableConfig(name="grasp", min_size_to_sample=1)),
        checkpoint_period_s=3600,
    )
    from sag.wire import ActionLimits

    # the limits of transition_bytes()'s 8 x 8 states (replay checks every body's size)
    server = ReplayServer(cfg, FakeBus(), ReplayMetrics(m), "", ActionLimits(num_rotations=16, heightmap_size=8))
    yield server, m
    server.stop()


def test_real_messages_are_accepted(replay, tmp_path):
    server, m = replay
    server._on_transition(Message("t", REAL["transition"], {}))
    assert server.tables["push"].size >= 1
    server._on_sample(Message("s", REAL["sample"], {}))
    server._on_priorities(Message("p", REAL["priorities"], {}))
    assert bad_count(m) == 0


@SETTINGS
@given(data=hostile("transition"))
def test_replay_transition_handler(replay, data):
    server, m = replay
    before, size = bad_count(m), server.tables["push"].size
    server._on_transition(Message("sag/fuzz/transitions/evil", data, {}))
    assert bad_count(m) == before + 1
    assert server.tables["push"].size <= max(size, 1)  # nothing new stored


@SETTINGS
@given(
    data=st.one_of(
        hostile("sample"),
        st.builds(
            lambda n, t: encode(SampleRequest(table=t, n=n)),
            st.one_of(st.integers(min_value=-(2**63), max_value=0), st.integers(min_value=10**6, max_value=2**62)),
            st.sampled_from(["push", "nope", "", "../etc"]),
        ),
    )
)
def test_replay_sample_handler(replay, data):
    server, m = replay
    before = bad_count(m)
    with pytest.raises(BusError):
        server._on_sample(Message("sag/fuzz/replay/sample/push", data, {}))
    assert bad_count(m) == before + 1


@SETTINGS
@given(
    data=st.one_of(
        hostile("priorities"),
        st.just(encode(PriorityUpdate(table="push", keys=np.arange(3, dtype=np.int64), priorities=-np.ones(3)))),
        st.just(encode(PriorityUpdate(table="nope", keys=np.arange(3, dtype=np.int64), priorities=np.ones(3)))),
        st.just(encode(PriorityUpdate(table="push", keys=np.arange(3, dtype=np.int64), priorities=np.ones(2)))),
    )
)
def test_replay_priorities_handler(replay, data):
    server, m = replay
    before = bad_count(m)
    server._on_priorities(Message("sag/fuzz/replay/priorities/push", data, {}))
    assert bad_count(m) == before + 1


# ---------------------------------------------------------------- weights
@pytest.fixture(scope="module")
def weights():
    from sag.variables import WeightsClient, WeightsServer

    m_srv, m_cli = Metrics("learner"), Metrics("actor")
    srv = WeightsServer(FakeBus(), on_bad=m_srv.bad_message)
    srv.publish({"w": np.ones(4, np.float32)}, stage=1, learner_step=0)
    cli = WeightsClient(FakeBus(), on_bad=m_cli.bad_message)
    yield srv, m_srv, cli, m_cli
    cli.close()


_param_text = st.text(alphabet=st.characters(codec="utf-8"), max_size=12)


@SETTINGS
@given(
    params=st.one_of(
        st.fixed_dictionaries(
            {"version": _param_text.filter(lambda s: s.strip().lstrip("+-").isdigit() is False and s != "latest")}
        ),
        st.fixed_dictionaries(
            {
                "version": st.just("1"),
                "chunk": st.one_of(
                    st.integers(max_value=-1).map(str),
                    st.integers(min_value=1).map(str),
                    _param_text.filter(lambda s: not s.strip().lstrip("+-").isdigit()),
                ),
            }
        ),
    )
)
def test_weights_server_handler(weights, params):
    srv, m, _, _ = weights
    before = bad_count(m)
    with pytest.raises(BusError):
        srv._handle(Message("sag/fuzz/weights/data", b"", params))
    assert bad_count(m) == before + 1


def test_weights_server_answers_good_queries(weights):
    srv, m, _, _ = weights
    assert wire.decode(srv._handle(Message("k", b"", {"version": "latest"})), WeightsAnnouncement).version == 1
    assert srv._handle(Message("k", b"", {"version": "1", "chunk": "0"}))
    with pytest.raises(BusError):  # not served: an error reply, not a hostile message
        srv._handle(Message("k", b"", {"version": "99", "chunk": "0"}))


@SETTINGS
@given(data=hostile("announce"))
def test_weights_client_announce_handler(weights, data):
    _, _, cli, m = weights
    before, latest = bad_count(m), cli.latest_announced
    cli._on_announce(Message("sag/fuzz/weights/announce", data, {}))
    assert bad_count(m) == before + 1
    assert cli.latest_announced == latest


@SETTINGS
@given(data=hostile("announce"))
def test_weights_client_inline_frame_handler(weights, data):
    """The same bytes as an inline version's attachment, behind its magic and not
    (sag.variables.inline_header), with some weights as the payload."""
    from sag.variables import INLINE_MAGIC

    _, _, cli, m = weights
    before, latest = bad_count(m), cli.latest_announced
    cli._on_announce(Message("sag/fuzz/weights/announce", bytes(64), {}, INLINE_MAGIC + data))
    cli._on_announce(Message("sag/fuzz/weights/announce", bytes(64), {}, data))
    assert bad_count(m) == before + 2
    assert cli.latest_announced == latest


def test_weights_client_installs_an_inline_version_and_refuses_a_cut_one(weights):
    from sag.variables import inline_header
    from sag.wire import encode_arrays

    _, _, cli, m = weights
    arrays = {"w": np.arange(12, dtype=np.float32).reshape(3, 4)}
    blob = encode_arrays(arrays, level=0)
    ann = WeightsAnnouncement(
        version=cli.latest_announced + 5,
        stage=1,
        learner_step=0,
        nbytes=len(blob),
        num_chunks=1,
        chunk_bytes=4 << 20,
        crc32=[zlib.crc32(blob)],
    )
    before = bad_count(m)
    cli._on_announce(Message("k", bytes(blob)[:-1], {}, inline_header(ann)))
    assert bad_count(m) == before + 1
    cli._on_announce(Message("k", bytes(blob), {}, inline_header(ann)[:-1]))  # a cut announcement
    assert bad_count(m) == before + 2
    cli._on_announce(Message("k", bytes(blob), {}, inline_header(ann)))
    got = cli.poll()
    assert got is not None and got[0] == ann.version and np.array_equal(got[1]["w"], arrays["w"])


@SETTINGS
@given(data=hostile("flow"))
def test_actor_flow_handler(data):
    """The actor's FlowControl handler (sag.replay_client.TransitionWriter.on_flow) on hostile bytes."""
    from types import SimpleNamespace

    from sag.replay_client import TransitionWriter

    m = Metrics("actor")
    fake = SimpleNamespace(on_bad=m.bad_message, _flow={"push": False}, _flow_at=0.0)
    TransitionWriter.on_flow(fake, Message("sag/fuzz/replay/flow", data, {}))
    assert bad_count(m) == 1
    assert fake._flow == {"push": False} and fake._flow_at == 0.0


# ---------------------------------------------------------------- labeler
@pytest.fixture(scope="module")
def labeler(tmp_path_factory):
    from sag.sections.labeler import LabelerConfig
    from labeler.worker import LabelerMetrics, Worker

    m = Metrics("labeler")
    w = Worker(
        LabelerConfig(),
        stream=None,
        out_dir=Path(tmp_path_factory.mktemp("labels")),
        consumer="fuzz",
        mx=LabelerMetrics(m),
    )
    yield w, m
    w.close()


@SETTINGS
@given(data=hostile("framepair"), n=st.integers(0, 10**6))
def test_labeler_process(labeler, data, n):
    from sag.store import Entry

    w, m = labeler
    before = bad_count(m)
    w.process(Entry(f"{n}-0", "evil", data))
    assert bad_count(m) == before + 1
    last = (w.dir / "manifest.jsonl").read_text().splitlines()[-1]
    assert '"accepted": false' in last and f'"{n}-0"' in last
